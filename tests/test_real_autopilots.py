"""The real-autopilot tier: missions flown on real ArduCopter SITL and PX4 SIH instances.

Opt-in: a fresh machine has no autopilot binary (``docs/real_autopilots.md`` says how to build
them here). Set ``GCS_SWARM_ARDUCOPTER=/path/to/arducopter`` and/or
``GCS_SWARM_PX4=/path/to/build/px4_sitl_default/bin/px4``; without them every test here is
skipped, saying why. Each flight starts K instances on this machine (traffic on 127.0.0.1 only),
flies the mission with the ground station over one shared UDP port, lands and stops them.

What a real fleet must do, as the product promises: every stage's worst formation error at
its deadline within 5 % of the spacing, and no two vehicles closer than the safety radius.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from gcs_swarm.flightlog import summarize
from gcs_swarm.live import FlyOptions
from gcs_swarm.live.demo import fly_sitl
from gcs_swarm.mission import load_mission

ROOT = Path(__file__).resolve().parents[1]
SEVEN = ROOT / "missions" / "seven_real.yaml"
DEMO = ROOT / "missions" / "quick_demo.yaml"
SPEEDUP = {"arducopter": 4.0, "px4": 1.0}  # PX4 SIH: ~0.13 core per instance at 1x, ~0.5 at 5x; its
# offboard-loss timeout (1 s) shrinks by the speed factor, and a busy host then trips it


def _binary(kind: str) -> str:
    var = {"arducopter": "GCS_SWARM_ARDUCOPTER", "px4": "GCS_SWARM_PX4"}[kind]
    path = os.environ.get(var)
    if not path:
        pytest.skip(f"${var} is not set: the real-autopilot tier needs the {kind} SITL binary "
                    "(docs/real_autopilots.md)")
    if not (Path(path).is_file() and os.access(path, os.X_OK)):
        pytest.fail(f"${var}={path} is not an executable file")
    return path


def _options(log: Path) -> FlyOptions:
    return FlyOptions(log_dir=log, plots=False, status=False, formup_timeout_s=240.0,
                      arm_timeout_s=300.0, ready_timeout_s=300.0, discover_timeout_s=90.0)


def _assert_flown_within_tolerance(log: Path, mission_path: Path) -> dict:
    m = load_mission(mission_path)
    s = summarize(log)
    tol = 0.05 * m.spacing_m
    errs = {st["name"]: round(st["max_formation_err_m"], 3) for st in s["stages"]}
    assert all(e <= tol for e in errs.values()), (errs, tol)
    mp = s["min_pairwise_distance"]
    assert mp["distance_m"] >= m.safety_radius_m, mp
    assert s["flight"]["lost_uavs"] == []
    return s


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["arducopter", "px4"])
async def test_seven_real_vehicles_from_a_line_15_m_apart(kind, tmp_path):
    """The issue's start: 7 instances in a line 15 m apart; the ground station assigns them to
    the launch grid, forms up there inside the collision guard, flies the four stages, lands."""
    binary = _binary(kind)
    runner = await fly_sitl(SEVEN, _options(tmp_path / "log"), kind=kind, binary=binary,
                            speedup=SPEEDUP[kind], start="line:15")
    assert runner.phase == "done"
    _assert_flown_within_tolerance(tmp_path / "log", SEVEN)


@pytest.mark.slow
@pytest.mark.parametrize("start", ["grid", "line:15"])
@pytest.mark.parametrize("kind", ["arducopter", "px4"])
async def test_ten_real_vehicles_fly_the_quick_demo(kind, start, tmp_path):
    binary = _binary(kind)
    # ten PX4 SIH instances do not fit two cores at speed 1 (they stream at ~5 Hz): half speed
    speedup = min(SPEEDUP[kind], 0.5) if kind == "px4" and (os.cpu_count() or 1) <= 4 else SPEEDUP[kind]
    runner = await fly_sitl(DEMO, _options(tmp_path / "log"), kind=kind, binary=binary,
                            speedup=speedup, start=start)
    assert runner.phase == "done"
    _assert_flown_within_tolerance(tmp_path / "log", DEMO)
