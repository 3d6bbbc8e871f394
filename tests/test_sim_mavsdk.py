"""The real MAVSDK (native binding) accepts the simulator as it accepts a real autopilot."""

from __future__ import annotations

import asyncio
import socket

import pymap3d
import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from vehicle_sim import SimFleet


async def _connected_systems(m: Mavsdk, n: int, timeout_s: float = 10.0) -> dict:
    async with asyncio.timeout(timeout_s):
        while True:
            systems = await m.get_systems()
            ok = {await s.get_system_id(): s for s in systems if await s.is_connected()}
            if len(ok) >= n:
                return ok
            await asyncio.sleep(0.05)


async def _first_position(system) -> object:
    tel = TelemetryAsync(system)
    # ArduPilot streams nothing until asked; MAVSDK asks with SET_MESSAGE_INTERVAL
    await tel.set_rate_position(10.0)
    async with asyncio.timeout(10):
        async for pos in tel.subscribe_position():
            if pos.latitude_deg != 0:
                return pos
    raise AssertionError("unreachable")


def _free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
async def test_mavsdk_discovers_every_vehicle_and_reads_its_position(autopilot):
    async with SimFleet(5, autopilot=autopilot, speedup=5, ekf_delay_s=1.0, spacing_m=20.0) as fleet:
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as m:
            for host, port, _ in fleet.endpoints:
                await m.add_any_connection(f"udpout://{host}:{port}")
            systems = await _connected_systems(m, 5)
            assert sorted(systems) == [1, 2, 3, 4, 5]
            for sysid in (1, 5):
                pos = await _first_position(systems[sysid])
                home = fleet.state.home_lla[sysid - 1]
                n, e, _ = pymap3d.geodetic2ned(pos.latitude_deg, pos.longitude_deg, pos.absolute_altitude_m, *home)
                assert abs(n) < 0.05 and abs(e) < 0.05
                assert pos.absolute_altitude_m == pytest.approx(home[2], abs=0.05)
    assert fleet.stats.total.bad == 0


async def test_mavsdk_udpin_hears_a_fleet_that_pushes_to_it():
    port = _free_udp_port()
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as m:
        await m.add_any_connection(f"udpin://127.0.0.1:{port}")
        async with SimFleet(5, autopilot="px4", speedup=5, gcs=("127.0.0.1", port)) as fleet:
            systems = await _connected_systems(m, 5)
            assert sorted(systems) == [e.sysid for e in fleet.endpoints]


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
async def test_mavsdk_action_arm_and_takeoff(autopilot):
    async with SimFleet(2, autopilot=autopilot, speedup=5, ekf_delay_s=1.0) as fleet:
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as m:
            for host, port, _ in fleet.endpoints:
                await m.add_any_connection(f"udpout://{host}:{port}")
            systems = await _connected_systems(m, 2)
            await fleet.wait_until(1.5)
            action = ActionAsync(systems[2])
            await action.arm()
            assert fleet.vehicle(1).armed
            await action.takeoff()
            await fleet.wait_until(fleet.sim_time_s + 5.0)
            alt = -fleet.truth()["pos_ned_m"][1, 2]
            assert 1.5 < alt < 3.0  # MAVSDK's default takeoff altitude (2-2.5 m)
            assert not fleet.vehicle(0).armed


@pytest.mark.parametrize(("autopilot", "action", "timeout"),
                         [("ardupilot", ("FS_GCS_ENABLE", 5), ("FS_GCS_TIMEOUT", 3.5)),
                          ("px4", ("NAV_DLL_ACT", 3), ("COM_DL_LOSS_T", 7))])
async def test_mavsdk_reads_and_writes_the_gcs_loss_failsafe_parameters(autopilot, action, timeout):
    """MAVSDK decodes parameters per autopilot (ArduPilot casts integers to float, PX4 copies
    their bytes) and checks their types: it reads and writes the GCS-loss failsafe of vehicle-sim
    as of the real autopilots, the default off."""
    from mavsdk.asyncio.plugins.param import ParamAsync

    async with SimFleet(1, autopilot=autopilot, speedup=5, ekf_delay_s=1.0) as fleet:
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as m:
            host, port, _ = fleet.endpoints[0]
            await m.add_any_connection(f"udpout://{host}:{port}")
            system = (await _connected_systems(m, 1))[1]
            param = ParamAsync(system)
            async with asyncio.timeout(20):
                assert await param.get_param_int(action[0]) == 0
                await param.set_param_int(action[0], action[1])
                assert await param.get_param_int(action[0]) == action[1]
                if autopilot == "px4":  # an INT32 on PX4
                    await param.set_param_int(timeout[0], timeout[1])
                    assert await param.get_param_int(timeout[0]) == timeout[1]
                else:  # a float on ArduPilot
                    await param.set_param_float(timeout[0], timeout[1])
                    assert await param.get_param_float(timeout[0]) == pytest.approx(timeout[1])
            ap = fleet.autopilots[0]
            assert (ap.params[action[0]], ap.params[timeout[0]]) == (action[1], timeout[1])
