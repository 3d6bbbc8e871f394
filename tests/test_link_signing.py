"""MAVLink 2 signing end to end: the ground station against vehicle-sim over loopback UDP.

Every vehicle is a real UDP socket on 127.0.0.1, every byte real pymavlink or our wire code.
The forged-source attack of issue 11 is made as an attacker makes it: datagrams whose UDP
source is vehicle 3's own port, written with a raw socket (root; without it the test injects
them where the socket would hand them over, the link's receive callback, and says so).
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import socket
import struct
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as m2

from gcs_swarm.errors import SigningError
from gcs_swarm.link import FleetLink
from gcs_swarm.link.provision import provision
from gcs_swarm.link.signing import LinkSigning
from gcs_swarm.wire.keyfile import KeyEntry, KeyRing
from gcs_swarm.wire.signing import signing_timestamp

sim_fleet = pytest.importorskip("vehicle_sim.fleet", reason="vehicle_sim.fleet (SimFleet) not available")
SimFleet = sim_fleet.SimFleet

pytestmark = pytest.mark.timeout(120)
SPEEDUP = 5.0


def endpoints(sim) -> list[str]:
    return [f"udp://{e.host}:{e.port}" for e in sim.endpoints]


def _udp_checksum_free_ip(src: tuple[str, int], dst: tuple[str, int], payload: bytes) -> bytes:
    """An IPv4 + UDP datagram from ``src`` to ``dst`` (UDP checksum 0: none, allowed on IPv4)."""
    udp = struct.pack("!HHHH", src[1], dst[1], 8 + len(payload), 0) + payload
    ip = struct.pack("!BBHHHBBH4s4s", 0x45, 0, 20 + len(udp), 0, 0, 64, socket.IPPROTO_UDP, 0,
                     socket.inet_aton(src[0]), socket.inet_aton(dst[0]))
    return ip + udp  # the kernel fills in the IP checksum


class Forger:
    """Sends datagrams to the ground station with a vehicle's own UDP source address."""

    def __init__(self, fleet: FleetLink) -> None:
        self.fleet = fleet
        self.raw: socket.socket | None = None
        with contextlib.suppress(PermissionError, OSError):
            self.raw = socket.socket(socket.AF_INET, socket.SOCK_RAW, socket.IPPROTO_RAW)
        self.how = "raw socket, spoofed source port" if self.raw else "the link's receive callback"

    def send(self, vehicle_index: int, data: bytes) -> None:
        v = self.fleet.vehicles[vehicle_index]
        src = v.link.remote  # the vehicle's own address: where its datagrams come from
        if self.raw is not None:
            dst = v.link.local_address
            self.raw.sendto(_udp_checksum_free_ip(src, dst, data), (dst[0], 0))
        else:
            v.link._received(data, src)

    def close(self) -> None:
        if self.raw is not None:
            self.raw.close()


def _forgery(sysid: int, time_boot_ms: int, north_m: float, *, key: bytes | None = None) -> bytes:
    """Issue 11's attack: a LOCAL_POSITION_NED 53 m off and a HEARTBEAT in LOITER, claiming
    ``sysid`` (signed with ``key`` if given: a wrong one)."""
    m = m2.MAVLink(None, srcSystem=sysid, srcComponent=1)
    if key is not None:
        m.signing.secret_key = key
        m.signing.sign_outgoing = True
        m.signing.timestamp = signing_timestamp(time.time()) + 10**8
    lpn = m.local_position_ned_encode(time_boot_ms, north_m, 0.0, -3.0, 0.0, 0.0, 0.0).pack(m)
    m.seq += 1
    hb = m.heartbeat_encode(m2.MAV_TYPE_QUADROTOR, m2.MAV_AUTOPILOT_ARDUPILOTMEGA, 0x59, 5, 4).pack(m)
    return lpn + hb


@contextlib.asynccontextmanager
async def streaming(fleet: FleetLink, accel: np.ndarray, period_s: float = 0.02):
    async def run() -> None:
        while True:
            fleet.send_accel_setpoints(accel)
            await asyncio.sleep(period_s)

    task = asyncio.create_task(run(), name="test setpoint stream")
    try:
        yield
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


