"""Interrupts at every phase end cleanly and say what happened in words (issue 25).

A new user's first SIGTERM during discovery printed ``CancelledError: ; landing every vehicle``
and ``land/hold commands did not finish: AttributeError("'MissionRunner' object has no
attribute '_fleet_time'")``; SIGTERM after arming left ten armed vehicles to their GCS-loss
failsafe (Ctrl-C landed them). The runner's part is flown in memory
(``tests/memfleet.py``: the runner's task cancelled, as Ctrl-C and SIGTERM both do now); the
signal itself on a real ``gcs-swarm fly`` against vehicle-sim over loopback UDP.
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from childproc import Lines
from memfleet import TRIO, MemoryFleet, SimulatedTimeLoop

from gcs_swarm.live import FlyOptions, MissionRunner, launch_homes
from gcs_swarm.mission import build_mission, load_mission

pytestmark = pytest.mark.timeout(120)
ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "missions" / "quick_demo.yaml"
INTERNALS = ("Error", "Traceback", "_fleet_time", "Exception")


def _interrupt_when(phase_reached, tmp_path: Path) -> tuple[MissionRunner, MemoryFleet, str]:
    """Fly the trio in memory and cancel the runner's task (what Ctrl-C and SIGTERM do) once
    ``phase_reached(runner, fleet)``; the runner, the fleet and what the operator read."""
    mission = build_mission(TRIO, path="trio")
    out = io.StringIO()

    async def story() -> tuple[MissionRunner, MemoryFleet]:
        clock = asyncio.get_running_loop().clock  # type: ignore[attr-defined]
        async with MemoryFleet(mission.layout.size, seed=3, homes=launch_homes(mission)) as fleet:
            options = FlyOptions(log_dir=tmp_path, plots=False, predict=False, status=True)
            runner = MissionRunner(mission, fleet.links, options, clock=clock, status_stream=out)
            flight = asyncio.create_task(runner.run())
            while not phase_reached(runner, fleet):
                assert not flight.done(), f"the flight ended ({runner.phase}) before the interrupt"
                await asyncio.sleep(0.01)
            flight.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await flight
            # the fleet flies on: whatever was commanded is carried out (a landing: until disarmed)
            until = asyncio.get_running_loop().time() + 40.0
            while fleet.armed().any() and asyncio.get_running_loop().time() < until:
                await asyncio.sleep(0.5)
            await asyncio.sleep(1.0)
            return runner, fleet

    with SimulatedTimeLoop() as loop:
        runner, fleet = loop.run_until_complete(story())
    return runner, fleet, out.getvalue()


def test_an_interrupt_while_the_telemetry_is_requested_says_so_and_leaks_no_internals(tmp_path):
    _, fleet, said = _interrupt_when(lambda r, f: r.phase == "preparing" and r.vehicles, tmp_path)
    lines = [ln for ln in said.splitlines() if "interrupted" in ln or "vehicle" in ln]
    assert "interrupted (Ctrl-C or SIGTERM) during preparing" in said, said
    assert not [ln for ln in said.splitlines() if any(word in ln for word in INTERNALS)], lines
    assert not fleet.armed().any()


def test_an_interrupt_after_arming_lands_every_vehicle_and_says_so(tmp_path):
    runner, fleet, said = _interrupt_when(lambda r, f: f.armed().all() and f.altitude_m().max() > 2.0, tmp_path)
    assert "interrupted (Ctrl-C or SIGTERM) during takeoff; landing every vehicle" in said, said
    assert not [ln for ln in said.splitlines() if any(word in ln for word in INTERNALS)], said
    assert runner.landing is not None and runner.landing.action == "land" and runner.landing.ok, said
    assert not fleet.armed().any() and np.all(fleet.altitude_m() < 0.2), fleet.altitude_m()


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_sigterm_after_arming_lands_every_vehicle_as_ctrl_c_does(tmp_path):
    """A service manager stops ``gcs-swarm fly`` with SIGTERM right after the fleet armed: every
    vehicle lands and disarms before the process exits 130, which says so in words."""
    from vehicle_sim.fleet import SimFleetThread

    mission = load_mission(DEMO)
    n = mission.layout.size
    speedup = 5.0
    with SimFleetThread(count=n, homes=launch_homes(mission), speedup=speedup, ekf_delay_s=1.0, seed=21) as sim:
        connect = ",".join(f"udp://{e.host}:{e.port}" for e in sim.endpoints)
        fly = subprocess.Popen(
            [sys.executable, "-m", "gcs_swarm.cli", "fly", str(DEMO), "--connect", connect, "--log",
             str(tmp_path / "log"), "--no-plots", "--no-predict", "--stale", str(0.3 * speedup)],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        try:
            err = Lines(fly.stderr)
            err.wait_for("armed vehicles=10", 120)
            fly.send_signal(signal.SIGTERM)
            rc = fly.wait(timeout=120)
        finally:
            if fly.poll() is None:
                fly.kill()
        time.sleep(0.5)  # the last datagrams
        armed = [i + 1 for i in range(n) if sim.vehicle(i).armed]
    said = "\n".join(err.lines)
    assert rc == 130, said
    assert not armed, f"vehicles {armed} still armed after SIGTERM:\n{said}"
    assert "interrupted (Ctrl-C or SIGTERM)" in said and "land: 10/10 vehicles confirmed landed and disarmed" in said, said
    assert not [ln for ln in err.lines if any(word in ln for word in INTERNALS)], said
