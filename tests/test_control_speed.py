"""The controller holds ``max_speed_mps``: a vehicle recovering from a large error never exceeds it."""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import numpy as np
import pytest

from gcs_swarm.control import SwarmController
from gcs_swarm.control.speed import govern_speed, speed_band_mps
from gcs_swarm.dynamics import PointMassModel, VehicleLimits
from gcs_swarm.mission import load_mission

MISSIONS = Path(__file__).resolve().parents[1] / "missions"


@functools.cache
def _quick_demo():
    return load_mission(MISSIONS / "quick_demo.yaml")


# ---------------------------------------------------------------- the governor, on arrays
def test_below_the_band_a_command_is_untouched():
    vel = np.array([[3.0, 0.0, 0.0], [0.0, -4.0, 0.0]])
    acc = np.array([[2.0, 1.0, 0.0], [0.5, -3.0, 0.2]])
    np.testing.assert_array_equal(govern_speed(vel, acc, 8.0, band_mps=1.0), acc)


def test_in_the_band_the_speed_up_fades_and_turning_is_kept():
    vel = np.array([[7.5, 0.0, 0.0]])  # half-way into a 1 m/s band below 8 m/s
    out = govern_speed(vel, np.array([[2.0, 1.5, 0.0]]), 8.0, band_mps=1.0)
    np.testing.assert_allclose(out, [[1.0, 1.5, 0.0]])
    braking = govern_speed(vel, np.array([[-2.0, 0.0, 0.0]]), 8.0, band_mps=1.0)
    np.testing.assert_allclose(braking, [[-2.0, 0.0, 0.0]])  # slowing down is never cut


def test_above_the_limit_it_brakes_back():
    out = govern_speed(np.array([[0.0, 9.0, 0.0]]), np.array([[0.0, 3.0, 0.0]]), 8.0, band_mps=1.0, tau_s=0.5)
    np.testing.assert_allclose(out, [[0.0, -2.0, 0.0]])


def test_rows_without_a_state_are_left_alone():
    vel = np.array([[np.nan, 0.0, 0.0], [9.0, 0.0, 0.0]])
    acc = np.array([[1.0, 0.0, 0.0], [np.nan, 0.0, 0.0]])
    out = govern_speed(vel, acc, 8.0, band_mps=1.0)
    assert out[0, 0] == 1.0 and np.isnan(out[1, 0])


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="max_speed_mps"):
        govern_speed(np.zeros((1, 3)), np.zeros((1, 3)), 0.0, band_mps=1.0)
    with pytest.raises(ValueError, match="shape"):
        govern_speed(np.zeros((2, 3)), np.zeros((1, 3)), 8.0, band_mps=1.0)


# ---------------------------------------------------------------- the story
def _recover(max_speed_mps: float, *, offset_m: float = 200.0, latency_ticks: int = 3) -> tuple[float, float]:
    """quick_demo's first stage with uav 3 starting ``offset_m`` north of its launch point, on
    an airframe that does not limit speed itself (an autopilot flying acceleration-only setpoints
    does not), with telemetry ``latency_ticks`` control periods old. Returns (peak speed of uav 3
    [m/s], its error at the end [m])."""
    plan = _quick_demo().control_plan()
    plan = dataclasses.replace(plan, limits=dataclasses.replace(plan.limits, max_speed_mps=max_speed_mps))
    ctrl = SwarmController(plan)
    pos0, _ = ctrl.initial_state()
    pos0[3, 0] += offset_m
    lim = plan.limits
    model = PointMassModel.at_rest(pos0, VehicleLimits(lim.max_accel_mps2, 1000.0, lim.accel_lag_s))
    dt = 1.0 / plan.control_rate_hz
    seen: list[tuple[np.ndarray, np.ndarray]] = []
    peak = 0.0
    t_end = plan.stages[0].t_deadline_s
    out = None
    for k in range(int(t_end / dt) + 1):
        seen.append((model.pos_ned_m.copy(), model.vel_ned_mps.copy()))
        p, v = seen[max(0, len(seen) - 1 - latency_ticks)]
        out = ctrl.step(k * dt, p, v)
        model.step(out.accel_ned_mps2, dt)
        peak = max(peak, float(np.linalg.norm(model.vel_ned_mps[3])))
    assert out is not None
    return peak, float(out.err_m[3])


def test_a_vehicle_far_from_its_slot_never_exceeds_the_speed_limit():
    limit = _quick_demo().limits.max_speed_mps
    unlimited_peak, _ = _recover(1000.0)
    assert unlimited_peak > 1.5 * limit  # the law alone would race there (the test can fail)
    peak, err = _recover(limit)
    assert peak <= limit * 1.02, f"peak {peak:.2f} m/s above the {limit} m/s limit"
    assert err < 0.1 * 200.0  # and it got there nearly as well (200 m at <= 8 m/s takes most of the stage)


def test_the_band_is_what_the_loop_can_add_before_it_acts():
    assert speed_band_mps(3.0, 0.15, 0.05, 0.15) == pytest.approx(2.1)
