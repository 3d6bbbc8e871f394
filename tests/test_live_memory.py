"""The live ground station against the simulator in memory, in simulated time (no sockets).

Each test is an operator's story, flown by the real :class:`MissionRunner`, :class:`FleetLink`
and pymavlink on both sides, against ``vehicle_sim``'s :class:`FleetEngine` through
:class:`memfleet.MemoryLink` (``tests/memfleet.py``). The event loop runs on a simulated clock
injected into the runner and the fleet link, so a flight of a minute takes seconds and does not
depend on how busy the machine is. The same stories over loopback UDP, with a simulator in a
child process, are in ``test_e2e_live.py``.
"""

from __future__ import annotations

import asyncio
import json

import numpy as np
import pytest
from memfleet import TRIO, MemoryFleet, fly, until
from memfleet import memory_options as options
from memfleet import run_simulated as run
from pymavlink import mavutil

from gcs_swarm.errors import CommandError
from gcs_swarm.flightlog import read_plan, summarize
from gcs_swarm.live import MissionRunner, launch_homes
from gcs_swarm.mission import build_mission

pytestmark = pytest.mark.timeout(120)

@pytest.fixture(scope="module")
def trio():
    return build_mission(TRIO, path="trio")






def kinds(runner: MissionRunner) -> list[str]:
    return [e.kind for e in runner.events]


def in_mission_after(runner: MissionRunner, t_s: float):
    def ok() -> bool:
        snap = runner.snapshot()
        return runner.phase == "mission" and snap is not None and snap.phase == "mission" and snap.t_s >= t_s
    return ok


@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
@pytest.mark.slow
def test_the_fleet_takes_off_forms_up_flies_the_mission_and_lands(trio, tmp_path, flavour):
    # ArduPilot: GUIDED, arm, take-off; PX4: a setpoint stream first, then OFFBOARD and arm
    # (an ideal estimator: PX4 SIH's wandering velocity bias is not what is tested here)
    sim = {"vel_bias_mps": 0.0} if flavour == "px4" else {}
    runner, fleet = run(fly(trio, options(tmp_path), autopilot=flavour, **sim))
    assert {v.session.autopilot.value for v in runner.vehicles} == {flavour}
    assert runner.phase == "done"
    story = [k for k in kinds(runner) if k in ("fleet_ready", "armed", "formed_up", "mission_start",
                                                "stage_start", "mission_end", "landed")]
    assert story == ["fleet_ready", "armed", "formed_up", "mission_start", "stage_start", "stage_start",
                     "stage_start", "mission_end", "landed"]
    # every deadline met within the mission's tolerance, nobody closer than the safety radius
    s = summarize(tmp_path)
    tol = read_plan(tmp_path)["deadline_tolerance_m"]
    assert [st["name"] for st in s["stages"]] == ["form", "squeeze", "restore"]
    for st in s["stages"]:
        assert st["max_formation_err_m"] <= tol, st
    assert not s["min_pairwise_distance"]["below_safety_radius"]
    assert runner.summary is not None and runner.summary["live"]["lost_events"] == 0
    # an in-order link from take-off to landing: no position dropped or flagged (summary.json
    # counts them for the fleet and per vehicle, as the operator sees them)
    on_disk = json.loads((tmp_path / "summary.json").read_text())["live"]
    assert (on_disk["stale_dropped"], on_disk["position_jumps"]) == (0, 0)
    assert [(v["stale_dropped"], v["position_jumps"]) for v in on_disk["vehicles"]] == [(0, 0)] * 3
    # and nothing else refused: no bad frame, duplicate, intruder or stray peer's parser
    anomalies = on_disk["link_anomalies"]
    assert {k: anomalies[k] for k in ("bad_frames", "duplicate_messages", "intruder_messages",
                                      "strays_evicted")} == dict.fromkeys(
        ("bad_frames", "duplicate_messages", "intruder_messages", "strays_evicted"), 0), anomalies
    # one setpoint per telemetry sample, on the 20 Hz of the vehicles' clocks
    rate = runner.summary["live"]["setpoint_rate_hz"]
    assert rate["min"] > 0.9 * 20 and rate["median"] < 1.1 * 20
    # landed and disarmed where they flew
    assert not fleet.armed().any()
    assert np.all(fleet.altitude_m() < 0.2)


