"""Reading a flight log back: plan.json and flight.csv checked, with errors naming file, line and
column; the rows reshaped into ``(ticks, uavs)`` arrays (:class:`FlightGrid`)."""

from __future__ import annotations

import csv
import io
import json
import math
import os
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import FlightLogError
from .format import (
    _FORBIDDEN_IN_NAMES,
    _REQUIRED,
    _ROLE_NAMES,
    COLUMNS,
    FLIGHT_CSV,
    NO_STAGE,
    PLAN_JSON,
)

__all__ = ["FlightGrid", "flight_grid", "read_flight", "read_plan"]


def _require(cond: bool, message: str, path: Path, field: str) -> None:
    if not cond:
        raise FlightLogError(message, path=str(path), column=field)


def _is_number(x: object) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def read_plan(log_dir: str | os.PathLike[str]) -> dict[str, Any]:
    """Read and check ``log_dir/plan.json``.

    Checks the fields the summary and the plots use: ``safety_radius_m``, ``max_accel_mps2``,
    ``max_speed_mps``, ``spacing_m`` (numbers), ``obstacles`` (a list, may be absent) and
    ``stages`` (each with ``name``, ``t_start``, ``t_deadline`` and ``targets``, one ``[n, e, d]``
    per uav, the same count in every stage).

    Raises
    ------
    FlightLogError
        The file is missing, is not JSON (with the line and column), or a field is missing or
        of the wrong type (with the field path, e.g. ``stages[1].t_deadline``).
    """
    path = Path(log_dir) / PLAN_JSON
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FlightLogError("file not found (a flight log needs the plan written by the "
                             "recorder)", path=str(path)) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise FlightLogError(f"cannot read: {exc}", path=str(path)) from exc
    try:
        plan = json.loads(text)
    except json.JSONDecodeError as exc:
        raise FlightLogError(f"not valid JSON: {exc.msg} (column {exc.colno})",
                             path=str(path), line=exc.lineno) from None
    _require(isinstance(plan, dict), f"expected a JSON object, got {type(plan).__name__}", path, "")
    for key in ("safety_radius_m", "max_accel_mps2", "max_speed_mps", "spacing_m"):
        _require(key in plan, "missing", path, key)
        _require(_is_number(plan[key]), f"must be a finite number, got {plan[key]!r}", path, key)
    obstacles = plan.setdefault("obstacles", [])
    _require(isinstance(obstacles, list), f"must be a list, got {type(obstacles).__name__}", path, "obstacles")
    for i, ob in enumerate(obstacles):
        _check_obstacle(ob, path, f"obstacles[{i}]")
    stages = plan.get("stages")
    _require(isinstance(stages, list), "missing or not a list", path, "stages")
    n_targets: int | None = None
    if isinstance(plan.get("layout"), dict) and isinstance(plan["layout"].get("role"), list):
        n_targets = len(plan["layout"]["role"])
    seen: set[str] = set()
    for i, st in enumerate(stages):
        where = f"stages[{i}]"
        _require(isinstance(st, dict), "must be an object", path, where)
        for key in ("name", "t_start", "t_deadline", "targets"):
            _require(key in st, "missing", path, f"{where}.{key}")
        name = st["name"]
        _require(isinstance(name, str) and name != "" and name != NO_STAGE
                 and not any(ch in name for ch in _FORBIDDEN_IN_NAMES),
                 f"must be a non-empty name without commas, quotes or line breaks, got {name!r}",
                 path, f"{where}.name")
        _require(name not in seen, f"duplicate stage name {name!r}", path, f"{where}.name")
        seen.add(name)
        for key in ("t_start", "t_deadline"):
            _require(_is_number(st[key]), f"must be a finite number, got {st[key]!r}", path, f"{where}.{key}")
        _require(st["t_deadline"] >= st["t_start"],
                 f"t_deadline {st['t_deadline']} is before t_start {st['t_start']}", path, f"{where}.t_deadline")
        targets = st["targets"]
        ok = isinstance(targets, list) and all(
            isinstance(p, list) and len(p) == 3 and all(_is_number(v) for v in p) for p in targets)
        _require(ok, "must be a list of [n, e, d] numbers, one per uav", path, f"{where}.targets")
        if n_targets is None:
            n_targets = len(targets)
        _require(len(targets) == n_targets,
                 f"has {len(targets)} targets, expected {n_targets} (one per uav)", path, f"{where}.targets")
    return plan


