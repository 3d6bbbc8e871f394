"""A ground station killed in flight (SIGKILL: no land command, no goodbye) leaves no vehicle in
the air: the GCS-loss failsafe `gcs-swarm fly` set before take-off lands every one by itself.

And the operator can do better than wait for it: a second `gcs-swarm fly --resume LOG`, started
before the failsafe's timeout, takes the airborne fleet over and finishes the mission.

`gcs-swarm fly` is a real subprocess; vehicle-sim runs in this process (SimFleetThread, real
UDP sockets on loopback) so that the test reads the vehicles' own state after the kill.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from childproc import Lines
from hostspeed import affordable_speedup, starved

from gcs_swarm.flightlog import read_plan
from gcs_swarm.live import launch_homes
from gcs_swarm.mission import load_mission
from vehicle_sim.failsafe import LAND_PAUSE_S
from vehicle_sim.fleet import SimFleetThread

pytestmark = [pytest.mark.slow, pytest.mark.flight, pytest.mark.timeout(400)]
ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "missions" / "quick_demo.yaml"
SPEEDUP = 5.0
TIMEOUT_S = 5.0  # --gcs-loss-timeout [s, vehicle time]


@pytest.mark.parametrize(("autopilot", "land_mode"), [("ardupilot", "LAND"), ("px4", "LAND")])
def test_sigkill_mid_mission_lands_and_disarms_every_vehicle_by_itself(tmp_path, autopilot, land_mode):
    mission = load_mission(DEMO)
    n = mission.layout.size
    speedup = affordable_speedup(SPEEDUP)
    # an exact estimator: PX4's default flies SIH's wandering velocity error (0.2 m/s), which
    # moves its descent at 0.7 m/s by as much and its landing time by seconds (61 s against
    # the 58 s bound below); the failsafe's logic is under test here, not the estimate
    with SimFleetThread(count=n, autopilot=autopilot, homes=launch_homes(mission), speedup=speedup,
                        ekf_delay_s=2.0, seed=11, vel_bias_mps=0.0) as sim:
        connect = ",".join(f"udp://{e.host}:{e.port}" for e in sim.endpoints)
        fly = subprocess.Popen(
            [sys.executable, "-m", "gcs_swarm.cli", "fly", str(DEMO), "--connect", connect, "--log", str(tmp_path / "log"),
             "--no-plots", "--stale", str(0.3 * speedup), "--gcs-loss", "land", "--gcs-loss-timeout", f"{TIMEOUT_S:g}"],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        try:
            err = Lines(fly.stderr)
            err.wait_for("GCS-loss failsafe set on 10 vehicle(s)", 120)
            err.wait_for("stage_start stage=1", 200)  # well into the mission
        finally:
            fly.send_signal(signal.SIGKILL)
            fly.wait(timeout=10)
        killed_s = sim.sim_time_s
        alt = -sim.truth()["pos_ned_m"][:, 2]
        assert fly.returncode == -signal.SIGKILL
        assert np.all(alt > 0.8 * mission.altitude_m), alt  # they were flying
        expect = {"FS_GCS_ENABLE": 5, "FS_GCS_TIMEOUT": TIMEOUT_S} if autopilot == "ardupilot" else \
            {"NAV_DLL_ACT": 3, "COM_DL_LOSS_T": TIMEOUT_S, "COM_OBL_RC_ACT": 5}
        for ap in sim.autopilots:
            assert {k: ap.params[k] for k in expect} == expect

        # the failsafe's timeout, ArduCopter's pause, the descent at the landing speed, margin
        land_speed = 0.7 if autopilot == "px4" else 0.5
        bound_s = TIMEOUT_S + 1.0 + LAND_PAUSE_S + float(alt.max()) / land_speed + 5.0
        if autopilot == "px4":
            # PX4 loses OFFBOARD first (COM_OF_LOSS_T, 1 s) and holds (COM_OBL_RC_ACT 5, set
            # with the failsafe) until the GCS loss lands it
            bound_s += 1.0
        deadline = time.monotonic() + 1.5 * bound_s / speedup + 30.0
        while time.monotonic() < deadline and any(sim.vehicle(i).armed for i in range(n)):
            time.sleep(0.2)
        took_s = sim.sim_time_s - killed_s
        status = [sim.vehicle(i) for i in range(n)]
        truth = sim.truth()
    assert not any(s.armed for s in status), [(s.index, s.mode, s.armed) for s in status]
    assert all(s.mode == land_mode for s in status), [s.mode for s in status]
    assert np.all(-truth["pos_ned_m"][:, 2] < 0.2), truth["pos_ned_m"][:, 2]  # on the ground
    assert took_s <= bound_s, (took_s, bound_s)
    assert all(ap.gcs.losses == 1 for ap in sim.autopilots)
    # the log the ground station left (no summary: it never got to write one)
    assert (tmp_path / "log" / "flight.tlog").stat().st_size > 0
    assert not os.path.exists(tmp_path / "log" / "summary.json")
    # ... which the operator rebuilds from the flight log it did leave
    rebuilt = subprocess.run([sys.executable, "-m", "gcs_swarm.cli", "summarize", str(tmp_path / "log")],
                             capture_output=True, text=True, timeout=60)
    assert rebuilt.returncode == 0, rebuilt.stderr
    summary = json.loads((tmp_path / "log" / "summary.json").read_text())
    assert summary["rebuilt"]["from"] == ["flight.csv", "plan.json"] and summary["flight"]["uavs"] == n
    assert summary["flight"]["t_end"] > 0 and len(summary["stages"]) == len(mission.stages)


def _kill_and_resume(log: Path, speedup: float, n: int) -> tuple[subprocess.CompletedProcess, list, dict, list[dict]]:
    """The first `gcs-swarm fly` into ``log``, SIGKILLed in stage 1, then `gcs-swarm fly --resume
    LOG` to its end. Returns the second one, then the vehicles, the truth and their failsafe
    parameters after it."""
    with SimFleetThread(count=n, autopilot="ardupilot", homes=launch_homes(load_mission(DEMO)), speedup=speedup,
                        ekf_delay_s=2.0, seed=12) as sim:
        connect = ",".join(f"udp://{e.host}:{e.port}" for e in sim.endpoints)
        common = ["--connect", connect, "--no-plots", "--stale", str(0.3 * speedup), "--gcs-loss", "land",
                  "--gcs-loss-timeout", "30"]
        first = subprocess.Popen([sys.executable, "-m", "gcs_swarm.cli", "fly", str(DEMO), "--log", str(log), *common],
                                 stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        try:
            Lines(first.stderr).wait_for("stage_start stage=1", 300)
            time.sleep(3.0 / speedup)  # into the stage
        finally:
            first.send_signal(signal.SIGKILL)
            first.wait(timeout=10)
        time.sleep(5.0 / speedup)  # the operator starts another ground station
        second = subprocess.run([sys.executable, "-m", "gcs_swarm.cli", "fly", str(DEMO), "--resume", str(log),
                                 *common], stdin=subprocess.DEVNULL, capture_output=True, text=True,
                                timeout=60 + 400 / speedup)
        return (second, [sim.vehicle(i) for i in range(n)], sim.truth(),
                [dict(FS_GCS_ENABLE=ap.params["FS_GCS_ENABLE"]) for ap in sim.autopilots])


def _starved_and_missed(log: Path) -> str:
    """Why the resumed flight in ``log`` is flown again ('' if it is not): it missed a deadline
    while the machine visibly starved it (:func:`hostspeed.starved`; a starved simulator's
    physics is not what was commanded, as ``test_e2e_live.fly`` says)."""
    path = log / "resume-1" / "summary.json"
    if not path.exists():
        return ""
    summary = json.loads(path.read_text())
    tol = read_plan(log / "resume-1")["deadline_tolerance_m"]
    # off its slot (the verdict, the exit code) or out of shape (this test's own check)
    missed = [st["name"] for st in summary["stages"]
              if max(st.get("max_err_m") or 0.0, st.get("max_formation_err_m") or 0.0) > tol]
    why = starved(summary["live"])
    return f"{', '.join(missed)} missed while {why}" if missed and why else ""


def test_a_ground_station_killed_mid_mission_is_replaced_and_the_second_one_finishes_the_mission(tmp_path):
    """The operator's recovery: `gcs-swarm fly` dies (SIGKILL) in the mission; the vehicles, told
    to land after 30 s without a ground station, brake and hover; `gcs-swarm fly --resume LOG`
    started 5 s later takes them over, flies them back onto where the log ended, finishes the
    mission and lands them, restoring the failsafe values they had before the first flight.
    Flown once more (into ``log-again``, at half the speed-up, with a warning) only if the
    resumed flight missed a deadline while the machine starved it; the second try is checked
    as it is."""
    mission = load_mission(DEMO)
    n = mission.layout.size
    speedup = affordable_speedup(SPEEDUP)
    log = tmp_path / "log"
    second, status, truth, params = _kill_and_resume(log, speedup, n)
    why = _starved_and_missed(log)
    if why:
        slower = max(1.0, round(speedup / 2, 1))
        warnings.warn(f"the resumed flight: {why}; flying it all again at speed-up {slower:g} instead of "
                      f"{speedup:g}", stacklevel=1)
        log = tmp_path / "log-again"
        second, status, truth, params = _kill_and_resume(log, slower, n)
    assert second.returncode == 0, second.stdout + second.stderr[-3000:]
    assert "taken_over vehicles=10" in second.stderr and "armed vehicles=" not in second.stderr  # no take-off
    resumed = log / "resume-1"
    summary = json.loads((resumed / "summary.json").read_text())
    assert summary["live"]["resumed_from"]["stage"] == mission.stages[1].name
    tol = mission.deadline_tolerance_m
    met = [st for st in summary["stages"] if st.get("max_formation_err_m") is not None]
    assert [st["name"] for st in met] == [st.name for st in mission.stages[1:]]  # every deadline after the kill
    assert all(st["max_formation_err_m"] <= tol for st in met), met
    assert not summary["min_pairwise_distance"]["below_safety_radius"], summary["min_pairwise_distance"]
    assert not any(s.armed for s in status) and np.all(-truth["pos_ned_m"][:, 2] < 0.2)
    assert params == [{"FS_GCS_ENABLE": 0}] * n  # what they had before the first flight
    assert (log / "flight.csv").stat().st_size > 0 and not (log / "summary.json").exists()  # the first log, as left
