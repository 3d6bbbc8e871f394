"""The ground station's link layer against the project's simulator over loopback UDP.

Every vehicle is a real UDP socket on 127.0.0.1 (port 0), every byte goes through pymavlink on
both sides; the simulator runs at a speed-up, so the ground station's clock sync is exercised
(vehicle time runs K times faster than ours).
"""

from __future__ import annotations

import asyncio
import contextlib
import socket

import numpy as np
import pymap3d
import pytest
from hostspeed import affordable_speedup
from pymavlink.dialects.v20 import ardupilotmega as m2

from gcs_swarm.errors import DiscoveryError
from gcs_swarm.link import DuplicateSystem, FleetLink, LossyLink, UdpInLink, UdpLink

sim_fleet = pytest.importorskip("vehicle_sim.fleet", reason="vehicle_sim.fleet (SimFleet) not available")
SimFleet = sim_fleet.SimFleet

pytestmark = pytest.mark.timeout(120)
SPEEDUP = 5.0


def endpoints(sim) -> list[str]:
    return [f"udp://{e.host}:{e.port}" for e in sim.endpoints]


@contextlib.asynccontextmanager
async def streaming(fleet: FleetLink, accel: np.ndarray, period_s: float = 0.01):
    """Send ``accel`` (mutable) to the fleet every ``period_s`` like the fly loop will."""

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


@pytest.mark.slow
@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
async def test_discover_arm_takeoff_and_fly_accel_setpoints(flavour):
    # vel_bias_mps=0: the telemetry is compared with the truth below (PX4's default reports a
    # wandering bias, as PX4 SIH does)
    speedup = affordable_speedup(SPEEDUP)
    async with SimFleet(count=5, autopilot=flavour, speedup=speedup, ekf_delay_s=2.0, seed=3,
                        vel_bias_mps=0.0) as sim, \
            FleetLink.connect(endpoints(sim), expected=[1, 2, 3, 4, 5]) as fleet:
        vehicles = await fleet.discover(timeout_s=10, settle_s=0.3)
        loop = asyncio.get_running_loop()
        wall0, sim0 = loop.time(), sim.sim_time_s
        assert [v.sysid for v in vehicles] == [1, 2, 3, 4, 5]
        assert {v.session.autopilot.value for v in vehicles} == {flavour}
        await fleet.request_telemetry(rate_hz=20)
        await fleet.wait_ready(timeout_s=20)
        assert all(v.session.version is not None and v.session.version.uid for v in vehicles)

        # the common frame: vehicle 0's origin; each position where pymap3d puts its home
        state = fleet.state()
        homes = sim.truth()["home_lla"]
        for i in range(5):
            expect = pymap3d.geodetic2ned(*homes[i], *homes[0])
            assert np.allclose(state.pos_ned_m[i], expect, atol=0.05), i
        assert np.all(np.abs(state.age_s) < 1.0)

        hold = "GUIDED" if flavour == "ardupilot" else "HOLD"
        await fleet.for_each(lambda v: v.set_mode(hold))
        await fleet.for_each(lambda v: v.arm())
        assert fleet.state().armed.all()
        await fleet.for_each(lambda v: v.takeoff(5.0))
        await sim.wait_until(sim.sim_time_s + 8.0, timeout_s=20)
        state = fleet.state()
        assert np.allclose(state.pos_ned_m[:, 2], -5.0, atol=0.3), state.pos_ned_m

        accel = np.zeros((5, 3))
        async with streaming(fleet, accel):
            if flavour == "px4":
                await sim.wait_until(sim.sim_time_s + 1.5, timeout_s=10)  # > 1 s of setpoints first
                await fleet.for_each(lambda v: v.set_mode("OFFBOARD"))
            v0 = fleet.state().vel_ned_mps[:, 0].copy()
            accel[:] = [1.0, 0.0, 0.0]  # 1 m/s^2 north, common NED
            accel[2] = [0.0, -1.0, 0.0]  # one vehicle west instead
            t0 = sim.sim_time_s
            await sim.wait_until(t0 + 2.0, timeout_s=10)
            state = fleet.state()
        assert state.mode == ["GUIDED" if flavour == "ardupilot" else "OFFBOARD"] * 5
        dv = state.vel_ned_mps[:, 0] - v0
        north = [0, 1, 3, 4]
        # ~2 m/s after 2 s on ArduCopter (lag, latency); PX4 flies acceleration only against its
        # airframe's drag: (1 - e^(-k t)) / k ~ 1 m/s
        lo, hi = (1.0, 2.6) if flavour == "ardupilot" else (0.75, 1.3)
        assert np.all(dv[north] > lo) and np.all(dv[north] < hi), dv
        assert state.vel_ned_mps[2, 1] < -lo and abs(state.vel_ned_mps[2, 0]) < 0.2
        truth = sim.truth()["vel_ned_mps"]
        assert np.allclose(state.vel_ned_mps, truth, atol=0.6)  # telemetry lags truth by < 1 sample
        # the ground station tracks the simulator's clock rate (K sim seconds per wall second):
        # the rate it ran at since discovery (a host that starves the simulator slows it down,
        # as a lockstep SITL slows down), never above the speed-up asked for
        achieved = (sim.sim_time_s - sim0) / (loop.time() - wall0)
        rates = [v.session.clock.rate for v in vehicles]
        assert all(0.9 * achieved < r < 1.05 * speedup for r in rates), (rates, achieved, speedup)
        assert achieved > 0.5 * speedup, (achieved, speedup)  # the host kept the simulator close to it


