"""The JSON the bridge publishes: schema version 1 (sans-IO: values in, bytes out).

Every payload is a UTF-8 JSON object with ``"v": 1`` (:data:`SCHEMA_VERSION`, raised only
for incompatible changes; new optional fields may appear without a bump) and ``"time"``, the
ground station's wall-clock time [s since the Unix epoch] when the payload was made. Numbers
that are unknown (NaN: no position yet) are ``null``. Frames are MAVLink's: local NED in the
swarm's common frame [m, m/s], WGS-84 latitude/longitude [deg] and altitude [m, AMSL].

``<prefix>vehicle/<uav>/telemetry`` (QoS 0, rate-limited to ``telemetry_rate_hz``)::

    {"v": 1, "time": 1718000000.25, "uav": 3, "sysid": 4,
     "x": 12.0, "y": -3.5, "z": -20.0,            # position, common local NED [m]
     "vx": 1.2, "vy": 0.0, "vz": -0.1,            # velocity, NED [m/s]
     "lat": 47.3977419, "lon": 8.5455938, "alt": 508.0,   # WGS-84 [deg, deg, m AMSL]
     "mode": "GUIDED", "armed": true, "link_age_s": 0.04}

``uav`` is the swarm index (0 = leader; unique at any size), ``sysid`` the MAVLink system id
(``null`` if not given), ``link_age_s`` the ground-station seconds since the vehicle's last
position arrived.

``<prefix>swarm`` (QoS 0, same rate)::

    {"v": 1, "time": ..., "t_s": 42.5, "stage": 2, "stage_count": 5, "stage_name": "line",
     "progress": 0.4, "paused": false, "vehicles": 21,
     "group_err_m": [0.3, 1.2, 0.8], "min_separation_m": 4.1}

and, once the ground station has counted them, ``"link"``: the link's anomalies so far
(``{"bad_frames": 3, "duplicate_messages": 0, "intruder_messages": 12, "stale_dropped": 37, ...}``,
the fields of :class:`gcs_swarm.link.LinkAnomalies`).

``t_s`` is mission time [s], ``stage`` the 0-based stage index, ``progress`` the fraction
[0, 1] of the current stage's prescribed time elapsed, ``group_err_m[k]`` group k's formation
error [m] (index 0 = the leader's tracking error), ``min_separation_m`` the smallest distance
between any two vehicles [m].

``<prefix>event`` (QoS 1, never dropped to make room for telemetry)::

    {"v": 1, "time": ..., "seq": 7, "kind": "stage_start", "stage": 2, ...}

``kind`` is one of :class:`EventKind`; ``seq`` counts events from 0 per bridge; other fields
depend on the kind (stage, uav, reason, ...).

``<prefix>status`` (QoS 1, retained; the offline one is also the connection's last will)::

    {"v": 1, "time": ..., "state": "online", "swarm": "demo", "client_id": "gcs-swarm-1a2b3c4d"}
    {"v": 1, "time": ..., "state": "offline", "swarm": "demo", "client_id": "...",
     "reason": "shutdown"}      # or "connection lost"

In the last will ``time`` is when the connection was made (the broker sends the will later).

``<prefix>cmd/ack``: see :mod:`gcs_swarm.mqtt.commands`.
"""

from __future__ import annotations

import enum
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import PurePath
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "SCHEMA_VERSION",
    "EventKind",
    "SwarmState",
    "TelemetryBatch",
    "VehicleTelemetry",
    "dumps",
    "event_payload",
    "status_payload",
    "swarm_payload",
]

SCHEMA_VERSION = 1


class EventKind(enum.StrEnum):
    """The kinds of ``<prefix>event`` messages (new kinds may be added without a schema bump)."""

    FLEET_READY = "fleet_ready"
    ARMED = "armed"
    FORMED_UP = "formed_up"
    MISSION_START = "mission_start"
    STAGE_START = "stage_start"
    STAGE_END = "stage_end"
    NEXT_STAGE = "next_stage"
    VEHICLE_LOST = "vehicle_lost"
    VEHICLE_REJOINED = "vehicle_rejoined"
    FAILSAFE = "failsafe"
    PAUSED = "paused"
    RESUMED = "resumed"
    ABORT = "abort"
    MISSION_LOADED = "mission_loaded"
    MISSION_END = "mission_end"
    LANDED = "landed"
    RETURNED = "returned"
    READINESS = "readiness"
    FLEET_ACTION = "fleet_action"
    FLEET_ACTION_RESULT = "fleet_action_result"
    RTL_LAYERED = "rtl_layered"


