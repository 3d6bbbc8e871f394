"""MAVLink outputs (``--out``): another ground station watches the fleet, and cannot fly it.

The ground station's side is the real :class:`~gcs_swarm.link.outputs.MavlinkOutputs` on real
loopback UDP sockets, fed the frames three vehicles would send (made here with pymavlink); the
observer is a real pymavlink ``mavutil`` connection, as MAVProxy opens its master. No fleet
link: what would reach a vehicle is what the outputs hand to their ``route`` (kept here). The
live story on vehicle-sim with a real MAVProxy is ``tests/test_mavlink_outputs_live.py``.
"""

from __future__ import annotations

import asyncio
import contextlib
import socket

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as m2

from gcs_swarm.errors import EndpointError
from gcs_swarm.link import FleetLink
from gcs_swarm.link.output_cache import CachedVehicle, FrameCache, split_frames
from gcs_swarm.link.output_session import OutputSession
from gcs_swarm.link.output_spec import parse_output
from gcs_swarm.link.outputs import MavlinkOutputs
from gcs_swarm.link.params import ParamValue
from gcs_swarm.live import FlyOptions
from vehicle_sim.fleet import SimFleet

pytestmark = pytest.mark.timeout(30)

SYSIDS = (1, 2, 3)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Vehicles:
    """What three ArduCopters send a ground station: HEARTBEAT, GLOBAL_POSITION_INT, once their
    AUTOPILOT_VERSION; and the parameters the ground station has read of them."""

    def __init__(self) -> None:
        self.mavs = {s: m2.MAVLink(None, srcSystem=s, srcComponent=1) for s in SYSIDS}
        self.params = {s: {"FS_GCS_ENABLE": ParamValue("FS_GCS_ENABLE", 5.0, m2.MAV_PARAM_TYPE_INT8, 7, 900, 0.0),
                           "FS_GCS_TIMEOUT": ParamValue("FS_GCS_TIMEOUT", 5.0, m2.MAV_PARAM_TYPE_REAL32, 8, 900, 0.0)}
                       for s in SYSIDS}
        self.t_ms = 0

    def cached(self) -> list[CachedVehicle]:
        return [CachedVehicle(s, 1, self.params[s]) for s in SYSIDS]

    def datagram(self, sysid: int) -> bytes:
        mav = self.mavs[sysid]
        self.t_ms += 50
        return (mav.heartbeat_encode(m2.MAV_TYPE_QUADROTOR, m2.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 4, 3).pack(mav)
                + mav.global_position_int_encode(self.t_ms, -353632610 + sysid * 100, 1491652370, 600000,
                                                 10000, 0, 0, 0, 0).pack(mav))

    def version(self, sysid: int) -> bytes:
        mav = self.mavs[sysid]
        return mav.autopilot_version_encode(0, 0x04050000, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
                                            1000 + sysid).pack(mav)


@contextlib.asynccontextmanager
async def running(spec: str, vehicles: Vehicles):
    """The outputs, fed 20 times a second with every vehicle's frames; what they routed."""
    routed: list[tuple[int, bytes]] = []
    outputs = MavlinkOutputs([spec], clock=lambda: asyncio.get_running_loop().time(), vehicles=vehicles.cached,
                             route=lambda sysid, frame: routed.append((sysid, frame)) or 1)
    await outputs.open()
    for s in SYSIDS:
        outputs.vehicle_data(vehicles.version(s))

    async def feed() -> None:
        while True:
            for s in SYSIDS:
                outputs.vehicle_data(vehicles.datagram(s))
            await asyncio.sleep(0.05)

    task = asyncio.create_task(feed())
    try:
        yield outputs, routed
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        await outputs.close()


def observer(port: int, source_system: int = 255) -> mavutil.mavfile:
    return mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=source_system, dialect="ardupilotmega")


async def recv(conn: mavutil.mavfile, kind: str | list[str], timeout_s: float = 3.0, condition: str | None = None):
    return await asyncio.to_thread(conn.recv_match, type=kind, blocking=True, timeout=timeout_s, condition=condition)


