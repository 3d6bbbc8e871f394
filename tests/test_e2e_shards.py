"""The demo flown on two link shards (issue 24), and one shard killed mid-mission.

``gcs-swarm demo missions/quick_demo.yaml --shards 2`` as the user runs it (a child process,
vehicle-sim under it, two ``gcs-swarm shard`` processes of its own, each with five of the ten
vehicles' UDP links, over real Zenoh on loopback). Once the second stage starts, shard 1 is
killed (SIGKILL, as a crash or the OOM killer does). Its five vehicles lose the ground station:
the controller learns it from the shard's liveliness within the lease, treats them as lost (as a
lost link today) and flies the other five to every deadline with the safety radius kept, and
the verdict passes (lost uavs do not count against a deadline). At the end (``--on-exit hold``)
nobody can confirm the lost five hold: the demo exits with status 4 naming exactly them. One flight, every assert on it.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from hostspeed import affordable_speedup

from gcs_swarm.flightlog import read_plan, summarize
from gcs_swarm.verdict import EXIT_NOT_CONFIRMED

pytestmark = [pytest.mark.slow, pytest.mark.flight, pytest.mark.timeout(400)]
ROOT = Path(__file__).resolve().parents[1]
DEMO_SPEEDUP = 3.0  # the simulator, the controller and two shards on two shared cores


def _shard_pid(parent: int, shard_id: int) -> int | None:
    """The pid of ``parent``'s child ``gcs-swarm shard --id shard_id``."""
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            argv = (d / "cmdline").read_bytes().split(b"\0")
            ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        if ppid == parent and b"shard" in argv and argv[argv.index(b"--id") + 1] == str(shard_id).encode():
            return int(d.name)
    return None


def test_two_shards_fly_the_demo_and_a_killed_shard_leaves_the_rest_on_their_deadlines(tmp_path):
    speedup = affordable_speedup(DEMO_SPEEDUP)
    log = tmp_path / "log"
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen(
        [sys.executable, "-m", "gcs_swarm.cli", "demo", str(ROOT / "missions" / "quick_demo.yaml"), "--shards", "2",
         "--speedup", f"{speedup:g}", "--log", str(log), "--no-plots", "--no-web", "--on-exit", "hold", "--land-timeout", "10"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=tmp_path)
    lines: list[tuple[float, str]] = []
    killed: list[float] = []

    def watch() -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            lines.append((time.monotonic(), line.rstrip()))
            if not killed and "stage_start stage=1" in line:
                pid = _shard_pid(proc.pid, 1)
                assert pid is not None
                os.kill(pid, signal.SIGKILL)
                killed.append(time.monotonic())

    reader = threading.Thread(target=watch, daemon=True)
    reader.start()
    assert proc.stdout is not None
    out = proc.stdout.read()  # the report; stderr (the events) is the reader's alone
    proc.wait(timeout=60 + 400 / speedup)
    reader.join(5)
    t_kill = killed[0] if killed else math.nan
    err = "\n".join(f"{t - t_kill:+8.2f} {text}" for t, text in lines)
    assert killed, f"the mission's second stage never started:\n{err[-3000:]}"
    # the controller heard the shard go within the Zenoh lease, and said what it means
    lost = [(t, text) for t, text in lines if "shard_lost shard=1" in text]
    assert lost, err[-3000:]
    assert lost[0][0] - killed[0] < 1.5
    assert "links=5" in lost[0][1] and "GCS-loss failsafe" in lost[0][1]
    # the verdict passed: every deadline met by the uavs alive then, no pair within the radius
    assert "verdict: PASS" in out, out
    s = summarize(log)
    tol = read_plan(log)["deadline_tolerance_m"]
    after = [st for st in s["stages"] if st["t_deadline"] > 20.0]
    assert after and all(st["alive"] == 5 for st in after), s["stages"]
    assert all(st["max_err_m"] <= tol for st in s["stages"]), s["stages"]
    assert not s["min_pairwise_distance"]["below_safety_radius"], s["min_pairwise_distance"]
    assert sorted(s["flight"]["lost_uavs"]) == [5, 6, 7, 8, 9]
    # shard 0's five were flown to the end, each with a setpoint at least every few ticks
    live = json.loads((log / "summary.json").read_text())["live"]
    conditions = [v["condition"] for v in live["vehicles"]]
    assert conditions == ["flying"] * 5 + ["lost"] * 5, conditions
    assert live["max_setpoint_gap_fleet_s"] < 0.3, live["max_setpoint_gap_fleet_s"]
    # nobody can confirm the lost five hold (they fly their GCS-loss failsafe): the demo says
    # so, naming exactly them, and exits 4
    names = [v["name"] for v in live["vehicles"]]
    assert live["landing"]["confirmed"] == 5
    assert sorted(live["landing"]["not_confirmed"]) == sorted(names[5:])
    assert proc.returncode == EXIT_NOT_CONFIRMED, (proc.returncode, out[-2000:])