@pytest.mark.slow
def test_pause_holds_the_swarm_where_it_is_and_resume_finishes_the_mission(trio, tmp_path):
    seen: dict[str, object] = {}

    async def operator(runner: MissionRunner, fleet: MemoryFleet) -> None:
        await until(runner, "6 s into the mission", in_mission_after(runner, 6.0))
        snap = runner.snapshot()
        assert snap is not None
        where = snap.pos_ned_m.copy()
        runner.pause()
        await asyncio.sleep(1.0)
        snap = runner.snapshot()
        assert snap is not None and snap.paused
        t_paused = snap.t_s
        await asyncio.sleep(8.0)  # the hold brakes the swarm and brings it back where it was
        snap = runner.snapshot()
        assert snap is not None
        seen["clock_moved_s"] = snap.t_s - t_paused
        seen["off_m"] = float(np.linalg.norm(snap.pos_ned_m - where, axis=1).max())
        seen["speed_mps"] = float(np.linalg.norm(snap.vel_ned_mps, axis=1).max())
        runner.resume()

    runner, _ = run(fly(trio, options(tmp_path), script=operator))
    assert runner.phase == "done"
    assert seen["clock_moved_s"] == 0.0  # the mission clock stood still while paused
    assert seen["off_m"] < 0.5 and seen["speed_mps"] < 0.2, seen  # the swarm held where it was paused
    k = kinds(runner)
    assert k.index("paused") < k.index("resumed") < k.index("mission_end") < k.index("landed")
    tol = read_plan(tmp_path)["deadline_tolerance_m"]
    for st in summarize(tmp_path)["stages"]:  # the ramped resume still meets every deadline
        assert st["max_formation_err_m"] <= tol, st


@pytest.mark.slow
def test_a_vehicle_lost_mid_mission_is_avoided_and_rejoins_when_its_link_returns(trio, tmp_path):
    log: dict[str, object] = {}

    async def radio(runner: MissionRunner, fleet: MemoryFleet) -> None:
        await until(runner, "4 s into the mission", in_mission_after(runner, 4.0))
        fleet.silence([2])  # a co-leader's radio drops out
        await until(runner, "uav 2 lost", lambda: "vehicle_lost" in kinds(runner), timeout_s=5.0)
        snap = runner.snapshot()
        assert snap is not None
        log["flying_while_lost"] = snap.flying.tolist()
        sent = runner.stats.setpoints.copy()
        await asyncio.sleep(1.0)
        log["setpoints_while_lost"] = (runner.stats.setpoints - sent).tolist()
        fleet.silence([2], silent=False)
        await until(runner, "uav 2 back", lambda: "vehicle_rejoined" in kinds(runner), timeout_s=5.0)

    runner, fleet = run(fly(trio, options(tmp_path), script=radio))
    assert runner.phase == "done"
    lost = [e for e in runner.events if e.kind == "vehicle_lost"]
    back = [e for e in runner.events if e.kind == "vehicle_rejoined"]
    assert [e.fields["uav"] for e in lost] == [2] and [e.fields["uav"] for e in back] == [2]
    assert log["flying_while_lost"] == [True, True, False]
    sent = log["setpoints_while_lost"]
    assert sent[2] == 0 and min(sent[:2]) >= 15  # none to the lost one; the others flew on at 20 Hz
    assert runner.summary is not None and runner.summary["live"]["lost_events"] == 1
    assert runner.summary["live"]["vehicles"][2]["condition"] == "flying"  # it finished the mission
    assert runner.summary["live"]["position_jumps"] == 0  # back where it flew meanwhile: no jump
    s = summarize(tmp_path)
    assert s["flight"]["lost_uavs"] in ([], [2])
    assert not s["min_pairwise_distance"]["below_safety_radius"]
    assert "mission_end" in kinds(runner) and not fleet.armed().any()


def test_an_abort_mid_mission_lands_every_vehicle_where_it_is(trio, tmp_path):
    async def operator(runner: MissionRunner, fleet: MemoryFleet) -> None:
        await until(runner, "5 s into the mission", in_mission_after(runner, 5.0))
        runner.abort("land")

    runner, fleet = run(fly(trio, options(tmp_path), script=operator))
    assert runner.phase == "done"
    k = kinds(runner)
    assert "abort" in k and k[-1] == "landed" and "mission_end" not in k
    assert not fleet.armed().any() and np.all(fleet.altitude_m() < 0.2)
    assert summarize(tmp_path)["flight"]["t_end"] < 6.0  # the log ends at the abort, not at 30 s