async def test_an_observer_sees_every_vehicle_and_its_arm_and_mode_are_refused():
    port = free_port()
    conn = observer(port)
    vehicles = Vehicles()
    try:
        async with running(f"udp:127.0.0.1:{port}", vehicles) as (outputs, routed):
            told: list[tuple[str, int]] = []  # what the operator is told (the fly loop prints it)
            outputs.notify_refused(lambda out, name, source: told.append((name, source)))
            seen: dict[str, set[int]] = {"HEARTBEAT": set(), "GLOBAL_POSITION_INT": set()}
            while any(len(v) < 3 for v in seen.values()):
                msg = await recv(conn, list(seen))
                assert msg is not None, f"the observer saw only {seen}"
                seen[msg.get_type()].add(msg.get_srcSystem())
            conn.target_system, conn.target_component = 2, 1
            conn.mav.command_long_send(2, 1, m2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)  # arm throttle
            ack = await recv(conn, "COMMAND_ACK", condition="COMMAND_ACK.command==400")
            conn.mav.set_mode_send(2, m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 5)  # mode LOITER, the old way
            conn.mav.command_long_send(2, 1, m2.MAV_CMD_DO_SET_MODE, 0, 1, 5, 0, 0, 0, 0, 0)
            mode_ack = await recv(conn, "COMMAND_ACK", condition="COMMAND_ACK.command==176")
            conn.mav.set_position_target_local_ned_send(0, 2, 1, m2.MAV_FRAME_LOCAL_NED, 0b110111000111,
                                                        0, 0, 0, 5, 0, 0, 0, 0, 0, 0, 0)  # fly north at 5 m/s
            conn.mav.mission_count_send(2, 1, 3, m2.MAV_MISSION_TYPE_MISSION)  # a mission upload
            mission_ack = await recv(conn, "MISSION_ACK")
            await asyncio.sleep(0.1)
            counters = outputs.outputs[0].counters
    finally:
        conn.close()
    assert ack.result == m2.MAV_RESULT_DENIED and ack.get_srcSystem() == 2 and ack.target_system == 255
    assert mode_ack.result == m2.MAV_RESULT_DENIED
    assert routed == []  # nothing reached a vehicle
    assert mission_ack.type == m2.MAV_MISSION_DENIED and mission_ack.get_srcSystem() == 2
    assert counters.refused == {"COMMAND_LONG:MAV_CMD_COMPONENT_ARM_DISARM": 1, "SET_MODE": 1,
                                "COMMAND_LONG:MAV_CMD_DO_SET_MODE": 1, "SET_POSITION_TARGET_LOCAL_NED": 1,
                                "MISSION_COUNT": 1}
    assert counters.forwarded > 6 and counters.filtered == counters.rate_dropped == 0
    assert told == [(name, 255) for name in counters.refused]  # once each