def _num(x: float, ndigits: int) -> float | None:
    return round(x, ndigits) if math.isfinite(x) else None


def _jsonable(obj: Any, where: str) -> Any:
    """Plain JSON types from numpy scalars/arrays, enums, paths; NaN/inf -> None."""
    if obj is None or isinstance(obj, bool | str | int):
        return obj
    if isinstance(obj, enum.Enum):
        return obj.value
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, np.generic):
        return _jsonable(obj.item(), where)
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist(), where)
    if isinstance(obj, PurePath):
        return str(obj)
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v, f"{where}.{k}") for k, v in obj.items()}
    if isinstance(obj, Sequence | set | frozenset):
        return [_jsonable(v, f"{where}[{i}]") for i, v in enumerate(obj)]
    raise TypeError(f"{where}: cannot put a {type(obj).__name__} into JSON ({obj!r:.60})")


def dumps(obj: Mapping[str, Any], where: str = "payload") -> bytes:
    """Compact UTF-8 JSON of ``obj`` after :func:`_jsonable` (raises TypeError naming the field)."""
    return json.dumps(_jsonable(obj, where), separators=(",", ":"), allow_nan=False).encode()


def status_payload(state: str, *, time_s: float, swarm: str, client_id: str,
                   reason: str | None = None) -> bytes:
    """The retained ``<prefix>status`` payload (``state`` is ``"online"`` or ``"offline"``)."""
    body: dict[str, Any] = {"v": SCHEMA_VERSION, "time": round(time_s, 3), "state": state,
                            "swarm": swarm, "client_id": client_id}
    if reason is not None:
        body["reason"] = reason
    return dumps(body)


_EVENT_RESERVED = frozenset({"v", "time", "seq", "kind"})


def event_payload(kind: str | EventKind, fields: Mapping[str, Any], *, time_s: float, seq: int) -> bytes:
    """The ``<prefix>event`` payload; raises ValueError/TypeError naming a bad kind or field."""
    try:
        kind = EventKind(kind)
    except ValueError:
        raise ValueError(f"unknown event kind {kind!r} (expected one of "
                         f"{', '.join(k.value for k in EventKind)})") from None
    clash = _EVENT_RESERVED & set(fields)
    if clash:
        raise ValueError(f"event {kind.value}: field(s) {sorted(clash)} are reserved by the schema")
    body: dict[str, Any] = {"v": SCHEMA_VERSION, "time": round(time_s, 3), "seq": seq, "kind": kind.value}
    body.update(fields)
    return dumps(body, where=f"event {kind.value}")


def _vector(name: str, value: ArrayLike | None, n: int, dtype: type = np.float64) -> NDArray[Any] | None:
    if value is None:
        return None
    arr: NDArray[Any] = np.array(value, dtype=dtype)  # a copy: the caller may reuse its buffers next tick
    if arr.shape != (n,):
        raise ValueError(f"VehicleTelemetry.{name}: expected shape ({n},), got {arr.shape}")
    return arr