async def _airborne(sim, fleet: FleetLink) -> list:
    vehicles = await fleet.discover(timeout_s=10, settle_s=0.3)
    await fleet.request_telemetry(rate_hz=20)
    await fleet.wait_ready(timeout_s=20)
    await fleet.for_each(lambda v: v.set_mode("GUIDED"))
    await fleet.for_each(lambda v: v.arm())
    await fleet.for_each(lambda v: v.takeoff(3.0))
    await sim.wait_until(sim.sim_time_s + 5.0, timeout_s=20)
    return vehicles


def _refused(sim, i: int) -> int:
    c = sim.autopilots[i].counters
    return c.unsigned + c.bad_signature


async def test_a_signed_fleet_flies_and_nothing_is_refused_on_either_side():
    ring = KeyRing(KeyEntry.new(), {2: KeyEntry.new()})  # one fleet key, vehicle 2 its own
    async with SimFleet(count=3, speedup=SPEEDUP, ekf_delay_s=1.0, seed=7, signing_keys=ring) as sim, \
            FleetLink.connect(endpoints(sim), expected=[1, 2, 3],
                              signing=LinkSigning(ring, "require")) as fleet:
        await _airborne(sim, fleet)
        # before discovery our HEARTBEAT is signed with the fleet key (the vehicle behind a
        # link is not known yet): vehicle 2, which has its own, refuses those, and only those
        early = [_refused(sim, i) for i in range(3)]
        assert early[0] == early[2] == 0 and early[1] <= 3, early
        accel = np.zeros((3, 3))
        async with streaming(fleet, accel):
            v0 = fleet.state().vel_ned_mps[:, 0].copy()
            accel[:] = [1.0, 0.0, 0.0]
            await sim.wait_until(sim.sim_time_s + 2.0, timeout_s=10)
            state = fleet.state()
        assert state.mode == ["GUIDED"] * 3 and state.armed.all()
        assert np.all(state.vel_ned_mps[:, 0] - v0 > 1.0), state.vel_ned_mps  # the setpoints flew
        assert np.allclose(state.pos_ned_m[:, 2], -3.0, atol=0.5)
        assert fleet.signature_failures().tolist() == [0, 0, 0], fleet.signing.rejected
        refused = [sim.autopilots[i].counters.as_dict() for i in range(3)]
        assert [_refused(sim, i) for i in range(3)] == early, refused  # every frame since verified
        assert all(fleet.signing.verified[s] > 50 for s in (1, 2, 3))


@pytest.mark.parametrize("signing", ["require", "off"])
async def test_the_forged_source_attack(signing: str):
    """Issue 11: LOCAL_POSITION_NED + HEARTBEAT forged from vehicle 3's own UDP source port.
    With ``require`` nothing changes (position, mode, the setpoints it gets) and the forgeries
    are counted; with signing off the same datagrams move it 53 m and out of GUIDED."""
    ring = KeyRing(KeyEntry.new())
    keys = ring if signing == "require" else None
    async with SimFleet(count=3, speedup=SPEEDUP, ekf_delay_s=1.0, seed=8, signing_keys=keys) as sim, \
            FleetLink.connect(endpoints(sim), expected=[1, 2, 3],
                              signing=LinkSigning(ring, signing)) as fleet:
        await _airborne(sim, fleet)
        forger = Forger(fleet)
        try:
            accel = np.zeros((3, 3))
            async with streaming(fleet, accel):
                await sim.wait_until(sim.sim_time_s + 0.5, timeout_s=10)
                before = fleet.state().pos_ned_m[2].copy()
                got_before = sim.autopilots[2].counters.packets
                worst_m, modes = 0.0, set()
                for _ in range(20):
                    t_ms = fleet.vehicles[2].session.vehicle_time_ms(fleet.now()) + 50
                    forger.send(2, _forgery(3, t_ms, before[0] + 53.0))  # unsigned
                    forger.send(2, _forgery(3, t_ms + 1, before[0] + 53.0, key=os.urandom(32)))  # a wrong key
                    await asyncio.sleep(0.01)
                    # what the ground station believes right after each forgery
                    seen = fleet.state()
                    worst_m = max(worst_m, float(np.abs(seen.pos_ned_m[2] - before).max()))
                    modes.add(seen.mode[2])
                    await asyncio.sleep(0.01)
                await sim.wait_until(sim.sim_time_s + 0.5, timeout_s=10)
                got_after = sim.autopilots[2].counters.packets
        finally:
            forger.close()
        failures = fleet.signature_failures()
        if signing == "require":
            assert worst_m < 0.5, (worst_m, forger.how)  # its position never jumped
            assert modes == {"GUIDED"}, (modes, forger.how)  # the forged LOITER never taken
            assert got_after - got_before > 10  # its setpoints kept coming
            assert failures[2] >= 70 and failures[0] == failures[1] == 0, (failures, forger.how)
            rej = fleet.signing.rejected[3]
            assert rej.unsigned >= 35 and rej.bad_signature >= 35, rej
        else:  # the exposure, as issue 11 found it: the forgeries are believed
            assert worst_m > 40.0 or "LOITER" in modes, (worst_m, modes, forger.how)
            assert failures.tolist() == [0, 0, 0]


