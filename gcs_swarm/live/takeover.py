"""Take over an airborne fleet after a ground-station crash: the record a flight leaves, the state
its log ends in, and which vehicle is which.

Every ``gcs-swarm fly --log DIR`` writes ``DIR/takeover.json`` (:class:`TakeoverRecord`) once the
fleet is prepared and its GCS-loss failsafe set, and again at the first step of each mission (the
slot assignment is made there, from where the vehicles are). It holds what a second ground
station cannot learn from the vehicles themselves:

* the mission flown (its name and a SHA-256 of its validated contents), and the loop delay it
  was re-planned for;
* the frames: the common NED frame's WGS-84 origin and the mission frame's offset in it [m], so
  that positions in the log mean the same after the takeover;
* per uav: system and component id, the link it was reached on, the autopilot, its hardware id
  (AUTOPILOT_VERSION ``uid`` / ``uid2``) and its EKF origin;
* the controller's slot assignment (``perm``);
* the GCS-loss failsafe parameters each vehicle had *before* the first flight touched them (the
  values a landing restores);
* the flight's safety settings (:data:`SAFETY_SETTINGS`: the GCS-loss action and timeout, the
  landing timeout, what to do on exit), which the takeover flies with unless told otherwise.

``gcs-swarm fly MISSION --resume DIR`` (:class:`gcs_swarm.live.MissionRunner` with
``FlyOptions.resume_from``) then:

1. reads the record and the last complete tick of ``flight.csv`` (:func:`last_state`: the mission
   time, the stage and every uav's position then, in the mission frame);
2. discovers the fleet and matches every recorded uav to a vehicle (:func:`match_vehicles`): by
   hardware id where the record has one that tells the vehicles apart, else by (link, system id),
   else by system id; a vehicle that answers at a recorded system id with *another* hardware id is
   refused, by name (another airframe on that id), and so is one whose EKF origin moved by more
   than :data:`ORIGIN_MOVED_M` (it rebooted or reset its EKF: the log's positions no longer apply);
3. refuses unless every vehicle is armed and airborne (``--then continue``), naming those that are
   not; ``--then home`` brings home those that are;
4. streams a hold where each vehicle is, inside the collision guard, and takes each back into
   GUIDED / OFFBOARD, whatever its own failsafe had switched it to (BRAKE, LAND, RTL, HOLD);
5. ``continue``: forms up on the positions of the last logged tick and runs the mission clock from
   that tick's time, ramped up from rest as after an operator's pause (the swarm had stopped);
   ``home``: forms up on the launch grid at the mission altitude and lands.

Choices, and why:

* Positions at the last logged tick rather than the controller's slots at that time: they are
  where the formation actually was (within its error then), and flying back onto them makes the
  resumed flight start from a state the original flight had.
* The mission clock resumes with the pause ramp (:meth:`gcs_swarm.flight.policy.ControlPolicy.resume`):
  the swarm stood still after the crash, and a clock that jumped to cruise speed would saturate
  every vehicle at once. The mission ends half a ramp later than it would have.
* The failsafe's "previous" values are the record's, not what the vehicles hold now (that is the
  crashed ground station's setting): the landing restores what the operator had.
* The resumed flight writes a log of its own (``DIR/resume-K`` unless ``--log`` says where),
  never over the crashed flight's, and a takeover record of its own, so it can be taken over too.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pymap3d

from ..errors import FlightError, FlightLogError
from ..flightlog import FLIGHT_CSV, flight_grid, read_flight, read_plan
from ..mission import Mission

__all__ = ["ORIGIN_MOVED_M", "SAFETY_SETTINGS", "TAKEOVER_JSON", "Found", "LastState", "TakeoverError", "TakeoverRecord",
           "TakeoverVehicle", "flying_mask", "last_state", "match_vehicles", "mission_digest", "next_resume_dir",
           "read_takeover", "write_takeover"]

TAKEOVER_JSON = "takeover.json"
_FORMAT = "gcs-swarm takeover 1"

#: The FlyOptions a takeover carries over from the flight it takes over (its record's
#: ``safety``), with the values each may take (a kind of number, or the choices) and how the
#: operator reads it. A record written before they were kept has none: the takeover's own apply.
SAFETY_SETTINGS: dict[str, tuple[type | tuple[str, ...], str]] = {
    "gcs_loss": (("land", "rtl", "off", "keep"), "GCS-loss action (--gcs-loss)"),
    "gcs_loss_timeout_s": (float, "GCS-loss timeout (--gcs-loss-timeout)"),
    "land_timeout_s": (float, "landing timeout (--land-timeout)"),
    "on_exit": (("land", "hold"), "on exit (--on-exit)"),
}
#: A vehicle's EKF origin this far [m] from the recorded one means it rebooted or reset its EKF.
ORIGIN_MOVED_M = 1.0


class TakeoverError(FlightError):
    """A takeover record or flight log that cannot be resumed from, naming the file and field."""


def mission_digest(mission: Mission) -> str:
    """SHA-256 of the mission's validated contents (its spec; not the file's bytes, so comments
    and key order do not count)."""
    data = mission.spec.model_dump(mode="json")
    return hashlib.sha256(json.dumps(data, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


@dataclass(frozen=True)
class TakeoverVehicle:
    """One uav of the record."""

    uav: int
    sysid: int
    compid: int
    link: str
    autopilot: str  # "ardupilot" / "px4"
    hardware_id: str  # AUTOPILOT_VERSION uid (hex) or uid2; "" when the vehicle never said
    origin: tuple[float, float, float] | None  # its GPS_GLOBAL_ORIGIN (lat deg, lon deg, alt m)
    failsafe_before: dict[str, float]  # its GCS-loss parameters before the flight set them
    ground_z_m: float  # where it stood before take-off [m, down; mission NED]


@dataclass(frozen=True)
class TakeoverRecord:
    """What a flight leaves for a ground station that takes it over (see the module docstring)."""

    mission_name: str
    mission_sha256: str
    loop_latency_s: float
    common_origin: tuple[float, float, float]  # the common NED frame's WGS-84 origin
    offset_ned_m: tuple[float, float, float]  # the mission frame's origin in the common frame [m]
    vehicles: tuple[TakeoverVehicle, ...]
    perm: tuple[int, ...] | None  # the controller's slot assignment (None before the mission)
    flight_log: str  # the flight.csv's directory, relative to the record's (a later mission's)
    signing: str
    safety: dict[str, Any] = field(default_factory=dict)  # the flight's SAFETY_SETTINGS

    def to_json(self) -> dict[str, Any]:
        return {
            "format": _FORMAT,
            "mission": {"name": self.mission_name, "sha256": self.mission_sha256,
                        "loop_latency_s": self.loop_latency_s},
            "frame": {"common_origin": list(self.common_origin), "offset_ned_m": list(self.offset_ned_m)},
            "vehicles": [{"uav": v.uav, "sysid": v.sysid, "compid": v.compid, "link": v.link,
                          "autopilot": v.autopilot, "hardware_id": v.hardware_id,
                          "origin": list(v.origin) if v.origin is not None else None,
                          "failsafe_before": v.failsafe_before, "ground_z_m": v.ground_z_m}
                         for v in self.vehicles],
            "perm": list(self.perm) if self.perm is not None else None,
            "flight_log": self.flight_log,
            "signing": self.signing,
            "safety": dict(self.safety),
        }


def write_takeover(log_dir: str | os.PathLike[str], record: TakeoverRecord) -> Path:
    """Write ``log_dir/takeover.json`` atomically (a crash mid-write leaves the previous one)."""
    path = Path(log_dir) / TAKEOVER_JSON
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(record.to_json(), indent=1) + "\n", encoding="utf-8")
    os.replace(tmp, path)
    return path


def _get(data: Mapping[str, Any], key: str, kind: type | tuple[type, ...], path: Path, where: str) -> Any:
    if not isinstance(data, Mapping) or key not in data:
        raise TakeoverError(f"{path}: field {where}{key} is missing")
    value = data[key]
    if (isinstance(value, bool) and kind is not bool) or not isinstance(value, kind):
        raise TakeoverError(f"{path}: field {where}{key} = {value!r} is not {_kind_name(kind)}")
    return value


def _kind_name(kind: type | tuple[type, ...]) -> str:
    kinds = kind if isinstance(kind, tuple) else (kind,)
    return " or ".join({"int": "an integer", "float": "a number", "str": "a string", "list": "a list",
                        "dict": "a mapping", "NoneType": "null"}.get(k.__name__, k.__name__) for k in kinds)


def _point(value: Any, path: Path, where: str) -> tuple[float, float, float]:
    if not (isinstance(value, list) and len(value) == 3
            and all(isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) for x in value)):
        raise TakeoverError(f"{path}: field {where} = {value!r} is not three finite numbers")
    return (float(value[0]), float(value[1]), float(value[2]))


def read_takeover(log_dir: str | os.PathLike[str]) -> TakeoverRecord:
    """Read and check ``log_dir/takeover.json``.

    Raises
    ------
    TakeoverError
        No record (a log written before takeover records existed, or a flight that never got
        its fleet prepared), not JSON, or a field missing or of the wrong kind, naming it.
    """
    path = Path(log_dir) / TAKEOVER_JSON
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise TakeoverError(f"{path}: no takeover record: this log's flight never got its fleet prepared, "
                            "or was written by a ground station without --resume support") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise TakeoverError(f"{path}: not a readable takeover record ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != _FORMAT:
        got = data.get("format") if isinstance(data, dict) else data
        raise TakeoverError(f"{path}: field format = {got!r}, expected {_FORMAT!r}")
    mission = _get(data, "mission", dict, path, "")
    frame = _get(data, "frame", dict, path, "")
    vehicles = []
    for k, v in enumerate(_get(data, "vehicles", list, path, "")):
        w = f"vehicles[{k}]."
        origin = _get(v, "origin", (list, type(None)), path, w)
        before = _get(v, "failsafe_before", dict, path, w)
        for name, value in before.items():
            if not (isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)):
                raise TakeoverError(f"{path}: field {w}failsafe_before.{name} = {value!r} is not a number")
        uav = _get(v, "uav", int, path, w)
        if uav != k:
            raise TakeoverError(f"{path}: field {w}uav = {uav!r}, expected {k} (the vehicles in uav order)")
        ground = _get(v, "ground_z_m", (int, float), path, w)
        if not math.isfinite(ground):
            raise TakeoverError(f"{path}: field {w}ground_z_m = {ground!r} is not a finite number")
        sysid = _get(v, "sysid", int, path, w)
        if not 1 <= sysid <= 255:
            raise TakeoverError(f"{path}: field {w}sysid = {sysid!r} is not a MAVLink system id (1-255)")
        vehicles.append(TakeoverVehicle(
            uav=uav, sysid=sysid, compid=_get(v, "compid", int, path, w), link=_get(v, "link", str, path, w),
            autopilot=_get(v, "autopilot", str, path, w), hardware_id=_get(v, "hardware_id", str, path, w),
            origin=_point(origin, path, w + "origin") if origin is not None else None,
            failsafe_before={str(n): float(x) for n, x in before.items()}, ground_z_m=float(ground)))
    if not vehicles:
        raise TakeoverError(f"{path}: field vehicles is empty")
    perm = _get(data, "perm", (list, type(None)), path, "")
    if perm is not None and sorted(perm) != list(range(len(vehicles))):
        raise TakeoverError(f"{path}: field perm = {perm!r} is not a permutation of 0..{len(vehicles) - 1}")
    latency = _get(mission, "loop_latency_s", (int, float), path, "mission.")
    if not (math.isfinite(latency) and latency >= 0):
        raise TakeoverError(f"{path}: field mission.loop_latency_s = {latency!r} is not a number >= 0")
    return TakeoverRecord(
        mission_name=_get(mission, "name", str, path, "mission."),
        mission_sha256=_get(mission, "sha256", str, path, "mission."),
        loop_latency_s=float(latency),
        common_origin=_point(_get(frame, "common_origin", list, path, "frame."), path, "frame.common_origin"),
        offset_ned_m=_point(_get(frame, "offset_ned_m", list, path, "frame."), path, "frame.offset_ned_m"),
        vehicles=tuple(vehicles), perm=tuple(int(p) for p in perm) if perm is not None else None,
        flight_log=_get(data, "flight_log", str, path, ""), signing=_get(data, "signing", str, path, ""),
        safety=_safety(data.get("safety", {}), path))


def _safety(data: Any, path: Path) -> dict[str, Any]:
    """The record's ``safety`` (:data:`SAFETY_SETTINGS`), checked field by field."""
    if not isinstance(data, Mapping):
        raise TakeoverError(f"{path}: field safety = {data!r} is not a mapping")
    out: dict[str, Any] = {}
    for name, value in data.items():
        if name not in SAFETY_SETTINGS:
            raise TakeoverError(f"{path}: field safety.{name} is not a setting a takeover carries over "
                                f"({', '.join(SAFETY_SETTINGS)})")
        kind = SAFETY_SETTINGS[name][0]
        if isinstance(kind, tuple):
            if value not in kind:
                raise TakeoverError(f"{path}: field safety.{name} = {value!r} is not one of {', '.join(kind)}")
        elif isinstance(value, bool) or not isinstance(value, int | float) or not (math.isfinite(value) and value > 0):
            raise TakeoverError(f"{path}: field safety.{name} = {value!r} is not a positive number [s]")
        out[name] = float(value) if kind is float else value
    return out


