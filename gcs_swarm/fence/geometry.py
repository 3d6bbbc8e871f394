"""A geofence as the autopilots enforce it: pure geometry on arrays (mission frame, local NED).

A :class:`Fence` is one inclusion zone (a polygon or a circle), any number of exclusion zones,
an altitude ceiling and an optional floor [m above the leader's start, up positive], the
margin it was built with and the breach action. Positions are ``(N, 3)`` [m; mission NED], so
an altitude is ``-z``. :meth:`Fence.breaches` says which positions are outside and why, as
ArduCopter's AC_Fence and PX4's geofence judge them (horizontal zones, then the altitudes);
:meth:`Fence.clearance_m` how far inside the tightest one is.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["Fence", "Zone", "envelope_polygon"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Zone:
    """A polygon (``vertices_ne_m``, (K, 2) [m], in order) or a circle (``center_ne_m``,
    ``radius_m``), horizontal, in the mission frame."""

    kind: Literal["polygon", "circle"]
    vertices_ne_m: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))
    center_ne_m: FloatArray = field(default_factory=lambda: np.zeros(2))
    radius_m: float = 0.0

    @classmethod
    def polygon(cls, vertices_ne_m: ArrayLike) -> Zone:
        v = np.asarray(vertices_ne_m, dtype=np.float64).reshape(-1, 2)
        if len(v) < 3:
            raise ValueError(f"a fence polygon needs at least 3 corners, got {len(v)}")
        return cls("polygon", vertices_ne_m=v)

    @classmethod
    def circle(cls, center_ne_m: ArrayLike, radius_m: float) -> Zone:
        if not radius_m > 0:
            raise ValueError(f"a fence circle needs a radius > 0 m, got {radius_m!r}")
        return cls("circle", center_ne_m=np.asarray(center_ne_m, dtype=np.float64).reshape(2), radius_m=float(radius_m))

    def signed_distance_m(self, pts_ne_m: ArrayLike) -> FloatArray:
        """(N,) distance [m] of each point to the zone's edge: positive inside, negative outside."""
        p = np.asarray(pts_ne_m, dtype=np.float64).reshape(-1, 2)
        if self.kind == "circle":
            return self.radius_m - np.linalg.norm(p - self.center_ne_m, axis=1)
        v = self.vertices_ne_m
        a, b = v, np.roll(v, -1, axis=0)
        ab = b - a  # (K, 2)
        ap = p[:, None, :] - a[None, :, :]  # (N, K, 2)
        t = np.clip(np.einsum("nkj,kj->nk", ap, ab) / np.maximum(np.einsum("kj,kj->k", ab, ab), 1e-12), 0.0, 1.0)
        d = np.linalg.norm(ap - t[..., None] * ab[None], axis=2).min(axis=1)
        # even-odd rule: a ray to the east crosses the edges an odd number of times from inside
        ya, yb = a[:, 1][None], b[:, 1][None]
        xa, xb = a[:, 0][None], b[:, 0][None]
        py, px = p[:, 1][:, None], p[:, 0][:, None]
        straddle = (ya > py) != (yb > py)
        with np.errstate(divide="ignore", invalid="ignore"):
            x_at = xa + (py - ya) * (xb - xa) / (yb - ya)
        inside = (straddle & (px < x_at)).sum(axis=1) % 2 == 1
        return np.where(inside, d, -d)

    def describe(self) -> str:
        if self.kind == "circle":
            c = self.center_ne_m
            return f"circle r {self.radius_m:.1f} m at [{c[0]:.1f}, {c[1]:.1f}]"
        v = self.vertices_ne_m
        lo, hi = v.min(axis=0), v.max(axis=0)
        return (f"polygon of {len(v)} corners, north {lo[0]:.1f}..{hi[0]:.1f} m, "
                f"east {lo[1]:.1f}..{hi[1]:.1f} m")