async def test_a_replayed_signed_frame_is_refused():
    """A signed frame captured off the air (here: the ground station's --forward mirror) and sent
    again from the vehicle's own port is refused as a replay; the position stays the vehicle's."""
    ring = KeyRing(KeyEntry.new())
    cap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    cap.bind(("127.0.0.1", 0))
    cap.setblocking(False)
    try:
        async with SimFleet(count=1, speedup=SPEEDUP, ekf_delay_s=0.5, seed=9, signing_keys=ring) as sim, \
                FleetLink.connect(endpoints(sim), expected=[1], signing=LinkSigning(ring, "require"),
                                  forward=f"127.0.0.1:{cap.getsockname()[1]}") as fleet:
            await fleet.discover(timeout_s=10, settle_s=0.0)
            await fleet.request_telemetry(rate_hz=20)
            await fleet.wait_ready(timeout_s=20)
            captured = []
            while len(captured) < 20:
                with contextlib.suppress(BlockingIOError):
                    data, _ = cap.recvfrom(65536)
                    if data[0] == 0xFD and data[2] == 1 and data[7:10] == b"\x20\x00\x00":  # signed LOCAL_POSITION_NED
                        captured.append(data)
                        continue
                await asyncio.sleep(0.005)
            before = fleet.signing.rejected.get(1)
            replays = 0 if before is None else before.replay
            forger = Forger(fleet)
            try:
                for d in captured:
                    forger.send(0, d)
                await asyncio.sleep(0.3)
            finally:
                forger.close()
            assert fleet.signing.rejected[1].replay - replays >= len(captured), forger.how
            parser = m2.MAVLink(None)  # reads signed frames without the key
            stamps = [x.time_boot_ms for d in captured for x in parser.parse_buffer(d) or []
                      if x.get_type() == "LOCAL_POSITION_NED"]
            assert len(stamps) == len(captured)
            assert fleet.vehicles[0].session.local_position.time_boot_ms > max(stamps)  # kept the newest
    finally:
        cap.close()


@pytest.mark.slow
async def test_require_refuses_a_vehicle_that_does_not_sign_or_signs_with_another_key():
    ring = KeyRing(KeyEntry.new())
    other = KeyRing(KeyEntry.new(), {2: KeyEntry.new()})  # vehicle 2 signs with a key we lack
    async with SimFleet(count=3, speedup=SPEEDUP, seed=10, signing_keys=other) as sim:
        sim.autopilots[2].signing.setup(bytes(32), 0)  # vehicle 3 does not sign at all
        ours = KeyRing(other.fleet)  # the fleet key is right for vehicle 1 only
        async with FleetLink.connect(endpoints(sim), expected=[1, 2, 3],
                                     signing=LinkSigning(ours, "require")) as fleet:
            with pytest.raises(SigningError) as err:
                await fleet.discover(timeout_s=3)
        text = str(err.value)
        assert "system id 2" in text and "bad signature" in text
        assert "system id 3" in text and "unsigned" in text
        assert "system id 1" not in text
        assert ring.fleet.key.hex() not in text and other.fleet.key.hex() not in text