@dataclass(frozen=True)
class LastState:
    """The last complete tick of a flight log (every uav has a row there)."""

    t_mission_s: float
    stage: int  # index into the plan's stages (-1: before the first)
    stage_name: str
    pos_ned_m: np.ndarray  # (N, 3) [m; mission NED]
    alive: np.ndarray  # (N,) bool: flown at that tick
    ticks: int  # ticks in the log
    notes: tuple[str, ...]  # e.g. a last line cut short


def last_state(log_dir: str | os.PathLike[str], n: int) -> LastState:
    """The mission time, stage and positions of the last tick of ``log_dir/flight.csv`` at which all
    ``n`` uavs have a finite position (the recorder writes a tick's rows together, but a crash can
    cut a write short).

    Raises
    ------
    TakeoverError
        No flight.csv / plan.json, no rows, or no complete tick (naming the file).
    """
    log_dir = Path(log_dir)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            plan = read_plan(log_dir)
            rows = read_flight(log_dir, plan=plan)
        except FlightLogError as exc:
            raise TakeoverError(f"cannot resume from {log_dir}: {exc}") from None
    notes = tuple(str(w.message) for w in caught)
    if rows.size == 0:
        raise TakeoverError(f"{log_dir / FLIGHT_CSV}: no rows: the mission had not started (nothing to "
                            "continue; use --then home)")
    grid = flight_grid(rows, plan, path=log_dir / FLIGHT_CSV)
    if grid.pos_ned_m.shape[1] != n:
        raise TakeoverError(f"{log_dir / FLIGHT_CSV}: {grid.pos_ned_m.shape[1]} uavs, the mission has {n}")
    complete = np.flatnonzero(np.isfinite(grid.pos_ned_m).all(axis=(1, 2)))
    if complete.size == 0:
        raise TakeoverError(f"{log_dir / FLIGHT_CSV}: no tick has a position for every uav")
    k = int(complete[-1])
    stage = int(grid.stage[k])
    names = [str(s["name"]) for s in plan["stages"]]
    return LastState(t_mission_s=float(grid.t_s[k]), stage=stage, stage_name=names[stage] if stage >= 0 else "",
                     pos_ned_m=grid.pos_ned_m[k].copy(), alive=grid.alive[k].copy(), ticks=grid.ticks, notes=notes)


