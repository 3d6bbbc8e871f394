"""Readiness and fleet-wide actions, flown by the real runner against vehicle-sim in memory.

The operator's stories of issue 22 in simulated time (``tests/memfleet.py``): take-off waits for
every vehicle's readiness and names the one without a position estimate; a fleet-wide hold,
then land, is confirmed on every vehicle, and a vehicle that never answers is named.
"""

from __future__ import annotations

import pytest
from memfleet import TRIO, MemoryFleet, fly, until
from memfleet import memory_options as options
from memfleet import run_simulated as run

from gcs_swarm.errors import FlightError
from gcs_swarm.live import MissionRunner, launch_homes
from gcs_swarm.live.keyboard import KeyCommands, apply
from gcs_swarm.live.operator import CommandExecutor
from gcs_swarm.mission import build_mission
from gcs_swarm.mqtt.commands import parse_command

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def trio():
    return build_mission(TRIO, path="trio")






def events(runner: MissionRunner, kind: str):
    return [e for e in runner.events if e.kind == kind]


def test_take_off_waits_for_readiness_and_names_the_vehicle_without_a_position_estimate(trio, tmp_path):
    async def flight() -> tuple[MissionRunner, MemoryFleet, str]:
        import asyncio
        clock = asyncio.get_running_loop().clock
        async with MemoryFleet(3, homes=launch_homes(trio), seed=1) as fleet:
            fleet.sim.delay_ekf(1)  # uav 1's EKF never gets a position (no GPS)
            runner = MissionRunner(trio, fleet.links, options(tmp_path, readiness_timeout_s=8.0), clock=clock)
            with pytest.raises(FlightError) as err:
                await runner.run()
            return runner, fleet, str(err.value)

    runner, fleet, message = run(flight())
    assert "1 of 3 vehicle(s) not ready to take off" in message
    name = runner.vehicles[1].name
    assert f"{name} (" in message and "no position estimate" in message
    assert "pre-arm checks failing" in message
    for other in (runner.vehicles[0].name, runner.vehicles[2].name):
        assert other not in message
    board = runner.readiness
    assert board is not None and [v.ready for v in board.vehicles] == [True, False, True]
    bad = board.vehicles[1]
    assert bad.estimator_ok is False and bad.prearm_ok is False and not bad.home_set
    assert bad.gps_fix_type == 1 and "Need Position Estimate" in bad.prearm_lines
    good = board.vehicles[0]
    assert good.gps_fix_type == 3 and good.satellites == 12 and good.home_set and good.battery_pct == 100
    assert not fleet.armed().any()  # nothing took off
    assert events(runner, "readiness")[-1].fields["ready"] is False


@pytest.mark.slow
def test_a_fleet_wide_hold_then_land_is_confirmed_and_a_vehicle_that_never_answers_is_named(trio, tmp_path):
    async def operator(runner: MissionRunner, fleet: MemoryFleet) -> None:
        await until(runner, "3 s into the mission",
                    lambda: runner.phase == "mission" and (s := runner.snapshot()) is not None and s.t_s >= 3.0)
        fleet.silence([2])  # uav 2 hears nothing from now on, and says nothing
        # the hold from MQTT (the web view's commands take the same executor), the land from the keyboard
        CommandExecutor(pool=False).execute(runner, parse_command(b'{"id": "op-1", "command": "hold"}'),
                                            lambda cmd, **answer: answers.append(answer))
        await until(runner, "the hold's result", lambda: bool(events(runner, "fleet_action_result")))
        with pytest.raises(FlightError, match="must be confirmed"):
            runner.fleet_action("kill")
        apply(runner, KeyCommands().feed("l", 0.0), said.append)

    answers: list[dict] = []
    said: list[str] = []
    runner, fleet = run(fly(trio, options(tmp_path, land_timeout_s=40.0), script=operator))
    assert answers == [{"result": {"action": "hold", "t_s": answers[0]["result"]["t_s"]}}]
    assert said == ["gcs-swarm: fleet-wide land"]
    hold, land = events(runner, "fleet_action_result")
    silent = runner.vehicles[2].name
    assert hold.fields["action"] == "hold" and hold.fields["confirmed"] == 2
    assert list(hold.fields["not_confirmed"]) == [silent]
    assert land.fields["action"] == "land" and land.fields["confirmed"] == 2
    assert list(land.fields["not_confirmed"]) == [silent] and "TIMEOUT" in land.fields["acks"][silent]
    armed = fleet.armed()
    assert not armed[0] and not armed[1]  # the two that heard landed and disarmed
    # (uav 2 came down too, by its own GCS-loss failsafe: the ground station cannot know it)
    assert runner.phase == "done"


@pytest.mark.slow
def test_a_fleet_wide_return_layers_the_rtl_altitudes_and_a_confirmed_kill_drops_every_vehicle(trio, tmp_path):
    heights: list[float] = []

    async def operator(runner: MissionRunner, fleet: MemoryFleet) -> None:
        await until(runner, "3 s into the mission",
                    lambda: runner.phase == "mission" and (s := runner.snapshot()) is not None and s.t_s >= 3.0)
        runner.fleet_action("return")
        await until(runner, "the RTL altitudes layered", lambda: bool(events(runner, "rtl_layered")))
        await until(runner, "every vehicle climbing to its own height",
                    lambda: float(fleet.altitude_m().max()) > trio.altitude_m + 3 * 2 * trio.safety_radius_m - 1.0)
        heights.extend(fleet.altitude_m().tolist())
        runner.fleet_action("kill", confirm=True)

    runner, fleet = run(fly(trio, options(tmp_path, land_timeout_s=60.0), script=operator))
    rtl_alt_cm = sorted(ap.params["RTL_ALT"] for ap in fleet.sim.autopilots)
    # 15 m mission + one layer of 4 m (the safety diameter) per vehicle, in ArduCopter's cm...
    # ...written back once they were down (the kill confirmed them disarmed): ArduCopter's default
    assert rtl_alt_cm == [1500, 1500, 1500]
    layered = events(runner, "rtl_layered")[0].fields
    assert (layered["base_m"], layered["layer_m"], layered["top_m"]) == (19.0, 4.0, 27.0)
    assert max(heights) - min(heights) > 4.0  # not converging: each at its own altitude
    (result,) = [e for e in events(runner, "fleet_action_result") if e.fields["action"] == "kill"]
    assert result.fields["ok"] and result.fields["confirmed"] == 3
    sinking_mps = fleet.engine.state.model.vel_ned_mps[:, 2]  # NED: down is positive
    assert not fleet.armed().any() and (sinking_mps > 0.5).all()  # motors off: falling
