"""A ground station that dies mid-mission, and a second one that takes the airborne fleet over.

The operator's story: ``gcs-swarm fly`` crashes (its host loses power: nothing in or out, no
land command) in the middle of a stage; the vehicles' own GCS-loss failsafe is set to land after
30 s. The operator starts ``gcs-swarm fly MISSION --resume LOGDIR`` a few seconds later. The
second ground station recognises every vehicle, takes it back from its autopilot's failsafe
(ArduCopter braked and hovers in GUIDED; PX4 lost OFFBOARD and holds; or the GCS-loss failsafe
already fired and they are landing), flies the swarm
back onto where the log ended and continues the mission from there (or brings it home).

In memory and in simulated time (``tests/memfleet.py``): the real runner, fleet link and
pymavlink against vehicle-sim's engine. The crash is the links going silent both ways and the
first runner's task cancelled: what it then sends reaches nobody. The same story over UDP with
real processes killed by SIGKILL is in ``test_e2e_gcs_loss.py``.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
from pathlib import Path

import numpy as np
import pytest
from memfleet import TRIO, MemoryFleet, MemoryLink, SimulatedTimeLoop, until

from gcs_swarm.errors import FlightError
from gcs_swarm.flightlog import read_plan, summarize
from gcs_swarm.live import FlyOptions, MissionRunner, launch_homes
from gcs_swarm.live.takeover import (
    TAKEOVER_JSON,
    Found,
    TakeoverError,
    last_state,
    match_vehicles,
    read_takeover,
)
from gcs_swarm.mission import build_mission

pytestmark = [pytest.mark.timeout(180), pytest.mark.slow]  # in-memory flights: seconds of CPU each

CRASH_AT_S = 16.0  # mission time: in the squeeze
GCS_LOSS_S = 30.0  # the vehicles land by themselves after this long without a ground station


@pytest.fixture(scope="module")
def trio():
    return build_mission(TRIO, path="trio")


def options(log: Path, **kw) -> FlyOptions:
    kw.setdefault("plots", False)
    # the pre-flight prediction has its own story (a mission it refuses is not flown); the
    # other stories fly missions it admits, and skip the seconds it takes
    kw.setdefault("predict", False)
    kw.setdefault("status", False)
    kw.setdefault("gcs_loss_timeout_s", GCS_LOSS_S)
    return FlyOptions(log_dir=log, **kw)


def in_mission_after(runner: MissionRunner, t_s: float):
    def ok() -> bool:
        snap = runner.snapshot()
        return runner.phase == "mission" and snap is not None and snap.phase == "mission" and snap.t_s >= t_s
    return ok


async def crash_then_take_over(mission, first_log: Path, *, outage_s: float, resume: dict, autopilot: str,
                               before_resume=None) -> dict:
    """Fly ``mission``, crash the ground station at CRASH_AT_S, wait ``outage_s`` (simulated),
    start a second one with ``FlyOptions(**resume)``. Returns what the test checks."""
    loop = asyncio.get_running_loop()
    clock = loop.clock  # type: ignore[attr-defined]
    n = mission.layout.size
    out: dict = {"min_separation_m": np.inf}
    async with MemoryFleet(n, seed=3, autopilot=autopilot, homes=launch_homes(mission)) as fleet:
        state = fleet.engine.state
        home = np.array([state.lla_to_ned(0, *state.home_lla[i]) for i in range(n)])  # in vehicle 0's NED

        async def watch() -> None:  # the simulator's truth, through crash and takeover
            while True:
                p = np.asarray(state.model.pos_ned_m) + home
                d = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=-1)[np.triu_indices(n, 1)]
                if (fleet.altitude_m() > 1.0).all() and float(d.min()) < out["min_separation_m"]:
                    out["min_separation_m"] = float(d.min())
                    who = out.get("second")
                    out["closest"] = (round(float(d.min()), 2), round(loop.time(), 1),
                                      who.phase if who is not None else "first/outage",
                                      [ap.mode.name for ap in fleet.sim.autopilots])
                await asyncio.sleep(0.05)

        watcher = asyncio.create_task(watch())
        first = MissionRunner(mission, fleet.links, options(first_log), clock=clock)
        flight = asyncio.create_task(first.run())
        await until(first, f"{CRASH_AT_S} s into the mission", in_mission_after(first, CRASH_AT_S))
        # the host dies: its links carry nothing any more, either way
        for link in fleet.links:
            link.silent = True
        fleet.links = [MemoryLink(fleet.engine, i) for i in range(n)]
        flight.cancel()
        await asyncio.sleep(outage_s)
        out["modes_at_resume"] = [ap.mode.name for ap in fleet.sim.autopilots]
        if before_resume is not None:
            before_resume(fleet)
        second = MissionRunner(mission, fleet.links, FlyOptions(**({"plots": False, "status": False,
                                                                     "gcs_loss_timeout_s": GCS_LOSS_S} | resume)),
                               clock=clock)
        out["second"] = second
        try:
            await second.run()
        finally:
            watcher.cancel()
            with contextlib.suppress(BaseException):
                await flight
            with contextlib.suppress(asyncio.CancelledError):
                await watcher
        out["armed"] = fleet.armed()
        out["altitude_m"] = fleet.altitude_m()
        out["params"] = fleet.sim.autopilots
        out["fleet"] = fleet
    return out


def run(coro):
    with SimulatedTimeLoop() as loop:
        return loop.run_until_complete(coro)


@pytest.mark.parametrize(("autopilot", "outage_s", "found_in"), [
    ("ardupilot", 6.0, "GUIDED"),  # GUID_TIMEOUT: it braked and hovers
    ("px4", 6.0, "HOLD"),  # offboard lost after COM_OF_LOSS_T: it holds (COM_OBL_RC_ACT 5, set with the failsafe)
    ("ardupilot", GCS_LOSS_S + 4.0, "LAND"),  # its GCS-loss failsafe fired: landing, still airborne
])
def test_a_second_ground_station_takes_the_airborne_fleet_over_and_finishes_the_mission(
        trio, tmp_path, autopilot, outage_s, found_in):
    first, resumed = tmp_path / "flight", tmp_path / "flight" / "resume-1"
    # the re-check before the takeover has its own story below; here it would only add the
    # seconds of CPU its in-memory flight of the rest of the mission takes
    out = run(crash_then_take_over(trio, first, outage_s=outage_s, autopilot=autopilot,
                                   resume={"resume_from": first, "predict": False}))
    second: MissionRunner = out["second"]
    assert second.phase == "done", second.phase
    assert out["modes_at_resume"] == [found_in] * 3
    kinds = [e.kind for e in second.events]
    assert "taken_over" in kinds and "armed" not in kinds  # nothing took off again
    taken = next(e for e in second.events if e.kind == "taken_over").fields
    assert taken["vehicles"] == 3 and taken["stage"] == "squeeze" and taken["modes_found"] == found_in
    assert CRASH_AT_S - 1.5 <= taken["t_mission_s"] <= CRASH_AT_S + 0.1  # the log's last tick (flushed each 1 s)
    # the resumed flight has a log of its own, starting where the first one ended
    assert second.log_dir == resumed and (resumed / "flight.csv").exists()
    s = summarize(resumed)
    tol = read_plan(resumed)["deadline_tolerance_m"]
    stages = {st["name"]: st for st in s["stages"]}
    assert stages["form"]["max_err_m"] is None and stages["form"]["note"] == "stage not in the log"  # before the crash
    for name in ("squeeze", "restore"):  # the deadlines after the takeover are met
        assert stages[name]["max_formation_err_m"] <= tol, stages[name]
    assert s["flight"]["t_start"] == pytest.approx(taken["t_mission_s"], abs=0.06)
    assert not s["min_pairwise_distance"]["below_safety_radius"]
    # and the simulator's truth never broke the radius, through the crash, the outage and the takeover
    assert out["min_separation_m"] >= trio.safety_radius_m, out["closest"]
    live = json.loads((resumed / "summary.json").read_text())["live"]
    assert live["resumed_from"]["stage"] == "squeeze" and live["resumed_from"]["then"] == "continue"
    # everyone landed, and got the failsafe values it had before the *first* flight set them
    assert not out["armed"].any() and (out["altitude_m"] < 0.2).all()
    action = "FS_GCS_ENABLE" if autopilot == "ardupilot" else "NAV_DLL_ACT"
    assert [ap.params[action] for ap in out["params"]] == [0, 0, 0]
    # the takeover record of the first flight named each vehicle and its slots
    rec = read_takeover(first)
    assert rec.perm is not None and [v.sysid for v in rec.vehicles] == [1, 2, 3]
    assert all(v.hardware_id for v in rec.vehicles) and all(v.failsafe_before[action] == 0 for v in rec.vehicles)


def test_a_fleet_taken_over_can_be_brought_home_instead(trio, tmp_path):
    first = tmp_path / "flight"
    out = run(crash_then_take_over(trio, first, outage_s=4.0, autopilot="ardupilot",
                                   resume={"resume_from": first, "predict": False, "then": "home", "log_dir": tmp_path / "home"}))
    second: MissionRunner = out["second"]
    assert second.phase == "done"
    kinds = [e.kind for e in second.events]
    assert kinds.index("taken_over") < kinds.index("formed_up") < kinds.index("landed")
    assert "mission_start" not in kinds
    # landed on the launch grid, each where it took off (its local frame's origin is its home)
    pos = np.asarray(out["fleet"].engine.state.model.pos_ned_m)
    assert not out["armed"].any() and (out["altitude_m"] < 0.2).all()
    assert (np.linalg.norm(pos[:, :2], axis=1) < 1.0).all(), pos
    assert out["min_separation_m"] >= trio.safety_radius_m


def test_a_takeover_refuses_a_vehicle_that_is_on_the_ground_naming_it(trio, tmp_path):
    first = tmp_path / "flight"

    def land_one(fleet: MemoryFleet) -> None:  # a pilot took uav 2 down meanwhile
        fleet.engine.state.armed[2] = False
        fleet.engine.state.model.pos_ned_m[2, 2] = fleet.engine.state.model.ground_down_m[2]

    with pytest.raises(FlightError, match=r"cannot continue the mission: 1 of 3 vehicle\(s\) are not flying: uav 2 "
                                          r".*disarmed.*--then home"):
        run(crash_then_take_over(trio, first, outage_s=4.0, autopilot="ardupilot", resume={"resume_from": first, "predict": False},
                                 before_resume=land_one))


# ---- the record and the log, read without any vehicle ------------------------------------------

def _found(rec) -> list[Found]:
    """The record's vehicles as discovery would find them again, unchanged."""
    return [Found(f"v{v.sysid}", v.sysid, v.compid, v.link, v.hardware_id, v.origin) for v in rec.vehicles]


