"""The map part of the web view's ``scene`` message: where the mission frame lies on the Earth.

``scene["map"]`` (absent: no map, the page keeps its metre views only)::

    {"origin": [lat_deg, lon_deg, alt_m_amsl] or null,   # the mission NED frame's origin (WGS-84)
     "tiles": {"url": "tiles/{z}/{x}/{y}", "min_zoom": 0, "max_zoom": 19, "attribution": "",
               "source": "site.mbtiles"} or null}        # null: a scaled grid with lat / lon labels

The origin is the mission's own (``origin: {lat_deg, ...}``); else, in a live flight, the
leader's start as the link's common frame places it (the frame's WGS-84 origin, the leader's
GPS_GLOBAL_ORIGIN, moved by the flight's offset: the mission frame's origin in the common
frame); in a replay, the flight log's ``plan.json`` ``origin`` or its ``takeover.json`` frame.
The page places mission NED on the map about it (``static/map.js``).

``scene["geofence"]``, when the mission has one (a ``geofence`` section), is its JSON as is.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from ..mission.geo import fixed_origin, ned_to_geodetic
from .tiles import TileSource

__all__ = ["geofence_json", "live_origin", "map_fields", "map_scene", "replay_origin"]


def _point(p: Any) -> list[float] | None:
    try:
        vals = [float(x) for x in p]
    except (TypeError, ValueError):
        return None
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals) or not (-90 <= vals[0] <= 90 and -180 <= vals[1] <= 180):
        return None
    return [round(vals[0], 8), round(vals[1], 8), round(vals[2], 3)]


def live_origin(runner: Any) -> list[float] | None:
    """The WGS-84 origin of a live flight's mission frame, None while it is not known."""
    anchor = fixed_origin(runner.mission)
    if anchor is not None:
        return _point(anchor)
    fleet, policy = getattr(runner, "fleet", None), getattr(runner, "policy", None)
    frame_origin = getattr(getattr(fleet, "frame", None), "origin", None)
    offset = getattr(policy, "offset_ned_m", None)
    if frame_origin is None or offset is None:
        return None
    return _point(ned_to_geodetic(offset, frame_origin))


def replay_origin(log_dir: str | Path, plan: dict[str, Any]) -> list[float] | None:
    """The WGS-84 origin of a logged flight's mission frame: ``plan.json``'s ``origin``, else the
    takeover record's frame (a live flight's); None for neither."""
    got = _point(plan.get("origin")) if plan.get("origin") is not None else None
    if got is not None:
        return got
    try:
        frame = json.loads((Path(log_dir) / "takeover.json").read_text())["frame"]
        common, offset = _point(frame["common_origin"]), frame["offset_ned_m"]
        return None if common is None else _point(ned_to_geodetic(offset, (common[0], common[1], common[2])))
    except (OSError, ValueError, KeyError, TypeError, IndexError):
        return None


def geofence_json(mission: Any) -> Any:
    """The geofence of a mission (or of a flight log's plan.json) as JSON, None without zones of
    its own (a ``geofence:`` section with an inclusion or exclusions)."""
    if isinstance(mission, dict):
        return mission.get("geofence")
    fence = getattr(mission, "geofence", None)
    if fence is None:
        fence = getattr(getattr(mission, "spec", None), "geofence", None)
    if fence is None:
        return None
    for name in ("to_json", "model_dump"):
        fn = getattr(fence, name, None)
        if callable(fn):
            fence = fn()
            break
    if isinstance(fence, dict) and fence.get("inclusion") is None and not fence.get("exclusions"):
        return None  # no zones of its own (the fence fly builds from the envelope is not drawn)
    return fence


def map_scene(origin: list[float] | None, tiles: TileSource | None) -> dict[str, Any]:
    """``scene["map"]``."""
    return {"origin": origin, "tiles": None if tiles is None else tiles.info()}


def map_fields(mission: Any, origin: list[float] | None, tiles: TileSource | None) -> dict[str, Any]:
    """What the scene gains for the map: ``map`` and, with a fence, ``geofence``
    (``mission``: a Mission, or a flight log's plan.json)."""
    out: dict[str, Any] = {"map": map_scene(origin, tiles)}
    fence = geofence_json(mission)
    if fence is not None:
        out["geofence"] = fence
    return out
