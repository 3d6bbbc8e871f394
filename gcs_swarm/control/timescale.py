"""Prescribed-time convergence for a double integrator (the paper's Eq. 30-36, done for Eq. 1).

The paper's time-varying scaling function (Eq. 30)::

    a(t) = a0 t / (1 - t/T),   a'(t) = a0 / (1 - t/T)^2   (Eq. 31),
    a''(t) = 2 a0 / (T (1 - t/T)^3),   a''/a' = 2 / (T - t)

maps the stage time ``t in [0, T)`` onto the virtual time ``tau = a(t) in [0, inf)`` (Eq. 32-34).

Derivation for the double integrator
------------------------------------
Let ``e(t)`` be a UAV's formation error (its offset from its slot relative to its parent, see
:mod:`gcs_swarm.control.laws`) and let the *nominal* law be the paper's potential-field law
(Eq. 7 / Eq. 21), which in the error coordinates is the linear system

    E_tautau = -k M E - b M E_tau                                  (nominal, virtual time)

with ``M`` positive definite (own term plus the vector-offset consensus of Eq. 48), so ``E -> 0``
as ``tau -> inf``. We want the real error to follow the virtual one, ``e(t) = E(a(t))``. Then

    e'  = a' E_tau
    e'' = a'' E_tau + a'^2 E_tautau = (a''/a') e' + a'^2 (-k M e - b M e'/a')

so the real-time law is

    u_rel = -(a'^2) k M e - (a') b M e' + (a''/a') e'              (*)

the position term takes ``a'^2``, the velocity term ``a'`` and the velocity correction ``a''/a'``.
Because ``tau -> inf`` as ``t -> T``, ``e(T) = E(inf) = 0``. Scaling the nominal command by ``a'``
alone (the first-order reading of Eq. 36) gives a system that is *not* the nominal one in any
time variable and misses the deadline (see ``tests/test_control_timescale.py``).

Discrete loop and the cap
-------------------------
``a'`` grows without bound as ``t -> T`` but the loop runs at a fixed rate and the airframe lags
its command (``accel_lag_s``), so the effective natural frequency ``omega0 a'(t)`` is capped at
``omega_max``. The cap is applied to the *clock*, not to the gains alone: from the time ``t_cap``
where ``omega0 a'(t_cap) = omega_max`` on, the clock runs linearly, ``a'_c = omega_max / omega0``
and ``a''_c = 0``. ``a_c`` is still a valid (C1, monotone) time change, so (*) with ``a'_c, a''_c``
is *exactly* the nominal system in ``tau = a_c(t)`` and stays stable; the error at ``T`` is then
no longer exactly zero but ``E(a_c(T))``, which the mission loader checks against the tolerance
(``gcs_swarm.mission.feasibility``). ``omega_max`` defaults to ``0.5 / (accel_lag_s + dt)``: the
third-order loop ``lag s^3 + s^2 + 2 zeta w s + w^2`` is Hurwitz for ``w < 2 zeta / lag``;
the default keeps a factor of about 4 to that bound once the sample delay is counted.

The clock restarts at each stage (``t`` is the time since the stage started) and after the
deadline the gains return to the nominal ``(1, 1, 0)``.

Choice of ``a0`` (the paper leaves it free): :func:`choose_a0` picks, per stage, the ``a0`` that
minimises the peak acceleration of the unit-error response subject to the residual at the
deadline being below a tolerance (a slow start and a fast finish would saturate at the end;
a fast start saturates at the beginning).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "LINK_ROUND_TRIP_ALLOWED_S",
    "LOOP_LATENCY_S",
    "ROUND_TRIP_WEIGHT",
    "PrescribedTimeScaling",
    "UnitResponse",
    "choose_a0",
    "default_omega_max",
    "loop_latency_for",
    "unit_response",
]

FloatArray = NDArray[np.float64]


#: The loop delay [s] the default cap allows for beyond the airframe's lag and the control
#: period: telemetry that is up to ~50 ms old when it is used (a real link, a loaded host) and
#: the autopilot's own answer to a changed setpoint; a link measured slower than that is re-planned
#: for (:func:`loop_latency_for`). Measured on the earlier ArduCopter model (lag 0.05 s): with
#: 0.1 s of latency, seven_real missed its deadlines by 2.4-3.9 m with the cap at 0.5 / (lag + dt)
#: = 2.5 rad/s and by 0.01 m at 1.5 rad/s (benchmarks/README.md). On today's model (SITL's frame
#: drag and a 0.18 s attitude lag, docs/autopilot_models.md) seven_real flies within 0.012 m
#: with 0.05 s of telemetry latency at this cap (1.43 rad/s); 0.1 s, a 0.2 s round trip, is what
#: the live ground station re-plans for (0.35 s: 0.03 m), and unplanned it misses by 2-3.5 m.
LOOP_LATENCY_S = 0.15


#: The link round trip [s, vehicle time] that :data:`LOOP_LATENCY_S` already holds: telemetry
#: up to ~25 ms old and a setpoint ~25 ms on its way.
LINK_ROUND_TRIP_ALLOWED_S = 0.05

#: Each second of round trip beyond :data:`LINK_ROUND_TRIP_ALLOWED_S` costs this many seconds
#: of loop delay in the cap. Measured on real ArduCopter SITL (seven_real, 7 instances at
#: speed-up 2 behind a relay delaying every datagram 50 ms of vehicle time each way, a 0.116 s
#: round trip): re-planned by the earlier rule (0.1 s held, two for one: 0.18 s, 1.31 rad/s)
#: every deadline was missed by 1.2-4.2 m, saturated; vehicle-sim's ArduCopter, fitted with
#: SITL's drag (docs/autopilot_models.md), predicts the same failure (0.8-2.8 m), where the
#: earlier model flew it. On that model, quick_demo and seven_real with the same delay both ways
#: fly within 0.03 m at the default cap for 25 ms each way, need 0.25 s for 50 ms (0.03-0.05 m)
#: and 0.5 s for 100 ms (seven_real 0.19 m; quick_demo is refused there, and flown at 0.45 s it
#: missed by 7.4 m). So 2.5 for one beyond 0.05 s: a 0.2 s round trip plans for 0.525 s.
ROUND_TRIP_WEIGHT = 2.5


def loop_latency_for(autopilot_latency_s: float, round_trip_s: float) -> float:
    """The loop delay [s] to plan the cap for: the autopilot's allowance
    (each autopilot's own, ``gcs_swarm.autopilots.AutopilotProfile.loop_latency_s``) plus :data:`ROUND_TRIP_WEIGHT` times the part of the
    measured link round trip ``round_trip_s`` [s, vehicle time; NaN: not measured] beyond
    :data:`LINK_ROUND_TRIP_ALLOWED_S`, which the allowance holds already."""
    extra = round_trip_s - LINK_ROUND_TRIP_ALLOWED_S if math.isfinite(round_trip_s) else 0.0
    return float(autopilot_latency_s) + ROUND_TRIP_WEIGHT * max(0.0, extra)


def default_omega_max(accel_lag_s: float, dt_s: float, latency_s: float = LOOP_LATENCY_S) -> float:
    """Largest safe closed-loop natural frequency [rad/s] for a loop at ``dt_s`` with an airframe
    lag ``accel_lag_s`` and a further loop delay ``latency_s`` (telemetry age and the autopilot's
    response): ``0.5 / (accel_lag_s + dt_s + latency_s)``, half a radian of phase at the cap."""
    return 0.5 / (accel_lag_s + dt_s + latency_s)


@dataclass(frozen=True, slots=True)
class PrescribedTimeScaling:
    """The capped scaling function of one stage.

    Attributes
    ----------
    duration_s : float
        The prescribed time ``T`` [s] (the stage's duration).
    a0 : float
        The paper's ``a0`` (Eq. 30), > 0 (dimensionless: virtual seconds per second at ``t = 0``).
    omega0_rad_s : float
        The nominal law's natural frequency [rad/s].
    omega_max_rad_s : float
        The cap on ``omega0 * a'(t)`` [rad/s].
    """

    duration_s: float
    a0: float
    omega0_rad_s: float
    omega_max_rad_s: float

    def __post_init__(self) -> None:
        for name in ("duration_s", "a0", "omega0_rad_s", "omega_max_rad_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"PrescribedTimeScaling.{name} must be a positive number, got {v!r}")

    @property
    def rate_cap(self) -> float:
        """The largest ``a'`` allowed: ``omega_max / omega0``."""
        return self.omega_max_rad_s / self.omega0_rad_s

    @property
    def t_cap_s(self) -> float:
        """Stage time [s] from which the clock runs linearly (``a'`` reached the cap)."""
        ratio = self.a0 / self.rate_cap
        if ratio >= 1.0:
            return 0.0
        return self.duration_s * (1.0 - math.sqrt(ratio))

    # --- the uncapped function of the paper (Eq. 30-31), vectorised ------------------------
    def a(self, t_s: ArrayLike) -> FloatArray:
        """Eq. 30: ``a(t) = a0 t / (1 - t/T)`` for ``0 <= t < T``."""
        t = np.asarray(t_s, dtype=np.float64)
        return self.a0 * t / (1.0 - t / self.duration_s)

    def da(self, t_s: ArrayLike) -> FloatArray:
        """Eq. 31: ``a'(t) = a0 / (1 - t/T)^2``."""
        t = np.asarray(t_s, dtype=np.float64)
        return self.a0 / (1.0 - t / self.duration_s) ** 2

    def dda(self, t_s: ArrayLike) -> FloatArray:
        """``a''(t) = 2 a0 / (T (1 - t/T)^3)``."""
        t = np.asarray(t_s, dtype=np.float64)
        return 2.0 * self.a0 / (self.duration_s * (1.0 - t / self.duration_s) ** 3)

    # --- the capped clock actually flown ----------------------------------------------------
    def virtual_time(self, t_s: float) -> float:
        """The capped virtual time ``tau = a_c(t)`` [virtual s] at stage time ``t_s``."""
        t = max(0.0, t_s)
        tc = self.t_cap_s
        if t < tc:
            return float(self.a(t))
        base = float(self.a(tc)) if tc > 0 else 0.0
        return base + self.rate_cap * (t - tc)

    def gains(self, t_s: float) -> tuple[float, float, float]:
        """``(a'^2, a', a''/a')`` of the capped clock at stage time ``t_s``.

        Before the stage (``t_s < 0``) and from the deadline on (``t_s >= T``) the nominal
        ``(1, 1, 0)``. Pure Python floats: called once per controller step.
        """
        T = self.duration_s
        if t_s < 0.0 or t_s >= T:
            return 1.0, 1.0, 0.0
        if t_s >= self.t_cap_s:
            r = self.rate_cap
            return r * r, r, 0.0
        g = 1.0 - t_s / T
        da = self.a0 / (g * g)
        return da * da, da, 2.0 / (T - t_s)


@dataclass(frozen=True, slots=True)
class UnitResponse:
    """The closed-loop response of one error mode to a unit initial error (at rest).

    Arrays are per candidate ``a0``. ``residual`` is ``|e(T)|``, ``peak_accel`` the largest
    commanded relative acceleration [1/s^2 per metre of initial error], ``peak_speed`` the largest
    relative speed [1/s per metre].
    """

    a0: FloatArray
    residual: FloatArray
    peak_accel: FloatArray
    peak_speed: FloatArray


def unit_response(
    duration_s: float,
    a0: ArrayLike,
    *,
    omega0_rad_s: float,
    omega_max_rad_s: float,
    zeta: float,
    dt_s: float,
    accel_lag_s: float,
    time_scaling: bool = True,
) -> UnitResponse:
    """Fly the scalar law (*) from ``e = 1, e' = 0`` through one stage, as the loop does.

    Zero-order hold at ``dt_s``, first-order lag ``accel_lag_s``, exact integration: the same
    discretisation as :class:`vehicle_sim.dynamics.PointMassModel`. Vectorised over ``a0``.
    """
    a0s = np.atleast_1d(np.asarray(a0, dtype=np.float64))
    k = omega0_rad_s**2
    b = 2.0 * zeta * omega0_rad_s
    for x in a0s:  # validates each candidate
        PrescribedTimeScaling(duration_s, float(x), omega0_rad_s, omega_max_rad_s)
    cap = omega_max_rad_s / omega0_rad_s
    e = np.ones_like(a0s)
    v = np.zeros_like(a0s)
    acc = np.zeros_like(a0s)
    peak_u = np.zeros_like(a0s)
    peak_v = np.zeros_like(a0s)
    alpha = 1.0 - math.exp(-dt_s / accel_lag_s) if accel_lag_s > 0 else 1.0
    steps = round(duration_s / dt_s)
    gains = np.empty((3, a0s.size))
    for n in range(steps):
        t = n * dt_s
        if time_scaling:
            # the same capped clock as PrescribedTimeScaling.gains, vectorised over a0
            g = 1.0 - t / duration_s
            da = a0s / (g * g)
            capped = da >= cap
            da = np.where(capped, cap, da)
            gains[0] = da * da
            gains[1] = da
            gains[2] = np.where(capped, 0.0, 2.0 / (duration_s - t))
        else:
            gains[:] = np.array([[1.0], [1.0], [0.0]])
        u = -gains[0] * k * e - (gains[1] * b - gains[2]) * v
        np.maximum(peak_u, np.abs(u), out=peak_u)
        acc += (u - acc) * alpha
        e += v * dt_s + 0.5 * acc * dt_s * dt_s
        v += acc * dt_s
        np.maximum(peak_v, np.abs(v), out=peak_v)
    return UnitResponse(a0=a0s, residual=np.abs(e), peak_accel=peak_u, peak_speed=peak_v)


def choose_a0(
    duration_s: float,
    *,
    omega0_rad_s: float,
    omega_max_rad_s: float,
    zeta: float,
    dt_s: float,
    accel_lag_s: float,
    residual_max: float,
) -> tuple[float, UnitResponse]:
    """The ``a0`` with the lowest peak acceleration whose unit residual is ``<= residual_max``.

    Searches a log-spaced grid (virtual time at mid-stage from 0.3 to 30 nominal time
    constants). If no candidate meets the residual, returns the one with the smallest residual
    (the caller then refuses the stage with the numbers).
    """
    # a(T/2) = a0 T: a0 * omega0 * T is the number of nominal time constants by mid-stage.
    scale = 1.0 / (omega0_rad_s * duration_s)
    grid = scale * np.geomspace(0.3, 30.0, 25)
    resp = unit_response(
        duration_s, grid, omega0_rad_s=omega0_rad_s, omega_max_rad_s=omega_max_rad_s,
        zeta=zeta, dt_s=dt_s, accel_lag_s=accel_lag_s,
    )
    ok = resp.residual <= residual_max
    if np.any(ok):
        idx = int(np.argmin(np.where(ok, resp.peak_accel, np.inf)))
    else:
        idx = int(np.argmin(resp.residual))
    return float(grid[idx]), resp
