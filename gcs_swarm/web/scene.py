"""What the web view's page is sent (sans-IO: runner state or a flight log in, JSON text out).

Two kinds of messages reach the page over the websocket, each a JSON object with ``"type"``:

``scene`` (once per connection and whenever the mission changes): what does not move::

    {"type": "scene", "mode": "live", "mission": "quick_demo", "n": 10,
     "group": [0, 1, 1, ...], "role": ["leader", ...], "sysid": [1, 2, ...],
     "safety_radius_m": 2.0, "obstacles": [...plan.json's...],
     "route": [[n, e, d], ...],                 # the leader's reference [m; mission NED]
     "stages": [{"name": "form", "t_start": 0.0, "t_deadline": 20.0}, ...],
     "duration_s": 60.0, "operator": true,      # operator: this connection may command
     "map": {"origin": [lat, lon, alt], "tiles": {...}}}   # where it is on the Earth (mapscene.py)

``frame`` (at most ``rate_hz`` a second, the newest only): the flight now. Per-vehicle arrays
are little-endian typed arrays in base64 (a 1,000-vehicle frame is ~25 kB and costs tens of
microseconds to make, where JSON numbers would cost milliseconds of the control loop's time)::

    {"type": "frame", "t_s": 42.5, "phase": "mission", "stage": 2, "stage_name": "line",
     "stage_count": 4, "progress": 0.4, "paused": false,
     "pos": "<float32 N*3: mission NED [m]>", "slot": "<float32 N*3 or null>",
     "state": "<uint8 N: 0 flying, 1 lost, 2 not flying>", "age": "<float32 N: link age [s]>",
     "group_err_m": [0.3, 1.2], "min_sep": {"m": 4.1, "uavs": [3, 7]},
     "conditions": {"flying": 10}, "max_age_s": 0.05}

Events are the MQTT ``<prefix>event`` payloads, acks the ``<prefix>cmd/ack`` ones, wrapped:
``{"type": "event", "event": {...}}``, ``{"type": "ack", "ack": {...}}``; problems with what
the page sent: ``{"type": "error", "error": "..."}``.

A flight log is replayed from two HTTP resources made by :func:`replay_data`: a JSON meta
document (the scene, mission times, stages with their planned targets, ``summary.json``) and
one binary block of the decimated flight (float32 positions, float32 errors, uint8 alive).
"""

from __future__ import annotations

import base64
import json
import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from ..flightlog import FlightGrid, stage_deadline_ticks

__all__ = ["REPLAY_RATE_HZ", "frame_message", "live_scene", "replay_data", "worst_pair"]

#: The replay's frames per second of mission time at most (deadline ticks are always kept).
REPLAY_RATE_HZ = 10.0
_ROUTE_POINTS = 400


def _b64(a: NDArray[Any]) -> str:
    return base64.b64encode(np.ascontiguousarray(a).tobytes()).decode("ascii")


def _num(x: float, nd: int = 3) -> float | None:
    return round(float(x), nd) if math.isfinite(x) else None


def worst_pair(pos_ned_m: NDArray[np.float64], alive: NDArray[np.bool_]) -> tuple[float, int, int] | None:
    """The closest two live vehicles: ``(distance [m], i, j)`` with i < j, None with fewer than two."""
    ok = np.flatnonzero(alive & np.isfinite(pos_ned_m).all(axis=1))
    if ok.size < 2:
        return None
    p = pos_ned_m[ok]
    d, idx = cKDTree(p).query(p, k=2)
    k = int(np.argmin(d[:, 1]))
    i, j = int(ok[k]), int(ok[idx[k, 1]])
    return float(d[k, 1]), min(i, j), max(i, j)


def live_scene(mission: Any, *, sysid: list[int] | None = None, operator: bool = False) -> dict[str, Any]:
    """The ``scene`` message of a live flight of ``mission`` (a :class:`~gcs_swarm.mission.Mission`)."""
    lay = mission.layout
    t = np.linspace(0.0, float(mission.duration_s), _ROUTE_POINTS)
    route, _, _, _ = mission.route.states(t)
    return {
        "type": "scene", "mode": "live", "mission": mission.name, "n": int(lay.size),
        "group": lay.group.astype(int).tolist(), "role": [lay.role_name(i) for i in range(lay.size)],
        "sysid": sysid if sysid is not None else lay.default_sysid().astype(int).tolist(),
        "safety_radius_m": float(mission.safety_radius_m), "obstacles": mission.obstacles.to_json(),
        "route": np.round(route, 2).tolist(),
        "stages": [{"name": s.name, "t_start": float(s.t_start_s), "t_deadline": float(s.t_start_s + s.duration_s)}
                   for s in mission.stages],
        "duration_s": float(mission.duration_s), "operator": operator,
    }


