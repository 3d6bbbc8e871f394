"""Telemetry that cannot go backwards (issue 11, item 2): a vehicle's late, repeated or
impossible LOCAL_POSITION_NED never reaches the table the ground station flies on; each is
counted for the operator. Frames built by pymavlink, fed to the fleet protocol by both of its
routes (the hot path and the demux); then a simulated fleet over loopback UDP whose datagrams
the network reorders."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from gcs_swarm.link import FleetLink, GateLimits, PositionGate, VehicleRebooted
from gcs_swarm.link.protocol import FleetProtocol
from gcs_swarm.live.status import format_status

LINK = "udp://127.0.0.1:9"
PEER = ("127.0.0.1", 14555)
MAX_SPEED_MPS = 10.0  # the mission's limit: 2 x 10 m/s x dt + 1 m between two samples


class Vehicle:
    """One vehicle's downlink as pymavlink encodes it, into a fleet protocol of one."""

    def __init__(self, *, hot_path: bool) -> None:
        self.proto = FleetProtocol(hot_path=hot_path, gate=GateLimits(max_speed_mps=MAX_SPEED_MPS))
        self.m = mav.MAVLink(None, srcSystem=7, srcComponent=1)
        self.now_s = 100.0
        self._send(self.m.heartbeat_encode(2, 3, 0, 0, 4))
        self.proto.set_vehicles(list(self.proto.demux.sessions))
        self._send(self.m.gps_global_origin_encode(-353632610, 1491652300, 584000, 0))
        self.proto.next_events()

    def _send(self, msg: mav.MAVLink_message) -> None:
        data = msg.pack(self.m)
        self.m.seq = (self.m.seq + 1) % 256
        self.proto.receive_data(LINK, PEER, data, self.now_s)
        self.proto.flush()

    def position(self, t_ms: int, north_m: float, east_m: float = 0.0) -> None:
        """A LOCAL_POSITION_NED stamped ``t_ms`` arrives now (and the clock moves on 50 ms)."""
        self._send(self.m.local_position_ned_encode(t_ms, north_m, east_m, -10.0, 0.0, 0.0, 0.0))
        self.now_s += 0.05

    def table(self) -> tuple[int, float]:
        """What the ground station flies on: the sample's time_boot_ms and its north [m]."""
        st = self.proto.telemetry(self.now_s)
        return round(st.stamp_s[0] * 1000), round(float(self.proto.table.pos[0, 0]), 3)

    def counts(self) -> tuple[int, int]:
        st = self.proto.telemetry(self.now_s)
        s = self.proto.session(0)
        assert (s.stale_dropped, s.position_jumps) == (int(st.stale_dropped[0]), int(st.position_jumps[0]))
        assert (s.stale_dropped, s.position_jumps) == (int(self.proto.stale_dropped[0]),
                                                       int(self.proto.position_jumps[0]))
        return s.stale_dropped, s.position_jumps


ROUTES = pytest.mark.parametrize("hot_path", [True, False], ids=["hot-path", "demux"])


@ROUTES
def test_a_late_or_repeated_position_is_dropped_and_counted(hot_path: bool) -> None:
    v = Vehicle(hot_path=hot_path)
    for k in range(3):
        v.position(60_000 + 50 * k, 0.5 * k)
    assert v.table() == (60_100, 1.0)
    v.position(60_075, 0.75)  # overtaken on the way: older than the newest
    v.position(60_100, 1.0)  # the same datagram twice
    v.position(59_000, -9.0)  # a second late: still no reboot (that is 2 s back)
    assert v.table() == (60_100, 1.0)
    assert v.proto.session(0).local_position.time_boot_ms == 60_100  # the session agrees
    assert v.counts() == (3, 0)
    assert v.proto.telemetry(v.now_s).samples[0] == 3  # only the samples taken
    v.position(60_150, 1.5)
    assert v.table() == (60_150, 1.5)


