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


def test_a_wind_carries_an_undriven_airframe_at_its_own_speed_through_the_drag():
    """The wind acts through the air drag: an airframe asked for nothing drifts downwind until it
    moves with the air (a north wind, SITL's SIM_WIND_DIR 0, carries it south); without drag it
    does not feel the wind."""
    from gcs_swarm.dynamics import Disturbance

    lim = VehicleLimits(max_accel_mps2=6.0, max_speed_mps=20.0, accel_lag_s=0.1, drag_per_s=0.22,
                        quadratic_drag_per_m=0.0335)
    m = PointMassModel.at_rest(np.zeros((1, 3)), lim, disturbance=Disturbance(wind_speed_mps=5.0, wind_from_deg=0.0))
    for _ in range(3000):
        m.step(np.zeros((1, 3)), 0.01)
    assert m.vel_ned_mps[0] == pytest.approx([-5.0, 0.0, 0.0], abs=0.05)
    calm = PointMassModel.at_rest(np.zeros((1, 3)), VehicleLimits(drag_per_s=0.0),
                                  disturbance=Disturbance(wind_speed_mps=5.0))
    for _ in range(100):
        calm.step(np.zeros((1, 3)), 0.01)
    assert np.all(calm.vel_ned_mps == 0.0)


def test_turbulence_is_seeded_as_strong_as_sitls_and_adds_drag_not_a_random_walk():
    """SIM_WIND_TURB's turbulence: a speed of ~its value in standard deviation, low-passed at
    0.04 s, in a direction SITL draws anew at every 1.2 kHz step. Over a step its linear drag
    averages out, its quadratic drag does not: in a steady wind the airframe is pushed harder
    (the mean over directions), and the same seed gives the same flight."""
    from gcs_swarm.dynamics import Disturbance

    lim = VehicleLimits(max_accel_mps2=6.0, max_speed_mps=20.0, accel_lag_s=0.1, drag_per_s=0.22,
                        quadratic_drag_per_m=0.0335)

    def drift(seed: int, turb: float) -> np.ndarray:
        m = PointMassModel.at_rest(np.zeros((50, 3)), lim,
                                   disturbance=Disturbance(wind_speed_mps=5.0, turbulence_mps=turb, seed=seed))
        m.vel_ned_mps[:] = [-5.0, 0.0, 0.0]  # moving with the air
        m.step(np.zeros((50, 3)), 0.01)
        return m.vel_ned_mps.copy()

    assert np.array_equal(drift(7, 2.0), drift(7, 2.0))
    m = PointMassModel.at_rest(np.zeros((400, 3)), lim, disturbance=Disturbance(turbulence_mps=2.0, seed=3))
    for _ in range(50):
        m.step(np.zeros((400, 3)), 0.01)
    assert np.sqrt(np.mean(m._turb[:, 0] ** 2)) == pytest.approx(2.0, rel=0.15)
    # moving with the air, calm air pushes nothing; turbulence pushes back on it on average
    assert np.abs(drift(1, 0.0)[:, :2] + [5.0, 0.0]).max() < 1e-9
    assert np.abs(drift(1, 2.0)[:, 0] + 5.0).mean() < 0.01


@pytest.mark.parametrize("limits", [VehicleLimits(), VehicleLimits(accel_lag_s=0.0, max_speed_mps=4.0),
                                    VehicleLimits(drag_per_s=0.3, quadratic_drag_per_m=0.02, accel_lag_s=0.2)])
def test_the_compiled_calm_air_step_is_the_numpy_step(limits):
    """In calm air step() is one compiled loop; step_vectorised() its numpy twin: the same
    states through saturated, lagged, dragged, non-finite and ground-hitting commands."""
    rng = np.random.default_rng(8)
    start = rng.uniform(-20, 20, (15, 3))
    start[:, 2] = -rng.uniform(0.2, 1.0, 15)  # near the ground (down 0)
    fast = PointMassModel.at_rest(start, limits, ground_down_m=0.0)
    twin = PointMassModel.at_rest(start.copy(), limits, ground_down_m=0.0)
    landed = 0
    for k in range(400):
        cmd = rng.normal(0, 4, (15, 3))
        cmd[:, 2] += 4.0 if k % 50 < 25 else -4.0  # now and then down into the ground
        if k % 17 == 0:
            cmd[3, 1] = np.nan
            cmd[4, 0] = np.inf
        fast.step(cmd, 0.05)
        twin.step_vectorised(cmd, 0.05)
        for name in ("pos_ned_m", "vel_ned_mps", "accel_ned_mps2"):
            np.testing.assert_allclose(getattr(fast, name), getattr(twin, name), rtol=1e-12, atol=1e-12, err_msg=name)
        landed += int(fast.on_ground.sum())
    assert landed > 0  # the ground was reached
