"""A stale or late sample widens the separation margin (the guard accounts for telemetry age)."""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest

from gcs_swarm.control import SwarmController
from gcs_swarm.control.repulsion import pair_repulsion, position_uncertainty_m
from gcs_swarm.dynamics import PointMassModel
from gcs_swarm.errors import ControllerError
from gcs_swarm.flight import goto_accel
from gcs_swarm.mission import load_mission

MISSIONS = Path(__file__).resolve().parents[1] / "missions"


@functools.cache
def _quick_demo():
    return load_mission(MISSIONS / "quick_demo.yaml")


def test_the_uncertainty_of_an_extrapolated_position():
    u = position_uncertainty_m([0.0, 0.2, np.nan], [3.0, 3.0, 3.0], max_accel_mps2=3.0, jitter_s=0.05)
    np.testing.assert_allclose(u, [0.15, 0.5 * 3.0 * 0.04 + 0.15, 0.15])


def test_a_pair_is_pushed_as_if_closer_by_both_uncertainties():
    pos = np.array([[0.0, 0.0, 0.0], [3.2, 0.0, 0.0]])  # just outside a 3 m sensing radius
    vel = np.zeros((2, 3))
    kw = {"safety_radius_m": 2.0, "sensing_radius_m": 3.0, "scale_mps2": 3.0}
    none, d0 = pair_repulsion(pos, vel, **kw)
    assert not none.any() and d0 == np.inf
    zero, _ = pair_repulsion(pos, vel, **kw, uncertainty_m=np.zeros(2))
    assert not zero.any()
    pushed, d = pair_repulsion(pos, vel, **kw, uncertainty_m=np.array([0.3, 0.3]))
    assert d == pytest.approx(2.6)
    same_as, _ = pair_repulsion(np.array([[0.0, 0.0, 0.0], [2.6, 0.0, 0.0]]), vel, **kw)
    np.testing.assert_allclose(pushed, same_as)  # exactly as a pair 2.6 m apart
    assert pushed[0, 0] < 0 < pushed[1, 0]


def test_the_controller_names_a_bad_uncertainty():
    ctrl = SwarmController(_quick_demo().control_plan())
    pos, vel = ctrl.initial_state()
    with pytest.raises(ControllerError, match="pos_uncertainty_m"):
        ctrl.step(0.0, pos, vel, pos_uncertainty_m=np.zeros(3))
    with pytest.raises(ControllerError, match=">= 0"):
        ctrl.guard(pos, vel, np.zeros_like(pos), pos_uncertainty_m=np.full(len(pos), -1.0))
    np.testing.assert_array_equal(ctrl.step(0.0, pos, vel, pos_uncertainty_m=np.zeros(len(pos))).accel_ned_mps2,
                                  SwarmController(_quick_demo().control_plan()).step(0.0, pos, vel).accel_ned_mps2)


def _head_on(age_ticks: int, widen: bool) -> float:
    """Two vehicles sent at each other's start points 40 m apart at 3 m/s, inside the guard,
    on telemetry ``age_ticks`` control periods old (extrapolated by its velocity, as the live
    loop does). Returns their true closest approach [m]."""
    m = _quick_demo()
    ctrl = SwarmController(m.control_plan())
    n = m.layout.size
    pos = np.array([[100.0 * k, 300.0, -15.0] for k in range(n)])  # the others far away
    pos[0], pos[1] = [0.0, 0.0, -15.0], [40.0, 0.3, -15.0]
    target = pos.copy()
    target[0], target[1] = pos[1], pos[0]
    model = PointMassModel.at_rest(pos, m.limits)
    dt = 1.0 / m.control_rate_hz
    seen: list[tuple[np.ndarray, np.ndarray]] = []
    closest = np.inf
    for _ in range(int(25.0 / dt)):
        seen.append((model.pos_ned_m.copy(), model.vel_ned_mps.copy()))
        p, v = seen[max(0, len(seen) - 1 - age_ticks)]
        age = min(age_ticks, len(seen) - 1) * dt
        p = p + v * age
        a = goto_accel(p, v, target, max_speed_mps=3.0, max_accel_mps2=0.5 * m.limits.max_accel_mps2)
        unc = (position_uncertainty_m(np.full(n, age), np.linalg.norm(v, axis=1),
                                      max_accel_mps2=m.limits.max_accel_mps2, jitter_s=0.05) if widen else None)
        model.step(ctrl.guard(p, v, a, closing_speed_mps=6.0, pos_uncertainty_m=unc), dt)
        closest = min(closest, float(np.linalg.norm(model.pos_ned_m[0] - model.pos_ned_m[1])))
    return closest


def test_old_telemetry_widens_the_margin_of_a_closing_pair():
    radius = _quick_demo().safety_radius_m
    plain, widened = _head_on(6, False), _head_on(6, True)  # telemetry 0.3 s old
    assert plain >= radius and widened >= radius
    assert widened - plain > 0.2  # the two uncertainties (0.15 + 0.13 m each) kept them apart
    assert _head_on(0, True) == pytest.approx(_head_on(0, False), abs=0.2)  # fresh: ~no change
