"""The simulator over real loopback UDP sockets with a pymavlink ground station."""

from __future__ import annotations

import asyncio
import socket
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from vehicle_sim import SimConfigError, SimFleet, SimFleetThread

ACCEL_ONLY = 0x0C3F


async def _sim_sleep(fleet: SimFleet, sim_s: float) -> None:
    await fleet.wait_until(fleet.sim_time_s + sim_s)


@pytest.mark.slow
@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
async def test_arm_takeoff_and_accelerate_over_udp(mav_client, autopilot):
    # an ideal estimator: the truth is held to the setpoints below (PX4's default flies SIH's
    # wandering velocity error, which moves the truth off them by ~0.2 m)
    async with SimFleet(3, autopilot=autopilot, speedup=10, ekf_delay_s=2.0, vel_bias_mps=0.0) as fleet:
        host, port, sysid = fleet.endpoints[2]
        gcs = mav_client((host, port))
        gcs.send(gcs.mav.heartbeat_encode(6, 8, 0, 0, 0))
        ack = await gcs.command(sysid, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack.result != mav.MAV_RESULT_ACCEPTED  # EKF not ready yet
        await fleet.wait_until(2.2)
        if autopilot == "px4":
            assert (await gcs.command(sysid, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)).result == 0
            ack = await gcs.command(sysid, mav.MAV_CMD_NAV_TAKEOFF, *[float("nan")] * 6,
                                    fleet.state.home_lla[2, 2] + 10.0)
        else:
            assert (await gcs.command(sysid, mav.MAV_CMD_DO_SET_MODE, 1, 4)).result == 0
            assert (await gcs.command(sysid, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)).result == 0
            ack = await gcs.command(sysid, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10.0)
        assert ack.result == 0
        await _sim_sleep(fleet, 8.0)
        assert fleet.truth()["pos_ned_m"][2, 2] == pytest.approx(-10.0, abs=0.2)
        assert fleet.truth()["pos_ned_m"][0, 2] == 0.0  # the others are still on the ground

        def accel(a: float) -> None:
            gcs.send(gcs.mav.set_position_target_local_ned_encode(
                0, sysid, 1, mav.MAV_FRAME_LOCAL_NED, ACCEL_ONLY, 0, 0, 0, 0, 0, 0, a, 0, 0, 0, 0))

        if autopilot == "px4":
            for _ in range(20):
                accel(0.0)
                await _sim_sleep(fleet, 0.1)
            mode = (await gcs.command(sysid, mav.MAV_CMD_DO_SET_MODE, 1, 6, 0)).result
            assert mode == mav.MAV_RESULT_ACCEPTED
        t0, v0 = fleet.sim_time_s, fleet.truth()["vel_ned_mps"][2, 0]
        while fleet.sim_time_s - t0 < 3.0:
            accel(1.0)
            await _sim_sleep(fleet, 0.1)
        t1 = fleet.sim_time_s
        for _ in range(5):
            accel(0.0)
            await _sim_sleep(fleet, 0.1)
        dt = fleet.sim_time_s - t0 - 0.5
        dv = fleet.truth()["vel_ned_mps"][2, 0] - v0
        if autopilot == "px4":
            # PX4 closes no loop on acceleration only: the airframe's drag k damps it, while the
            # command is 1 m/s^2 and after it, at zero
            k = fleet.state.limits.drag_per_s
            expect = (1.0 - np.exp(-k * (t1 - t0))) / k * np.exp(-k * (fleet.sim_time_s - t1))
        else:
            # ArduCopter integrates the jerk-limited acceleration: a.t less the ramp and the lag
            expect = 1.0 * (dt - fleet.state.limits.accel_lag_s - 1.0 / (2 * fleet.state.controller.params.PSC_JERK_XY))
        assert dv == pytest.approx(expect, abs=0.35)  # within the wall-clock jitter of a 10x run
        assert fleet.vehicle(2).armed and fleet.stats.total.bad == 0


async def test_garbage_on_the_socket_is_counted_and_ignored(mav_client):
    async with SimFleet(1, speedup=5) as fleet:
        host, port, sysid = fleet.endpoints[0]
        gcs = mav_client((host, port))
        other = mav_client((host, port))
        good = gcs.mav.command_long_encode(sysid, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0).pack(gcs.mav)
        bad = bytearray(good)
        bad[-2] ^= 0x55
        other.send_raw(good[: len(good) // 2])  # truncated, from another peer
        gcs.send_raw(bytes(bad))
        gcs.send_raw(bytes(range(1, 200)).replace(b"\xfd", b"").replace(b"\xfe", b""))
        gcs.send_raw(b"\xfd\x01\x00\x00\x00\xff\xbe\xef\xbe\x7f\x01\x00\x00")  # unknown msg id
        gcs.send(gcs.mav.command_long_encode(99, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))  # other system
        gcs.send_raw(good)
        ack = await gcs.wait_for(lambda m: m.get_type() == "COMMAND_ACK")
        assert ack.result == mav.MAV_RESULT_UNSUPPORTED
        c = fleet.stats.total
        assert (c.truncated, c.bad_crc, c.unknown_id, c.other_sysid) == (1, 1, 1, 1)
        assert c.garbage_bytes > 150 and "bad_crc" in fleet.stats.line()
        assert fleet.autopilots[0].internal_errors == 0


async def test_answers_the_last_sender_and_pushes_to_the_fixed_gcs(mav_client):
    pushed = mav_client()
    async with SimFleet(2, speedup=10, gcs=pushed.addr) as fleet:
        await _sim_sleep(fleet, 3.0)
        pushed.poll()
        assert {m.get_srcSystem() for m in pushed.received if m.get_type() == "HEARTBEAT"} == {1, 2}
        assert pushed.sources == {("127.0.0.1", e.port) for e in fleet.endpoints}
        a = mav_client(fleet.endpoints[0][:2])
        a.send(a.mav.heartbeat_encode(6, 8, 0, 0, 0))
        await a.wait_for(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1, 3.0)
        b = mav_client(fleet.endpoints[0][:2])
        b.send(b.mav.heartbeat_encode(6, 8, 0, 0, 0))
        await b.wait_for(lambda m: m.get_type() == "HEARTBEAT", 3.0)
        a.poll()
        await _sim_sleep(fleet, 3.0)
        assert not [m for m in a.poll() if m.get_type() == "HEARTBEAT"]  # b sent last: b gets it


@pytest.mark.slow
async def test_loss_latency_and_silence_faults(mav_client):
    async with SimFleet(3, speedup=10, seed=3) as fleet:
        clients = [mav_client(e[:2]) for e in fleet.endpoints]
        fleet.set_loss(1.0, vehicles=1)
        fleet.set_latency(1.0, vehicles=2)
        for c in clients:
            c.send(c.mav.heartbeat_encode(6, 8, 0, 0, 0))
        t_sent = fleet.sim_time_s
        await clients[0].wait_for(lambda m: m.get_type() == "HEARTBEAT", 3.0)
        await clients[2].wait_for(lambda m: m.get_type() == "HEARTBEAT", 3.0)
        # the uplink delay alone is 1 s of sim time, the reply another
        assert fleet.sim_time_s - t_sent >= 1.0
        ack = await clients[2].command(3, 31999)
        assert ack.result == mav.MAV_RESULT_UNSUPPORTED
        await _sim_sleep(fleet, 2.0)
        assert not clients[1].poll() and fleet.stats.dropped_by_faults > 0
        # vehicle 0 goes silent for 3 s of sim time and comes back
        fleet.silence(0, duration_s=3.0)
        assert fleet.vehicle(0).silent
        await _sim_sleep(fleet, 0.5)
        clients[0].poll()
        await _sim_sleep(fleet, 2.0)
        assert not clients[0].poll()
        await _sim_sleep(fleet, 2.0)
        assert not fleet.vehicle(0).silent
        await clients[0].wait_for(lambda m: m.get_type() == "HEARTBEAT", 3.0)


@pytest.mark.slow
async def test_speedup_runs_sim_time_faster_than_the_wall_clock():
    """Sim time runs at speed-up x wall time, less what a starved simulator could not
    simulate, which it reports (``behind_s``, like a lockstep SITL slowing down): the sum is
    exact whatever the machine's load, and two vehicles keep well ahead of real time."""
    async with SimFleet(2, speedup=40) as fleet:
        w0, s0, b0 = time.monotonic(), fleet.sim_time_s, fleet.stats.behind_s
        await asyncio.sleep(1.0)
        wall = time.monotonic() - w0
        simulated = fleet.sim_time_s - s0
        skipped = fleet.stats.behind_s - b0
        # (the clock is read between its steps: up to a step or two of a busy loop behind)
        assert 40 * wall - 1.5 < simulated + skipped <= 40 * wall + 0.3
        assert simulated > 5 * wall  # even a loaded 2-core machine runs 2 vehicles far ahead


def test_fleet_in_a_background_thread(mav_client):
    with SimFleetThread(count=2, autopilot="px4", speedup=10) as fleet:
        c = mav_client(fleet.endpoints[1][:2])
        c.send(c.mav.heartbeat_encode(6, 8, 0, 0, 0))
        deadline = time.monotonic() + 3
        while time.monotonic() < deadline and not any(m.get_type() == "ATTITUDE" for m in c.received):
            c.poll()
            time.sleep(0.01)
        assert any(m.get_type() == "ATTITUDE" and m.get_srcSystem() == 2 for m in c.received)
        assert fleet.vehicle(1).mode == "HOLD"


async def test_a_port_already_taken_is_a_clear_error():
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", 0))
    port = taken.getsockname()[1]
    try:
        with pytest.raises(SimConfigError, match=f"cannot bind UDP 127.0.0.1:{port} for vehicle 0"):
            async with SimFleet(2, base_port=port):
                pass
    finally:
        taken.close()


def test_bad_options_name_the_option():
    with pytest.raises(SimConfigError, match="count"):
        SimFleet(0)
    with pytest.raises(SimConfigError, match="unknown autopilot 'inav'"):
        SimFleet(1, autopilot="inav")
    with pytest.raises(SimConfigError, match="loss"):
        SimFleet(1).set_loss(1.5)
    with pytest.raises(SimConfigError, match="no vehicle 7"):
        SimFleet(2).silence(7)
    with pytest.raises(ValueError, match="speedup"):
        SimFleet(1, speedup=0)
    assert np.all(SimFleet(4, spacing_m=10).state.home_lla[:, 2] == pytest.approx(584.0))
