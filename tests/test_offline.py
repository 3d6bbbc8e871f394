"""The offline closed-loop flight: the controller flying vehicle_sim's PointMassModel."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gcs_swarm.control import SwarmController
from gcs_swarm.errors import MissionError
from gcs_swarm.flightlog import read_flight, summarize
from gcs_swarm.mission import load_mission
from gcs_swarm.offline import simulate
from vehicle_sim.dynamics import PointMassModel

# A small mission of our own (7 uavs, 25 s) so these tests do not depend on the shipped files.
TINY = """\
name: tiny
altitude_m: 10
fleet:
  groups: 2
  followers_per_group: 2
  spacing_m: 6
  safety_radius_m: 2
  limits: {max_accel_mps2: 4, max_speed_mps: 8, accel_lag_s: 0.15}
route: {heading_deg: 0, speed_mps: 2, accel_mps2: 0.5}
obstacles:
  safety_distance_m: 2
  items:
    - {type: sphere, center_ned_m: [40, 60, -10], radius_m: 3}
stages:
  - {name: form, kind: form, t_start_s: 0, duration_s: 15}
  - {name: hold, kind: restore, t_start_s: 15, duration_s: 10}
control: {rate_hz: 20}
"""


@pytest.fixture
def tiny_path(tmp_path):
    path = tmp_path / "tiny.yaml"
    path.write_text(TINY)
    return path


def test_simulate_writes_a_log_whose_summary_is_what_it_returns(tiny_path, tmp_path):
    log = tmp_path / "log"
    stats: dict = {}
    summary = simulate(tiny_path, log, stats=stats)
    assert summary == summarize(log) == json.loads((log / "summary.json").read_text())
    rows = read_flight(log)
    mission = load_mission(tiny_path)
    n = mission.layout.size
    assert rows.size == 501 * n  # t = 0, 0.05, ..., 25.0
    np.testing.assert_allclose(np.unique(rows["t"]), np.arange(501) / 20.0, atol=5e-4)
    assert set(rows["stage"]) == {"form", "hold"}
    plan = json.loads((log / "plan.json").read_text())
    assert plan == json.loads(json.dumps(SwarmController(mission).plan()))
    # The prescribed-time controller meets its deadlines on this easy mission.
    assert [s["name"] for s in summary["stages"]] == ["form", "hold"]
    assert all(s["max_err_m"] < 0.05 * mission.spacing_m for s in summary["stages"])
    assert summary["min_pairwise_distance"]["below_safety_radius"] is False
    assert summary["limits"]["accel_limit_exceeded"] is False
    assert stats["ticks"] == 501 and stats["uavs"] == n and stats["speedup"] > 0
    assert stats["controller_s"] + stats["dynamics_s"] + stats["record_s"] <= stats["wall_s"]


def test_the_log_is_the_fixed_step_loop_on_the_shared_dynamics_model(tiny_path, tmp_path):
    """Re-fly the documented loop by hand: the log must hold exactly its states."""
    simulate(tiny_path, tmp_path, rate_hz=10.0)
    rows = read_flight(tmp_path)
    mission = load_mission(tiny_path)
    n = mission.layout.size
    ctrl = SwarmController(mission)
    pos0, vel0 = ctrl.initial_state()
    model = PointMassModel.at_rest(pos0, mission.limits)
    model.vel_ned_mps[:] = vel0
    ticks = rows.size // n
    assert ticks == 251
    for k in range(ticks):
        t = k / 10.0
        out = ctrl.step(t, model.pos_ned_m, model.vel_ned_mps)
        r = rows[k * n:(k + 1) * n]
        logged = np.stack([r["x"], r["y"], r["z"]], axis=1)
        np.testing.assert_allclose(logged, model.pos_ned_m, atol=5e-4 + 1e-9)
        np.testing.assert_allclose(np.stack([r["ax_cmd"], r["ay_cmd"], r["az_cmd"]], axis=1),
                                   out.accel_ned_mps2, atol=5e-5 + 1e-9)
        np.testing.assert_allclose(r["err"], out.err_m, atol=5e-5 + 1e-9)
        model.step(out.accel_ned_mps2, 0.1)


def test_without_time_scaling_the_deadlines_are_missed(tiny_path, tmp_path):
    scaled = simulate(tiny_path, tmp_path / "a")
    nominal = simulate(tiny_path, tmp_path / "b", time_scaling=False)
    assert scaled["stages"][0]["max_err_m"] < 0.1
    assert nominal["stages"][0]["max_err_m"] > 10 * max(scaled["stages"][0]["max_err_m"], 0.1)


def test_simulate_refuses_bad_arguments(tiny_path, tmp_path):
    with pytest.raises(ValueError, match="rate_hz must be a positive number, got -5"):
        simulate(tiny_path, tmp_path, rate_hz=-5)
    bad = tmp_path / "bad.yaml"
    bad.write_text(TINY.replace("spacing_m: 6", "spacing_m: -6"))
    with pytest.raises(MissionError, match=r"bad\.yaml"):
        simulate(bad, tmp_path / "log")
    assert not (tmp_path / "log").exists()  # nothing flies from a file that does not load
