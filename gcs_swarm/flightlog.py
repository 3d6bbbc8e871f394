"""Flight logs: what a flight did, written the same way offline and live.

A flight log is a directory of three files (the format is documented in the README section
"Flight log format"):

``flight.csv``
    One row per uav per control tick: time, identity, state in the swarm's common local NED frame
    [m, m/s], the commanded acceleration [m/s^2], the tracking error [m] and the stage in force.
``plan.json``
    The controller's plan (:meth:`gcs_swarm.control.SwarmController.plan`, written as is): limits,
    obstacles and, per stage, its deadline and every uav's target relative to the swarm leader.
``summary.json``
    Numbers computed from the two files above alone (:func:`summarize`): the worst error at each
    stage deadline, the closest approach between uavs and to obstacles, and whether the
    acceleration and speed limits were reached.

:class:`FlightRecorder` writes the log. It buffers rows in preallocated NumPy arrays and writes
each chunk with one string-formatting call, so recording a 43-uav flight at 20 Hz costs a few
microseconds per tick; a chunk is written (and flushed to the OS) at least every
``flush_interval_s`` of mission time, so a crash loses at most that much.

:func:`read_flight` / :func:`read_plan` read a log back with errors that name the file, line and
column; :func:`flight_grid` reshapes the rows into ``(ticks, uavs)`` arrays for analysis and plots.
"""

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
from types import TracebackType
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import FlightLogError
from .swarm import ControlOutput, Role, SwarmLayout

__all__ = [
    "COLUMNS",
    "FLIGHT_CSV",
    "NO_STAGE",
    "PLAN_JSON",
    "SUMMARY_JSON",
    "FlightGrid",
    "FlightRecorder",
    "flight_grid",
    "format_summary",
    "obstacle_clearance_m",
    "read_flight",
    "read_plan",
    "stage_deadline_ticks",
    "summarize",
    "summarize_grid",
]

FLIGHT_CSV = "flight.csv"
PLAN_JSON = "plan.json"
SUMMARY_JSON = "summary.json"

#: The ``stage`` value of rows logged before the first stage starts (ControlOutput.stage == -1).
NO_STAGE = "-"

#: Columns of flight.csv, in the order the recorder writes them.
COLUMNS: tuple[str, ...] = (
    "tick", "t", "uav", "sysid", "group", "role",
    "x", "y", "z", "vx", "vy", "vz", "ax_cmd", "ay_cmd", "az_cmd", "err",
    "stage", "alive", "saturated",
)

# Columns a reader cannot do without; ``tick``, ``alive`` and ``saturated`` are optional so that
# logs written by other tools (or older versions) still read.
_REQUIRED = tuple(c for c in COLUMNS if c not in ("tick", "alive", "saturated"))

# Decimals written per float column: 1 mm, 1 mm/s, 0.1 mm/s^2, 0.1 mm, 1 ms. Fixed-point keeps the
# file compact (a 430 s, 43-uav flight at 20 Hz is ~45 MB) and far finer than any GPS.
_DECIMALS = {"t": 3, "x": 3, "y": 3, "z": 3, "vx": 3, "vy": 3, "vz": 3,
             "ax_cmd": 4, "ay_cmd": 4, "az_cmd": 4, "err": 4}

_INT_COLUMNS = ("tick", "uav", "sysid", "group", "alive", "saturated")
_STR_COLUMNS = ("role", "stage")
_ROLE_NAMES = tuple(str(r) for r in Role)  # index == Role value
_FORBIDDEN_IN_NAMES = (",", '"', "\n", "\r")

# Tolerances for "the limit was reached": the log keeps 4 decimals of each acceleration
# component and 3 of each velocity component, so a norm read back can differ from the
# controller's by up to ~1e-4 m/s^2 / 1e-3 m/s; 0.1 % of the limit is well above both.
_LIMIT_REACHED_REL = 1e-3


# --------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------


def _json_default(obj: object) -> object:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _write_json(path: Path, data: Mapping[str, Any]) -> None:
    # Write to a temporary file and rename, so a reader never sees half a JSON document.
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, default=_json_default, allow_nan=False) + "\n",
                   encoding="utf-8")
    os.replace(tmp, path)