async def test_provision_rotate_revoke_and_the_tlog_holds_no_key(tmp_path):
    """Keys go to fresh vehicles with SETUP_SIGNING and are confirmed by HEARTBEATs that verify;
    a rotation is signed with the old key; a revocation (all-zero key) turns signing off. The
    tlog of all that holds no key and no SETUP_SIGNING."""
    first = KeyRing(KeyEntry.new(), {2: KeyEntry.new()})
    second = first.with_fleet(KeyEntry.new())
    tlog = tmp_path / "provision.tlog"
    async with SimFleet(count=2, speedup=SPEEDUP, seed=11) as sim, \
            FleetLink.connect(endpoints(sim), expected=[1, 2], signing=LinkSigning(KeyRing(), "prefer"),
                              tlog=str(tlog)) as fleet:
        vehicles = await fleet.discover(timeout_s=10, settle_s=0.0)
        results = await provision(fleet, vehicles, first, current_keys=KeyRing())
        assert all(r.confirmed for r in results), [r.line for r in results]
        assert [ap.signing.key for ap in sim.autopilots] == [first.key_for(1), first.key_for(2)]
        results = await provision(fleet, vehicles, second, current_keys=first)
        assert all(r.confirmed for r in results), [r.line for r in results]
        assert [ap.signing.key for ap in sim.autopilots] == [second.key_for(1), first.key_for(2)]
        results = await provision(fleet, vehicles, KeyRing(), current_keys=second)
        assert all(r.confirmed for r in results), [r.line for r in results]
        assert [ap.signing.key for ap in sim.autopilots] == [None, None]
        redacted = fleet.tlog.redacted
    data = tlog.read_bytes()
    assert redacted >= 6  # three rounds, two vehicles
    for key in (first.fleet.key, first.vehicles[2].key, second.fleet.key):
        assert key not in data
    parser = m2.MAVLink(None)
    parser.robust_parsing = True
    assert not [x for x in parser.parse_buffer(data) or [] if x.get_type() == "SETUP_SIGNING"]


@pytest.mark.slow
def test_the_keys_command_provisions_rotates_and_revokes_a_simulated_fleet(tmp_path, capsys):
    """``gcs-swarm keys`` as an operator runs it, against vehicle-sim over loopback UDP."""
    from gcs_swarm.cli import main as gcs_main
    from gcs_swarm.wire.keyfile import load_keys

    path = str(tmp_path / "keys.json")
    with sim_fleet.SimFleetThread(count=2, speedup=SPEEDUP, seed=12, base_port=0) as sim:
        connect = ",".join(endpoints(sim))
        talk = ["--connect", connect, "--sysids", "1-2", "--keys", path]
        assert gcs_main(["keys", "generate", "--keys", path]) == 0
        assert gcs_main(["keys", "provision", *talk]) == 0
        out = capsys.readouterr().out
        ring = load_keys(path)
        assert out.count("confirmed") == 2 and ring.fleet.key.hex() not in out
        assert [ap.signing.key for ap in sim.autopilots] == [ring.fleet.key] * 2
        assert gcs_main(["keys", "rotate", *talk]) == 0
        rotated = load_keys(path)
        assert rotated.fleet.key != ring.fleet.key
        assert [ap.signing.key for ap in sim.autopilots] == [rotated.fleet.key] * 2
        assert gcs_main(["keys", "revoke", *talk, "--sysid", "2"]) == 0
        assert [ap.signing.key for ap in sim.autopilots] == [rotated.fleet.key, None]
        assert load_keys(path).key_for(2) is None and load_keys(path).key_for(1) == rotated.fleet.key