@pytest.fixture(scope="module")
def crashed_log(trio, tmp_path_factory):
    """A flight crashed in the squeeze, its record and log (the takeover itself not flown)."""
    log = tmp_path_factory.mktemp("crashed") / "flight"

    async def story() -> None:
        loop = asyncio.get_running_loop()
        async with MemoryFleet(3, seed=3, homes=launch_homes(trio)) as fleet:
            first = MissionRunner(trio, fleet.links, options(log), clock=loop.clock)  # type: ignore[attr-defined]
            flight = asyncio.create_task(first.run())
            await until(first, "the squeeze", in_mission_after(first, CRASH_AT_S))
            for link in fleet.links:
                link.silent = True
            flight.cancel()
            with contextlib.suppress(BaseException):
                await flight

    run(story())
    return log


@pytest.mark.xdist_group("crashed_log")  # one crash flight for these, on one worker
def test_the_vehicles_are_matched_by_hardware_id_whatever_order_they_answer_in(crashed_log):
    rec = read_takeover(crashed_log)
    found = _found(rec)
    order, notes = match_vehicles(rec, found[::-1])
    assert order == [2, 1, 0] and notes == []


@pytest.mark.xdist_group("crashed_log")  # one crash flight for these, on one worker
def test_another_flight_controller_at_a_recorded_system_id_is_refused_by_name(crashed_log):
    rec = read_takeover(crashed_log)
    found = _found(rec)
    v = found[1]
    found[1] = Found(v.name, v.sysid, v.compid, v.link, "00000000000000ff", v.origin)  # a spare airframe, sysid 2
    with pytest.raises(TakeoverError, match=r"uav 1 \(sysid 2, uid .*\): v2 reports uid 00000000000000ff: another "
                                            r"flight controller"):
        match_vehicles(rec, found)