class FlightRecorder:
    """Record a swarm flight to ``log_dir`` (flight.csv, plan.json, summary.json).

    Use as a context manager, or call :meth:`close`::

        with FlightRecorder(log_dir, mission.layout, plan=ctrl.plan()) as rec:
            for k in range(ticks):
                out = ctrl.step(t, pos, vel)
                rec.record(t, pos, vel, out, ctrl.stage_name(out.stage))
        summary = rec.summary

    Parameters
    ----------
    log_dir : str or Path
        The log directory; created if missing. Existing log files in it are replaced.
    layout : SwarmLayout
        Roles and groups of the ``N`` uavs (the ``uav``, ``group`` and ``role`` columns).
    sysid : array_like of int, shape (N,), optional
        MAVLink system id of each uav (default ``layout.default_sysid()``).
    plan : dict, optional
        The controller's plan (``SwarmController.plan()``), written to plan.json as is. Without
        a plan the recorder writes only flight.csv and :meth:`close` computes no summary; a plan
        can also be given later with :meth:`set_plan` (a live flight learns it after discovery).
    chunk_rows : int
        Rows buffered before a write (the buffer holds ``max(1, chunk_rows // N)`` ticks).
    flush_interval_s : float
        Also write when the buffered ticks span this much mission time [s].
    """

    def __init__(
        self,
        log_dir: str | os.PathLike[str],
        layout: SwarmLayout,
        *,
        sysid: ArrayLike | None = None,
        plan: Mapping[str, Any] | None = None,
        chunk_rows: int = 8192,
        flush_interval_s: float = 1.0,
    ) -> None:
        self.log_dir = Path(log_dir)
        self.layout = layout
        n = layout.size
        self._n = n
        ids = layout.default_sysid() if sysid is None else np.asarray(sysid, dtype=np.int64)
        if ids.shape != (n,):
            raise ValueError(f"FlightRecorder: sysid must have shape ({n},), got {ids.shape}")
        if np.any((ids < 0) | (ids > 255)):
            raise ValueError(f"FlightRecorder: sysid values must be 0..255, got {ids.min()}..{ids.max()}")
        if chunk_rows < 1:
            raise ValueError(f"FlightRecorder: chunk_rows must be >= 1, got {chunk_rows}")
        if not flush_interval_s > 0:
            raise ValueError(f"FlightRecorder: flush_interval_s must be > 0, got {flush_interval_s!r}")
        self.sysid = ids
        self._flush_interval_s = float(flush_interval_s)
        self._cap = max(1, chunk_rows // n)
        # Per tick and uav: tick, t, x, y, z, vx, vy, vz, ax, ay, az, err, alive, saturated.
        self._row = np.zeros((n, 14))
        self._text: list[str] = []  # the buffered ticks, formatted
        self._tick = 0
        self._last_t = -math.inf
        self._first_buffered_t = 0.0
        self._stage_codes: dict[str, int] = {}
        self._stage_templates: list[str] = []
        self._row_fmt = self._build_row_formats()
        self._plan: dict[str, Any] | None = None
        self._plan_stage_names: set[str] | None = None
        self.summary: dict[str, Any] | None = None
        self._closed = False

        self.log_dir.mkdir(parents=True, exist_ok=True)
        for stale in (PLAN_JSON, SUMMARY_JSON):
            (self.log_dir / stale).unlink(missing_ok=True)
        self._csv = open(self.log_dir / FLIGHT_CSV, "w", encoding="utf-8", newline="")  # noqa: SIM115
        self._csv.write(",".join(COLUMNS) + "\n")
        self._csv.flush()
        if plan is not None:
            self.set_plan(plan)

    # -- setup --------------------------------------------------------------------------------

    def _build_row_formats(self) -> list[tuple[str, str]]:
        """Per uav, the row's format split around the stage name (constants baked in)."""
        lay = self.layout
        d = _DECIMALS
        rows = []
        for uav in range(self._n):
            role = _ROLE_NAMES[int(lay.role[uav])]
            head = (f"%d,%.{d['t']}f,{uav},{int(self.sysid[uav])},{int(lay.group[uav])},{role},"
                    + ",".join(f"%.{d[c]}f" for c in ("x", "y", "z", "vx", "vy", "vz",
                                                      "ax_cmd", "ay_cmd", "az_cmd", "err"))
                    + ",")
            rows.append((head, ",%d,%d\n"))
        return rows

    def _stage_code(self, name: str) -> int:
        code = self._stage_codes.get(name)
        if code is not None:
            return code
        if not isinstance(name, str) or not name or any(ch in name for ch in _FORBIDDEN_IN_NAMES):
            raise ValueError(f"FlightRecorder: stage name {name!r} must be a non-empty string "
                             "without commas, quotes or line breaks")
        if (self._plan_stage_names is not None and name != NO_STAGE
                and name not in self._plan_stage_names):
            raise ValueError(f"FlightRecorder: stage {name!r} is not in the plan's stages "
                             f"{sorted(self._plan_stage_names)}")
        safe = name.replace("%", "%%")
        self._stage_templates.append("".join(h + safe + tail for h, tail in self._row_fmt))
        code = len(self._stage_templates) - 1
        self._stage_codes[name] = code
        return code

    def set_plan(self, plan: Mapping[str, Any]) -> None:
        """Write ``plan`` to plan.json (as is) and check later stage names against it."""
        self._check_open()
        plan = dict(plan)
        stages = plan.get("stages")
        if not isinstance(stages, list):
            raise ValueError("FlightRecorder: plan must have a 'stages' list")
        names = {str(s.get("name")) for s in stages if isinstance(s, Mapping)}
        unknown = [n for n in self._stage_codes if n != NO_STAGE and n not in names]
        if unknown:
            raise ValueError(f"FlightRecorder: stages already recorded are not in the plan: {unknown}")
        self._plan = plan
        self._plan_stage_names = names
        _write_json(self.log_dir / PLAN_JSON, plan)

    # -- recording ----------------------------------------------------------------------------

    def record(
        self,
        t_s: float,
        pos_ned_m: ArrayLike,
        vel_ned_mps: ArrayLike,
        out: ControlOutput,
        stage_name: str | None,
        alive: ArrayLike | None = None,
    ) -> None:
        """Buffer one control tick.

        Parameters
        ----------
        t_s : float
            Mission time [s]; must not decrease.
        pos_ned_m, vel_ned_mps : array_like, shape (N, 3)
            State of every uav [m, m/s; common local NED]; rows of lost uavs may be NaN.
        out : ControlOutput
            The controller's output for this tick (command, error, saturation).
        stage_name : str or None
            Name of the stage in force (``ctrl.stage_name(out.stage)``); None, or any name
            while ``out.stage == -1``, is logged as :data:`NO_STAGE`.
        alive : array_like of bool, shape (N,), optional
            Which uavs are flying and reporting (default: all).
        """
        if self._closed:
            self._check_open()
        t = float(t_s)
        if not t >= self._last_t:  # also refuses NaN
            raise ValueError(f"FlightRecorder.record: t_s must be finite and not decrease "
                             f"(got {t_s!r} after {self._last_t!r})")
        n = self._n
        shape = (n, 3)
        pos = np.asarray(pos_ned_m, dtype=np.float64)
        vel = np.asarray(vel_ned_mps, dtype=np.float64)
        acc = out.accel_ned_mps2
        for label, arr in (("pos_ned_m", pos), ("vel_ned_mps", vel), ("out.accel_ned_mps2", acc)):
            if arr.shape != shape:
                raise ValueError(f"FlightRecorder.record: {label} must have shape {shape}, got {np.shape(arr)}")
        code = self._stage_code(NO_STAGE if stage_name is None or out.stage < 0 else stage_name)
        if not self._text:
            self._first_buffered_t = t
        row = self._row
        row[:, 0] = self._tick
        row[:, 1] = t
        row[:, 2:5] = pos
        row[:, 5:8] = vel
        row[:, 8:11] = acc
        row[:, 11] = out.err_m
        row[:, 12] = 1.0 if alive is None else np.asarray(alive, dtype=bool)
        row[:, 13] = out.saturated
        # Formatted now, one tick at a time: formatting the whole chunk in flush() was one
        # synchronous stretch of ~18 ms at 1,000 UAVs (8 ticks), which a live loop's telemetry
        # waited behind; one tick costs ~2 ms, spread over the ticks.
        self._text.append(self._stage_templates[code] % tuple(row.ravel().tolist()))
        self._tick += 1
        self._last_t = t
        if len(self._text) == self._cap or t - self._first_buffered_t >= self._flush_interval_s:
            self.flush()

    def flush(self) -> None:
        """Write the buffered ticks to flight.csv and flush the file to the OS."""
        if not self._text or self._csv.closed:
            return
        self._csv.write("".join(self._text))
        self._csv.flush()
        self._text.clear()

    # -- closing ------------------------------------------------------------------------------

    @property
    def ticks(self) -> int:
        """Number of ticks recorded so far."""
        return self._tick

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f"FlightRecorder for {self.log_dir} is closed")

    def close(self, *, summarize_flight: bool = True) -> dict[str, Any] | None:
        """Write the remaining rows, close flight.csv and write summary.json.

        Returns
        -------
        dict or None
            The summary (:func:`summarize` of the directory), or None when there is no plan
            or ``summarize_flight`` is False. Calling close again returns the same summary.
        """
        if self._closed:
            return self.summary
        try:
            self.flush()
        finally:
            self._csv.close()
            self._closed = True
        if summarize_flight and self._plan is not None:
            self.summary = summarize(self.log_dir)
            _write_json(self.log_dir / SUMMARY_JSON, self.summary)
        return self.summary

    def __enter__(self) -> FlightRecorder:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        # After an error keep the rows (they are what explains it) but skip the summary:
        # ``summarize(log_dir)`` can still be run on them afterwards.
        self.close(summarize_flight=exc_type is None)


