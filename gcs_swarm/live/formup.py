"""Fly to fixed points with acceleration setpoints (pure, vectorised on (N, 3) arrays).

Used outside the mission clock: holding on the ground while PX4 wants a setpoint stream before
OFFBOARD, the PX4 climb, the form-up to the mission's initial formation at altitude, and
holding position while paused. A cascade: the position error gives a speed-limited velocity
demand, its error an acceleration-limited command. The same saturation as the controller
(:func:`vehicle_sim.dynamics.saturate_norm`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vehicle_sim.dynamics import saturate_norm

__all__ = ["goto_accel", "settled"]

FloatArray = NDArray[np.float64]


def goto_accel(pos_ned_m: ArrayLike, vel_ned_mps: ArrayLike, target_ned_m: ArrayLike, *,
               max_speed_mps: float, max_accel_mps2: float, pos_gain_per_s: float = 0.6,
               vel_gain_per_s: float = 2.0) -> FloatArray:
    """Acceleration commands [m/s^2; NED] (N, 3) that bring each vehicle to its target and stop.

    Parameters
    ----------
    pos_ned_m, vel_ned_mps, target_ned_m : array_like, shape (N, 3)
        State and targets [m, m/s; one common NED frame].
    max_speed_mps, max_accel_mps2 : float
        Limits of the velocity demand and of the command.
    pos_gain_per_s, vel_gain_per_s : float
        Cascade gains; 0.6 and 2.0 [1/s] settle without overshoot with a 0.15 s acceleration lag.
    """
    pos = np.asarray(pos_ned_m, dtype=np.float64)
    vel = np.asarray(vel_ned_mps, dtype=np.float64)
    target = np.asarray(target_ned_m, dtype=np.float64)
    v_des = saturate_norm(pos_gain_per_s * (target - pos), max_speed_mps)
    return saturate_norm(vel_gain_per_s * (v_des - vel), max_accel_mps2)


def settled(pos_ned_m: ArrayLike, vel_ned_mps: ArrayLike, target_ned_m: ArrayLike, *,
            tol_m: float, speed_tol_mps: float) -> NDArray[np.bool_]:
    """True per vehicle when it is within ``tol_m`` of its target and slower than ``speed_tol_mps``."""
    d = np.linalg.norm(np.asarray(pos_ned_m, dtype=np.float64) - np.asarray(target_ned_m), axis=1)
    s = np.linalg.norm(np.asarray(vel_ned_mps, dtype=np.float64), axis=1)
    return (d <= tol_m) & (s <= speed_tol_mps)
