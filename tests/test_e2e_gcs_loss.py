"""A ground station killed in flight (SIGKILL: no land command, no goodbye) leaves no vehicle in
the air: the GCS-loss failsafe `gcs-swarm fly` set before take-off lands every one by itself.

`gcs-swarm fly` is a real subprocess; vehicle-sim runs in this process (SimFleetThread, real
UDP sockets on loopback) so that the test reads the vehicles' own state after the kill.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from hostspeed import affordable_speedup

from gcs_swarm.live import launch_homes
from gcs_swarm.mission import load_mission
from vehicle_sim.failsafe import LAND_PAUSE_S
from vehicle_sim.fleet import SimFleetThread

pytestmark = [pytest.mark.slow, pytest.mark.timeout(400)]
ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "missions" / "quick_demo.yaml"
SPEEDUP = 5.0
TIMEOUT_S = 5.0  # --gcs-loss-timeout [s, vehicle time]


class Lines:
    """The child's stderr, read in a thread: wait for a line, keep them all."""

    def __init__(self, stream) -> None:
        self.lines: list[str] = []
        self._new = threading.Condition()
        self._thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._thread.start()

    def _read(self, stream) -> None:
        for line in stream:
            with self._new:
                self.lines.append(line.rstrip())
                self._new.notify_all()

    def wait_for(self, text: str, timeout_s: float) -> str:
        deadline = time.monotonic() + timeout_s
        with self._new:
            while True:
                hit = next((ln for ln in self.lines if text in ln), None)
                if hit is not None:
                    return hit
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(f"no {text!r} within {timeout_s:g} s: " + " | ".join(self.lines[-15:]))
                self._new.wait(left)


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
            {"NAV_DLL_ACT": 3, "COM_DL_LOSS_T": TIMEOUT_S}
        for ap in sim.autopilots:
            assert {k: ap.params[k] for k in expect} == expect

        # the failsafe's timeout, ArduCopter's pause, the descent at the landing speed, margin
        land_speed = 0.7 if autopilot == "px4" else 0.5
        bound_s = TIMEOUT_S + 1.0 + LAND_PAUSE_S + float(alt.max()) / land_speed + 5.0
        if autopilot == "px4":
            # PX4 loses OFFBOARD first (COM_OF_LOSS_T, 1 s) and, with no RC, returns: it climbs
            # towards RTL_RETURN_ALT (30 m) until the GCS loss lands it, then descends that too
            bound_s += max(0.0, 30.0 - float(alt.min())) / land_speed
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