@dataclass(frozen=True)
class Found:
    """A discovered vehicle as :func:`match_vehicles` sees it."""

    name: str
    sysid: int
    compid: int
    link: str
    hardware_id: str  # "" when it has not said (yet)
    origin: tuple[float, float, float] | None


def _origin_distance_m(a: tuple[float, float, float], b: tuple[float, float, float]) -> float:
    """How far EKF origin ``b`` (lat, lon [deg], alt [m]; WGS-84) is from ``a`` [m]."""
    n, e, d = pymap3d.geodetic2ned(b[0], b[1], b[2], a[0], a[1], a[2])
    return math.sqrt(n * n + e * e + d * d)


def match_vehicles(record: TakeoverRecord, found: Sequence[Found]) -> tuple[list[int], list[str]]:
    """Which discovered vehicle is each recorded uav: ``order[i]`` is the index in ``found`` of uav
    ``i``; and notes for the operator (vehicles matched without a hardware id).

    A uav is matched by its hardware id when the record's ids tell the vehicles apart (real
    flight controllers; ArduPilot SITL instances may all report the same one), else by (link,
    system id, component id), else by (system id, component id) when that is unique.

    Raises
    ------
    TakeoverError
        Every problem at once: a recorded uav with no vehicle (or several), a vehicle at a recorded
        system id with another hardware id, an EKF origin moved by more than ORIGIN_MOVED_M.
    """
    ids = [v.hardware_id for v in record.vehicles]
    by_uid = all(ids) and len(set(ids)) == len(ids)
    problems: list[str] = []
    notes: list[str] = []
    order: list[int] = []
    taken: set[int] = set()
    for rv in record.vehicles:
        who = f"uav {rv.uav} (sysid {rv.sysid}" + (f", uid {rv.hardware_id}" if rv.hardware_id else "") + ")"
        same_id = [k for k, f in enumerate(found) if f.sysid == rv.sysid and f.compid == rv.compid and k not in taken]
        if by_uid:
            cands = [k for k in same_id if found[k].hardware_id == rv.hardware_id]
            if not cands:
                cands = [k for k, f in enumerate(found) if f.hardware_id == rv.hardware_id and k not in taken]
            if not cands:
                silent = [k for k in same_id if not found[k].hardware_id]
                if len(silent) > 1:
                    silent = [k for k in silent if found[k].link == rv.link]
                if len(silent) == 1:
                    cands = silent
                    notes.append(f"{found[cands[0]].name} did not report its hardware id: taken as {who} by its system id")
                elif same_id:  # someone answers at that system id, with another hardware id
                    others = ", ".join(f"{found[k].name} reports uid {found[k].hardware_id}" for k in same_id[:3])
                    problems.append(f"{who}: {others}: another flight controller at that system id")
                    continue
        else:
            cands = [k for k in same_id if found[k].link == rv.link] or same_id
        if not cands:
            problems.append(f"{who}: no such vehicle among the {len(found)} discovered")
            continue
        if len(cands) > 1:
            problems.append(f"{who}: {len(cands)} vehicles could be it ({', '.join(found[k].name for k in cands[:5])})")
            continue
        k = cands[0]
        f = found[k]
        if rv.hardware_id and f.hardware_id and f.hardware_id != rv.hardware_id:
            problems.append(f"{who}: {f.name} reports uid {f.hardware_id}: another flight controller at that "
                            "system id")
            continue
        if rv.origin is not None and f.origin is not None:
            moved = _origin_distance_m(rv.origin, f.origin)
            if moved > ORIGIN_MOVED_M:
                problems.append(f"{who}: {f.name}'s EKF origin moved {moved:.1f} m since the flight (it rebooted "
                                "or reset its EKF): the log's positions do not apply to it")
                continue
        taken.add(k)
        order.append(k)
    if problems:
        raise TakeoverError(f"cannot take the fleet over ({len(problems)} problem(s)): " + "; ".join(problems[:10]))
    return order, notes