async def test_an_rw_output_passes_commands_to_the_addressed_vehicle_as_sent():
    port = free_port()
    second = observer(port, source_system=254)
    vehicles = Vehicles()
    try:
        async with running(f"udp:127.0.0.1:{port},rw", vehicles) as (outputs, routed):
            await recv(second, "HEARTBEAT")
            second.mav.command_long_send(2, 1, m2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
            second.mav.set_mode_send(3, m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 5)
            second.mav.heartbeat_send(m2.MAV_TYPE_GCS, m2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            second.mav.set_position_target_local_ned_send(0, 2, 1, m2.MAV_FRAME_LOCAL_NED, 0b110111000111,
                                                          0, 0, 0, 5, 0, 0, 0, 0, 0, 0, 0)  # a second controller
            for _ in range(40):
                if len(routed) >= 2:
                    break
                await asyncio.sleep(0.025)
            # an observer with this ground station's own system id would take its answers for theirs
            second.mav.srcSystem = 255
            second.mav.command_long_send(1, 1, m2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
            denied = await recv(second, "COMMAND_ACK")
            counters = outputs.outputs[0].counters
    finally:
        second.close()
    assert [s for s, _ in routed] == [2, 3]  # the HEARTBEAT stays here (the vehicles' GCS-loss failsafe is ours)
    parsed = [m2.MAVLink(None).parse_char(f) for _, f in routed]
    assert [(m.get_type(), m.get_srcSystem()) for m in parsed] == [("COMMAND_LONG", 254), ("SET_MODE", 254)]
    assert denied.result == m2.MAV_RESULT_DENIED and counters.routed == 2
    assert list(counters.refused) == [
        "SET_POSITION_TARGET_LOCAL_NED (the swarm streams this vehicle's setpoints: take it out of GUIDED / "
        "OFFBOARD first)",
        "COMMAND_LONG:MAV_CMD_COMPONENT_ARM_DISARM (source system 255 is this ground station's own)"]


async def test_an_observers_reads_are_answered_from_the_cache_not_by_the_vehicles():
    port = free_port()
    conn = observer(port)
    vehicles = Vehicles()
    try:
        async with running(f"udp:127.0.0.1:{port}", vehicles) as (outputs, routed):
            await recv(conn, "HEARTBEAT")
            conn.mav.param_request_list_send(2, 1)
            values = [await recv(conn, "PARAM_VALUE") for _ in range(2)]
            conn.mav.param_request_read_send(3, 1, b"FS_GCS_ENABLE", -1)
            one = await recv(conn, "PARAM_VALUE")
            conn.mav.param_request_read_send(1, 1, b"", 8)  # by the vehicle's index
            by_index = await recv(conn, "PARAM_VALUE")
            conn.mav.param_request_read_send(3, 1, b"WPNAV_SPEED", -1)  # never read by the ground station
            conn.mav.mission_request_list_send(1, 1, m2.MAV_MISSION_TYPE_MISSION)
            count = await recv(conn, "MISSION_COUNT")
            conn.mav.command_long_send(1, 1, m2.MAV_CMD_REQUEST_MESSAGE, 0, m2.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                       0, 0, 0, 0, 0, 0)
            version = await recv(conn, "AUTOPILOT_VERSION")
            conn.mav.command_long_send(1, 1, m2.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                       m2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 1e6, 0, 0, 0, 0, 0)  # 1 Hz for me
            interval_ack = await recv(conn, "COMMAND_ACK", condition="COMMAND_ACK.command==511")
            conn.mav.request_data_stream_send(0, 0, m2.MAV_DATA_STREAM_ALL, 50, 1)
            conn.mav.param_set_send(2, 1, b"FS_GCS_ENABLE", 0, m2.MAV_PARAM_TYPE_INT8)  # a write: refused
            kept = await recv(conn, "PARAM_VALUE")
            await asyncio.sleep(0.1)
            counters = outputs.outputs[0].counters
    finally:
        conn.close()
    assert sorted((v.param_id, v.param_value, v.param_index, v.param_count) for v in values) == [
        ("FS_GCS_ENABLE", 5.0, 7, 900), ("FS_GCS_TIMEOUT", 5.0, 8, 900)]  # numbered as the vehicle does
    assert all(v.get_srcSystem() == 2 for v in values)
    assert (one.get_srcSystem(), one.param_id, one.param_value) == (3, "FS_GCS_ENABLE", 5.0)
    assert (by_index.get_srcSystem(), by_index.param_id) == (1, "FS_GCS_TIMEOUT")
    assert count.count == 0 and count.get_srcSystem() == 1  # no mission was uploaded: the swarm flies setpoints
    assert version.uid == 1001 and version.get_msgbuf() == vehicles.version(1)  # as the vehicle sent it
    assert interval_ack.result == m2.MAV_RESULT_ACCEPTED
    assert outputs.outputs[0].session.intervals_hz == {m2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 1.0}
    assert (kept.get_srcSystem(), kept.param_value) == (2, 5.0)  # the value it keeps: PARAM_SET's "no"
    assert routed == []  # none of it reached a vehicle
    assert counters.unanswered == 1 and counters.answered == 6  # list, reads, mission, version, interval
    assert counters.refused == {"PARAM_SET": 1} and counters.kept_local >= 1


async def test_a_udpin_output_serves_the_station_that_speaks_first():
    port = free_port()
    vehicles = Vehicles()
    async with running(f"udpin:127.0.0.1:{port}", vehicles) as (outputs, _):
        assert outputs.outputs[0].peer is None  # nobody to send to yet
        conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255, dialect="ardupilotmega")
        try:
            conn.mav.heartbeat_send(m2.MAV_TYPE_GCS, m2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            got = await recv(conn, "GLOBAL_POSITION_INT")
        finally:
            conn.close()
    assert got is not None and got.get_srcSystem() in SYSIDS
    assert outputs.outputs[0].counters.kept_local == 1  # its HEARTBEAT went nowhere


def test_the_sysid_filter_and_the_rate_limit_hold_and_signed_frames_pass_as_received():
    vehicles = Vehicles()
    session = OutputSession(parse_output("udp:127.0.0.1:14550,sysids=1-2,rate=2"), vehicles=vehicles.cached,
                            cache=FrameCache())
    mav3 = vehicles.mavs[3]
    received: dict[int, int] = {}
    for k in range(200):  # 10 s at 20 Hz per vehicle
        now_s = k * 0.05
        for s in SYSIDS:
            data = vehicles.datagram(s)
            out = session.outgoing(split_frames(data), data, now_s)
            for _frame, sysid, _, msgid in split_frames(out or b""):
                received[sysid] = received.get(sysid, 0) + (msgid == m2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT)
    assert set(received) == {1, 2}  # vehicle 3 is not this output's
    assert all(19 <= n <= 21 for n in received.values()), received  # 2 Hz over 10 s
    assert session.counters.filtered == 400

    signer = m2.MAVLink(None, srcSystem=1, srcComponent=1)
    signer.signing.secret_key = bytes(range(32))
    signer.signing.sign_outgoing = True
    signed = signer.heartbeat_encode(2, 3, 0, 4, 3).pack(signer) + mav3.heartbeat_encode(2, 3, 0, 4, 3).pack(mav3)
    out = session.outgoing(split_frames(signed), signed, 100.0)
    assert out == signed[:len(out)] and len(out) == 12 + 9 + 13  # vehicle 1's signed frame, byte for byte


def test_out_strings_are_checked_and_forward_is_a_read_only_out():
    spec = parse_output("udp:127.0.0.1:14550,sysids=1-3+7,rate=4,rw")
    assert (spec.mode, spec.host, spec.port, spec.rw, spec.sysids, spec.rate_hz) == (
        "udpout", "127.0.0.1", 14550, True, frozenset({1, 2, 3, 7}), 4.0)
    assert parse_output("udpin:0.0.0.0:14551").mode == "udpin"
    forward = parse_output("127.0.0.1:14550")  # --forward HOST:PORT
    assert (forward.mode, forward.rw, forward.sysids, forward.rate_hz) == ("udpout", False, None, None)
    for bad, why in [("tcp:1.2.3.4:5", "unknown scheme 'tcp'"), ("udp:127.0.0.1:99999", "not within 1..65535"),
                     ("udp:127.0.0.1:14550,rate=0", "rate='0' must be a positive number"),
                     ("udp:127.0.0.1:14550,sysids=0-3", "within 1..255"),
                     ("udp:127.0.0.1:14550,ro", "unknown option 'ro'")]:
        with pytest.raises(EndpointError, match=why):
            parse_output(bad)
    with pytest.raises(ValueError, match=r"FlyOptions.outputs: MAVLink output 'udp:h:1,rate=x': rate='x'"):
        FlyOptions(outputs=("udp:h:1,rate=x",))


@pytest.mark.slow
async def test_on_vehicle_sim_a_read_only_arm_changes_nothing_and_an_rw_one_arms():
    """The real fleet link and vehicle-sim over UDP: the same force-arm and mode change from a
    read-only and an ``rw`` output; only the ``rw`` one reaches the vehicle, whose answer comes
    back to that observer through the output."""
    ro_port, rw_port = free_port(), free_port()
    ro, rw = observer(ro_port), observer(rw_port, source_system=254)
    try:
        async with SimFleet(count=2, speedup=1.0, ekf_delay_s=0.5, seed=5) as sim, \
                FleetLink.connect([f"udp://{e.host}:{e.port}" for e in sim.endpoints], expected=2,
                                  outputs=[f"udp:127.0.0.1:{ro_port}", f"udp:127.0.0.1:{rw_port},rw"]) as fleet:
            await fleet.discover(timeout_s=10, settle_s=0.3)
            mode_before = sim.vehicle(1).mode
            for conn in (ro, rw):
                assert await recv(conn, "HEARTBEAT", condition="HEARTBEAT.get_srcSystem()==2")
            ro.mav.command_long_send(2, 1, m2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 21196, 0, 0, 0, 0, 0)
            ro.mav.command_long_send(2, 1, m2.MAV_CMD_DO_SET_MODE, 0, 1, 9, 0, 0, 0, 0, 0)  # LAND
            ro_ack = await recv(ro, "COMMAND_ACK", condition="COMMAND_ACK.command==400")
            await asyncio.sleep(0.3)
            after_ro = sim.vehicle(1)
            rw.mav.command_long_send(2, 1, m2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 21196, 0, 0, 0, 0, 0)
            rw_ack = await recv(rw, "COMMAND_ACK", condition="COMMAND_ACK.command==400")
            armed = await recv(rw, "HEARTBEAT", condition="HEARTBEAT.get_srcSystem()==2 and "
                                                          "HEARTBEAT.base_mode & 128")
            after_rw = sim.vehicle(1)
            ro_counts, rw_counts = (o.counters for o in fleet.outputs)
    finally:
        ro.close()
        rw.close()
    assert ro_ack.result == m2.MAV_RESULT_DENIED and not after_ro.armed and after_ro.mode == mode_before
    assert ro_counts.refused_total == 2 and ro_counts.routed == 0
    assert rw_ack.result == m2.MAV_RESULT_ACCEPTED and rw_ack.target_system == 254  # the vehicle's own answer
    assert armed is not None and after_rw.armed and not sim.vehicle(0).armed
    assert rw_counts.routed == 1


def test_demo_takes_several_outputs_and_forward_beside_them():
    from gcs_swarm.cli import build_parser
    from gcs_swarm.cli.flying import _fly_options

    args = build_parser().parse_args(["demo", "missions/quick_demo.yaml", "--out", "udp:127.0.0.1:14550",
                                      "--out", "udpin:0.0.0.0:14560,sysids=1-4,rw", "--forward", "127.0.0.1:14551"])
    opts = _fly_options(args)
    assert opts.outputs == ("udp:127.0.0.1:14550", "udpin:0.0.0.0:14560,sysids=1-4,rw")
    assert opts.forward == "127.0.0.1:14551"
