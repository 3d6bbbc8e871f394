"""Static obstacles: spheres and vertical cylinders, with vectorised clearance and normals."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..compiled import near_obstacle_rows

__all__ = ["ObstacleSet"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ObstacleSet:
    """Spheres and vertical cylinders in the mission's common NED frame.

    Attributes
    ----------
    sphere_center_ned_m : ndarray, shape (S, 3)
    sphere_radius_m : ndarray, shape (S,)
    cylinder_center_ne_m : ndarray, shape (C, 2)
        Axis position [north, east; m].
    cylinder_radius_m : ndarray, shape (C,)
    cylinder_top_down_m : ndarray, shape (C,)
        NED down coordinate of the top face (``-height`` above the start level); ``-inf`` for a
        cylinder of unbounded height. Cylinders extend downwards without limit (they stand on
        the ground).
    safety_distance_m : float
        The smallest clearance allowed to any obstacle surface [m].
    """

    sphere_center_ned_m: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    sphere_radius_m: FloatArray = field(default_factory=lambda: np.zeros(0))
    cylinder_center_ne_m: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))
    cylinder_radius_m: FloatArray = field(default_factory=lambda: np.zeros(0))
    cylinder_top_down_m: FloatArray = field(default_factory=lambda: np.zeros(0))
    safety_distance_m: float = 0.0
    _ne_center: FloatArray = field(init=False, repr=False, compare=False)
    _all_radius: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_ne_center", np.concatenate(
            (self.sphere_center_ned_m[:, :2], self.cylinder_center_ne_m), axis=0).reshape(-1, 2))
        object.__setattr__(self, "_all_radius", np.concatenate((self.sphere_radius_m, self.cylinder_radius_m)))

    @property
    def count(self) -> int:
        """Number of obstacles."""
        return int(self.sphere_radius_m.shape[0] + self.cylinder_radius_m.shape[0])

    def surfaces(self, pos_ned_m: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Clearance to every obstacle and the outward unit normal.

        Returns
        -------
        clearance_m : ndarray, shape (N, M)
            Signed distance to each obstacle's surface [m] (negative inside); spheres first.
        normal_ned : ndarray, shape (N, M, 3)
            Unit vector from the nearest surface point towards the uav.
        """
        p = np.asarray(pos_ned_m, dtype=np.float64).reshape(-1, 3)
        n = p.shape[0]
        parts_c = []
        parts_n = []
        if self.sphere_radius_m.size:
            d = p[:, None, :] - self.sphere_center_ned_m[None, :, :]
            r = np.sqrt(np.einsum("nmk,nmk->nm", d, d))
            unit = d / np.where(r > 1e-9, r, 1.0)[..., None]
            unit[r <= 1e-9] = (0.0, 0.0, -1.0)
            parts_c.append(r - self.sphere_radius_m[None, :])
            parts_n.append(unit)
        if self.cylinder_radius_m.size:
            h = p[:, None, :2] - self.cylinder_center_ne_m[None, :, :]
            rho = np.sqrt(np.einsum("nmk,nmk->nm", h, h))
            h_unit = h / np.where(rho > 1e-9, rho, 1.0)[..., None]
            h_unit[rho <= 1e-9] = (1.0, 0.0)
            dr = rho - self.cylinder_radius_m[None, :]
            dz = self.cylinder_top_down_m[None, :] - p[:, 2][:, None]  # > 0: above the top
            above = dz > 0
            rim = above & (dr > 0)
            rim_len = np.where(rim, np.hypot(dr, dz), 1.0)
            # above: the rim or the top disc; beside: radial; inside: the nearer of side and top
            inside_top = ~above & (dr < 0) & (dz > dr)
            clear = np.where(above, np.where(rim, rim_len, dz), np.where(dr >= 0, dr, np.maximum(dr, dz)))
            radial = np.concatenate((h_unit, np.zeros((n, h.shape[1], 1))), axis=2)
            up = np.array([0.0, 0.0, -1.0])
            rim_dir = (radial * np.maximum(dr, 0)[..., None] + up * np.maximum(dz, 0)[..., None]) / rim_len[..., None]
            nrm = np.where(((above & ~rim) | inside_top)[..., None], up, radial)
            nrm = np.where(rim[..., None], rim_dir, nrm)
            parts_c.append(clear)
            parts_n.append(nrm)
        if not parts_c:
            return np.zeros((n, 0)), np.zeros((n, 0, 3))
        return np.concatenate(parts_c, axis=1), np.concatenate(parts_n, axis=1)

    def clearances_m(self, pos_ned_m: ArrayLike) -> FloatArray:
        """(N, M) the clearances of :meth:`surfaces` without the normals (cheaper) [m].

        The same arithmetic as :meth:`surfaces`, term for term (``tests/test_flightlog.py``
        checks they are equal); for the flight log's analysis and the feasibility check.
        """
        p = np.asarray(pos_ned_m, dtype=np.float64).reshape(-1, 3)
        parts = []
        if self.sphere_radius_m.size:
            d = p[:, None, :] - self.sphere_center_ned_m[None, :, :]
            parts.append(np.sqrt(np.einsum("nmk,nmk->nm", d, d)) - self.sphere_radius_m[None, :])
        if self.cylinder_radius_m.size:
            h = p[:, None, :2] - self.cylinder_center_ne_m[None, :, :]
            dr = np.sqrt(np.einsum("nmk,nmk->nm", h, h)) - self.cylinder_radius_m[None, :]
            dz = self.cylinder_top_down_m[None, :] - p[:, 2][:, None]  # > 0: above the top
            above = dz > 0
            rim = above & (dr > 0)
            rim_len = np.where(rim, np.hypot(dr, dz), 1.0)
            parts.append(np.where(above, np.where(rim, rim_len, dz), np.where(dr >= 0, dr, np.maximum(dr, dz))))
        if not parts:
            return np.zeros((p.shape[0], 0))
        return np.concatenate(parts, axis=1)

    def lower_bound_m(self, pos_ned_m: FloatArray) -> FloatArray:
        """(N,) a cheap lower bound of :meth:`clearance_m`: horizontal distance to the nearest
        obstacle's axis or centre minus its radius [m] (inf if none). Used to skip far UAVs."""
        if self._ne_center.shape[0] == 0:
            return np.full(pos_ned_m.shape[0], np.inf)
        d = pos_ned_m[:, None, :2] - self._ne_center[None, :, :]
        return (np.sqrt(np.einsum("nmk,nmk->nm", d, d)) - self._all_radius[None, :]).min(axis=1)

    def near_rows(self, pos_ned_m: FloatArray, reach_m: float) -> NDArray[np.bool_]:
        """(N,) ``lower_bound_m(pos_ned_m) < reach_m``, by one compiled loop
        (:func:`~gcs_swarm.compiled.near_obstacle_rows`; ``lower_bound_m`` is its twin)."""
        return near_obstacle_rows(np.ascontiguousarray(pos_ned_m, dtype=np.float64),
                                  self._ne_center, self._all_radius, float(reach_m))

    def clearance_m(self, pos_ned_m: ArrayLike) -> FloatArray:
        """(N,) distance from each position to the nearest obstacle surface [m] (inf if none)."""
        c = self.clearances_m(pos_ned_m)
        if c.shape[1] == 0:
            return np.full(c.shape[0], np.inf)
        return c.min(axis=1)

    def to_json(self) -> list[dict]:
        """The obstacles as plain dicts (``plan.json``); :meth:`from_json` reads them back."""
        out: list[dict] = []
        for c, r in zip(self.sphere_center_ned_m, self.sphere_radius_m, strict=True):
            out.append({"type": "sphere", "center_ned_m": [float(x) for x in c], "radius_m": float(r),
                        "safety_distance_m": self.safety_distance_m})
        for c, r, top in zip(self.cylinder_center_ne_m, self.cylinder_radius_m, self.cylinder_top_down_m, strict=True):
            out.append({
                "type": "cylinder",
                "center_ned_m": [float(c[0]), float(c[1]), 0.0],
                "radius_m": float(r),
                "top_down_m": None if not np.isfinite(top) else float(top),
                "safety_distance_m": self.safety_distance_m,
            })
        return out

    @classmethod
    def from_json(cls, items: list[dict], safety_distance_m: float | None = None) -> ObstacleSet:
        """Rebuild from :meth:`to_json` output."""
        sph = [o for o in items if o["type"] == "sphere"]
        cyl = [o for o in items if o["type"] == "cylinder"]
        if safety_distance_m is None:
            safety_distance_m = float(items[0].get("safety_distance_m", 0.0)) if items else 0.0
        return cls(
            sphere_center_ned_m=np.array([o["center_ned_m"] for o in sph], dtype=np.float64).reshape(-1, 3),
            sphere_radius_m=np.array([o["radius_m"] for o in sph], dtype=np.float64),
            cylinder_center_ne_m=np.array([o["center_ned_m"][:2] for o in cyl], dtype=np.float64).reshape(-1, 2),
            cylinder_radius_m=np.array([o["radius_m"] for o in cyl], dtype=np.float64),
            cylinder_top_down_m=np.array(
                [-np.inf if o.get("top_down_m") is None else o["top_down_m"] for o in cyl], dtype=np.float64
            ),
            safety_distance_m=float(safety_distance_m),
        )