@pytest.mark.parametrize("seed", [1, 4])
@pytest.mark.slow
def test_px4s_wandering_velocity_error_is_flown_out_and_every_deadline_is_met(trio, tmp_path, seed):
    # vehicle-sim's PX4 flavour as PX4 SIH is: its EKF's velocity wanders ~0.2 m/s against its
    # own position and the autopilot flies that estimate. The ground station measures the
    # disagreement and sends each vehicle its velocity in the estimator's frame (without that,
    # seed 4 misses the form-up deadline: 0.37 m against 0.3 m)
    runner, _ = run(fly(trio, options(tmp_path), autopilot="px4", seed=seed))
    assert runner.phase == "done"
    s = summarize(tmp_path)
    tol = read_plan(tmp_path)["deadline_tolerance_m"]
    errs = [st["max_formation_err_m"] for st in s["stages"]]
    assert max(errs) <= tol, errs
    assert not s["min_pairwise_distance"]["below_safety_radius"]


# ---- a slow link: the start-up measures its round trip and the cap allows for it ---------------

@pytest.fixture(scope="module")
def quick_demo():
    from pathlib import Path

    from gcs_swarm.mission import load_mission
    return load_mission(Path(__file__).resolve().parent.parent / "missions" / "quick_demo.yaml")


@pytest.mark.slow
def test_a_link_with_50_ms_each_way_is_measured_and_the_mission_replanned_for_it(
        quick_demo, tmp_path):
    # at the default cap this link made quick_demo miss its deadlines by up to 18 m (vehicle-sim,
    # in memory) and real ArduCopter SITL miss seven_real's by 4 m: the time-scaled gains outran
    # the 0.1 s round trip and oscillated, saturated
    runner, _ = run(fly(quick_demo, options(tmp_path), link_latency_s=0.05))
    assert runner.phase == "done"
    replanned = [e.fields for e in runner.events if e.kind == "replanned"]
    assert len(replanned) == 1 and "link round trip" in replanned[0]["reason"], replanned
    assert replanned[0]["round_trip_s"] == pytest.approx(0.1, abs=0.03)
    assert replanned[0]["omega_max_rad_s"] < replanned[0]["was_rad_s"]
    s = summarize(tmp_path)
    errs = [st["max_formation_err_m"] for st in s["stages"]]
    assert max(errs) <= read_plan(tmp_path)["deadline_tolerance_m"], errs
    assert not s["min_pairwise_distance"]["below_safety_radius"]
    live = json.loads((tmp_path / "summary.json").read_text())["live"]
    assert live["link_round_trip_s"] == pytest.approx(0.1, abs=0.03)


def test_a_link_too_slow_for_the_mission_refuses_it_before_take_off_naming_the_round_trip(quick_demo, tmp_path):
    from gcs_swarm.errors import FlightError

    async def flight():
        with pytest.raises(FlightError, match=r"link's round trip \(0\.[12]\d s, vehicle time\).*cannot be flown: .*stage '"):
            await fly(quick_demo, options(tmp_path), link_latency_s=0.1, script=never_armed)

    async def never_armed(runner: MissionRunner, fleet: MemoryFleet) -> None:
        while True:
            assert not fleet.armed().any()
            await asyncio.sleep(0.1)

    run(flight())


@pytest.mark.slow
def test_reordering_latency_of_0_to_100_ms_per_datagram_is_flown_replanned_and_every_deadline_met(
        quick_demo, tmp_path):
    """Issue 11's random latency, at half its size: every datagram, both ways, late by its own
    draw in [0, 0.1) s (seeded), so positions overtake each other. The ordering gate drops the
    overtaken, the start-up measures the round trip (its slow ones: the 75th percentile) and
    re-plans for it, and the swarm meets its deadlines and keeps the radius."""
    runner, _ = run(fly(quick_demo, options(tmp_path), link_jitter_s=0.1, link_seed=5))
    assert runner.phase == "done"
    replanned = next(e.fields for e in runner.events if e.kind == "replanned")
    assert "link round trip" in replanned["reason"] and 0.12 < replanned["round_trip_s"] < 0.2, replanned
    live = json.loads((tmp_path / "summary.json").read_text())["live"]
    assert live["stale_dropped"] > 100  # overtaken positions, not flown on
    s = summarize(tmp_path)
    errs = [st["max_formation_err_m"] for st in s["stages"]]
    assert max(errs) <= read_plan(tmp_path)["deadline_tolerance_m"], errs
    assert not s["min_pairwise_distance"]["below_safety_radius"], s["min_pairwise_distance"]


