"""A lossy link through the real `gcs-swarm fly` CLI: with half the datagrams lost during the
landing every vehicle is confirmed down (gcs_swarm.live.landing) and the exit status is 0; a
vehicle that never confirms is named on the last line and the exit status is 4; 30 % loss
during the start-up (discovery to form-up) is survived (gcs_swarm.live.startup).

vehicle-sim runs in this process (SimFleetThread, UDP on loopback) so that its fault injection
starts when the mission ends, and its own view of the vehicles is checked afterwards.
"""

from __future__ import annotations

import json
import os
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
from gcs_swarm.verdict import EXIT_NOT_CONFIRMED
from vehicle_sim.fleet import SimFleetThread

pytestmark = [pytest.mark.slow, pytest.mark.flight, pytest.mark.timeout(400)]

# The two stories at 30-50 % loss are the long tier (GCS_SWARM_LONG=1, as the 43-UAV flights):
# since the readiness board and the field checks joined the start-up they take 130-260 s each
# on CI's 2 cores, more than CI's 15 minutes allow beside the rest. Every other flight here runs
# in every CI.
_LONG = pytest.mark.skipif(not os.environ.get("GCS_SWARM_LONG"),
                           reason="$GCS_SWARM_LONG is not set: the flights at 30-50 % loss are the long tier")
SPEEDUP = 5.0
QUAD = {"name": "quad", "altitude_m": 12,
        "fleet": {"groups": 3, "followers_per_group": 0, "spacing_m": 6, "safety_radius_m": 2},
        "route": {"speed_mps": 2}, "control": {"deadline_tolerance_frac": 0.5},
        "stages": [{"name": "form", "kind": "form", "t_start_s": 0, "duration_s": 15}]}


TEN = QUAD | {"name": "ten", "fleet": {"groups": 3, "followers_per_group": 2, "spacing_m": 6, "safety_radius_m": 2}}


def _fly(tmp_path: Path, fault, *extra: str, spec: dict = QUAD, when: str = "mission_end",
         start=None) -> tuple[subprocess.CompletedProcess, list, dict, list[str]]:
    """Fly ``spec`` with `gcs-swarm fly`; ``start(sim)`` before it starts, ``fault(sim)`` at the
    first stderr line with ``when``. Returns the finished process (stdout lines in ``.stdout``),
    the sim's vehicles, its truth, the stderr lines."""
    path = tmp_path / f"{spec['name']}.yaml"
    path.write_text(json.dumps(spec))
    mission = load_mission(path)
    n = mission.layout.size
    speedup = affordable_speedup(SPEEDUP)
    with SimFleetThread(count=n, homes=launch_homes(mission), speedup=speedup, ekf_delay_s=2.0, seed=5) as sim:
        if start is not None:
            start(sim)
        connect = ",".join(f"udp://{e.host}:{e.port}" for e in sim.endpoints)
        proc = subprocess.Popen(
            [sys.executable, "-m", "gcs_swarm.cli", "fly", str(path), "--connect", connect, "--log",
             str(tmp_path / "log"), "--no-plots", "--stale", str(0.3 * speedup),
             # the GCS-loss timeout as 5 s of wall time: a busy host must not land the fleet
             "--gcs-loss-timeout", f"{5 * speedup:g}", *extra],
            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        err: list[str] = []
        ended = threading.Event()

        def read() -> None:
            assert proc.stderr is not None
            for line in proc.stderr:
                err.append(line.rstrip())
                if when in line and not ended.is_set():
                    fault(sim)
                    ended.set()

        reader = threading.Thread(target=read, daemon=True)
        reader.start()
        proc.wait(timeout=300)  # (not communicate(): it would read stderr too)
        assert proc.stdout is not None
        out = proc.stdout.read()
        reader.join(timeout=10)
        assert ended.is_set(), " | ".join(err[-20:])
        # the sim's own word: give a vehicle landing by its own failsafe the time to finish
        deadline = time.monotonic() + 60.0
        while any(sim.vehicle(i).armed for i in range(n)) and time.monotonic() < deadline:
            time.sleep(0.2)
        status = [sim.vehicle(i) for i in range(n)]
        truth = sim.truth()
    return subprocess.CompletedProcess(proc.args, proc.returncode, out.splitlines(), ""), status, truth, err


@_LONG
def test_half_the_datagrams_lost_during_landing_every_vehicle_confirms_and_exit_is_0(tmp_path):
    # (--fence off: the fence's restore after landing, at this loss, is a story of its own)
    res, status, truth, err = _fly(tmp_path, lambda sim: sim.set_loss(0.5), "--fence", "off")
    assert res.returncode == 0, (res.stdout[-5:], err[-10:])
    assert res.stdout[-1].startswith("verdict: PASS"), res.stdout[-3:]
    assert not any(s.armed for s in status) and np.all(-truth["pos_ned_m"][:, 2] < 0.2)
    landing = json.loads((tmp_path / "log" / "summary.json").read_text())["live"]["landing"]
    assert landing["action"] == "land" and landing["confirmed"] == 4 and landing["not_confirmed"] == {}
    assert all(t >= 1 for t in landing["tries"].values())


def test_a_vehicle_that_never_confirms_is_named_on_the_last_line_and_exit_is_4(tmp_path):
    # vehicle 2 hears and says nothing from the end of the mission on: the ground station cannot
    # confirm it (its own GCS-loss failsafe lands it, which the ground station cannot know)
    res, status, _, err = _fly(tmp_path, lambda sim: sim.silence(2), "--land-timeout", "40")
    assert res.returncode == EXIT_NOT_CONFIRMED, (res.stdout[-5:], err[-10:])
    last = res.stdout[-1]
    assert last.startswith("land: 1/4 vehicle(s) NOT confirmed landed and disarmed: "), last
    sysid = status[2].sysid
    assert f"/{sysid} (armed in GUIDED after " in last and "command(s)" in last, last
    assert sum(f"/{s.sysid} (" in last for s in status) == 1  # only that one is named
    landing = json.loads((tmp_path / "log" / "summary.json").read_text())["live"]["landing"]
    assert landing["confirmed"] == 3 and len(landing["not_confirmed"]) == 1
    name, why = next(iter(landing["not_confirmed"].items()))
    assert landing["tries"][name] >= 1 and "MAV_CMD_NAV_LAND -> TIMEOUT" in why  # each try: 5 sends
    assert not any(s.armed for s in status)  # the silent one landed by itself (GCS-loss failsafe)


@_LONG
def test_thirty_percent_loss_during_the_start_up_is_survived(tmp_path):
    # discovery, stream requests, the failsafe parameters, modes, arming, take-off and form-up
    # of ten vehicles, each datagram lost with p = 0.3 both ways (a round trip: one in two)
    # (--fence off: the geofence's upload at this loss is a story of its own, and too slow for
    # this one's time: tests/test_mission_transfer.py; issue 22's note)
    res, status, truth, err = _fly(tmp_path, lambda sim: sim.set_loss(0.0), "--fence", "off", spec=TEN,
                                   when="formed_up", start=lambda sim: sim.set_loss(0.3))
    assert res.returncode == 0, (res.stdout[-5:], err[-15:])
    assert any("GCS-loss failsafe set on 10 vehicle(s)" in ln for ln in err)
    assert not any(s.armed for s in status) and np.all(-truth["pos_ned_m"][:, 2] < 0.2)