def flying_mask(ground_z_m: Any, pos_z_m: Any, armed: Any, names: Sequence[str], *, then: str,
                airborne_m: float = 1.0) -> tuple[np.ndarray, str | None]:
    """Who of a fleet taken over is flying: armed and more than ``airborne_m`` above its ground
    (``ground_z_m``, ``pos_z_m`` [m, down; mission NED], per uav). Returns the mask and a note for
    the operator (None when all fly).

    Raises
    ------
    FlightError
        ``then == "continue"`` and one is not flying (a formation cannot be continued without
        it), or nobody is flying at all; naming each with why.
    """
    up_m = np.asarray(ground_z_m, dtype=np.float64) - np.asarray(pos_z_m, dtype=np.float64)
    armed = np.asarray(armed, dtype=bool)
    flying = armed & (up_m > airborne_m)
    if flying.all():
        return flying, None
    down = np.flatnonzero(~flying)
    why = ", ".join(f"uav {i} {names[i]} (" + ("disarmed" if not armed[i] else f"{up_m[i]:.1f} m above its ground")
                    + ")" for i in down[:10])
    if then == "continue":
        raise FlightError(f"cannot continue the mission: {down.size} of {flying.size} vehicle(s) are not "
                          f"flying: {why}; --then home brings the others home and lands them")
    if not flying.any():
        raise FlightError(f"nothing to bring home: no vehicle is flying: {why}")
    return flying, f"{down.size} vehicle(s) not flying are left where they are: {why}"


def next_resume_dir(log_dir: str | os.PathLike[str]) -> Path:
    """``log_dir/resume-K`` for the first K from 1 not taken: the resumed flight's own log."""
    base = Path(log_dir)
    k = 1
    while (base / f"resume-{k}").exists():
        k += 1
    return base / f"resume-{k}"