@ROUTES
def test_a_reboot_starts_the_order_again(hot_path: bool) -> None:
    v = Vehicle(hot_path=hot_path)
    for k in range(3):
        v.position(60_000 + 50 * k, 0.5 * k)
    v.position(800, 30.0)  # rebooted: its clock starts again, its EKF picked another origin
    assert any(isinstance(e, VehicleRebooted) for _, e in v.proto.next_events())
    assert v.table() == (800, 30.0)  # taken, however far back and away
    v.position(750, 29.0)  # older than the reboot's first sample
    v.position(850, 30.0)
    assert v.table() == (850, 30.0)
    assert v.counts() == (1, 0)


@ROUTES
def test_a_position_beyond_the_speed_limit_is_flagged_not_flown_on(hot_path: bool) -> None:
    v = Vehicle(hot_path=hot_path)
    v.position(60_000, 0.0)
    v.position(60_050, 1.9)  # 38 m/s for 50 ms: within 2 x 10 m/s x 0.05 s + 1 m = 2 m
    assert v.table() == (60_050, 1.9)
    v.position(60_100, 1.9 + 2.1)  # 2.1 m in 50 ms: beyond
    assert v.table() == (60_050, 1.9) and v.counts() == (0, 1)
    v.position(60_150, 53.0)  # issue 11's forged sample, 53 m away
    assert v.table() == (60_050, 1.9) and v.counts() == (0, 2)
    v.position(60_200, 2.4)  # the vehicle's own next sample: taken, the jumps forgotten
    assert v.table() == (60_200, 2.4)
    v.position(60_250, 53.0)  # one forged sample again: one alone is never taken
    v.position(60_300, 2.9)
    assert v.table() == (60_300, 2.9) and v.counts() == (0, 3)


@ROUTES
def test_a_position_that_stays_jumped_is_taken_on_its_third_sample(hot_path: bool) -> None:
    """An EKF reset moves the estimate for good: three samples in a row that agree with each
    other (and with physics) but not with the last one taken are the vehicle's new track."""
    v = Vehicle(hot_path=hot_path)
    v.position(60_000, 0.0)
    v.position(60_050, 40.0)
    v.position(60_100, 40.2)
    assert v.table() == (60_000, 0.0) and v.counts() == (0, 2)
    v.position(60_075, 40.1)  # a late one of the new track changes nothing
    assert v.counts() == (1, 2)
    v.position(60_150, 40.4)
    assert v.table() == (60_150, 40.4)
    v.position(60_200, 40.6)  # and it follows the new track from there
    assert v.table() == (60_200, 40.6) and v.counts() == (1, 2)
    # jumps that do not agree with each other never make a track
    for k, north in enumerate((0.0, 80.0, 0.0, 80.0)):
        v.position(60_250 + 50 * k, north)
    assert v.table() == (60_200, 40.6) and v.counts() == (1, 6)


@ROUTES
def test_a_vehicle_silent_for_a_while_is_taken_back_wherever_it_flew(hot_path: bool) -> None:
    v = Vehicle(hot_path=hot_path)
    v.position(60_000, 0.0)
    v.position(70_000, 60.0, 80.0)  # 100 m in 10 s: 10 m/s
    assert v.table() == (70_000, 60.0) and v.counts() == (0, 0)


def test_a_gate_without_a_speed_limit_keeps_the_order_only() -> None:
    gate = PositionGate(2)
    assert gate.admit(0, 1000, 0.0, 0.0, 0.0, 0)
    assert gate.admit(0, 1050, 5000.0, 0.0, 0.0, 0)  # no limit: any distance
    assert not gate.admit(0, 1050, 0.0, 0.0, 0.0, 0)
    assert gate.admit(0, 10, 0.0, 0.0, 0.0, 1)  # another epoch (a reboot): taken
    ok = gate.admit_many(np.array([0, 1]), np.array([5, 7]), np.zeros((2, 3)), np.array([1, 0]))
    assert ok.tolist() == [False, True]
    assert gate.stale_dropped.tolist() == [2, 0] and gate.jumps.tolist() == [0, 0]