async def test_arm_is_retried_until_the_ekf_has_a_position():
    async with SimFleet(count=1, speedup=SPEEDUP, ekf_delay_s=6.0, seed=1) as sim, \
            FleetLink.connect(endpoints(sim), expected=1) as fleet:
        (v,) = await fleet.discover(timeout_s=10, settle_s=0.0)
        await fleet.request_telemetry(rate_hz=10)
        await v.set_mode("GUIDED")
        assert not sim.vehicle(0).ekf_ready
        await v.arm(timeout_s=30, retry_s=0.2)
        assert v.heartbeat.armed and sim.vehicle(0).armed
        assert v.refusals and all(r.result == "MAV_RESULT_FAILED" for r in v.refusals)
        assert "Need Position Estimate" in v.refusals[0].statustext


async def test_telemetry_yields_a_state_per_burst_of_new_samples():
    async with SimFleet(count=3, speedup=SPEEDUP, ekf_delay_s=0.5, seed=4) as sim, \
            FleetLink.connect(endpoints(sim), expected=3) as fleet:
        await fleet.discover(timeout_s=10, settle_s=0.0)
        await fleet.request_telemetry(rate_hz=20)
        await fleet.wait_ready(timeout_s=20)
        states = []
        async for state in fleet.telemetry(timeout_s=5.0):
            states.append(state)
            if len(states) == 10:
                break
        assert all(np.isfinite(s.pos_ned_m).all() for s in states)
        samples = np.array([s.samples for s in states])
        assert (np.diff(samples.sum(axis=1)) > 0).all()  # each state after the first has news
        assert states[-1].time_s > states[0].time_s
        assert not fleet.has_new_samples() or fleet.new_sample_count < 3 * 20  # taken as they came


@pytest.mark.slow
async def test_mode_set_during_boot_is_confirmed_after_the_reset():
    # the simulated ArduPilot resets the mode to STABILIZE when it says "ArduPilot Ready"
    async with SimFleet(count=1, speedup=2.0, boot_s=2.0, ekf_delay_s=3.0, seed=2) as sim, \
            FleetLink.connect(endpoints(sim), expected=1) as fleet:
        (v,) = await fleet.discover(timeout_s=10, settle_s=0.0)
        await v.set_mode("GUIDED")  # acknowledged and shown in HEARTBEAT...
        assert v.heartbeat.mode == "GUIDED"
        await sim.wait_until(3.0, timeout_s=10)
        assert sim.vehicle(0).mode == "STABILIZE"  # ...then undone by "ArduPilot Ready"
        await v.arm(mode="GUIDED", retry_s=0.2)  # checks the mode in HEARTBEAT before arming
        assert v.heartbeat.mode == "GUIDED" and v.heartbeat.armed
        assert sim.vehicle(0).mode == "GUIDED" and sim.vehicle(0).armed


@pytest.mark.slow
async def test_commands_survive_a_lossy_link():
    async with SimFleet(count=2, speedup=SPEEDUP, ekf_delay_s=1.0, seed=4) as sim:
        links = [LossyLink(UdpLink(e.host, e.port), loss=0.3, latency_s=0.01, seed=k)
                 for k, e in enumerate(sim.endpoints)]
        async with FleetLink(links, expected=2, command_timeout_s=0.3, command_attempts=10) as fleet:
            await fleet.discover(timeout_s=10, settle_s=0.3)
            await fleet.request_telemetry(rate_hz=10)
            await fleet.wait_ready(timeout_s=20)
            await fleet.for_each(lambda v: v.set_mode("GUIDED"))

            async def arm(v) -> None:
                await v.arm(retry_s=0.3)
                assert sim.vehicle(v.index).armed  # (before ArduCopter's auto-disarm on the ground)

            await fleet.for_each(arm)
        assert sum(ln.lost_tx + ln.lost_rx for ln in links) > 10  # the wrapper really dropped traffic