# --------------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------------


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


# --------------------------------------------------------------------------------------------
# Obstacles and the summary
# --------------------------------------------------------------------------------------------


def obstacle_clearance_m(obstacles: Sequence[Mapping[str, Any]], pos_ned_m: ArrayLike) -> NDArray[np.float64]:
    """Signed distance from each point to each obstacle's surface [m] (< 0 inside).

    Parameters
    ----------
    obstacles : sequence of dict
        plan.json's ``obstacles``: ``{"type": "sphere", "center_ned_m": [n, e, d], "radius_m"}``
        or ``{"type": "cylinder", "center_ned_m": [n, e] or [n, e, d], "radius_m",
        "top_down_m": d or null, "bottom_down_m": d or null}`` (a vertical cylinder; a null or
        absent end is unbounded, so a cylinder with neither is an infinite vertical column).
    pos_ned_m : array_like, shape (M, 3)
        Points [m; common local NED].

    Returns
    -------
    ndarray, shape (M, K)
        Column ``k`` is the clearance to obstacle ``k``.
    """
    p = np.asarray(pos_ned_m, dtype=np.float64).reshape(-1, 3)
    out = np.empty((p.shape[0], len(obstacles)))
    for k, ob in enumerate(obstacles):
        c = np.asarray(ob["center_ned_m"], dtype=np.float64)
        r = float(ob["radius_m"])
        if ob["type"] == "sphere":
            out[:, k] = np.linalg.norm(p - c, axis=1) - r
            continue
        radial = np.hypot(p[:, 0] - c[0], p[:, 1] - c[1]) - r
        top = ob.get("top_down_m")
        bottom = ob.get("bottom_down_m")
        top_d = -np.inf if top is None else float(top)
        bottom_d = np.inf if bottom is None else float(bottom)
        # Signed distance to a capped cylinder: outside, the Euclidean distance to the nearest
        # point of the solid; inside, minus the distance to the nearest face.
        axial = np.maximum(top_d - p[:, 2], p[:, 2] - bottom_d)
        outside = np.hypot(np.maximum(radial, 0.0), np.maximum(axial, 0.0))
        out[:, k] = outside + np.minimum(np.maximum(radial, axial), 0.0)
    return out