@pytest.mark.parametrize("jitter_s", [0.2, 0.3])
def test_reordering_latency_of_0_to_200_or_300_ms_refuses_the_mission_before_take_off_naming_the_round_trip(
        quick_demo, tmp_path, jitter_s):
    """The issue's 0-0.3 s (where an unordered ground station let two vehicles pass 1.19 m
    apart), and 0-0.2 s: re-planned for the link's slow round trips, quick_demo's stages cannot
    meet their deadlines, so nothing takes off, and the error says why. (Planned for the median
    round trip, 0-0.2 s flew, and one vehicle in two runs of four oscillated at 6 m/s at the end
    of a stage, missing its deadline by 2.7 m.)"""
    from gcs_swarm.errors import FlightError

    async def flight():
        with pytest.raises(FlightError, match=r"link's round trip \(0\.[2-6]\d s, vehicle time\).*cannot be flown: .*stage '"):
            await fly(quick_demo, options(tmp_path), link_jitter_s=jitter_s, link_seed=5, script=never_armed)

    async def never_armed(runner: MissionRunner, fleet: MemoryFleet) -> None:
        while True:
            assert not fleet.armed().any()
            await asyncio.sleep(0.1)

    run(flight())


# ---- a ground station too busy to fly: the autopilots land the swarm ---------------------------

def busy_host(stall_s: float, every_s: float):
    """A script that blocks the event loop for ``stall_s`` every ``every_s`` (simulated time): the
    ground station's host busy with something else, the vehicles flying on meanwhile."""
    async def script(runner: MissionRunner, fleet: MemoryFleet) -> None:
        loop = asyncio.get_running_loop()
        await until(runner, "the form-up", lambda: runner.phase in ("formup", "mission"))
        while True:
            await asyncio.sleep(every_s)
            loop.clock.advance(stall_s)  # nothing runs meanwhile: not the loop, not the links
    return script


def test_a_ground_station_that_runs_a_fifth_of_its_frames_lands_the_swarm_and_says_why(trio, tmp_path):
    from gcs_swarm.errors import FlightError

    seen: dict[str, object] = {}
    busy = busy_host(0.8, 0.2)

    async def script(runner: MissionRunner, fleet: MemoryFleet) -> None:
        seen["runner"], seen["fleet"] = runner, fleet
        await busy(runner, fleet)

    async def flight() -> None:
        with pytest.raises(FlightError, match=r"cannot keep up with its control loop: its vehicles got \d+\.\d setpoints per second"):
            await fly(trio, options(tmp_path), script=script)

    run(flight())
    runner = seen["runner"]
    assert isinstance(runner, MissionRunner) and runner.phase == "failed"
    ev = [e.fields for e in runner.events if e.kind == "overloaded"]
    assert len(ev) == 1 and ev[0]["setpoint_rate_fraction"] < 0.25, ev
    # brought down by the autopilots' own LAND mode, every one confirmed in it
    assert runner.landing is not None and runner.landing.ok and len(runner.landing.confirmed) == 3
    fleet = seen["fleet"]
    assert isinstance(fleet, MemoryFleet)
    assert {ap.mode.name for ap in fleet.sim.autopilots} == {"LAND"}


@pytest.mark.slow
def test_a_busy_host_that_still_runs_most_frames_flies_the_mission(trio, tmp_path):
    # a 0.1 s stall every half second: 80 % of the frames run, nothing to stop for
    runner, fleet = run(fly(trio, options(tmp_path), script=busy_host(0.1, 0.4)))
    assert runner.phase == "done"
    assert "overloaded" not in [e.kind for e in runner.events]
    assert not fleet.armed().any()