def frame_message(snap: Any, *, stale_s: float, pair: tuple[int, int] | bool | None = True) -> str:
    """The ``frame`` message of one :class:`~gcs_swarm.live.LiveSnapshot` (JSON text).

    ``pair``: the closest two vehicles (i, j) to name, None for none, True to find them now
    (a k-d tree: ~0.6 ms at 1,000 vehicles, so a caller at 10 Hz may look less often and
    pass the last pair found; the distance sent is always the pair's distance in this frame).
    """
    pos = np.asarray(snap.pos_ned_m, dtype=np.float64)
    flying = np.asarray(snap.flying, dtype=bool)
    st = snap.fleet_state
    age = np.asarray(getattr(st, "rx_age_s", np.full(len(pos), np.nan)), dtype=np.float32)
    lost = ~flying & ~(np.isfinite(age) & (age < stale_s))
    state = np.where(flying, 0, np.where(lost, 1, 2)).astype(np.uint8)
    if pair is True:
        found = worst_pair(pos, flying)
        pair = None if found is None else (found[1], found[2])
    min_sep = None
    if isinstance(pair, tuple) and max(pair) < len(pos):
        d = float(np.linalg.norm(pos[pair[0]] - pos[pair[1]]))
        if math.isfinite(d):
            min_sep = {"m": round(d, 3), "uavs": [int(pair[0]), int(pair[1])]}
    slot = snap.target_ned_m if getattr(snap, "target_ned_m", None) is not None else None
    msg = {
        "type": "frame", "t_s": _num(snap.t_s), "phase": snap.phase, "stage": snap.stage,
        "stage_name": snap.stage_name, "stage_count": snap.stage_count, "progress": _num(snap.stage_progress, 4),
        "paused": bool(snap.paused), "n": len(pos),
        "pos": _b64(pos.astype("<f4")), "slot": None if slot is None else _b64(np.asarray(slot).astype("<f4")),
        "state": _b64(state), "age": _b64(age.astype("<f4")),
        "group_err_m": [_num(e) for e in snap.group_err_m],
        "min_sep": min_sep,
        "conditions": dict(snap.conditions), "max_age_s": _num(snap.max_age_s),
    }
    return json.dumps(msg, separators=(",", ":"))


def phase_message(phase: str) -> str:
    """A ``frame`` with the phase only (no setpoint loop yet: discovery, preparation, landing)."""
    return json.dumps({"type": "frame", "phase": phase, "t_s": None, "stage": -1, "n": 0, "pos": None},
                      separators=(",", ":"))


def replay_data(grid: FlightGrid, plan: Mapping[str, Any], summary: Mapping[str, Any] | None, *,
                rate_hz: float = REPLAY_RATE_HZ) -> tuple[dict[str, Any], bytes]:
    """The replay of a flight log: ``(meta, data)``.

    ``data`` holds, for the kept ticks K (at most ``rate_hz`` per second of mission time, and
    every stage's deadline tick), float32 positions (K, N, 3) [m; mission NED], float32
    errors (K, N) [m], then uint8 alive (K, N), one block after the other.
    """
    t = grid.t_s
    keep = np.zeros(grid.ticks, dtype=bool)
    if grid.ticks:
        slot = np.floor((t - t[0]) * rate_hz).astype(np.int64)
        keep[0] = True
        keep[1:] = slot[1:] != slot[:-1]
        keep[-1] = True
    deadlines = stage_deadline_ticks(grid, plan)
    for k in deadlines:
        if k is not None:
            keep[k] = True
    idx = np.flatnonzero(keep)
    pos = grid.pos_ned_m[idx].astype("<f4")
    err = grid.err_m[idx].astype("<f4")
    alive = grid.alive[idx].astype(np.uint8)
    n = grid.uavs
    role_names = ["leader", "co_leader", "follower"]
    layout: dict[str, Any] = plan["layout"] if isinstance(plan.get("layout"), dict) else {}
    roles = layout.get("role") if isinstance(layout.get("role"), list) else [
        role_names[r] if 0 <= r < 3 else "?" for r in grid.role.tolist()]
    # the leader's path stands in for its route (the log keeps no reference)
    lead = grid.pos_ned_m[idx, 0]
    lead = lead[np.isfinite(lead).all(axis=1)]
    step = max(1, len(lead) // _ROUTE_POINTS)
    where = {int(k): int(np.searchsorted(idx, k)) for k in deadlines if k is not None}
    meta = {
        "type": "scene", "mode": "replay", "mission": plan.get("mission"), "n": n,
        "group": grid.group.astype(int).tolist(), "role": roles, "sysid": grid.sysid.astype(int).tolist(),
        "safety_radius_m": float(plan["safety_radius_m"]), "obstacles": plan.get("obstacles") or [],
        "route": np.round(lead[::step], 2).tolist(),
        "stages": [{"name": s["name"], "t_start": float(s["t_start"]), "t_deadline": float(s["t_deadline"]),
                    "targets": s.get("targets"),
                    "frame": where.get(k) if (k := deadlines[i]) is not None else None}
                   for i, s in enumerate(plan["stages"])],
        "duration_s": float(plan.get("duration_s") or (t[-1] if grid.ticks else 0.0)),
        "operator": False, "frames": int(idx.size),
        "t": np.round(t[idx], 3).tolist(), "stage_index": grid.stage[idx].astype(int).tolist(),
        "summary": summary,
    }
    return meta, pos.tobytes() + err.tobytes() + alive.tobytes()