def _min_pairwise(grid: FlightGrid) -> dict[str, Any] | None:
    """The closest approach of two alive uavs over the whole flight.

    One k-d tree for all ticks at once: each tick's points are moved to the origin (by their
    bounding box's low corner) and tick ``k`` is shifted by ``k * L`` along north, with ``L``
    more than twice the largest box diagonal ``S``. Two points of one tick are then at most
    ``S`` apart and points of different ticks more than ``L - S > S``, so every point's nearest
    neighbour (``query(k=2)``) lies in its own tick whenever that tick has two points, and the
    smallest nearest-neighbour distance is the flight's minimum pairwise distance.
    """
    from scipy.spatial import cKDTree  # here: keeps `import gcs_swarm` light

    pos = grid.pos_ned_m
    ok = grid.alive & np.all(np.isfinite(pos), axis=2)
    ok &= (ok.sum(axis=1) >= 2)[:, None]
    kk, ii = np.nonzero(ok)
    if kk.size == 0:
        return None
    pts = pos[kk, ii]
    masked = np.where(ok[:, :, None], pos, np.nan)
    used = ok.any(axis=1)
    low = np.zeros((grid.ticks, 3))
    low[used] = np.nanmin(masked[used], axis=1)
    span = np.nanmax(masked[used], axis=1) - low[used]
    diag = float(np.max(np.linalg.norm(span, axis=1)))
    step = 2.0 * diag + 1.0
    shifted = pts - low[kk]
    shifted[:, 0] += kk * step
    dist, nb = cKDTree(shifted).query(shifted, k=2)
    j = int(np.argmin(dist[:, 1]))
    other = int(nb[j, 1])
    k = int(kk[j])
    a, b = int(ii[j]), int(ii[other])
    # Recompute from the logged positions, without the shift's rounding.
    d = float(np.linalg.norm(pos[k, a] - pos[k, b]))
    return {"distance_m": d, "t": float(grid.t_s[k]), "tick": int(grid.tick[k]),
            "uavs": [min(a, b), max(a, b)]}


