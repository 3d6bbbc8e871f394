"""A simulated autopilot's geofence, enforced as ArduCopter's AC_Fence and PX4's geofence do.

The zones are the items of its MAV_MISSION_TYPE_FENCE list (MAV_CMD_NAV_FENCE_POLYGON_VERTEX_*
and FENCE_CIRCLE_*, lat/lon in degE7), the rest parameters:

- ArduCopter: on with ``FENCE_ENABLE`` 1; ``FENCE_TYPE`` bits 1 ceiling (``FENCE_ALT_MAX`` [m
  above home]), 2 a circle of ``FENCE_RADIUS`` round home, 4 the uploaded zones, 8 the floor
  (``FENCE_ALT_MIN``, enforced once the vehicle has been above it); ``FENCE_ACTION`` 0 report,
  1 RTL, 2 land, 3 / 5 SmartRTL (here RTL), 4 brake.
- PX4: on while ``GF_ACTION`` is not 0 and a zone or ``GF_MAX_VER_DIST`` / ``GF_MAX_HOR_DIST``
  is set; ``GF_ACTION`` 1 warning, 2 hold, 3 return, 4 terminate (here disarm), 5 land.

A breach is reported once (STATUSTEXT) and its action taken once; the fence is judged again
after the vehicle is back inside.
"""

from __future__ import annotations

import math
from typing import Any

__all__ = ["FenceCheck", "fence_action_mode"]

_INC_POLY, _EXC_POLY, _INC_CIRC, _EXC_CIRC = 5001, 5002, 5003, 5004


def _inside_polygon(p: tuple[float, float], v: list[tuple[float, float]]) -> bool:
    inside = False
    n = len(v)
    for k in range(n):
        (xa, ya), (xb, yb) = v[k], v[(k + 1) % n]
        if (ya > p[1]) != (yb > p[1]) and p[0] < xa + (p[1] - ya) * (xb - xa) / (yb - ya):
            inside = not inside
    return inside


class FenceCheck:
    """The zones of one vehicle's fence in its local NED (rebuilt when its fence list changes)."""

    def __init__(self, items: list[Any], to_ned: Any) -> None:
        self.inclusions: list[tuple[str, Any]] = []
        self.exclusions: list[tuple[str, Any]] = []
        k = 0
        while k < len(items):
            it = items[k]
            cmd = it.command
            if cmd in (_INC_POLY, _EXC_POLY):
                count = max(1, round(it.param1))
                corners = [tuple(to_ned(x.x * 1e-7, x.y * 1e-7)) for x in items[k:k + count]]
                (self.inclusions if cmd == _INC_POLY else self.exclusions).append(("polygon", corners))
                k += count
                continue
            if cmd in (_INC_CIRC, _EXC_CIRC):
                c = tuple(to_ned(it.x * 1e-7, it.y * 1e-7))
                (self.inclusions if cmd == _INC_CIRC else self.exclusions).append(("circle", (c, float(it.param1))))
            k += 1

    @property
    def has_zones(self) -> bool:
        return bool(self.inclusions or self.exclusions)

    def horizontal_breach(self, ne: tuple[float, float]) -> str | None:
        def inside(zone: tuple[str, Any]) -> bool:
            kind, data = zone
            if kind == "circle":
                (cn, ce), r = data
                return math.hypot(ne[0] - cn, ne[1] - ce) <= r
            return _inside_polygon(ne, data)

        if self.inclusions and not any(inside(z) for z in self.inclusions):
            return "outside the inclusion fence"
        if any(inside(z) for z in self.exclusions):
            return "inside an exclusion zone"
        return None


def fence_action_mode(px4: bool, action: float) -> tuple[str | None, bool]:
    """(the mode a breach takes the vehicle to, or None; whether it disarms) for the action value."""
    a = int(action)
    if px4:
        return {2: ("HOLD", False), 3: ("RTL", False), 4: (None, True), 5: ("LAND", False)}.get(a, (None, False))
    return {1: ("RTL", False), 2: ("LAND", False), 3: ("RTL", False), 4: ("HOLD", False),
            5: ("RTL", False)}.get(a, (None, False))