def _check_obstacle(ob: object, path: Path, where: str) -> None:
    _require(isinstance(ob, dict), "must be an object", path, where)
    assert isinstance(ob, dict)
    kind = ob.get("type")
    _require(kind in ("sphere", "cylinder"), f"type must be 'sphere' or 'cylinder', got {kind!r}",
             path, f"{where}.type")
    c = ob.get("center_ned_m")
    need = 3 if kind == "sphere" else (2, 3)
    ok = isinstance(c, list) and all(_is_number(v) for v in c) and (
        len(c) == need if isinstance(need, int) else len(c) in need)
    _require(ok, f"must be a list of {need if isinstance(need, int) else '2 or 3'} numbers, got {c!r}",
             path, f"{where}.center_ned_m")
    r = ob.get("radius_m")
    _require(_is_number(r) and float(r) >= 0, f"must be a number >= 0, got {r!r}", path,  # type: ignore[arg-type]
             f"{where}.radius_m")
    for key in ("top_down_m", "bottom_down_m"):
        if ob.get(key) is not None:
            _require(_is_number(ob[key]), f"must be a number or null, got {ob[key]!r}", path, f"{where}.{key}")
    # A cylinder stands on the ground and goes on into it (the mission's obstacles, and what the
    # controller's repulsion avoids, :class:`gcs_swarm.control.ObstacleSet`): a bottom at or below
    # the start level (down >= 0) is that ground; a floating cylinder is no obstacle we fly around.
    bottom = ob.get("bottom_down_m")
    _require(bottom is None or float(bottom) >= 0.0,
             f"a cylinder stands on the ground: bottom_down_m must be >= 0 (at or below the start "
             f"level) or null, got {bottom!r}", path, f"{where}.bottom_down_m")


def _csv_dtype(name: str, stage_width: int) -> str:
    if name in ("tick", "uav"):
        return "i8"
    if name in ("sysid", "group"):
        return "i4"
    if name in ("alive", "saturated"):
        return "i1"
    if name == "role":
        return "U9"  # one more than the longest role, so a longer (bad) value is caught
    if name == "stage":
        return f"U{stage_width}"
    return "f8"


def _diagnose_csv(path: Path, raw: bytes, header: list[str], used: Sequence[str],
                  stage_width: int) -> FlightLogError:
    """Find the first bad field of ``text`` the slow way (only called after a fast read failed)."""
    index = {name: header.index(name) for name in used}
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        return FlightLogError(f"not UTF-8 text (byte 0x{raw[exc.start]:02x})", path=str(path),
                              line=raw.count(b"\n", 0, exc.start) + 1)
    reader = csv.reader(io.StringIO(text))
    next(reader, None)
    for lineno, fields in enumerate(reader, start=2):
        if len(fields) != len(header):
            return FlightLogError(f"expected {len(header)} comma-separated fields, found {len(fields)}",
                                  path=str(path), line=lineno)
        for name, j in index.items():
            value = fields[j]
            kind = _csv_dtype(name, stage_width)
            try:
                if kind.startswith("i"):
                    int(value)
                elif kind == "f8":
                    float(value)
            except ValueError:
                what = "an integer" if kind.startswith("i") else "a number"
                return FlightLogError(f"{value!r} is not {what}", path=str(path), line=lineno, column=name)
    return FlightLogError("cannot be parsed", path=str(path))


