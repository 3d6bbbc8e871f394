"""Detours: the formation plane split and opened around an obstacle for a while (pure numpy).

The paper passes obstacles by changing the formation with a bijection between a virtual and the
real space (Fig. 1b, Eq. 43-47): the controller regulates the *virtual* swarm, whose laws know
nothing of the obstacle, and the map carries it into the real space, where the obstacle is not
in the image. A user-written reshape stage is one such map, fixed for a stage; a detour is the
same idea made automatic and timed to the obstacle (the planner is
:mod:`gcs_swarm.mission.detours`):

* the plane is cut by lines parallel to the route through the obstacles' axes (``splits``, the
  lateral coordinate ``eta`` across the route measured from ``origin_ne_m`` along
  ``normal_ne``) into *pieces*, and each UAV keeps the piece of its virtual slot for the whole
  detour (``piece_of_slot``: sticky, so no UAV is ever carried across an obstacle);
* each piece ``p`` is mapped laterally by the affine map ``eta_r = a (eta - m_p) + m_p + b``
  with ``a = 1 + (scale_p - 1) beta(t)`` and ``b = shift_p beta(t)`` (the along-track and
  vertical coordinates are unchanged): a shift and, where a piece must squeeze between two
  obstacles, a compression about its centre ``m_p``; between the pieces the map opens a gap
  wider than every obstacle's keep-out disc;
* ``beta(t)`` ramps from 0 to 1 before the swarm reaches the obstacle, holds while any UAV
  passes it, and ramps back to 0 (smootherstep, C2: finite jerk), so the real paths are bent
  around the obstacle smoothly and rejoin the virtual ones after it.

With ``q = W(t, q~)`` the real acceleration of a UAV whose virtual one is ``u~`` is, laterally,
``a u~ + 2 a' v~ + a'' (eta - m) + b''`` (the chain rule; along-track unchanged): the map's own
motion is fed forward, so the virtual swarm flies exactly the nominal laws and the real one
exactly their image. Piecewise affine and invertible per piece (``a > 0``), the map is the
paper's Lemma 2-3 with the triangles replaced by lateral strips; ``scale >= `` the planner's
floor keeps every pair of one piece farther apart than the sensing radius.

All lengths in metres in the horizontal (north, east) plane of the mission's NED frame; times in
seconds of mission time.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["Detour", "DetourSet", "ramp"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: the smootherstep's largest second derivative, ``max |s''(u)|`` on [0, 1] (10 / sqrt 3)
RAMP_PEAK_ACCEL = 10.0 / np.sqrt(3.0)


def ramp(u: float) -> tuple[float, float, float]:
    """The smootherstep ``s(u) = 6u^5 - 15u^4 + 10u^3`` on [0, 1] and its first two derivatives
    (0 outside: ``s`` is 0 before and 1 after)."""
    if u <= 0.0:
        return 0.0, 0.0, 0.0
    if u >= 1.0:
        return 1.0, 0.0, 0.0
    u2 = u * u
    return (u2 * u * (10.0 + u * (6.0 * u - 15.0)), 30.0 * u2 * (u - 1.0) ** 2,
            60.0 * u * (1.0 + u * (2.0 * u - 3.0)))


@dataclass(frozen=True)
class Detour:
    """One passage of one or more obstacles (see the module docstring).

    Attributes
    ----------
    t_start_s, t_open_s, t_close_s, t_end_s : float
        The map opens from ``t_start_s`` to ``t_open_s``, is fully open until ``t_close_s``
        and closes by ``t_end_s`` [s, mission time].
    origin_ne_m : ndarray, shape (2,)
        The lateral coordinate's zero [m; north, east].
    normal_ne : ndarray, shape (2,)
        Its unit direction (across the route, to the right of it).
    splits : ndarray, shape (K,)
        The cuts between the pieces, increasing [m of eta]; piece ``p`` lies between
        ``splits[p - 1]`` and ``splits[p]``.
    scale, center_m, shift_m : ndarray, shape (K + 1,)
        Each piece's map when open: ``eta_r = scale (eta - center) + center + shift``.
    piece_of_slot : ndarray of int, shape (N,)
        The piece each *virtual slot* keeps (uav ``i`` flies slot ``perm[i]``).
    obstacles : tuple of int
        The obstacles it passes (``plan.json`` order), for reports.

    A detour whose ``t_start_s`` equals its ``t_open_s`` is open from its start: one open when
    the mission starts (the swarm reaches the obstacle too soon to open in time) is flown from
    the launch grid's image under it (:attr:`gcs_swarm.mission.Mission.start_ned_m`).
    """

    t_start_s: float
    t_open_s: float
    t_close_s: float
    t_end_s: float
    origin_ne_m: FloatArray
    normal_ne: FloatArray
    splits: FloatArray
    scale: FloatArray
    center_m: FloatArray
    shift_m: FloatArray
    piece_of_slot: IntArray
    obstacles: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        k = self.splits.shape[0]
        for name in ("scale", "center_m", "shift_m"):
            if getattr(self, name).shape != (k + 1,):
                raise ValueError(f"Detour.{name} must have shape ({k + 1},), got {getattr(self, name).shape}")
        if not np.all(self.scale > 0):
            raise ValueError(f"Detour.scale must be > 0, got {self.scale.tolist()}")
        if not (self.t_start_s <= self.t_open_s <= self.t_close_s <= self.t_end_s):
            raise ValueError(f"Detour: times must not decrease, got {self.t_start_s}, {self.t_open_s}, "
                             f"{self.t_close_s}, {self.t_end_s}")

    def beta(self, t_s: float) -> tuple[float, float, float]:
        """How open the map is at mission time ``t_s``, in [0, 1], and its two time derivatives."""
        t_open = self.t_open_s
        if t_s >= self.t_end_s:
            return 0.0, 0.0, 0.0
        if t_s < t_open:
            if t_s <= self.t_start_s:
                return 0.0, 0.0, 0.0
            T = t_open - self.t_start_s
            b, b1, b2 = ramp((t_s - self.t_start_s) / T)
            return b, b1 / T, b2 / (T * T)
        if t_s <= self.t_close_s:
            return 1.0, 0.0, 0.0
        T = self.t_end_s - self.t_close_s
        b, b1, b2 = ramp((self.t_end_s - t_s) / T)
        return b, -b1 / T, b2 / (T * T)

    def lateral(self, t_s: float, slots: IntArray, *, time_rate: float = 1.0,
                time_rate_dot: float = 0.0) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray,
                                                     FloatArray, FloatArray]:
        """Per uav flying virtual slot ``slots[i]``: ``(a, a', a'', b, b', b'', m)`` at ``t_s``,
        the derivatives in physical time for a mission clock at rate ``time_rate``."""
        p = self.piece_of_slot[slots]
        beta, d1, d2 = self.beta(t_s)
        # chain rule for a mission clock that does not run at the vehicles' rate
        d2 = d2 * time_rate * time_rate + d1 * time_rate_dot
        d1 = d1 * time_rate
        s1 = self.scale[p] - 1.0
        sh = self.shift_m[p]
        return (1.0 + s1 * beta, s1 * d1, s1 * d2, sh * beta, sh * d1, sh * d2, self.center_m[p])


@dataclass(frozen=True)
class DetourSet:
    """The detours of a mission, in time order, never two open at once (the planner merges
    those that would be)."""

    detours: tuple[Detour, ...] = ()

    def __post_init__(self) -> None:
        for a, b in itertools.pairwise(self.detours):
            if b.t_start_s < a.t_end_s - 1e-9:
                raise ValueError(f"DetourSet: detours overlap in time ({a.t_end_s} > {b.t_start_s})")

    def __len__(self) -> int:
        return len(self.detours)

    def active(self, t_s: float) -> Detour | None:
        """The detour open (or opening, closing) at mission time ``t_s``, or None."""
        for d in self.detours:
            # open from its start (no opening: a detour open when the mission starts) or opening
            if (d.t_start_s < t_s or t_s >= d.t_open_s) and t_s < d.t_end_s:
                return d
        return None

    def to_real(self, t_s: float, slots: IntArray, pos_v: FloatArray, vel_v: FloatArray | None = None, *,
                time_rate: float = 1.0, time_rate_dot: float = 0.0) -> tuple[FloatArray, FloatArray | None]:
        """Virtual positions (and velocities) of the uavs flying ``slots`` (N,) to real ones at
        ``t_s`` [m, m/s; NED] (the identity outside every detour)."""
        d = self.active(t_s)
        if d is None:
            return pos_v, vel_v
        a, a1, _, b, b1, _, m = d.lateral(t_s, slots, time_rate=time_rate, time_rate_dot=time_rate_dot)
        nrm = d.normal_ne
        eta = (pos_v[:, :2] - d.origin_ne_m) @ nrm
        d_eta = (a - 1.0) * (eta - m) + b
        pos = pos_v.copy()
        pos[:, :2] += d_eta[:, None] * nrm
        if vel_v is None:
            return pos, None
        v_eta = vel_v[:, :2] @ nrm
        vel = vel_v.copy()
        vel[:, :2] += ((a - 1.0) * v_eta + a1 * (eta - m) + b1)[:, None] * nrm
        return pos, vel

    def to_virtual(self, t_s: float, slots: IntArray, pos: FloatArray, vel: FloatArray, *,
                   time_rate: float = 1.0, time_rate_dot: float = 0.0) -> tuple[FloatArray, FloatArray]:
        """The inverse of :meth:`to_real`: real positions and velocities to virtual ones."""
        d = self.active(t_s)
        if d is None:
            return pos, vel
        a, a1, _, b, b1, _, m = d.lateral(t_s, slots, time_rate=time_rate, time_rate_dot=time_rate_dot)
        nrm = d.normal_ne
        eta_r = (pos[:, :2] - d.origin_ne_m) @ nrm
        eta = (eta_r - m - b) / a + m
        pos_v = pos.copy()
        pos_v[:, :2] += (eta - eta_r)[:, None] * nrm
        v_r = vel[:, :2] @ nrm
        v_eta = (v_r - a1 * (eta - m) - b1) / a
        vel_v = vel.copy()
        vel_v[:, :2] += (v_eta - v_r)[:, None] * nrm
        return pos_v, vel_v

    def accel_to_real(self, t_s: float, slots: IntArray, pos_v: FloatArray, vel_v: FloatArray,
                      acc_v: FloatArray, *, time_rate: float = 1.0, time_rate_dot: float = 0.0) -> FloatArray:
        """The real acceleration [m/s^2; NED] of uavs whose virtual state is ``(pos_v, vel_v)``
        and virtual acceleration ``acc_v``: laterally ``a u~ + 2 a' v~ + a'' (eta - m) + b''``."""
        d = self.active(t_s)
        if d is None:
            return acc_v
        a, a1, a2, _, _, b2, m = d.lateral(t_s, slots, time_rate=time_rate, time_rate_dot=time_rate_dot)
        nrm = d.normal_ne
        eta = (pos_v[:, :2] - d.origin_ne_m) @ nrm
        v_eta = vel_v[:, :2] @ nrm
        u_eta = acc_v[:, :2] @ nrm
        extra = (a - 1.0) * u_eta + 2.0 * a1 * v_eta + a2 * (eta - m) + b2
        out = acc_v.copy()
        out[:, :2] += extra[:, None] * nrm
        return out

    def to_json(self) -> list[dict]:
        """The detours as plain data (``plan.json``)."""
        return [{
            "t_start": d.t_start_s, "t_open": d.t_open_s, "t_close": d.t_close_s, "t_end": d.t_end_s,
            "origin_ne_m": [round(float(x), 3) for x in d.origin_ne_m],
            "normal_ne": [round(float(x), 6) for x in d.normal_ne],
            "splits_m": [round(float(x), 3) for x in d.splits],
            "scale": [round(float(x), 4) for x in d.scale],
            "center_m": [round(float(x), 3) for x in d.center_m],
            "shift_m": [round(float(x), 3) for x in d.shift_m],
            "piece_of_slot": [int(x) for x in d.piece_of_slot],
            "obstacles": list(d.obstacles),
        } for d in self.detours]