@pytest.mark.xdist_group("crashed_log")  # one crash flight for these, on one worker
def test_a_vehicle_whose_ekf_origin_moved_is_refused(crashed_log):
    rec = read_takeover(crashed_log)
    lat, lon, alt = rec.vehicles[0].origin
    moved = _found(rec)
    moved[0] = Found(moved[0].name, moved[0].sysid, moved[0].compid, moved[0].link, moved[0].hardware_id,
                     (lat + 1e-4, lon, alt))  # 11 m north: it rebooted or reset its EKF
    with pytest.raises(TakeoverError, match=r"uav 0 .*EKF origin moved 11\.\d m"):
        match_vehicles(rec, moved)


@pytest.mark.xdist_group("crashed_log")  # one crash flight for these, on one worker
def test_a_missing_vehicle_is_named(crashed_log):
    rec = read_takeover(crashed_log)
    with pytest.raises(TakeoverError, match=r"uav 2 \(sysid 3.*no such vehicle among the 2 discovered"):
        match_vehicles(rec, _found(rec)[:2])


@pytest.mark.xdist_group("crashed_log")  # one crash flight for these, on one worker
def test_the_log_ends_in_the_squeeze_with_every_uav_placed(crashed_log, trio):
    state = last_state(crashed_log, 3)
    assert state.stage_name == "squeeze" and CRASH_AT_S - 1.5 <= state.t_mission_s <= CRASH_AT_S + 0.1
    assert np.isfinite(state.pos_ned_m).all() and state.alive.all()
    assert (-state.pos_ned_m[:, 2] > 0.8 * trio.altitude_m).all()