def stage_deadline_ticks(grid: FlightGrid, plan: Mapping[str, Any]) -> list[int | None]:
    """Per plan stage, the grid tick used for "the error at the deadline" (None: not flown).

    It is the tick nearest the stage's ``t_deadline`` among the ticks *while that stage was in
    force*: at exactly the deadline the next stage may already have started, and the ``err``
    logged then is against the next stage's targets.
    """
    out: list[int | None] = []
    for s_index, st in enumerate(plan["stages"]):
        candidates = np.flatnonzero(grid.stage == s_index)
        if candidates.size == 0:
            out.append(None)
            continue
        near = np.argmin(np.abs(grid.t_s[candidates] - float(st["t_deadline"])))
        out.append(int(candidates[near]))
    return out


def summarize_grid(grid: FlightGrid, plan: Mapping[str, Any]) -> dict[str, Any]:
    """The summary of a flight (see :func:`summarize`) from its grid and plan."""
    alive = grid.alive & np.all(np.isfinite(grid.pos_ned_m), axis=2)
    summary: dict[str, Any] = {
        "mission": plan.get("mission"),
        # what a deadline is judged against (gcs_swarm.verdict reads it from here)
        "deadline_tolerance_m": plan.get("deadline_tolerance_m"),
        "flight": {
            "ticks": grid.ticks,
            "uavs": grid.uavs,
            "t_start": float(grid.t_s[0]) if grid.ticks else None,
            "t_end": float(grid.t_s[-1]) if grid.ticks else None,
            "min_alive": int(alive.sum(axis=1).min()) if grid.ticks else 0,
            "lost_uavs": [int(i) for i in np.flatnonzero(~alive[-1])] if grid.ticks else [],
        },
    }

    # -- per stage: the error at the deadline --------------------------------------------------
    stages = []
    deadline_ticks = stage_deadline_ticks(grid, plan)
    for s_index, st in enumerate(plan["stages"]):
        entry: dict[str, Any] = {"name": st["name"], "kind": st.get("kind"),
                                 "t_start": float(st["t_start"]), "t_deadline": float(st["t_deadline"])}
        k_or_none = deadline_ticks[s_index]
        if k_or_none is None:
            entry.update({"t_used": None, "max_err_m": None, "note": "stage not in the log"})
            stages.append(entry)
            continue
        k = k_or_none
        a = alive[k]
        err = np.where(a, grid.err_m[k], np.nan)
        entry["t_used"] = float(grid.t_s[k])
        entry["tick_used"] = int(grid.tick[k])
        entry["alive"] = int(a.sum())
        if a.any():
            worst = int(np.nanargmax(err))
            entry["max_err_m"] = float(err[worst])
            entry["worst_uav"] = worst
            entry["mean_err_m"] = float(np.nanmean(err))
            entry["max_err_m_by_group"] = {
                str(int(g)): float(np.nanmax(err[(grid.group == g) & a]))
                for g in np.unique(grid.group[a])}
        else:
            entry["max_err_m"] = None
        # The formation error against the plan: each uav's offset from the swarm leader versus
        # its planned offset at the deadline (independent of how the controller defines err).
        targets = np.asarray(st["targets"], dtype=np.float64)
        if targets.shape[0] == grid.uavs and grid.uavs and a[0]:
            rel = grid.pos_ned_m[k] - grid.pos_ned_m[k, 0]
            ferr = np.where(a, np.linalg.norm(rel - targets, axis=1), np.nan)
            worst_f = int(np.nanargmax(ferr))
            entry["max_formation_err_m"] = float(ferr[worst_f])
            entry["worst_formation_uav"] = worst_f
        else:
            entry["max_formation_err_m"] = None
        stages.append(entry)
    summary["stages"] = stages

    # -- separation ------------------------------------------------------------------------
    safety_radius = float(plan["safety_radius_m"])
    pair = _min_pairwise(grid)
    if pair is not None:
        pair["safety_radius_m"] = safety_radius
        pair["below_safety_radius"] = bool(pair["distance_m"] < safety_radius)
    summary["min_pairwise_distance"] = pair

    # -- obstacle clearance ------------------------------------------------------------------
    obstacles = plan.get("obstacles") or []
    clearance: dict[str, Any] | None = None
    if obstacles and alive.any():
        kk, ii = np.nonzero(alive)
        cl = obstacle_clearance_m(obstacles, grid.pos_ned_m[kk, ii])
        m = int(np.argmin(cl.min(axis=1)))
        ob = int(np.argmin(cl[m]))
        clearance = {"clearance_m": float(cl[m, ob]), "t": float(grid.t_s[kk[m]]),
                     "tick": int(grid.tick[kk[m]]), "uav": int(ii[m]), "obstacle": ob}
        safety = plan.get("safety_distance_m", obstacles[ob].get("safety_distance_m"))
        if _is_number(safety):
            clearance["safety_distance_m"] = float(safety)
            clearance["below_safety_distance"] = bool(clearance["clearance_m"] < float(safety))
        clearance["inside_obstacle"] = bool(clearance["clearance_m"] < 0)
    summary["min_obstacle_clearance"] = clearance

    # -- limits ------------------------------------------------------------------------------
    max_accel = float(plan["max_accel_mps2"])
    max_speed = float(plan["max_speed_mps"])
    acc = np.linalg.norm(grid.accel_cmd_ned_mps2, axis=2)
    spd = np.linalg.norm(grid.vel_ned_mps, axis=2)
    acc_peak = float(np.max(acc[alive])) if alive.any() else 0.0
    spd_peak = float(np.max(spd[alive])) if alive.any() else 0.0
    sat = grid.saturated & alive
    summary["limits"] = {
        "max_accel_mps2": max_accel,
        "max_accel_cmd_mps2": acc_peak,
        "accel_limit_reached": bool(acc_peak >= max_accel * (1 - _LIMIT_REACHED_REL)),
        "accel_limit_exceeded": bool(acc_peak > max_accel * (1 + _LIMIT_REACHED_REL)),
        "max_speed_mps": max_speed,
        "max_speed_observed_mps": spd_peak,
        "speed_limit_reached": bool(spd_peak >= max_speed * (1 - _LIMIT_REACHED_REL)),
        "speed_limit_exceeded": bool(spd_peak > max_speed * (1 + _LIMIT_REACHED_REL)),
        "saturated_uav_ticks": int(sat.sum()),
        "ticks_with_saturation": int(sat.any(axis=1).sum()),
        "uavs_ever_saturated": int(sat.any(axis=0).sum()),
    }
    return summary


