"""Closed-loop flights of the shipped missions on the project's one dynamics model.

The loop is the product's (``gcs_swarm.offline`` does the same): each tick
``out = ctrl.step(t, pos, vel)`` then ``model.step(out.accel_ned_mps2, dt)`` at the mission's
control rate, with the airframe's lag and limits (``vehicle_sim.dynamics.PointMassModel``).

Deadline tolerance: ``mission.deadline_tolerance_m`` = 5 % of the spacing (0.4 m for the paper
missions' 8 m, 0.3 m for the demo's 6 m): small against the gap between neighbours minus the
safety radius (>= 4 m), and above a real multirotor's hover precision with GNSS-RTK (~0.1 m).
"""

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from gcs_swarm.control import SwarmController
from gcs_swarm.errors import ControllerError
from gcs_swarm.mission import load_mission
from vehicle_sim.dynamics import PointMassModel

MISSIONS = Path(__file__).resolve().parents[1] / "missions"


@dataclass
class Flight:
    mission: object
    ctrl: SwarmController
    deadline_err: dict = field(default_factory=dict)
    min_pair_m: float = np.inf
    min_clear_m: float = np.inf
    max_accel: float = 0.0
    dead_cmd_max: float = 0.0
    min_to_dead_m: float = np.inf


def fly(name, *, time_scaling=True, lose=None):
    """Fly a mission; ``lose=(uav, t_s)`` loses a uav at t (it stops where it is)."""
    m = load_mission(MISSIONS / name)
    ctrl = SwarmController(m, time_scaling=time_scaling)
    pos, vel = ctrl.initial_state()
    model = PointMassModel.at_rest(pos, m.limits)
    model.vel_ned_mps[:] = vel
    dt = 1.0 / m.control_rate_hz
    deadlines = {round(s.t_deadline_s / dt): s for s in m.stages}
    f = Flight(m, ctrl)
    alive = None
    for n in range(round(m.duration_s / dt) + 1):
        t = n * dt
        if lose is not None and t >= lose[1]:
            alive = np.ones(m.layout.size, bool)
            alive[lose[0]] = False
            model.vel_ned_mps[lose[0]] = 0.0  # a lost vehicle brakes to a hover (GUID_TIMEOUT)
            model.accel_ned_mps2[lose[0]] = 0.0
        if n in deadlines:
            s = deadlines[n]
            # error against the stage's own slots at its deadline (relative to the leader)
            target = model.pos_ned_m[0] + m.stage_slots_ned_m(s.index, ctrl._perm)
            e = np.linalg.norm(model.pos_ned_m - target, axis=1)
            f.deadline_err[s.name] = float(e[1:].max() if alive is None else e[alive][1:].max())
        out = ctrl.step(t, model.pos_ned_m, model.vel_ned_mps, alive)
        d, _ = cKDTree(model.pos_ned_m).query(model.pos_ned_m, k=2)
        f.min_pair_m = min(f.min_pair_m, float(d[:, 1].min()))
        if m.obstacles.count:
            f.min_clear_m = min(f.min_clear_m, float(m.obstacles.clearance_m(model.pos_ned_m).min()))
        f.max_accel = max(f.max_accel, float(np.linalg.norm(out.accel_ned_mps2, axis=1).max()))
        if alive is not None:
            f.dead_cmd_max = max(f.dead_cmd_max, float(np.abs(out.accel_ned_mps2[~alive]).max()))
            f.min_to_dead_m = min(f.min_to_dead_m, float(np.linalg.norm(
                model.pos_ned_m[alive] - model.pos_ned_m[lose[0]], axis=1).min()))
        model.step(out.accel_ned_mps2, dt)
    return f


@pytest.fixture(scope="module", params=["paper_obstacle.yaml", "paper_turn.yaml", "quick_demo.yaml"])
def flown(request):
    return fly(request.param)


@pytest.mark.slow
def test_every_uav_reaches_its_slot_by_every_deadline(flown):
    tol = flown.mission.deadline_tolerance_m
    assert set(flown.deadline_err) == {s.name for s in flown.mission.stages}
    assert max(flown.deadline_err.values()) <= tol, flown.deadline_err


def test_no_collision_no_obstacle_contact_and_limits_held(flown):
    m = flown.mission
    assert flown.min_pair_m > m.safety_radius_m
    if m.obstacles.count:
        assert flown.min_clear_m > m.obstacles.safety_distance_m
    assert flown.max_accel <= m.limits.max_accel_mps2 * (1 + 1e-9)


@pytest.mark.parametrize("name", ["paper_obstacle.yaml", "paper_turn.yaml"])
@pytest.mark.slow
def test_without_time_scaling_the_same_stages_miss_their_deadlines(name):
    f = fly(name, time_scaling=False)
    tol = f.mission.deadline_tolerance_m
    missed = [k for k, e in f.deadline_err.items() if e > tol]
    assert missed == list(f.deadline_err), f.deadline_err  # every stage misses
    assert min(f.deadline_err.values()) > 5 * tol


def test_a_lost_coleader_gets_no_command_and_the_rest_avoid_it():
    f = fly("quick_demo.yaml", lose=(4, 25.0))
    m = f.mission
    assert f.dead_cmd_max == 0.0
    assert f.min_to_dead_m > m.safety_radius_m
    assert f.min_pair_m > m.safety_radius_m
    # its followers keep flying the formation relative to where it should be
    assert f.deadline_err["turn"] < 2.0


def test_step_checks_its_input():
    m = load_mission(MISSIONS / "quick_demo.yaml")
    ctrl = SwarmController(m)
    pos, vel = ctrl.initial_state()
    with pytest.raises(ControllerError, match=r"shape \(10, 3\)"):
        ctrl.step(0.0, pos[:5], vel[:5])
    bad = pos.copy()
    bad[3] = np.nan
    with pytest.raises(ControllerError, match=r"uav \[3\]"):
        ctrl.step(0.0, bad, vel)
    alive = np.ones(10, bool)
    alive[3] = False
    out = ctrl.step(0.0, bad, vel, alive)  # a lost uav's row may be NaN
    assert np.isfinite(out.accel_ned_mps2).all() and not out.accel_ned_mps2[3].any()
    assert out.stage == 0 and ctrl.stage_name(out.stage) == "form" and ctrl.stage_name(-1) == ""


def test_plan_lists_every_stage_with_targets_relative_to_the_leader():
    m = load_mission(MISSIONS / "paper_obstacle.yaml")
    plan = SwarmController(m).plan()
    assert plan["mission"] == "paper_obstacle" and plan["max_accel_mps2"] == 4.0
    assert plan["layout"]["role"][:2] == ["leader", "coleader"] and len(plan["layout"]["group"]) == 43
    assert [s["t_deadline"] for s in plan["stages"]] == [105, 220, 350, 430]
    for s in plan["stages"]:
        tg = np.array(s["targets"])
        assert tg.shape == (43, 3) and not tg[0].any()
    assert {o["type"] for o in plan["obstacles"]} == {"cylinder"}