@dataclass(frozen=True)
class VehicleTelemetry:
    """A fleet snapshot the control loop has each tick, published per vehicle.

    Build one per tick (it is cheap: it only checks shapes); the bridge copies it only when
    telemetry is due and makes JSON only for what it actually publishes.

    Attributes
    ----------
    pos_ned_m : array_like, shape (N, 3)
        Positions in the common local NED frame [m].
    vel_ned_mps : array_like, shape (N, 3)
        Velocities, NED [m/s].
    mode : sequence of str, length N
        Flight mode names from HEARTBEAT (``""`` when unknown).
    armed : array_like of bool, shape (N,)
    link_age_s : array_like, shape (N,)
        Ground-station seconds since each vehicle's last position sample (``FleetTelemetry.rx_age_s``).
    uav : array_like of int, shape (N,), optional
        Swarm indices (default ``0 .. N-1``); give it to publish a subset of the fleet.
    sysid : array_like of int, shape (N,), optional
        MAVLink system ids.
    lat_deg, lon_deg, alt_m : array_like, shape (N,), optional
        WGS-84 position [deg, deg, m AMSL]. If absent and ``origin_lla`` is given they are
        computed from ``pos_ned_m`` (only when published).
    origin_lla : (float, float, float), optional
        The common NED frame's origin: latitude, longitude [deg], altitude [m AMSL].
    """

    pos_ned_m: ArrayLike
    vel_ned_mps: ArrayLike
    mode: Sequence[str]
    armed: ArrayLike
    link_age_s: ArrayLike
    uav: ArrayLike | None = None
    sysid: ArrayLike | None = None
    lat_deg: ArrayLike | None = None
    lon_deg: ArrayLike | None = None
    alt_m: ArrayLike | None = None
    origin_lla: tuple[float, float, float] | None = None

    @classmethod
    def from_fleet_state(cls, state: Any, *, sysid: ArrayLike | None = None,
                         origin_lla: tuple[float, float, float] | None = None) -> VehicleTelemetry:
        """From a :class:`gcs_swarm.link.FleetTelemetry` (or anything with the same attributes)."""
        return cls(pos_ned_m=state.pos_ned_m, vel_ned_mps=state.vel_ned_mps, mode=state.mode,
                   armed=state.armed, link_age_s=state.rx_age_s, sysid=sysid, origin_lla=origin_lla)

    def freeze(self) -> TelemetryBatch:
        """Check shapes and copy the arrays into a :class:`TelemetryBatch` (raises ValueError)."""
        pos = np.array(self.pos_ned_m, dtype=np.float64)
        if pos.ndim != 2 or pos.shape[1] != 3:
            raise ValueError(f"VehicleTelemetry.pos_ned_m: expected shape (N, 3), got {pos.shape}")
        n = pos.shape[0]
        vel = np.array(self.vel_ned_mps, dtype=np.float64)
        if vel.shape != (n, 3):
            raise ValueError(f"VehicleTelemetry.vel_ned_mps: expected shape ({n}, 3), got {vel.shape}")
        mode = tuple(self.mode)
        if len(mode) != n:
            raise ValueError(f"VehicleTelemetry.mode: expected {n} names, got {len(mode)}")
        armed = _vector("armed", self.armed, n, bool)
        age = _vector("link_age_s", self.link_age_s, n)
        uav = _vector("uav", self.uav, n, np.int64)
        sysid = _vector("sysid", self.sysid, n, np.int64)
        geo = [_vector(k, getattr(self, k), n) for k in ("lat_deg", "lon_deg", "alt_m")]
        if any(g is None for g in geo) and not all(g is None for g in geo):
            raise ValueError("VehicleTelemetry: give all of lat_deg, lon_deg, alt_m or none")
        return TelemetryBatch(pos=pos, vel=vel, mode=mode, armed=armed, age=age,  # type: ignore[arg-type]
                              uav=uav if uav is not None else np.arange(n),
                              sysid=sysid, geo=None if geo[0] is None else np.stack(geo, axis=1),  # type: ignore[arg-type]
                              origin_lla=self.origin_lla)