def summarize(log_dir: str | os.PathLike[str]) -> dict[str, Any]:
    """Summarise the flight in ``log_dir`` from flight.csv and plan.json alone.

    Returns
    -------
    dict
        ``mission``; ``flight`` (ticks, uavs, t_start, t_end, min_alive, lost_uavs);
        ``stages``: per stage ``t_deadline``, ``t_used`` (the logged tick of that stage nearest
        its deadline), ``max_err_m`` and ``worst_uav`` (the ``err`` column there, alive uavs),
        ``mean_err_m``, ``max_err_m_by_group``, and ``max_formation_err_m`` (offset from the
        leader vs the plan's target); ``min_pairwise_distance`` (``distance_m``, ``t``,
        ``uavs``, ``below_safety_radius``); ``min_obstacle_clearance`` (``clearance_m``, ``t``,
        ``uav``, ``obstacle`` index; None without obstacles); ``limits`` (peak commanded
        acceleration and speed against the plan's limits, counts of saturated uav-ticks).
        Only uavs marked alive with finite positions count.
    """
    log_dir = Path(log_dir)
    plan = read_plan(log_dir)
    rows = read_flight(log_dir, plan=plan)
    if rows.size == 0:
        raise FlightLogError("no rows (the flight recorded no tick)", path=str(log_dir / FLIGHT_CSV), line=2)
    return summarize_grid(flight_grid(rows, plan, path=log_dir / FLIGHT_CSV), plan)