def read_flight(log_dir: str | os.PathLike[str], *, plan: Mapping[str, Any] | None = None
                ) -> NDArray[np.void]:
    """Read ``log_dir/flight.csv`` into a structured array, one record per row.

    Fields (see :data:`COLUMNS`): ``tick`` (int64), ``t`` [s], ``uav`` (int64), ``sysid``,
    ``group`` (int32), ``role`` (str), ``x, y, z`` [m; NED], ``vx, vy, vz`` [m/s],
    ``ax_cmd, ay_cmd, az_cmd`` [m/s^2], ``err`` [m], ``stage`` (str), ``alive``, ``saturated``
    (bool). Missing optional columns get defaults (``tick`` numbered from distinct ``t``,
    ``alive`` True, ``saturated`` False); unknown extra columns are ignored.

    A last line without its newline is the trace of a write cut short (a crash): it is dropped
    with a warning. Stage names are checked against ``plan`` (read from plan.json when not given).

    Raises
    ------
    FlightLogError
        Missing file, bad header, or a bad field, naming the file, the line and the column.
    """
    log_dir = Path(log_dir)
    path = log_dir / FLIGHT_CSV
    if plan is None:
        plan = read_plan(log_dir)
    stage_names = [str(s["name"]) for s in plan["stages"]]
    # One character wider than any valid name: a longer name read from the file is then
    # truncated to something that is not a valid name, and is reported.
    stage_width = max([len(NO_STAGE), *map(len, stage_names)]) + 1
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise FlightLogError("file not found", path=str(path)) from None
    except OSError as exc:
        raise FlightLogError(f"cannot read: {exc}", path=str(path)) from exc
    if not raw:
        raise FlightLogError("empty file (no header line)", path=str(path), line=1)
    max_rows = None
    if not raw.endswith(b"\n"):
        cut = raw.rfind(b"\n") + 1
        if cut == 0:
            raise FlightLogError("header line is incomplete", path=str(path), line=1)
        lines = raw.count(b"\n")
        warnings.warn(f"{path}: last line {lines + 1} is incomplete (the write was cut short); "
                      "it is ignored", stacklevel=2)
        raw = raw[:cut]
        max_rows = lines - 1
    blank = raw.find(b"\n\n")
    if blank >= 0:
        raise FlightLogError("blank line", path=str(path), line=raw.count(b"\n", 0, blank) + 2)
    try:
        header = raw[: raw.index(b"\n")].decode("utf-8").strip().split(",")
    except UnicodeDecodeError:
        raise FlightLogError("header is not UTF-8 text", path=str(path), line=1) from None
    if len(set(header)) != len(header):
        dup = sorted({h for h in header if header.count(h) > 1})
        raise FlightLogError(f"duplicate column(s) {dup} in the header", path=str(path), line=1)
    missing = [c for c in _REQUIRED if c not in header]
    if missing:
        raise FlightLogError(f"header lacks column(s) {missing}; found {header}", path=str(path), line=1)
    used = [c for c in header if c in COLUMNS]
    dtype = np.dtype([(c, _csv_dtype(c, stage_width)) for c in used])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "input contained no data": fine, 0 rows
        try:
            # Reading from the path is much faster than from an in-memory text buffer.
            data = np.loadtxt(path, delimiter=",", skiprows=1, comments=None, dtype=dtype,
                              usecols=[header.index(c) for c in used], ndmin=1,
                              max_rows=max_rows, encoding="utf-8")
        except (ValueError, UnicodeDecodeError):
            raise _diagnose_csv(path, raw, header, used, stage_width) from None
    rows = _canonical_rows(data, path)
    _check_rows(rows, path, set(stage_names))
    return rows


def _canonical_rows(data: NDArray[np.void], path: Path) -> NDArray[np.void]:
    """The rows with every field of :data:`COLUMNS`, ``alive``/``saturated`` as bool."""
    names = data.dtype.names or ()
    for c in ("alive", "saturated"):
        if c in names:
            bad = np.flatnonzero(data[c].view(np.uint8) > 1)
            if bad.size:
                raise FlightLogError(f"must be 0 or 1, got {int(data[c][bad[0]])}", path=str(path),
                                     line=int(bad[0]) + 2, column=c)
    out_dtype = np.dtype([(c, "?" if c in ("alive", "saturated")
                           else (data.dtype[c] if c in names else _csv_dtype(c, 1)))
                          for c in COLUMNS])
    if names == COLUMNS:
        # The recorder's own layout: 0/1 int8 and bool have the same bytes, so a view will do.
        return data.view(out_dtype)
    rows = np.zeros(data.shape[0], dtype=out_dtype)
    for c in COLUMNS:
        if c in names:
            rows[c] = data[c] if c not in ("alive", "saturated") else data[c] == 1
    rows["alive"] = rows["alive"] if "alive" in names else True
    if "tick" not in names:
        rows["tick"] = np.unique(data["t"], return_inverse=True)[1]
    return rows