async def test_discovery_names_missing_system_ids():
    async with SimFleet(count=2, speedup=SPEEDUP, seed=5) as sim, \
            FleetLink.connect(endpoints(sim), expected=[1, 2, 9]) as fleet:
        with pytest.raises(DiscoveryError, match=r"missing system ids \[9\]") as info:
            await fleet.discover(timeout_s=1.5)
        assert "/1" in str(info.value) and "/2" in str(info.value)


async def test_a_port_range_off_by_one_names_the_endpoint_where_nobody_answers():
    """Issue 25: the docs said udp://127.0.0.1:14561-14570 for a fleet on 14560-14569; `fly`
    said "found 9 of 10 vehicles" and `keys provision` "missing system ids [1]", neither
    naming the endpoint where nothing answered."""
    async with SimFleet(count=3, speedup=SPEEDUP, seed=4) as sim:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))  # a port with no vehicle behind it (the one past the fleet)
            silent = f"udp://127.0.0.1:{s.getsockname()[1]}"
        shifted = [*endpoints(sim)[1:], silent]
        for expected, says in ((3, "found 2 of 3 vehicles"), ([1, 2, 3], "missing system ids [1]")):
            async with FleetLink.connect(shifted, expected=expected) as fleet:
                with pytest.raises(DiscoveryError) as err:
                    await fleet.discover(timeout_s=1.0)
            text = str(err.value)
            assert says in text, text
            assert f"no vehicle answered on 1 endpoint(s): {silent}" in text, text
            assert "--base-port" in text, text


async def test_two_vehicles_with_one_sysid_on_a_shared_port_are_refused():
    listen = UdpInLink("127.0.0.1", 0)
    await listen.open()
    port = listen.local_address[1]
    async with SimFleet(count=1, sysid_base=7, gcs=("127.0.0.1", port), seed=6) as a, \
            SimFleet(count=1, sysid_base=7, gcs=("127.0.0.1", port), seed=7) as b, \
            FleetLink([listen], expected=[7]) as fleet:
        with pytest.raises(DiscoveryError, match="two vehicles with system id 7") as info:
            await fleet.discover(timeout_s=3)
        msg = str(info.value)
        assert str(a.endpoints[0].port) in msg and str(b.endpoints[0].port) in msg
        assert any(isinstance(e, DuplicateSystem) for _, e in fleet.events)


async def test_shared_udpin_port_with_many_vehicles_and_tlog(tmp_path):
    from pymavlink import mavutil

    listen = UdpInLink("127.0.0.1", 0)
    await listen.open()
    port = listen.local_address[1]
    tlog = tmp_path / "fleet.tlog"
    other_gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # --forward target
    other_gcs.bind(("127.0.0.1", 0))
    other_gcs.setblocking(False)
    forward = f"127.0.0.1:{other_gcs.getsockname()[1]}"
    async with SimFleet(count=4, speedup=SPEEDUP, ekf_delay_s=1.0, gcs=("127.0.0.1", port), seed=8), \
            FleetLink([listen], expected=4, tlog=str(tlog), forward=forward) as fleet:
        vehicles = await fleet.discover(timeout_s=10, settle_s=0.3)
        assert sorted(v.sysid for v in vehicles) == [1, 2, 3, 4]
        await fleet.request_telemetry(rate_hz=10)  # replies go to each vehicle's own address
        await fleet.wait_ready(timeout_s=20)
        fleet.send_accel_setpoints(np.zeros((4, 3)))
        assert fleet.mirror.frames > 20
    mirrored = m2.MAVLink(None)
    mirrored.robust_parsing = True
    systems = set()
    with contextlib.suppress(BlockingIOError):
        while True:
            systems |= {m.get_srcSystem() for m in mirrored.parse_buffer(other_gcs.recv(65535)) or []}
    other_gcs.close()
    assert systems == {1, 2, 3, 4}  # the other station sees every vehicle, and nothing of ours
    conn = mavutil.mavlink_connection(str(tlog))
    seen = set()
    while (m := conn.recv_match()) is not None:
        seen.add((m.get_type(), m.get_srcSystem()))
    assert {("LOCAL_POSITION_NED", s) for s in (1, 2, 3, 4)} <= seen
    assert ("SET_POSITION_TARGET_LOCAL_NED", 255) in seen and ("HEARTBEAT", 255) in seen
