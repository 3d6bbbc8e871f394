"""Issue 20: the swarm gets past what is in the way by itself.

Where the stages' paths would pass through an obstacle, the planner opens the formation around it
for the passage (the paper's bijection, timed to the obstacle: gcs_swarm.control.detour,
gcs_swarm.mission.detours): the mission is admitted, the check says what moved, and the flight on
ArduCopter's model keeps every distance and meets every deadline. What cannot be flown is still
refused, naming the obstacle and what to change.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import yaml

from gcs_swarm.control import SwarmController
from gcs_swarm.control.detour import Detour, DetourSet, ramp
from gcs_swarm.control.obstacles import ObstacleSet
from gcs_swarm.errors import FlightError, InfeasibleStageError
from gcs_swarm.flight.predict import predict_flight
from gcs_swarm.mission import build_mission
from gcs_swarm.mission.judgement import clearance_words
from gcs_swarm.offline import simulate
from gcs_swarm.verdict import flight_verdict

MISSIONS = Path(__file__).resolve().parents[1] / "missions"


def _demo(*items: dict) -> dict:
    data = yaml.safe_load((MISSIONS / "quick_demo.yaml").read_text())
    data["obstacles"]["items"] = list(items)
    return data


MAST_ON_ROUTE = {"type": "cylinder", "center_ne_m": [60, 0], "radius_m": 3, "height_m": 40}


# -- the user's story -----------------------------------------------------------------------------


@pytest.mark.slow
def test_a_mast_on_the_route_is_passed_by_a_detour_the_check_reports(tmp_path):
    m = build_mission(_demo(MAST_ON_ROUTE), path="mast.yaml")
    assert len(m.detours) == 1 and m.detours.detours[0].obstacles == (0,)
    assert any(n.startswith("detour around obstacle 0: opens") for n in m.feasibility.notes)
    flown, result = predict_flight(m, "arducopter")
    assert result.ok, [r.message for r in result.refusals]
    sd = m.obstacles.safety_distance_m
    assert min(min(p.clearance_m) for p in result.stages) >= sd
    summary = simulate(flown, tmp_path / "flown", plant="arducopter")
    v = flight_verdict(summary)
    assert v.ok, v.line
    assert summary["min_obstacle_clearance"]["clearance_m"] >= sd


@pytest.mark.slow
def test_without_the_detour_the_same_flight_is_held_off_its_slots_by_the_mast(tmp_path):
    """What the detour is for: the same mission flown on the laws' own paths pushes into the
    mast's repulsion, and either misses or is stopped by its governor (the detour can fail: this
    is the flight it prevents)."""
    m = build_mission(_demo(MAST_ON_ROUTE), path="mast.yaml")
    bare = dataclasses.replace(m, detours=DetourSet())
    try:
        v = flight_verdict(simulate(bare, tmp_path / "bare", plant="arducopter"))
    except FlightError as exc:  # the flight's governor stopped it before it flew into the mast
        assert "stopped by its governor" in str(exc)
    else:
        assert not v.ok, v.line


@pytest.mark.slow
def test_two_masts_either_side_are_passed_through_the_gate_or_around_it(tmp_path):
    gate = [{"type": "cylinder", "center_ne_m": [80, -14], "radius_m": 3, "height_m": 40},
            {"type": "cylinder", "center_ne_m": [80, 14], "radius_m": 3, "height_m": 40}]
    m = build_mission(_demo(*gate), path="gate.yaml")
    (d,) = m.detours.detours
    assert d.obstacles == (0, 1) and len(d.scale) == 3  # three pieces: left, the gate, right
    assert np.all(d.scale >= 0.5)
    summary = simulate(m, tmp_path, plant="arducopter")
    v = flight_verdict(summary)
    assert v.ok, v.line
    assert summary["min_pairwise_distance"]["distance_m"] >= m.safety_radius_m


@pytest.mark.slow
def test_a_mast_reached_too_soon_opens_the_detour_before_the_mission(tmp_path):
    """A mast 20 m up the route: no time to open the formation in flight. The detour is open from
    the start instead: the fleet forms up on the launch grid's image (Mission.start_ned_m), so the
    stages pay nothing for it, and the flight passes."""
    m = build_mission(_demo({"type": "cylinder", "center_ne_m": [20, 12], "radius_m": 4, "height_m": 40}),
                      path="near.yaml")
    (d,) = m.detours.detours
    assert d.t_start_s == d.t_open_s == 0.0
    assert not np.allclose(m.start_ned_m, m.launch_ned_m)  # the fleet starts where the map puts it
    v = flight_verdict(simulate(m, tmp_path, plant="arducopter"))
    assert v.ok, v.line


def test_what_cannot_be_flown_is_refused_naming_the_obstacle_and_the_fix():
    """Two masts reached too soon, and the launch grid moved aside for the first would stand next
    to the second: refused, naming it and what to change."""
    data = _demo({"type": "cylinder", "center_ne_m": [22, 0], "radius_m": 2, "height_m": 40},
                 {"type": "cylinder", "center_ne_m": [0, -24], "radius_m": 2, "height_m": 40})
    with pytest.raises(InfeasibleStageError) as info:
        build_mission(data, path="near.yaml")
    msg = str(info.value)
    assert info.value.field == "obstacles.items[1]"
    assert "reaches obstacle 0 too soon after the start" in msg and "obstacle 1 (cylinder at [0, -24]" in msg
    assert "move the obstacles or the route's start farther apart" in msg


def test_a_clearance_refusal_tells_the_body_from_the_margin():
    m = build_mission(_demo(MAST_ON_ROUTE), path="mast.yaml")
    assert clearance_words(-0.5, m, 0).startswith("0.50 m inside obstacle 0 (cylinder at [60, 0], radius 3) itself")
    inside_margin = clearance_words(1.2, m, 0)
    assert "1.20 m from the surface of obstacle 0" in inside_margin
    assert "1.80 m inside its safety margin (safety_distance_m 3)" in inside_margin


# -- the map ------------------------------------------------------------------------------------


def _detour() -> Detour:
    return Detour(t_start_s=10.0, t_open_s=14.0, t_close_s=20.0, t_end_s=25.0,
                  origin_ne_m=np.array([50.0, 5.0]), normal_ne=np.array([0.6, 0.8]),
                  splits=np.array([0.0]), scale=np.array([1.0, 0.7]), center_m=np.array([0.0, 8.0]),
                  shift_m=np.array([-6.0, 4.0]), piece_of_slot=np.array([0, 1, 1, 0]))


def test_the_ramp_is_a_smootherstep_continuous_to_its_second_derivative():
    assert ramp(0.0) == (0.0, 0.0, 0.0) and ramp(1.0) == (1.0, 0.0, 0.0)
    for u in (0.1, 0.5, 0.9):
        h = 1e-6
        _, s1, s2 = ramp(u)
        assert s1 == pytest.approx((ramp(u + h)[0] - ramp(u - h)[0]) / (2 * h), rel=1e-5, abs=1e-6)
        assert s2 == pytest.approx((ramp(u + h)[1] - ramp(u - h)[1]) / (2 * h), rel=1e-5, abs=1e-6)
    d = _detour()
    assert d.beta(10.0) == (0.0, 0.0, 0.0) and d.beta(17.0) == (1.0, 0.0, 0.0) and d.beta(25.0)[0] == 0.0


def test_the_map_is_invertible_and_its_motion_is_the_chain_rule():
    """A virtual trajectory carried to the real space: positions round-trip, and the real
    acceleration of accel_to_real is the second derivative of the mapped position."""
    ds = DetourSet((_detour(),))
    slots = np.array([0, 1, 2, 3])
    rng = np.random.default_rng(3)
    p0 = rng.uniform(-20, 20, (4, 3)) + np.array([50.0, 5.0, -20.0])
    v0 = rng.uniform(-2, 2, (4, 3))
    a0 = rng.uniform(-1, 1, (4, 3))

    def virtual(t: float) -> tuple[np.ndarray, np.ndarray]:
        return p0 + v0 * t + 0.5 * a0 * t * t, v0 + a0 * t

    for t in (11.0, 13.3, 16.0, 22.5):
        pv, vv = virtual(t)
        pr, vr = ds.to_real(t, slots, pv, vv)
        back_p, back_v = ds.to_virtual(t, slots, pr, vr)
        assert np.allclose(back_p, pv) and np.allclose(back_v, vv)
        h = 1e-4
        num_v = (ds.to_real(t + h, slots, virtual(t + h)[0])[0] - ds.to_real(t - h, slots, virtual(t - h)[0])[0]) / (2 * h)
        assert np.allclose(vr, num_v, atol=1e-5)
        num_a = (ds.to_real(t + h, slots, virtual(t + h)[0])[0] - 2 * pr
                 + ds.to_real(t - h, slots, virtual(t - h)[0])[0]) / (h * h)
        assert np.allclose(ds.accel_to_real(t, slots, pv, vv, np.tile(a0, 1)), num_a, atol=1e-3)


def test_the_controller_flies_the_virtual_laws_carried_into_the_real_space():
    """With a detour open, the command is the virtual swarm's carried to the real space: the
    controller without the detour (nor the obstacle, whose repulsion the virtual positions would
    feel: the real ones are clear of it) fed the virtual state."""
    m = build_mission(_demo(MAST_ON_ROUTE), path="mast.yaml")
    (d,) = m.detours.detours
    t = 0.5 * (d.t_open_s + d.t_close_s)
    ctrl = SwarmController(m)
    bare = SwarmController(dataclasses.replace(m, detours=DetourSet(), obstacles=ObstacleSet()))
    lead = np.array(m.route.state(t)[0])
    stage = max(k for k, st in enumerate(m.stages) if st.t_start_s <= t)
    slots = m.stages[stage].slots_virtual_ned_m[ctrl.control_plan.perm]
    rng = np.random.default_rng(1)
    pv = lead + slots + rng.normal(0, 0.05, slots.shape)  # near the slots: no term saturates
    vv = np.array(m.route.state(t)[1]) + rng.normal(0, 0.05, slots.shape)
    pr, vr = m.detours.to_real(t, ctrl.control_plan.perm, pv, vv)
    got = ctrl.step(t, pr, vr)
    want_v = bare.step(t, pv, vv)
    want = m.detours.accel_to_real(t, ctrl.control_plan.perm, pv, vv, want_v.accel_ned_mps2)
    assert np.allclose(got.accel_ned_mps2, want, atol=1e-9)
    # its targets are the virtual ones' images, and the errors are measured against them
    real_targets, _ = m.detours.to_real(t, ctrl.control_plan.perm, want_v.target_ned_m)
    assert np.allclose(got.target_ned_m, real_targets)
