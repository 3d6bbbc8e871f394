"""Fly to fixed points with acceleration setpoints (pure, vectorised on (N, 3) arrays).

Used outside the mission clock: holding on the ground while PX4 wants a setpoint stream before
OFFBOARD, the PX4 climb, the form-up to the mission's initial formation at altitude, and
holding position while paused. A cascade: the position error gives a speed-limited velocity
demand, its error an acceleration-limited command. The same saturation as the controller
(:func:`gcs_swarm.dynamics.saturate_norm`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import linear_sum_assignment

from ..dynamics import saturate_norm

__all__ = ["goto_accel", "launch_assignment", "settled"]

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


def launch_assignment(ground_ne_m: ArrayLike, launch_ne_m: ArrayLike, *,
                      keep_order: bool = False) -> tuple[NDArray[np.intp], FloatArray]:
    """Which vehicle takes which uav's place on the launch grid, and where the grid lies.

    The mission's launch grid (uav ``i`` at ``launch_ne_m[i]``, relative to the leader's start
    point) is laid where the fleet is: translated so that its centroid is the fleet's. Then,
    unless ``keep_order`` (an explicit ``--sysids`` mapping), each vehicle is given the uav whose
    launch point is nearest in the minimum-sum-of-squares sense (``linear_sum_assignment``):
    straight synchronous paths of such an assignment do not cross (Turpin et al., CAPT), and
    every vehicle is the same airframe, so any may take any role.

    Parameters
    ----------
    ground_ne_m : array_like, shape (N, 2)
        Where the vehicles are [m; north, east of a common frame].
    launch_ne_m : array_like, shape (N, 2)
        The launch grid [m; north, east relative to the leader's start point].

    Returns
    -------
    order : ndarray of int, shape (N,)
        uav ``i`` is the vehicle ``order[i]`` (the identity with ``keep_order``).
    origin_ne_m : ndarray, shape (2,)
        The leader's start point in the common frame: launch point ``i`` lies at
        ``origin_ne_m + launch_ne_m[i]``.
    """
    g = np.asarray(ground_ne_m, dtype=np.float64).reshape(-1, 2)
    grid = np.asarray(launch_ne_m, dtype=np.float64).reshape(-1, 2)
    if g.shape != grid.shape:
        raise ValueError(f"launch_assignment: {len(g)} vehicles for a launch grid of {len(grid)}")
    origin = g.mean(axis=0) - grid.mean(axis=0)
    if keep_order:
        return np.arange(len(g)), origin
    cost = (((origin + grid)[:, None, :] - g[None, :, :]) ** 2).sum(axis=2)
    rows, cols = linear_sum_assignment(cost)
    order = np.empty(len(g), dtype=np.intp)
    order[rows] = cols
    return order, origin
