"""Prescribed-time scaling (Eq. 30-36) for the double integrator: derivatives, cap, deadlines."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs_swarm.control import PrescribedTimeScaling, choose_a0, unit_response


@settings(max_examples=60, deadline=None)
@given(T=st.floats(5.0, 200.0), a0=st.floats(0.05, 5.0), frac=st.floats(0.02, 0.9))
def test_a_and_its_derivatives_match_finite_differences(T, a0, frac):
    s = PrescribedTimeScaling(T, a0, 0.05, 2.5)
    t = frac * T
    h = 1e-5 * T
    assert math.isclose(float(s.da(t)), (float(s.a(t + h)) - float(s.a(t - h))) / (2 * h), rel_tol=1e-5)
    assert math.isclose(float(s.dda(t)), (float(s.da(t + h)) - float(s.da(t - h))) / (2 * h), rel_tol=1e-5)
    # Eq. 31 and the a''/a' correction in closed form
    assert math.isclose(float(s.da(t)), a0 / (1 - t / T) ** 2, rel_tol=1e-12)
    assert math.isclose(float(s.dda(t) / s.da(t)), 2.0 / (T - t), rel_tol=1e-9)


@settings(max_examples=40, deadline=None)
@given(T=st.floats(5.0, 200.0), a0=st.floats(0.05, 5.0))
def test_capped_clock_is_a_valid_time_change(T, a0):
    s = PrescribedTimeScaling(T, a0, 0.05, 2.5)
    ts = np.linspace(0, T * 0.999, 400)
    tau = np.array([s.virtual_time(t) for t in ts])
    assert np.all(np.diff(tau) > 0)  # monotone
    # its derivative is the a' of gains(), continuous through the cap
    for t in ts[1:-1:37]:
        h = 1e-6 * T
        fd = (s.virtual_time(t + h) - s.virtual_time(t - h)) / (2 * h)
        assert math.isclose(fd, s.gains(t)[1], rel_tol=1e-3)
        assert s.gains(t)[1] <= s.rate_cap * (1 + 1e-12)
    assert s.gains(-1.0) == (1.0, 1.0, 0.0) and s.gains(T) == (1.0, 1.0, 0.0)  # nominal outside the stage


def _scalar_flight(T, gains_of_t, omega0=0.05, dt=0.05, lag=0.15):
    """Unit error at rest, flown with u = -s1 k e - (s2 b - c) v through the lagged plant."""
    k, b = omega0**2, 2 * omega0
    e, v, acc = 1.0, 0.0, 0.0
    alpha = 1 - math.exp(-dt / lag)
    for n in range(round(T / dt)):
        s1, s2, c = gains_of_t(n * dt)
        u = -s1 * k * e - (s2 * b - c) * v
        acc += (u - acc) * alpha
        e += v * dt + 0.5 * acc * dt * dt
        v += acc * dt
    return abs(e)


def test_double_integrator_scaling_meets_the_deadline_and_first_order_reading_does_not():
    T = 30.0
    a0, _ = choose_a0(T, omega0_rad_s=0.05, omega_max_rad_s=2.5, zeta=1.0, dt_s=0.05, accel_lag_s=0.15,
                      residual_max=1e-3)
    s = PrescribedTimeScaling(T, a0, 0.05, 2.5)
    proper = _scalar_flight(T, s.gains)

    def first_order(t):  # scale the whole nominal command by a'(t) (capped the same way)
        da = s.gains(t)[1]
        return da, da, 0.0

    naive = _scalar_flight(T, first_order)
    nominal = _scalar_flight(T, lambda t: (1.0, 1.0, 0.0))
    assert proper < 1e-3
    assert naive > 20 * proper
    assert nominal > 0.5  # the nominal law alone is nowhere near by the deadline


def test_unit_response_agrees_with_the_scalar_flight():
    T = 20.0
    r = unit_response(T, [0.5, 2.0], omega0_rad_s=0.05, omega_max_rad_s=2.5, zeta=1.0, dt_s=0.05,
                      accel_lag_s=0.15)
    for a0, res in zip(r.a0, r.residual, strict=True):
        s = PrescribedTimeScaling(T, float(a0), 0.05, 2.5)
        assert math.isclose(res, _scalar_flight(T, s.gains), rel_tol=1e-6, abs_tol=1e-12)