@dataclass
class TelemetryBatch:
    """One frozen snapshot waiting to be published, one message per vehicle (built lazily).

    ``start`` is the first vehicle not yet published or dropped; the outbox advances it.
    """

    pos: NDArray[np.float64]
    vel: NDArray[np.float64]
    mode: tuple[str, ...]
    armed: NDArray[np.bool_]
    age: NDArray[np.float64]
    uav: NDArray[np.int64]
    sysid: NDArray[np.int64] | None
    geo: NDArray[np.float64] | None
    origin_lla: tuple[float, float, float] | None
    time_s: float = 0.0
    start: int = 0
    _rows: list[Any] | None = field(default=None, repr=False)

    def __len__(self) -> int:
        return int(self.pos.shape[0]) - self.start

    def _materialize(self) -> list[Any]:
        # tolist() once per batch: per-vehicle indexing of numpy arrays is ~10x slower.
        geo = self.geo
        if geo is None and self.origin_lla is not None:
            import pymap3d

            lat0, lon0, alt0 = self.origin_lla
            lat, lon, h = pymap3d.ned2geodetic(self.pos[:, 0], self.pos[:, 1], self.pos[:, 2],
                                               lat0, lon0, alt0)
            geo = np.stack([lat, lon, h], axis=1)
        n = self.pos.shape[0]
        nan3 = [math.nan] * 3
        return [self.uav.tolist(), self.sysid.tolist() if self.sysid is not None else [None] * n,
                self.pos.tolist(), self.vel.tolist(), geo.tolist() if geo is not None else [nan3] * n,
                self.mode, self.armed.tolist(), self.age.tolist()]

    def pop(self) -> tuple[int, bytes]:
        """The next vehicle's ``(uav, payload)``; advances :attr:`start`."""
        if self._rows is None:
            self._rows = self._materialize()
        uav, sysid, pos, vel, geo, mode, armed, age = self._rows
        i = self.start
        self.start += 1
        p, v, g = pos[i], vel[i], geo[i]
        body = {"v": SCHEMA_VERSION, "time": round(self.time_s, 3), "uav": uav[i], "sysid": sysid[i],
                "x": _num(p[0], 3), "y": _num(p[1], 3), "z": _num(p[2], 3),
                "vx": _num(v[0], 3), "vy": _num(v[1], 3), "vz": _num(v[2], 3),
                "lat": _num(g[0], 7), "lon": _num(g[1], 7), "alt": _num(g[2], 3),
                "mode": mode[i], "armed": armed[i], "link_age_s": _num(age[i], 3)}
        return uav[i], json.dumps(body, separators=(",", ":")).encode()


@dataclass(frozen=True)
class SwarmState:
    """The swarm as a whole, published on ``<prefix>swarm``.

    Attributes
    ----------
    stage : int
        Current stage, 0-based (-1 before the first stage).
    progress : float
        Fraction [0, 1] of the current stage's prescribed time elapsed.
    group_err_m : array_like, shape (G + 1,)
        Formation error of each group [m]; index 0 is the leader's tracking error.
    min_separation_m : float
        Smallest distance between any two vehicles [m] (NaN if unknown).
    t_s : float
        Mission time [s].
    stage_name : str, optional
    stage_count : int, optional
    paused : bool
        True while a ``pause`` command holds the swarm.
    vehicles : int, optional
        Number of vehicles flying.
    link : mapping of str to int, optional
        The link's anomaly counters (``LinkAnomalies.as_dict()``); published as ``"link"``.
    """

    stage: int
    progress: float
    group_err_m: ArrayLike
    min_separation_m: float
    t_s: float = math.nan
    stage_name: str | None = None
    stage_count: int | None = None
    paused: bool = False
    vehicles: int | None = None
    link: Mapping[str, int] | None = None


def swarm_payload(state: SwarmState, *, time_s: float) -> bytes:
    """The ``<prefix>swarm`` payload."""
    err = np.asarray(state.group_err_m, dtype=np.float64)
    if err.ndim != 1:
        raise ValueError(f"SwarmState.group_err_m: expected shape (G + 1,), got {err.shape}")
    body: dict[str, Any] = {"v": SCHEMA_VERSION, "time": round(time_s, 3), "t_s": _num(float(state.t_s), 3),
            "stage": int(state.stage), "stage_count": state.stage_count, "stage_name": state.stage_name,
            "progress": _num(float(state.progress), 4), "paused": bool(state.paused),
            "vehicles": state.vehicles, "group_err_m": [_num(e, 3) for e in err.tolist()],
            "min_separation_m": _num(float(state.min_separation_m), 3)}
    if state.link is not None:
        body["link"] = {str(k): int(v) for k, v in state.link.items()}
    return dumps(body, where="SwarmState")