@dataclass(frozen=True)
class Fence:
    """What every vehicle's autopilot enforces (see the module).

    Attributes
    ----------
    inclusion : Zone
    exclusions : tuple of Zone
    ceiling_m : float
        Highest altitude [m above the leader's start].
    floor_m : float or None
        Lowest altitude once reached [m above the start]; None: none.
    margin_m : float
        The room left between the planned paths and the fence [m].
    action : {"rtl", "land", "hold", "report"}
    source : str
        ``envelope`` (built from the mission's paths) or ``mission`` (its ``geofence.inclusion``).
    """

    inclusion: Zone
    exclusions: tuple[Zone, ...]
    ceiling_m: float
    floor_m: float | None
    margin_m: float
    action: str
    source: str

    def breaches(self, pos_ned_m: ArrayLike, *, floor_armed: bool = True) -> list[str | None]:
        """Per position (N, 3) [m; mission NED], why it is outside the fence, or None inside.
        ``floor_armed``: the floor counts (autopilots enforce it only once it was reached)."""
        p = np.asarray(pos_ned_m, dtype=np.float64).reshape(-1, 3)
        alt = -p[:, 2]
        inc = self.inclusion.signed_distance_m(p[:, :2])
        exc = [z.signed_distance_m(p[:, :2]) for z in self.exclusions]
        out: list[str | None] = []
        for i in range(len(p)):
            if alt[i] > self.ceiling_m:
                out.append(f"{alt[i]:.1f} m above the {self.ceiling_m:g} m ceiling")
            elif self.floor_m is not None and floor_armed and alt[i] < self.floor_m:
                out.append(f"{alt[i]:.1f} m under the {self.floor_m:g} m floor")
            elif inc[i] < 0:
                out.append(f"{-inc[i]:.1f} m outside the inclusion {self.inclusion.kind}")
            else:
                k = next((k for k, d in enumerate(exc) if d[i] > 0), None)
                out.append(None if k is None else f"{exc[k][i]:.1f} m inside exclusion zone {k}")
        return out

    def clearance_m(self, pos_ned_m: ArrayLike) -> tuple[float, float]:
        """(horizontal, vertical) [m]: the least distance of any position to a horizontal edge
        (inclusion or exclusion; negative: outside) and to the ceiling (or the floor)."""
        p = np.asarray(pos_ned_m, dtype=np.float64).reshape(-1, 3)
        h = self.inclusion.signed_distance_m(p[:, :2])
        for z in self.exclusions:
            h = np.minimum(h, -z.signed_distance_m(p[:, :2]))
        alt = -p[:, 2]
        v = self.ceiling_m - alt
        return float(h.min()), float(v.min())

    def lines(self) -> list[str]:
        """The fence in words, one line a part (what ``gcs-swarm check`` prints)."""
        out = [f"geofence ({'the mission envelope + ' + format(self.margin_m, 'g') + ' m' if self.source == 'envelope' else 'from the mission file'}; "
               f"breach action {self.action}):",
               f"  inclusion: {self.inclusion.describe()}",
               f"  ceiling {self.ceiling_m:g} m" + (f", floor {self.floor_m:g} m" if self.floor_m is not None else ", no floor")
               + " above the start"]
        out += [f"  exclusion {k}: {z.describe()}" for k, z in enumerate(self.exclusions)]
        return out


def envelope_polygon(points_ne_m: ArrayLike, margin_m: float, *, sides: int = 24) -> FloatArray:
    """A convex polygon round ``points_ne_m`` (M, 2) [m] with every point at least
    ``margin_m`` [m] inside: (``sides``, 2) corners, in order.

    The polygon is the intersection of ``sides`` half-planes, one per direction ``u_k`` at equal
    angles, each ``margin_m`` beyond the farthest point along it (a discrete oriented polytope):
    every point is then ``margin_m`` from every edge's line, and the corner count is fixed
    (ArduPilot keeps its fence in a small storage area), whatever the path.
    """
    p = np.asarray(points_ne_m, dtype=np.float64).reshape(-1, 2)
    p = p[np.isfinite(p).all(axis=1)]
    if len(p) == 0:
        raise ValueError("envelope_polygon: no finite point")
    if not margin_m > 0:
        raise ValueError(f"envelope_polygon: margin_m must be > 0, got {margin_m!r}")
    ang = 2 * np.pi * np.arange(sides) / sides
    u = np.column_stack([np.cos(ang), np.sin(ang)])  # (K, 2) outward normals
    h = (p @ u.T).max(axis=0) + margin_m  # (K,)
    # corner k: where edge k meets edge k + 1 (u_k . x = h_k, u_k+1 . x = h_k+1)
    u2, h2 = np.roll(u, -1, axis=0), np.roll(h, -1)
    det = u[:, 0] * u2[:, 1] - u[:, 1] * u2[:, 0]
    x = (h * u2[:, 1] - h2 * u[:, 1]) / det
    y = (u[:, 0] * h2 - u2[:, 0] * h) / det
    return np.column_stack([x, y])
