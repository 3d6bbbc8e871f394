"""A fence as one vehicle's autopilot takes it: MAVLink fence items and parameters.

The zones go through the mission protocol as items of MAV_MISSION_TYPE_FENCE (MISSION_ITEM_INT,
``x`` / ``y`` latitude / longitude in degE7, frame MAV_FRAME_GLOBAL): a polygon is one
MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION (or _EXCLUSION) per corner, ``param1`` the corner
count; a circle one MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION (_EXCLUSION), ``param1`` its radius [m].
Each corner is placed from the vehicle's own origin (its GPS_GLOBAL_ORIGIN): the mission frame
point plus the mission's offset in the common frame, minus the vehicle's origin's offset, is
its local NED, and that from its origin is WGS-84. The altitudes are the vehicle's: the
ceiling [m above the leader's start] is ``ceiling - ground`` above its own home, ``ground``
its start's height in the mission frame (down positive).
"""

from __future__ import annotations

import numpy as np
import pymap3d
from numpy.typing import ArrayLike

from ..autopilots import AutopilotProfile
from ..link.codec import mavlink2
from ..link.mission_transfer import MissionItem as FenceItem
from .geometry import Fence, Zone

__all__ = ["FenceItem", "fence_items", "fence_params", "same_items"]

m2 = mavlink2
#: the most the autopilot's own fence margin is set to [m] (ArduCopter's default is 2 m; the
#: envelope's margin is room for the flight, not a distance the autopilot must keep)
_MARGIN_CAP_M = 2.0


def _latlon_e7(local_ne_m: np.ndarray, origin: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
    lat, lon, _ = pymap3d.ned2geodetic(local_ne_m[:, 0], local_ne_m[:, 1], 0.0, *origin)
    return np.round(np.asarray(lat) * 1e7).astype(np.int64), np.round(np.asarray(lon) * 1e7).astype(np.int64)


def _zone_items(zone: Zone, shift_ne_m: np.ndarray, origin: tuple[float, float, float], *, inclusion: bool,
                group: int) -> list[FenceItem]:
    frame = m2.MAV_FRAME_GLOBAL
    if zone.kind == "circle":
        lat, lon = _latlon_e7(zone.center_ne_m[None] + shift_ne_m, origin)
        cmd = m2.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION if inclusion else m2.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
        return [FenceItem(cmd, frame, (zone.radius_m, float(group) if inclusion else 0.0, 0.0, 0.0),
                          int(lat[0]), int(lon[0]))]
    v = zone.vertices_ne_m + shift_ne_m
    lat, lon = _latlon_e7(v, origin)
    cmd = (m2.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION if inclusion
           else m2.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION)
    return [FenceItem(cmd, frame, (float(len(v)), float(group) if inclusion else 0.0, 0.0, 0.0), int(a), int(b))
            for a, b in zip(lat, lon, strict=True)]


def fence_items(fence: Fence, *, mission_to_local_ne_m: ArrayLike,
                origin: tuple[float, float, float]) -> list[FenceItem]:
    """The items of ``fence`` for one vehicle: ``mission_to_local_ne_m`` (2,) [m] is what a
    mission-frame point gains to be in the vehicle's local NED (the mission's offset in the
    common frame minus the vehicle origin's), ``origin`` its GPS_GLOBAL_ORIGIN (lat, lon [deg],
    alt [m])."""
    shift = np.asarray(mission_to_local_ne_m, dtype=np.float64).reshape(2)
    items = _zone_items(fence.inclusion, shift, origin, inclusion=True, group=0)
    for z in fence.exclusions:
        items += _zone_items(z, shift, origin, inclusion=False, group=0)
    return items


def same_items(sent: list[FenceItem], got: list[FenceItem]) -> str:
    """Why the items read back differ from those sent ("" when they are the same)."""
    if len(sent) != len(got):
        return f"{len(got)} items read back, {len(sent)} sent"
    for k, (a, b) in enumerate(zip(sent, got, strict=True)):
        if a.command != b.command or (a.x, a.y) != (b.x, b.y) or not np.allclose(a.params[:1], b.params[:1]):
            return f"item {k} reads back as command {b.command} at ({b.x}, {b.y}) p1 {b.params[0]:g}, sent " \
                   f"command {a.command} at ({a.x}, {a.y}) p1 {a.params[0]:g}"
    return ""


def fence_params(profile: AutopilotProfile, fence: Fence, *, ground_down_m: float) -> dict[str, float]:
    """The parameters (in the order to write them, the enable last) that make ``profile``'s
    autopilot enforce ``fence`` for a vehicle whose home is ``ground_down_m`` [m, down
    positive] from the leader's start.

    Raises
    ------
    ValueError
        The ceiling is outside what the autopilot takes, naming its parameter and range.
    """
    f = profile.fence
    ceiling = fence.ceiling_m + ground_down_m  # above its own home
    lo, hi = f.ceiling_range_m
    if not lo <= ceiling <= hi:
        raise ValueError(f"geofence ceiling {ceiling:.1f} m above home: {profile.name}'s {f.ceiling_param} "
                         f"takes {lo:g}-{hi:g} m")
    out: dict[str, float] = {f.ceiling_param: round(ceiling, 2)}
    if f.floor_param is not None and fence.floor_m is not None:
        out[f.floor_param] = round(fence.floor_m + ground_down_m, 2)
    if f.margin_param is not None:
        out[f.margin_param] = float(min(fence.margin_m, _MARGIN_CAP_M))
    out[f.action_param] = float(f.action_value(fence.action))
    if f.type_param is not None:
        bits = dict(f.type_bits)
        mask = bits["ceiling"] | bits["polygon"]
        if fence.floor_m is not None and "floor" in bits:
            mask |= bits["floor"]
        out[f.type_param] = float(mask)
    if f.enable_param is not None:
        out[f.enable_param] = 1.0
    return out