def _raw_field(path: Path, lineno: int, column: str) -> str:
    """The text of one field as it is in the file (for error messages: not truncated)."""
    with open(path, encoding="utf-8", errors="replace", newline="") as f:
        reader = csv.reader(f)
        header = next(reader)
        for k, fields in enumerate(reader, start=2):
            if k == lineno:
                return fields[header.index(column)] if column in header else ""
    return ""


def _check_rows(rows: NDArray[np.void], path: Path, stage_names: set[str]) -> None:
    def fail(mask: NDArray[np.bool_], column: str, message: str) -> None:
        bad = np.flatnonzero(mask)
        if bad.size:
            i = int(bad[0])
            raise FlightLogError(message.format(value=_raw_field(path, i + 2, column)),
                                 path=str(path), line=i + 2, column=column)

    fail(rows["uav"] < 0, "uav", "uav index must be >= 0, got {value}")
    fail(~np.isfinite(rows["t"]), "t", "time must be finite, got {value}")
    fail(~np.isin(rows["role"], _ROLE_NAMES), "role", "role must be one of " + "/".join(_ROLE_NAMES) + ", got {value!r}")
    fail(~np.isin(rows["stage"], [*stage_names, NO_STAGE]), "stage",
         "stage {value!r} is not a stage of plan.json (nor '" + NO_STAGE + "')")
    if rows.size > 1:
        fail(np.r_[False, np.diff(rows["tick"]) < 0], "tick", "ticks must not decrease, got {value}")
        fail(np.r_[False, np.diff(rows["t"]) < 0], "t", "time must not decrease, got {value}")


@dataclass(frozen=True)
class FlightGrid:
    """A flight log as ``(T, N)`` arrays: tick ``k``, uav ``i`` (rows a log lacks are not alive).

    Attributes
    ----------
    tick : ndarray of int64, shape (T,)
    t_s : ndarray, shape (T,)
        Mission time of each tick [s].
    stage : ndarray of int64, shape (T,)
        Index into the plan's stages in force at each tick (-1: none).
    pos_ned_m, vel_ned_mps, accel_cmd_ned_mps2 : ndarray, shape (T, N, 3)
        Position [m], velocity [m/s], commanded acceleration [m/s^2]; common local NED; NaN
        where the log has no row.
    err_m : ndarray, shape (T, N)
        Distance to the desired position [m].
    alive, saturated : ndarray of bool, shape (T, N)
    group : ndarray of int64, shape (N,)
    role : ndarray of int8, shape (N,)
        :class:`~gcs_swarm.swarm.Role` values (-1 for a uav index absent from the log).
    sysid : ndarray of int64, shape (N,)
    """

    tick: NDArray[np.int64]
    t_s: NDArray[np.float64]
    stage: NDArray[np.int64]
    pos_ned_m: NDArray[np.float64]
    vel_ned_mps: NDArray[np.float64]
    accel_cmd_ned_mps2: NDArray[np.float64]
    err_m: NDArray[np.float64]
    alive: NDArray[np.bool_]
    saturated: NDArray[np.bool_]
    group: NDArray[np.int64]
    role: NDArray[np.int8]
    sysid: NDArray[np.int64]

    @property
    def ticks(self) -> int:
        """``T``."""
        return int(self.t_s.shape[0])

    @property
    def uavs(self) -> int:
        """``N``."""
        return int(self.group.shape[0])