@pytest.mark.parametrize("kwargs, needle", [
    ({"max_speed_mps": 0.0}, "max_speed_mps must be a positive number of m/s or None, got 0.0"),
    ({"speed_factor": 0.5}, "speed_factor must be >= 1, got 0.5"),
    ({"slack_m": -1.0}, "slack_m must be >= 0 m"),
    ({"confirm_samples": 1}, "confirm_samples must be an integer >= 2, got 1"),
])
def test_gate_limits_say_what_to_fix(kwargs: dict, needle: str) -> None:
    with pytest.raises(ValueError, match=needle):
        GateLimits(**kwargs)


def test_the_status_line_shows_late_and_jumped_positions() -> None:
    common = dict(mission="m", phase="mission", t_s=1.0, duration_s=2.0, stage="s", stage_index=0,
                  stages=1, stage_progress=0.5, group_err_m=[0.1], flying=3, total=3, lost=0,
                  excluded=0, max_age_s=0.05, min_sep_m=5.0, safety_radius_m=2.0)
    assert "late" not in format_status(**common) and "jump" not in format_status(**common)
    line = format_status(**common, stale_dropped=37, position_jumps=1)
    assert "link 3/3 ok, age 0.05s, 37 late, 1 jump " in line
    assert "2 jumps" in format_status(**common, position_jumps=2)


# ---------------------------------------------------------------- over loopback UDP
@pytest.mark.timeout(120)
@pytest.mark.slow
async def test_reordered_datagrams_over_udp_never_move_the_table_backwards(tmp_path) -> None:
    """vehicle-sim's downlinks delay each datagram by 10-110 ms (seeded jitter), so 20 Hz
    positions overtake each other on the way. Every snapshot's sample is at least as new as
    the one before, and the drops counted are exactly the late samples the tlog shows (the
    frames in the order the ground station took them)."""
    from vehicle_sim import SimFleet

    tlog = tmp_path / "fleet.tlog"
    n = 3
    async with SimFleet(count=n, speedup=2.0, ekf_delay_s=0.5, seed=21) as sim, \
            FleetLink.connect([f"udp://{e.host}:{e.port}" for e in sim.endpoints], expected=n,
                              tlog=str(tlog), gate=GateLimits(max_speed_mps=MAX_SPEED_MPS)) as fleet:
        await fleet.discover(timeout_s=10, settle_s=0.0)
        await fleet.request_telemetry(rate_hz=20)
        await fleet.wait_ready(timeout_s=20)
        sim.set_latency(0.01, jitter_s=0.1)  # both ways, sim seconds
        stamps = []
        loop = asyncio.get_running_loop()
        end = loop.time() + 3.0
        while loop.time() < end:
            await asyncio.sleep(0.01)
            stamps.append(fleet.state().stamp_s)
        sim.set_latency(0.0)
        await asyncio.sleep(0.3)  # what is still on the way arrives
        final = fleet.state()
    stamps_ms = np.rint(np.array(stamps) * 1000)
    assert (np.diff(stamps_ms, axis=0) >= 0).all()  # never backwards
    assert (stamps_ms[-1] - stamps_ms[0] > 2000).all()  # and it moved on: ~6 s of vehicle time
    # the late samples, from the frames as taken: one older than (or as old as) the newest before it
    conn = mavutil.mavlink_connection(str(tlog))
    newest: dict[int, int] = {}
    late = np.zeros(n, dtype=np.int64)
    while (msg := conn.recv_match(type="LOCAL_POSITION_NED")) is not None:
        sysid, t = msg.get_srcSystem(), msg.time_boot_ms
        if t <= newest.get(sysid, -1):
            late[sysid - 1] += 1
        newest[sysid] = max(t, newest.get(sysid, -1))
    assert late.tolist() == final.stale_dropped.tolist()
    assert (late > 5).all(), late  # 20 Hz against 100 ms of jitter: many overtake
    assert final.position_jumps.tolist() == [0] * n  # on the ground: nothing out of reach