@pytest.mark.parametrize("how", ["refused", "never answered"])
@pytest.mark.slow
def test_one_vehicle_that_will_not_take_guided_lands_the_fleet_and_nobody_arms_or_climbs_after(
        trio, tmp_path, how):
    # Vehicle 2 will not go to GUIDED (refused, as a real ArduCopter without a position refuses
    # it; or its DO_SET_MODE never arrives, as on a link losing everything it is sent). The
    # others are meanwhile being switched, armed and launched: the start-up's failure lands them,
    # and nothing the start-up had begun (a retried ARM, a take-off, a GUIDED) may reach them after.
    async def flight() -> tuple[MemoryFleet, str, list[str]]:
        loop = asyncio.get_running_loop()
        async with MemoryFleet(3, seed=1, homes=launch_homes(trio), physics_rate_hz=50.0) as fleet:
            ap = fleet.sim.autopilots[2]
            original = ap._set_mode

            def set_mode(custom_mode: int, now_s: float):
                spec = ap.flavour.mode_from_custom(custom_mode)
                if spec is not None and spec.name == "GUIDED":
                    if how == "refused":
                        return 4, None  # MAV_RESULT_FAILED
                    raise _Dropped
                return original(custom_mode, now_s)

            ap._set_mode = set_mode
            # vehicle 1 refuses to arm (no position estimate yet) until the ground station has
            # given up: its start-up is still retrying then
            slow = fleet.sim.autopilots[1]
            arm = slow._arm

            def late_arm(now_s: float, *, force: bool = False):
                if runner.phase != "failed":
                    return 4, "Arm: Need Position Estimate"
                return arm(now_s, force=force)

            slow._arm = late_arm
            receive = fleet.engine.receive
            parsers = [mavutil.mavlink.MAVLink(None) for _ in range(3)]
            after: list[str] = []  # the commands each vehicle got once the start-up had failed

            def receive_dropping(i, data, peer=None):
                if runner.phase == "failed":
                    for m in parsers[i].parse_buffer(data) or []:
                        if m.get_type() == "COMMAND_LONG":
                            after.append(f"{i}:{mavutil.mavlink.enums['MAV_CMD'][m.command].name}")
                try:
                    return receive(i, data, peer)
                except _Dropped:  # the command never arrived: no ACK
                    return b""

            fleet.engine.receive = receive_dropping
            runner = MissionRunner(trio, fleet.links, options(tmp_path), clock=loop.clock)
            with pytest.raises(CommandError, match=r"MAV_CMD_DO_SET_MODE") as exc:
                await runner.run()
            await asyncio.sleep(0)
            left = [t for t in asyncio.all_tasks() if t is not asyncio.current_task() and t is not fleet._task]
            assert not left, f"the start-up left tasks running: {left}"
            await asyncio.sleep(60.0)  # a minute later (simulated): what did the start-up leave?
            return fleet, str(exc.value), after

    fleet, err, after = run(flight())
    assert "/3" in err, err
    assert not [c for c in after if c.split(":")[1] in ("MAV_CMD_COMPONENT_ARM_DISARM", "MAV_CMD_NAV_TAKEOFF")], after
    assert not fleet.armed().any(), fleet.armed()
    assert np.all(fleet.altitude_m() < 0.2), fleet.altitude_m()


class _Dropped(Exception):
    """A command the test's vehicle never receives."""


@pytest.mark.slow
def test_a_mission_its_prediction_refuses_is_not_flown_and_nothing_arms(tmp_path):
    """Issue 20: before take-off the ground station flies the mission in memory on the found
    autopilots' models over the link as measured (what check prints), and refuses, naming why,
    what would not fly. quick_demo with its cap fixed at the default's 1.43 rad/s (a mission
    that sets control.omega_max_rad_s is not re-planned for the link) over 70 ms each way: the
    model misses by metres, so the fleet never arms; flown anyway, it cannot follow and the
    flight's governor stops it."""
    from pathlib import Path

    import yaml

    from gcs_swarm.errors import FlightError
    from gcs_swarm.mission import build_mission

    data = yaml.safe_load((Path(__file__).resolve().parent.parent / "missions" / "quick_demo.yaml").read_text())
    data["control"]["omega_max_rad_s"] = 1.43
    mission = build_mission(data, path="fixed-cap.yaml")

    async def never_armed(runner: MissionRunner, fleet: MemoryFleet) -> None:
        while True:
            assert not fleet.armed().any()
            await asyncio.sleep(0.1)

    async def flight():
        with pytest.raises(FlightError, match=r"would not fly on arducopter .*round trip 0\.1\d s.*stage '"):
            await fly(mission, options(tmp_path / "predicted", predict=True), link_latency_s=0.07, script=never_armed)

    run(flight())

    # and the prediction was right: flown without it, the formation cannot follow (the loop's
    # delay is past what its fixed cap allows); the governor slows, holds and finally stops the
    # flight, the vehicles never closer than the safety radius, rather than fly on into them
    async def unpredicted():
        with pytest.raises(FlightError, match=r"stopped by its governor: .*after 3 holds"):
            await fly(mission, options(tmp_path / "flown", predict=False), link_latency_s=0.07)

    run(unpredicted())
    s = summarize(tmp_path / "flown")
    assert not s["min_pairwise_distance"]["below_safety_radius"], s["min_pairwise_distance"]


@pytest.mark.slow
def test_a_mission_its_prediction_admits_flies_and_the_prediction_is_logged(quick_demo, tmp_path):
    runner, _ = run(fly(quick_demo, options(tmp_path, predict=True)))
    assert runner.phase == "done"
    (pred,) = [e.fields for e in runner.events if e.kind == "predicted"]
    assert pred["autopilot"] == "arducopter" and pred["admitted"] is True
    kinds = [e.kind for e in runner.events]
    assert kinds.index("predicted") < kinds.index("armed")
    s = summarize(tmp_path)
    flown = max(st["max_err_m"] for st in s["stages"])
    assert abs(flown - pred["worst_deadline_err_m"]) < 0.2  # the prediction within 0.2 m of the flight
