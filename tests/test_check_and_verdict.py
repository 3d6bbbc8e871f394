"""Issue 12: a check that agrees with the flight, ``gcs-swarm check``, a verdict on every flight,
and ``fly``'s checks before discovery. One test (at least) per row of the issue's table."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from gcs_swarm.cli import main
from gcs_swarm.control import saturate_with_priority
from gcs_swarm.errors import FlightError
from gcs_swarm.live.fleetcheck import check_fleet_arguments
from gcs_swarm.mission import build_mission, load_mission
from gcs_swarm.mission.feasibility import predict_feasibility
from gcs_swarm.offline import simulate
from gcs_swarm.verdict import EXIT_VERDICT_FAILED, flight_verdict

ROOT = Path(__file__).resolve().parents[1]
MISSIONS = ROOT / "missions"


def _mast_in_reach() -> dict:
    """quick_demo with its mast moved to 26 m east of the route: the squeezed formation's paths
    pass within the mast's keep-out (its repulsion's reach and the detour margin), where the
    laws' own paths would be pushed off their slots."""
    data = yaml.safe_load((MISSIONS / "quick_demo.yaml").read_text())
    data["obstacles"]["items"] = [{"type": "cylinder", "center_ne_m": [75, 26], "radius_m": 6, "height_m": 40}]
    return data


def _mast_too_soon() -> dict:
    """quick_demo with masts 22 m up the route and 24 m west of the start: too soon to open a
    detour in flight, and the launch grid moved aside with it would stand next to the second
    (a refusal)."""
    data = yaml.safe_load((MISSIONS / "quick_demo.yaml").read_text())
    data["obstacles"]["items"] = [{"type": "cylinder", "center_ne_m": [22, 0], "radius_m": 2, "height_m": 40},
                                  {"type": "cylinder", "center_ne_m": [0, -24], "radius_m": 2, "height_m": 40}]
    return data


# -- the check agrees with the flight ---------------------------------------------------------


@pytest.mark.slow
def test_slots_within_an_obstacles_reach_are_detoured_and_the_check_agrees_with_the_flight(tmp_path):
    """The check's closed loop is the flight: its deadline errors and clearances on ArduCopter's
    model are what ``simulate`` flies on it, and the detour keeps the mast out of reach."""
    from gcs_swarm.flight.predict import predict_flight

    m = build_mission(_mast_in_reach(), path="mast.yaml")
    assert len(m.detours) == 1
    flown, result = predict_flight(m, "arducopter")
    assert result.ok and result.closed_loop and result.autopilot == "arducopter"
    summary = simulate(flown, tmp_path, plant="arducopter")
    for p, st in zip(result.stages, summary["stages"], strict=True):
        assert st["max_err_m"] == pytest.approx(p.residual_m, abs=0.02), st["name"]
    assert summary["min_obstacle_clearance"]["clearance_m"] == pytest.approx(
        min(min(p.clearance_m) for p in result.stages), abs=0.05)
    assert flight_verdict(summary).ok


def test_feasibility_takes_the_start_positions_as_an_argument():
    m = load_mission(MISSIONS / "quick_demo.yaml")
    grid = predict_feasibility(m)
    same = predict_feasibility(m, m.launch_ned_m.copy())
    assert [p.residual_m for p in grid.stages] == [p.residual_m for p in same.stages]
    # the fleet found spread out 1.4 times wider than the grid (a live start): still flyable
    start = m.launch_ned_m[0] + 1.4 * (m.launch_ned_m - m.launch_ned_m[0])
    moved = predict_feasibility(m, start)
    assert moved.ok, [p.message for p in moved.refusals]
    assert moved.stages[0].change_m != grid.stages[0].change_m
    with pytest.raises(ValueError, match=r"shape \(10, 3\)"):
        predict_feasibility(m, np.zeros((3, 3)))


