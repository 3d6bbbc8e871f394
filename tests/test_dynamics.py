"""The shared dynamics model: the paper's double integrator with limits and a lag."""

import numpy as np
import pytest

from vehicle_sim.dynamics import PointMassModel, VehicleLimits, saturate_norm


def test_constant_acceleration_changes_velocity_by_a_t_after_the_lag():
    model = PointMassModel.at_rest(np.zeros((2, 3)), VehicleLimits(accel_lag_s=0.1))
    for _ in range(300):  # 3 s at 100 Hz
        model.step(np.array([[1.0, 0, 0], [0, -0.5, 0]]), 0.01)
    # the lag costs about tau * a of velocity
    np.testing.assert_allclose(model.vel_ned_mps[0], [3.0 - 0.1, 0, 0], atol=0.01)
    np.testing.assert_allclose(model.vel_ned_mps[1], [0, -(3.0 - 0.1) * 0.5, 0], atol=0.01)


def test_acceleration_and_speed_limits_hold():
    model = PointMassModel.at_rest(np.zeros((1, 3)), VehicleLimits(max_accel_mps2=2.0, max_speed_mps=5.0, accel_lag_s=0))
    model.step(np.array([[30.0, 40.0, 0]]), 0.1)
    assert np.linalg.norm(model.accel_ned_mps2[0]) == pytest.approx(2.0)
    for _ in range(100):
        model.step(np.array([[30.0, 40.0, 0]]), 0.1)
    assert np.linalg.norm(model.vel_ned_mps[0]) == pytest.approx(5.0)


def test_ground_stops_descent():
    model = PointMassModel.at_rest([[0, 0, -1.0]], ground_down_m=0.0)
    for _ in range(200):
        model.step([[0, 0, 3.0]], 0.01)
    assert model.pos_ned_m[0, 2] == 0.0
    assert model.vel_ned_mps[0, 2] == 0.0
    assert model.on_ground[0]


def test_is_on_ground_agrees_with_the_array():
    model = PointMassModel.at_rest([[0, 0, 0.0], [0, 0, -5.0], [0, 0, -0.005]], ground_down_m=[0.0, 0.0, 0.0])
    assert [model.is_on_ground(i) for i in range(3)] == model.on_ground.tolist() == [True, False, True]


def test_saturate_norm_keeps_direction():
    v = np.array([[3.0, 4.0, 0.0], [0.1, 0, 0]])
    out = saturate_norm(v, 1.0)
    np.testing.assert_allclose(out[0], [0.6, 0.8, 0])
    np.testing.assert_allclose(out[1], v[1])


def test_bad_shapes_are_named():
    model = PointMassModel.at_rest(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="accel_cmd_ned_mps2 must have shape"):
        model.step(np.zeros((2, 3)), 0.01)
    with pytest.raises(ValueError, match="dt_s must be > 0"):
        model.step(np.zeros((3, 3)), 0.0)