@pytest.mark.slow
async def test_fly_with_require_refuses_a_fleet_that_does_not_sign_naming_it(tmp_path):
    """``gcs-swarm fly --signing require`` against vehicles that were never provisioned: the
    flight never starts, and the error names each vehicle and why."""
    from pathlib import Path

    from gcs_swarm.live import FlyOptions, MissionRunner
    from gcs_swarm.mission import load_mission
    from gcs_swarm.wire.keyfile import save_keys

    m = load_mission(Path(__file__).resolve().parents[1] / "missions" / "quick_demo.yaml")
    keys = save_keys(KeyRing(KeyEntry.new()), tmp_path / "keys.json")
    async with SimFleet(count=m.layout.size, speedup=SPEEDUP, seed=13) as sim:
        opts = FlyOptions(signing="require", keys_file=keys, discover_timeout_s=3.0, status=False,
                          plots=False, log_dir=tmp_path / "log")
        runner = MissionRunner(m, endpoints(sim), opts)
        with pytest.raises(SigningError) as err:
            await runner.run()
        assert not any(ap.armed for ap in sim.autopilots)
    text = str(err.value)
    for sysid in range(1, m.layout.size + 1):
        assert f"system id {sysid} on udp://127.0.0.1:" in text
    assert "unsigned" in text and "gcs-swarm keys provision" in text


@pytest.mark.slow
async def test_fly_without_signing_against_a_fleet_that_signs_fails_in_discovery_naming_signing(tmp_path):
    """Issue 25: ``gcs-swarm fly`` (no ``--signing``) against ``vehicle-sim --signing-key ...``
    waited silently for more than 150 s while the vehicles refused every unsigned frame. Now
    discovery sees the vehicles' frames arrive signed and stops the flight, within its timeout,
    saying that they sign and what to pass."""
    from pathlib import Path

    from gcs_swarm.live import FlyOptions, MissionRunner
    from gcs_swarm.mission import load_mission

    m = load_mission(Path(__file__).resolve().parents[1] / "missions" / "quick_demo.yaml")
    ring = KeyRing(KeyEntry.new())
    async with SimFleet(count=m.layout.size, speedup=SPEEDUP, seed=14, signing_keys=ring) as sim:
        opts = FlyOptions(discover_timeout_s=5.0, status=False, plots=False, log_dir=tmp_path / "log")
        t0 = time.monotonic()
        with pytest.raises(SigningError) as err:
            await MissionRunner(m, endpoints(sim), opts).run()
        waited_s = time.monotonic() - t0
        assert not any(ap.armed for ap in sim.autopilots)
    text = str(err.value)
    assert waited_s < 5.0 + 2.0, f"the mismatch took {waited_s:.1f} s to be named (discovery timeout 5 s)"
    assert f"{m.layout.size} vehicle(s) sign their frames" in text, text
    assert "signing is off" in text and "--signing require" in text, text
    assert ring.fleet.key.hex() not in text


async def test_prefer_against_a_vehicle_that_signs_with_a_key_we_lack_fails_in_discovery_naming_it():
    """The other half of issue 25's silent hang: with ``--signing prefer`` a vehicle without a
    key in our file is taken unsigned, but one that *signs* refuses every unsigned command."""
    ring = KeyRing(KeyEntry.new())
    async with SimFleet(count=2, speedup=SPEEDUP, seed=15, signing_keys=ring) as sim:
        sim.autopilots[0].signing.setup(bytes(32), 0)  # vehicle 1 does not sign: fine under prefer
        async with FleetLink.connect(endpoints(sim), expected=[1, 2],
                                     signing=LinkSigning(KeyRing(), "prefer")) as fleet:
            with pytest.raises(SigningError) as err:
                await fleet.discover(timeout_s=3, settle_s=0.5)
    text = str(err.value)
    assert "--signing prefer: 1 vehicle(s) sign their frames with a key" in text, text
    import re

    assert re.search(r":\d+/2\b", text) and not re.search(r":\d+/1\b", text), text