def test_the_check_changes_nothing_and_the_mission_is_frozen():
    import dataclasses

    from gcs_swarm.control import ControlPlan, SwarmController
    from gcs_swarm.mission.feasibility import check_feasibility

    raw = load_mission(MISSIONS / "quick_demo.yaml", check=False)
    before = [(s.scaling, s.needed_accel_mps2) for s in raw.stages]
    result = check_feasibility(raw)
    assert [(s.scaling, s.needed_accel_mps2) for s in raw.stages] == before  # untouched
    assert raw.feasibility is None and raw.warnings == ()
    checked = raw.checked(result)
    assert [s.scaling for s in checked.stages] == result.scalings
    assert checked.feasibility is result
    loaded = load_mission(MISSIONS / "quick_demo.yaml")
    assert [s.scaling for s in loaded.stages] == [s.scaling for s in checked.stages]
    with pytest.raises(dataclasses.FrozenInstanceError):
        loaded.warnings = ()  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        loaded.stages[0].scaling = None  # type: ignore[misc]
    # the controller flies the plan; a mission passed as is is taken as its plan
    plan = loaded.control_plan()
    assert isinstance(plan, ControlPlan)
    assert SwarmController(loaded).plan() == SwarmController(plan).plan()


# -- gcs-swarm check ---------------------------------------------------------------------------