def flight_grid(rows: NDArray[np.void], plan: Mapping[str, Any], *,
                path: str | os.PathLike[str] = FLIGHT_CSV) -> FlightGrid:
    """Arrange the rows of :func:`read_flight` into a :class:`FlightGrid`.

    Raises
    ------
    FlightLogError
        When a uav appears twice in one tick (naming the line of the second row).
    """
    names = [str(s["name"]) for s in plan["stages"]]
    tick = rows["tick"]
    order: NDArray[np.intp] | None = None
    if rows.size > 1 and np.any(tick[1:] < tick[:-1]):
        order = np.argsort(tick, kind="stable")
    # Rows in tick order (as read_flight guarantees); one index per distinct tick.
    srt = tick if order is None else tick[order]
    new_tick = np.ones(rows.size, dtype=bool)
    new_tick[1:] = srt[1:] != srt[:-1]
    ti_sorted = np.cumsum(new_tick) - 1
    if order is None:
        ti = ti_sorted
    else:
        ti = np.empty_like(ti_sorted)
        ti[order] = ti_sorted
    starts = np.flatnonzero(new_tick) if order is None else order[new_tick]
    ticks = tick[starts]
    t_count = ticks.shape[0]
    n = int(rows["uav"].max()) + 1 if rows.size else 0
    if "layout" in plan and isinstance(plan["layout"], dict) and isinstance(plan["layout"].get("role"), list):
        n = max(n, len(plan["layout"]["role"]))
    ui = rows["uav"].astype(np.int64)
    flat = ti * max(n, 1) + ui
    increasing = rows.size < 2 or bool(np.all(flat[1:] > flat[:-1]))
    if not increasing:
        by_cell = np.argsort(flat, kind="stable")
        dup = np.flatnonzero(np.diff(flat[by_cell]) == 0)
        if dup.size:
            i = int(by_cell[dup[0] + 1])
            raise FlightLogError(f"uav {int(ui[i])} appears twice in tick {int(tick[i])}",
                                 path=str(path), line=i + 2, column="uav")
    # Every uav in every tick, in order (what the recorder writes): reshape instead of scatter.
    dense = increasing and rows.size == t_count * n

    def field(col: str, fill: object, dtype: Any) -> NDArray[Any]:
        if dense:
            return np.ascontiguousarray(rows[col], dtype=dtype).reshape(t_count, n)
        a = np.full((t_count, n), fill, dtype=dtype)
        a[ti, ui] = rows[col]
        return a

    def vec(cols: tuple[str, str, str]) -> NDArray[np.float64]:
        return np.stack([field(c, np.nan, np.float64) for c in cols], axis=-1)

    t_s = np.asarray(rows["t"][starts], dtype=np.float64)
    lookup = {name: k for k, name in enumerate(names)}
    uniq, si = np.unique(rows["stage"][starts], return_inverse=True)
    codes = np.array([lookup.get(str(u), -1) for u in uniq], dtype=np.int64)
    stage = codes[si].astype(np.int64)
    err = field("err", np.nan, np.float64)
    alive = field("alive", False, bool)
    saturated = field("saturated", False, bool)
    uavs, first = np.unique(ui, return_index=True)
    group = np.zeros(n, dtype=np.int64)
    group[uavs] = rows["group"][first]
    role = np.full(n, -1, dtype=np.int8)
    first_roles = rows["role"][first]
    role[uavs] = np.select([first_roles == r for r in _ROLE_NAMES], list(range(len(_ROLE_NAMES))), -1)
    sysid = np.zeros(n, dtype=np.int64)
    sysid[uavs] = rows["sysid"][first]
    return FlightGrid(tick=ticks.astype(np.int64), t_s=t_s, stage=stage,
                      pos_ned_m=vec(("x", "y", "z")), vel_ned_mps=vec(("vx", "vy", "vz")),
                      accel_cmd_ned_mps2=vec(("ax_cmd", "ay_cmd", "az_cmd")), err_m=err,
                      alive=alive, saturated=saturated, group=group, role=role, sysid=sysid)