@pytest.mark.xdist_group("crashed_log")  # one crash flight for these, on one worker
def test_another_mission_file_is_refused_before_any_link_opens(crashed_log, trio):
    other = build_mission(TRIO | {"altitude_m": 20}, path="trio-20m.yaml")
    with pytest.raises(TakeoverError, match=r"flew mission 'trio' \(sha256 [0-9a-f]{12}\.\.\.\), not trio-20m\.yaml"):
        MissionRunner(other, [], FlyOptions(resume_from=crashed_log))


@pytest.mark.parametrize(("damage", "message"), [
    (lambda d: d.pop("perm"), r"field perm is missing"),
    (lambda d: d["vehicles"][1].update(sysid=300), r"field vehicles\[1\]\.sysid = 300 is not a MAVLink system id"),
    (lambda d: d["frame"].update(offset_ned_m=[0, "x", 0]), r"field frame\.offset_ned_m = \[0, 'x', 0\] is not three"),
    (lambda d: d.update(format="v0"), r"field format = 'v0'"),
])
@pytest.mark.xdist_group("crashed_log")  # one crash flight for these, on one worker
def test_a_damaged_record_names_its_field(crashed_log, tmp_path, damage, message):
    data = json.loads((crashed_log / TAKEOVER_JSON).read_text())
    damage(data)
    (tmp_path / TAKEOVER_JSON).write_text(json.dumps(data))
    with pytest.raises(TakeoverError, match=message):
        read_takeover(tmp_path)


def test_a_log_without_a_record_says_so(tmp_path):
    with pytest.raises(TakeoverError, match=r"takeover\.json: no takeover record"):
        read_takeover(tmp_path)


def test_the_resumed_flight_may_not_write_over_the_log_it_resumes(tmp_path):
    with pytest.raises(ValueError, match=r"log_dir is FlyOptions\.resume_from"):
        FlyOptions(resume_from=tmp_path, log_dir=tmp_path)
    with pytest.raises(ValueError, match=r"sysids cannot be given"):
        FlyOptions(resume_from=tmp_path, sysids=[1, 2, 3])


def test_a_takeover_rechecks_what_is_left_of_the_mission_before_it_flies_it(trio, tmp_path):
    """With prediction on (as ``gcs-swarm fly --resume`` has it), the second ground station flies
    the rest of the mission in memory from where the log ended, on the found autopilot's model,
    before it takes the fleet back; the pace it will fly is in the log."""
    first = tmp_path / "flight"
    out = run(crash_then_take_over(trio, first, outage_s=6.0, autopilot="ardupilot",
                                   resume={"resume_from": first, "predict": True}))
    second: MissionRunner = out["second"]
    assert second.phase == "done"
    kinds = [e.kind for e in second.events]
    assert kinds.index("rechecked") < kinds.index("taken_over")
    checked = next(e for e in second.events if e.kind == "rechecked").fields
    assert checked["autopilots"] == "arducopter" and checked["pace"] == 1.0
    assert CRASH_AT_S - 1.5 <= checked["t_mission_s"] <= CRASH_AT_S + 0.1
    assert out["min_separation_m"] >= trio.safety_radius_m