def test_check_prints_the_design_table_for_paper_obstacle_and_its_time():
    """The table's shape, on the loader's (fast) linear prediction of the 43-UAV mission; the
    closed loop on an autopilot's model is the default (tests below, and benchmarks time it)."""
    exe = Path(sys.executable).with_name("gcs-swarm")
    proc = subprocess.run([str(exe), "check", str(MISSIONS / "paper_obstacle.yaml"), "--linear"],
                          capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    for head in ("extent L x W", "leader N, E at deadline", "accel", "speed", "miss", "min sep", "clear 0",
                 "clear 1", "verdict"):
        assert head in out
    assert "obstacle 0 (cylinder at [1350, -70], radius 40), kept 50.0 m from its axis by detours" in out
    for name in ("compose", "squeeze", "column", "reconstruct"):
        assert any(line.strip().startswith(name) and line.rstrip().endswith("ok") for line in out.splitlines())
    assert "on the loader's linear prediction" in out
    assert "check: ADMITTED" in out
    # the time it took is reported (not bounded here: speed is measured in benchmarks, where
    # controller_step.py times this mission's load and check; a timed bound failed a CI host
    # that ran the 0.5 s check in 3.1 s)
    checked = float(out.split("checked in ")[1].split(" s")[0])
    assert checked > 0.0, out


@pytest.mark.slow
def test_check_json_for_tools_and_a_refused_mission_exits_1(tmp_path, capsys):
    assert main(["check", str(MISSIONS / "quick_demo.yaml"), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["admitted"] is True and report["uavs"] == 10
    st = report["stages"][1]
    assert st["name"] == "squeeze" and len(st["min_clearance_m"]) == 1 and st["status"] in ("ok", "warning")
    assert {"extent_m", "leader_ned_m", "route_heading_deg", "peak_accel_mps2", "peak_speed_mps",
            "min_separation_m", "predicted_miss_m"} <= set(st)
    assert report["predicted_on"] == "arducopter" and report["stages"][0]["prediction"] == "closed-loop"
    assert report["obstacles"][0]["center_ne_m"] == [75.0, 30.0] and report["obstacles"][0]["radius_m"] == 4.0
    # numbers rounded to what they mean: no float noise in the JSON
    assert report["limits"]["accel_allowed_mps2"] == 2.8
    detoured = tmp_path / "mast.yaml"
    detoured.write_text(yaml.safe_dump(_mast_in_reach()))
    assert main(["check", str(detoured), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert len(report["detours"]) == 1 and report["detours"][0]["obstacles"] == [0]
    assert any(n.startswith("detour around obstacle 0") for n in report["notes"])
    bad = tmp_path / "near.yaml"
    bad.write_text(yaml.safe_dump(_mast_too_soon()))
    assert main(["check", str(bad)]) == 1
    out = capsys.readouterr().out
    assert "check: REFUSED" in out and "refused: obstacles.items[1]: the swarm reaches obstacle 0 too soon" in out


# -- a verdict on every flight -----------------------------------------------------------------


@pytest.mark.slow
def test_simulate_ends_with_a_verdict_line_and_exit_status(tmp_path, capsys):
    assert main(["simulate", str(MISSIONS / "quick_demo.yaml"), "--log", str(tmp_path / "ok"), "--quiet"]) == 0
    assert "verdict: PASS - 4/4 deadlines met within 0.300 m (worst: stage '" in capsys.readouterr().out
    rc = main(["simulate", str(MISSIONS / "quick_demo.yaml"), "--log", str(tmp_path / "nominal"), "--quiet",
               "--no-time-scaling"])
    assert rc == EXIT_VERDICT_FAILED
    assert "verdict: FAIL - stage '" in capsys.readouterr().out


def test_the_verdict_is_a_pure_function_of_summary_json(tmp_path):
    summary = {
        "deadline_tolerance_m": 0.3,
        "flight": {"lost_uavs": []},
        "stages": [{"name": "form", "max_err_m": 0.01, "worst_uav": 2},
                   {"name": "squeeze", "max_err_m": 0.2, "worst_uav": 5}],
        "min_pairwise_distance": {"distance_m": 4.0, "t": 3.0, "uavs": [1, 2], "safety_radius_m": 2.0,
                                  "below_safety_radius": False},
        "min_obstacle_clearance": {"clearance_m": 5.0, "t": 9.0, "uav": 4, "obstacle": 0,
                                   "safety_distance_m": 3.0, "below_safety_distance": False,
                                   "inside_obstacle": False},
    }
    v = flight_verdict(summary)
    assert v.ok and v.exit_code == 0
    assert v.line == ("verdict: PASS - 2/2 deadlines met within 0.300 m (worst: stage 'squeeze', uav 5, 0.200 m); "
                      "min separation 4.00 m (safety radius 2 m); min obstacle clearance 5.00 m (obstacle 0, "
                      "safety distance 3 m)")
    summary["min_pairwise_distance"].update(distance_m=1.5, below_safety_radius=True)
    summary["min_obstacle_clearance"].update(clearance_m=-0.5, below_safety_distance=True, inside_obstacle=True)
    summary["stages"][1]["max_err_m"] = 0.9
    v = flight_verdict(summary)
    assert not v.ok and v.exit_code == 3 and len(v.failures) == 3
    assert "stage 'squeeze' missed its deadline: uav 5 0.900 m off its slot > tolerance 0.300 m" in v.line
    assert "uavs 1 and 2 came 1.50 m apart" in v.line and "uav 4 came 0.50 m inside obstacle 0" in v.line
    summary["stages"][1]["max_err_m"] = None
    assert "not flown to the deadline: 'squeeze'" in flight_verdict(summary).line


def test_a_takeovers_verdict_counts_the_deadlines_after_its_log_starts():
    summary = {
        "deadline_tolerance_m": 0.3, "flight": {"lost_uavs": [], "t_start": 22.5},
        "stages": [{"name": "form", "t_deadline": 20.0, "max_err_m": None},
                   {"name": "squeeze", "t_deadline": 32.0, "max_err_m": 0.2, "worst_uav": 5}],
        "live": {"resumed_from": {"log": "logs/demo", "then": "continue", "t_mission_s": 22.5, "stage": "squeeze"}},
    }
    v = flight_verdict(summary)
    assert v.ok, v.line
    assert "1/1 deadlines met" in v.line and "1 before the takeover at t = 22.5 s (in logs/demo): 'form'" in v.line
    summary["live"]["resumed_from"] = None  # the same log from a flight that was not a takeover
    assert "not flown to the deadline: 'form'" in flight_verdict(summary).line


def test_fly_resume_options_that_do_not_fit_are_usage_errors(capsys, tmp_path):
    demo = str(MISSIONS / "quick_demo.yaml")
    connect = ["--connect", "udp://127.0.0.1:14540-14549", "--quiet"]
    assert main(["fly", demo, *connect, "--then", "home"]) == 2
    assert "--then says what follows a takeover: give it with --resume DIR" in capsys.readouterr().err
    assert main(["fly", demo, *connect, "--resume", str(tmp_path), "--log", str(tmp_path)]) == 2
    assert "--log is --resume" in capsys.readouterr().err
    assert main(["fly", demo, *connect, "--resume", str(tmp_path)]) == 1  # no record there
    err = capsys.readouterr().err
    assert "takeover.json: no takeover record" in err and "Traceback" not in err


def test_fly_and_demo_document_the_exit_status(capsys):
    for cmd in ("simulate", "fly", "demo"):
        with pytest.raises(SystemExit):
            main([cmd, "--help"])
        assert "3 the flight ended but its verdict failed" in " ".join(capsys.readouterr().out.split())


# -- fly checks what it can at once ------------------------------------------------------------


def test_fly_with_fewer_endpoints_or_sysids_than_uavs_fails_at_once(capsys):
    t0 = time.perf_counter()
    assert main(["fly", str(MISSIONS / "quick_demo.yaml"), "--connect", "udp://127.0.0.1:14540-14542",
                 "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "mission quick_demo has 10 uavs but --connect gives 3 udp endpoints" in err
    assert "udp://127.0.0.1:14540-14549" in err
    assert main(["fly", str(MISSIONS / "quick_demo.yaml"), "--connect", "udpin://0.0.0.0:14550",
                 "--sysids", "1-7", "--quiet"]) == 1
    assert "has 10 uavs but --sysids lists 7 system ids" in capsys.readouterr().err
    assert time.perf_counter() - t0 < 10.0  # no discovery wait
    with pytest.raises(FlightError, match="more than once"):
        check_fleet_arguments("m", 2, ["udpin://0.0.0.0:14550"], [3, 3])
    check_fleet_arguments("m", 10, ["udpin://0.0.0.0:14550"], None)  # a shared port: count unknown
    check_fleet_arguments("m", 10, ["udp://127.0.0.1:14540-14549"], list(range(1, 11)))


def test_fly_options_that_do_not_fit_together_are_a_usage_error_naming_the_flags(capsys):
    assert main(["fly", str(MISSIONS / "quick_demo.yaml"), "--connect", "udp://127.0.0.1:14540-14549",
                 "--rate", "1", "--stale", "0.05", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("gcs-swarm fly: error: --stale = 0.05 s is under two control periods at 1 Hz (--rate)")
    assert "Traceback" not in err and "FlyOptions" not in err


def test_fly_to_a_refused_tcp_port_or_an_unknown_host_fails_at_once_naming_it(capsys):
    import socket

    probe = socket.socket()
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()  # nobody listens there
    t0 = time.perf_counter()
    assert main(["fly", str(MISSIONS / "quick_demo.yaml"), "--connect", f"tcp://127.0.0.1:{port}",
                 "--quiet"]) == 1
    err = capsys.readouterr().err
    assert f"error: tcp://127.0.0.1:{port}: cannot connect: Connection refused" in err
    assert main(["fly", str(MISSIONS / "quick_demo.yaml"), "--connect", "udp://no-such-host.invalid:14540-14549",
                 "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "error: udp://no-such-host.invalid:14540: unknown host 'no-such-host.invalid'" in err
    assert time.perf_counter() - t0 < 10.0  # not the 30 s discovery timeout


def test_fly_documents_the_not_confirmed_exit_status_and_the_gcs_loss_options(capsys):
    with pytest.raises(SystemExit):
        main(["fly", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "4 a vehicle was not confirmed landed and disarmed (or holding)" in text
    assert "--gcs-loss {land,rtl,off,keep}" in text and "--gcs-loss-timeout S" in text and "--land-timeout S" in text
    with pytest.raises(SystemExit) as info:
        main(["fly", "m.yaml", "--connect", "udp://127.0.0.1:14540", "--gcs-loss-timeout", "1"])
    assert info.value.code == 2
    assert "within 2..300 s" in capsys.readouterr().err


def test_fly_has_a_discovery_timeout_and_says_it_follows_the_vehicles_clock(capsys):
    from gcs_swarm.cli import build_parser
    from gcs_swarm.cli.flying import _fly_options

    args = build_parser().parse_args(["fly", "m.yaml", "--connect", "udp://127.0.0.1:14540",
                                      "--discovery-timeout", "2.5"])
    assert _fly_options(args).discover_timeout_s == 2.5
    with pytest.raises(SystemExit):
        main(["fly", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "--discovery-timeout" in text
    assert "fly follows the vehicles' own clock" in text and "no speed-up option" in text
    with pytest.raises(SystemExit) as info:
        main(["fly", "m.yaml", "--connect", "udp://127.0.0.1:14540", "--speedup", "3"])
    assert info.value.code == 2


# -- the saturated column ----------------------------------------------------------------------


def test_saturated_means_what_the_readme_says():
    # safety overriding the formation at tiny accelerations also sets the flag: the README says so
    safety = np.array([[0.1, 0.0, 0.0]])
    formation = np.array([[-0.05, 0.0, 0.0]])
    acc, sat = saturate_with_priority(safety, formation, 4.0)
    assert sat[0] and np.linalg.norm(acc) < 0.2
    readme = " ".join((ROOT / "README.md").read_text().split())
    assert "`saturated` is 1 when the command was cut to the acceleration limit, or when a safety term" in readme
