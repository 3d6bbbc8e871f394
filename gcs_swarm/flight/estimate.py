"""The velocity the controller uses: the reported one, made consistent with the position (pure).

An autopilot's LOCAL_POSITION_NED carries a position and a velocity from its estimator, and they
need not agree: PX4 SIH's position departs from the integral of its own velocity by ~0.2 m in a
second and ~1 m in five (a slowly wandering velocity bias of ~0.2 m/s; ArduCopter SITL's agree).
The formation law regulates *positions* with a damping term on the *velocity*, so a biased
velocity turns into a steady position error: ``b_s * bias / k_s``, ~0.3 m at the capped gains.

:class:`ConsistentVelocity` estimates each vehicle's bias as the slow part of the disagreement
between the position's derivative (between two samples, from the vehicle's own time stamps) and
the reported velocity (their trapezoidal mean), low-passed with time constant ``tau_s`` (:data:`TAU_S`), and
returns ``reported + bias``: the velocity of the position the controller regulates. A gap
longer than ``max_gap_s`` (a lost vehicle) restarts a vehicle's estimate at zero.

The autopilot flies its own (biased) velocity, so the velocity the ground station sends it is
the reference minus :attr:`ConsistentVelocity.bias_mps`
(:meth:`gcs_swarm.flight.kernel.FlightKernel.step`): the position then moves at the reference.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["TAU_S", "ConsistentVelocity"]

FloatArray = NDArray[np.float64]

#: The bias filter's time constant [s], chosen on a real PX4 SIH flight (7 vehicles, seven_real,
#: 16,770 samples at 20 Hz; horizontal, against the derivative of the position over +-0.5 s):
#: the reported velocity is off by 0.21 m/s rms; corrected with tau 2 / 1 / 0.5 / 0.3 / 0.2 s it
#: is off by 0.112 / 0.076 / 0.048 / 0.033 / 0.024 m/s, while the correction's own sample noise
#: grows 0.004 / 0.008 / 0.013 / 0.018 / 0.022 m/s. PX4's positions are smooth (an estimator's
#: output), so 0.3 s: both under 0.035 m/s. (The formation law turns a velocity error ``dv`` into
#: ``2 dv / omega`` of position error: 0.15 m at 1 rad/s with tau 1 s, 0.07 m with 0.3 s.)
TAU_S = 0.3


class ConsistentVelocity:
    """Per-vehicle velocity-bias estimates for ``n`` vehicles [m/s; NED]."""

    def __init__(self, n: int, *, tau_s: float = TAU_S, max_gap_s: float = 1.0) -> None:
        if not (tau_s > 0 and max_gap_s > 0):
            raise ValueError(f"ConsistentVelocity: tau_s and max_gap_s must be > 0, got {tau_s!r}, {max_gap_s!r}")
        self.tau_s = float(tau_s)
        self.max_gap_s = float(max_gap_s)
        self.bias_mps = np.zeros((n, 3))
        self._t = np.full(n, np.nan)
        self._pos = np.zeros((n, 3))
        self._vel = np.zeros((n, 3))

    def update(self, t_s: ArrayLike, pos_ned_m: ArrayLike, vel_ned_mps: ArrayLike,
               new: ArrayLike) -> FloatArray:
        """Take the new samples (``new`` (N,) bool; their time stamps ``t_s`` (N,) [s], any
        per-vehicle offset) and return every vehicle's corrected velocity (N, 3)."""
        t = np.asarray(t_s, dtype=np.float64)
        pos = np.asarray(pos_ned_m, dtype=np.float64)
        vel = np.asarray(vel_ned_mps, dtype=np.float64)
        fresh = np.asarray(new, dtype=bool) & np.isfinite(t) & np.isfinite(pos).all(axis=1) & np.isfinite(vel).all(axis=1)
        if fresh.any():
            i = np.flatnonzero(fresh)
            dt = t[i] - self._t[i]
            ok = (dt > 1e-3) & (dt <= self.max_gap_s)
            j, d = i[ok], dt[ok][:, None]
            if j.size:
                seen = (pos[j] - self._pos[j]) / d - 0.5 * (vel[j] + self._vel[j])
                a = d / (self.tau_s + d)
                self.bias_mps[j] += (seen - self.bias_mps[j]) * a
            self.bias_mps[i[~ok]] = 0.0
            self._t[i], self._pos[i], self._vel[i] = t[i], pos[i], vel[i]
        return vel + self.bias_mps
