"""One common local NED frame for the whole fleet.

Each vehicle reports LOCAL_POSITION_NED relative to its own origin (its GPS_GLOBAL_ORIGIN,
where its EKF started). The ground station picks one common origin (the leader's, or an
explicit WGS-84 point) and precomputes, per vehicle, the offset of the vehicle's origin in
the common frame and the rotation between the two tangent planes (pymap3d does the geodesy).
The hot path is then ``pos_common = pos_local + offset`` (one vectorised add), or
``R @ pos_local + offset`` when origins are far enough apart for the tangent planes' tilt to
matter at the fleet's extent.
"""

from __future__ import annotations

import math

import numpy as np
import pymap3d
from numpy.typing import ArrayLike, NDArray

__all__ = ["CommonFrame", "ned_rotation"]

FloatArray = NDArray[np.float64]


def ned_rotation(lat_deg: ArrayLike, lon_deg: ArrayLike) -> FloatArray:
    """Rotation matrices from ECEF to the local NED tangent plane at each (lat, lon).

    Returns
    -------
    ndarray, shape (..., 3, 3)
        ``R`` with ``v_ned = R @ v_ecef``.
    """
    lat = np.radians(np.asarray(lat_deg, dtype=np.float64))
    lon = np.radians(np.asarray(lon_deg, dtype=np.float64))
    sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
    zero = np.zeros_like(lat)
    rows = [[-sl * co, -sl * so, cl], [-so, co, zero], [-cl * co, -cl * so, -sl]]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


class CommonFrame:
    """Per-vehicle transforms into one common local NED frame.

    Parameters
    ----------
    size : int
        Number of vehicles ``N``.
    extent_m : float
        The fleet's working radius around the origins [m]; with ``max_error_m`` it decides
        whether the rotation between tangent planes is applied.
    max_error_m : float
        Largest position error [m] accepted from skipping the rotation at ``extent_m``.

    Notes
    -----
    A vehicle whose origin is unknown gets NaN positions (its offset is NaN) and the identity
    rotation for vectors (velocity, acceleration), which is exact to ``~distance / R_earth``.
    """

    def __init__(self, size: int, *, extent_m: float = 2000.0, max_error_m: float = 0.001) -> None:
        self.size = size
        self.origin: tuple[float, float, float] | None = None
        self.offset_ned_m = np.full((size, 3), np.nan)
        self.rotation = np.broadcast_to(np.eye(3), (size, 3, 3)).copy()
        self.rotate = False
        self._vehicle_origin: list[tuple[float, float, float] | None] = [None] * size
        self._extent_m = extent_m
        self._max_error_m = max_error_m

    @property
    def has_origin(self) -> FloatArray:
        """Bool array (N,): True where the vehicle's origin is known and so positions are valid."""
        return np.isfinite(self.offset_ned_m[:, 0])

    def set_common_origin(self, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        """Choose the common origin (WGS-84 [deg, deg, m]) and recompute every transform."""
        _check_geodetic("common origin", lat_deg, lon_deg, alt_m)
        self.origin = (float(lat_deg), float(lon_deg), float(alt_m))
        for i, o in enumerate(self._vehicle_origin):
            if o is not None:
                self._update(i, *o)

    def set_vehicle_origin(self, index: int, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        """Record vehicle ``index``'s own origin (its GPS_GLOBAL_ORIGIN)."""
        _check_geodetic(f"vehicle {index} origin", lat_deg, lon_deg, alt_m)
        self._vehicle_origin[index] = (float(lat_deg), float(lon_deg), float(alt_m))
        if self.origin is not None:
            self._update(index, lat_deg, lon_deg, alt_m)

    def _update(self, i: int, lat: float, lon: float, alt: float) -> None:
        assert self.origin is not None
        lat0, lon0, alt0 = self.origin
        self.offset_ned_m[i] = pymap3d.geodetic2ned(lat, lon, alt, lat0, lon0, alt0)
        # R_common<-vehicle = R_ned<-ecef(common) @ R_ecef<-ned(vehicle)
        self.rotation[i] = ned_rotation(lat0, lon0) @ ned_rotation(lat, lon).T
        tilt_rad = float(np.abs(self.rotation - np.eye(3)).max())
        self.rotate = tilt_rad * self._extent_m > self._max_error_m

    def to_common(self, pos_local_ned_m: ArrayLike) -> FloatArray:
        """Positions (N, 3) [m; each vehicle's local NED] -> [m; common NED]."""
        p = np.asarray(pos_local_ned_m, dtype=np.float64)
        if self.rotate:
            return np.einsum("nij,nj->ni", self.rotation, p) + self.offset_ned_m
        return p + self.offset_ned_m

    def vectors_to_common(self, vec_local: ArrayLike) -> FloatArray:
        """Free vectors (N, 3) (velocity, acceleration) from each local NED into the common NED."""
        v = np.asarray(vec_local, dtype=np.float64)
        return np.einsum("nij,nj->ni", self.rotation, v) if self.rotate else v

    def vectors_to_local(self, vec_common: ArrayLike) -> FloatArray:
        """Free vectors (N, 3) from the common NED into each vehicle's local NED."""
        v = np.asarray(vec_common, dtype=np.float64)
        return np.einsum("nji,nj->ni", self.rotation, v) if self.rotate else v

    def to_local(self, pos_common_ned_m: ArrayLike) -> FloatArray:
        """Positions (N, 3) [m; common NED] -> [m; each vehicle's local NED]."""
        p = np.asarray(pos_common_ned_m, dtype=np.float64) - self.offset_ned_m
        return self.vectors_to_local(p)


def _check_geodetic(what: str, lat: float, lon: float, alt: float) -> None:
    if not (math.isfinite(lat) and -90.0 <= lat <= 90.0):
        raise ValueError(f"{what}: latitude must be within [-90, 90] deg, got {lat}")
    if not (math.isfinite(lon) and -180.0 <= lon <= 360.0):
        raise ValueError(f"{what}: longitude must be within [-180, 360] deg, got {lon}")
    if not math.isfinite(alt):
        raise ValueError(f"{what}: altitude must be finite, got {alt}")