def format_summary(summary: Mapping[str, Any]) -> str:
    """A few human-readable lines of a summary (what ``gcs-swarm simulate`` prints)."""
    fl = summary["flight"]
    lines = [f"mission {summary.get('mission')}: {fl['uavs']} uavs, {fl['ticks']} ticks, "
             f"t = {fl['t_start']:.2f} .. {fl['t_end']:.2f} s"]
    lines.append(f"  {'stage':<16} {'deadline [s]':>12} {'t used [s]':>11} {'max err [m]':>12} "
                 f"{'worst uav':>9} {'formation err [m]':>18}")
    for st in summary["stages"]:
        def num(x: Any, fmt: str) -> str:
            return "-" if x is None else format(x, fmt)
        lines.append(f"  {st['name']:<16} {st['t_deadline']:>12.2f} {num(st.get('t_used'), '.2f'):>11} "
                     f"{num(st.get('max_err_m'), '.4f'):>12} {num(st.get('worst_uav'), 'd'):>9} "
                     f"{num(st.get('max_formation_err_m'), '.4f'):>18}")
    pair = summary.get("min_pairwise_distance")
    if pair:
        flag = "  BELOW THE SAFETY RADIUS" if pair["below_safety_radius"] else ""
        lines.append(f"  min separation {pair['distance_m']:.3f} m (uavs {pair['uavs'][0]} and "
                     f"{pair['uavs'][1]} at t = {pair['t']:.2f} s; safety radius "
                     f"{pair['safety_radius_m']:.2f} m){flag}")
    cl = summary.get("min_obstacle_clearance")
    if cl:
        safety = cl.get("safety_distance_m")
        flag = "  INSIDE AN OBSTACLE" if cl["inside_obstacle"] else (
            "  BELOW THE SAFETY DISTANCE" if cl.get("below_safety_distance") else "")
        lines.append(f"  min obstacle clearance {cl['clearance_m']:.3f} m (uav {cl['uav']}, obstacle "
                     f"{cl['obstacle']} at t = {cl['t']:.2f} s"
                     + (f"; safety distance {safety:.2f} m" if safety is not None else "") + f"){flag}")
    lim = summary["limits"]
    lines.append(
        f"  peak accel command {lim['max_accel_cmd_mps2']:.3f} / {lim['max_accel_mps2']:.3f} m/s^2"
        f"{' (reached)' if lim['accel_limit_reached'] else ''}"
        f"{' EXCEEDED' if lim['accel_limit_exceeded'] else ''}; peak speed "
        f"{lim['max_speed_observed_mps']:.3f} / {lim['max_speed_mps']:.3f} m/s"
        f"{' (reached)' if lim['speed_limit_reached'] else ''}"
        f"{' EXCEEDED' if lim['speed_limit_exceeded'] else ''}; saturated uav-ticks "
        f"{lim['saturated_uav_ticks']} ({lim['ticks_with_saturation']} ticks, "
        f"{lim['uavs_ever_saturated']} uavs)")
    return "\n".join(lines)
