"""The swarm leader's route: straight legs and arcs of given radius, flown at a set speed.

The route starts at the origin of the common NED frame (the leader's start point, at the
mission altitude) with heading ``heading_deg`` (0 = north, 90 = east). The leader accelerates
from rest at ``accel_mps2`` to ``speed_mps`` and keeps it; after the last segment it flies
straight on. A turn's ``angle_deg`` is positive to the right (clockwise seen from above, the
NED sense of yaw). Along an arc of radius ``R`` at speed ``V`` the turning rate is ``V / R``
and the centripetal acceleration ``V^2 / R``.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["Route", "RouteSegment"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class RouteSegment:
    """One piece of the route: ``radius_m == 0`` for a straight leg, else an arc.

    Attributes
    ----------
    length_m : float
        Arc length [m].
    radius_m : float
        Turn radius [m] (0 for a leg).
    direction : int
        +1 right turn, -1 left turn, 0 leg.
    """

    length_m: float
    radius_m: float = 0.0
    direction: int = 0


class Route:
    """Arc-length parameterised leader path with a constant-acceleration start.

    Parameters
    ----------
    heading_deg : float
        Initial heading [deg from north, clockwise].
    speed_mps : float
        Cruise speed [m/s].
    accel_mps2 : float
        Acceleration from rest to cruise [m/s^2].
    segments : list of RouteSegment
    altitude_m : float
        Flight altitude above the start (NED down ``-altitude_m``).
    """

    def __init__(self, heading_deg: float, speed_mps: float, accel_mps2: float,
                 segments: list[RouteSegment], altitude_m: float) -> None:
        self.heading_rad = math.radians(heading_deg)
        self.speed_mps = float(speed_mps)
        self.accel_mps2 = float(accel_mps2)
        self.segments = [*list(segments), RouteSegment(length_m=math.inf)]
        self.altitude_m = float(altitude_m)
        # start state of each segment: arc length, position (n, e), heading
        self._s0: list[float] = []
        self._p0: list[tuple[float, float]] = []
        self._h0: list[float] = []
        s, n, e, h = 0.0, 0.0, 0.0, self.heading_rad
        for seg in self.segments:
            self._s0.append(s)
            self._p0.append((n, e))
            self._h0.append(h)
            if math.isinf(seg.length_m):
                break
            n, e, h = self._advance(seg, n, e, h, seg.length_m)
            s += seg.length_m
        self.t_ramp_s = self.speed_mps / self.accel_mps2

    @staticmethod
    def _advance(seg: RouteSegment, n: float, e: float, h: float, ds: float) -> tuple[float, float, float]:
        if seg.direction == 0:
            return n + ds * math.cos(h), e + ds * math.sin(h), h
        sig = seg.direction
        r = seg.radius_m
        # centre at sig * R * right-normal(h); p(h') = c - sig R right-normal(h')
        cn, ce = n + sig * r * (-math.sin(h)), e + sig * r * math.cos(h)
        h2 = h + sig * ds / r
        return cn - sig * r * (-math.sin(h2)), ce - sig * r * math.cos(h2), h2

    def arc_length(self, t_s: float) -> tuple[float, float, float]:
        """``(s [m], speed [m/s], tangential accel [m/s^2])`` at time ``t_s``."""
        t = max(0.0, t_s)
        if t < self.t_ramp_s:
            return 0.5 * self.accel_mps2 * t * t, self.accel_mps2 * t, self.accel_mps2
        return self.speed_mps * t - 0.5 * self.speed_mps * self.t_ramp_s, self.speed_mps, 0.0

    def state(self, t_s: float) -> tuple[tuple[float, float, float], tuple[float, float, float],
                                         tuple[float, float, float], float]:
        """Reference ``(pos_ned_m, vel_ned_mps, accel_ned_mps2, heading_rad)`` at time ``t_s`` (floats)."""
        s, v, at = self.arc_length(t_s)
        k = bisect.bisect_right(self._s0, s) - 1
        seg = self.segments[k]
        n0, e0 = self._p0[k]
        n, e, h = self._advance(seg, n0, e0, self._h0[k], s - self._s0[k])
        ch, sh = math.cos(h), math.sin(h)
        curv = seg.direction / seg.radius_m if seg.direction else 0.0
        ac = v * v * curv  # along the right normal (-sin h, cos h)
        z = -self.altitude_m
        return (n, e, z), (v * ch, v * sh, 0.0), (at * ch - ac * sh, at * sh + ac * ch, 0.0), h

    def states(self, t_s: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """:meth:`state` at many times: arrays (K, 3), (K, 3), (K, 3), (K,)."""
        ts = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        res = [self.state(float(t)) for t in ts]
        pos = np.array([r[0] for r in res])
        vel = np.array([r[1] for r in res])
        acc = np.array([r[2] for r in res])
        hdg = np.array([r[3] for r in res])
        return pos, vel, acc, hdg

    def heading_at(self, t_s: float) -> float:
        """Heading [rad] at time ``t_s``."""
        return self.state(t_s)[3]

    def segment_at(self, t_s: float) -> RouteSegment:
        """The segment the leader is on at ``t_s``."""
        s, _, _ = self.arc_length(t_s)
        return self.segments[bisect.bisect_right(self._s0, s) - 1]
