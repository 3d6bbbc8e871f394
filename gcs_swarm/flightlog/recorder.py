"""The flight recorder: writes flight.csv as the flight goes, plan.json, and summary.json at the end."""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ..swarm import ControlOutput, SwarmLayout
from .analysis import summarize, summarize_grid
from .format import (
    _FORBIDDEN_IN_NAMES,
    _ROLE_NAMES,
    COLUMNS,
    FLIGHT_CSV,
    NO_STAGE,
    PLAN_JSON,
    SUMMARY_JSON,
    write_json,
    write_summary,
)
from .kept import KeptRows
from .rows_text import RowText, format_tick
from .rows_text import warm_up as warm_up_writer

__all__ = ["FlightRecorder"]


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
    keep_rows : bool
        Also keep every tick's numbers in memory (:class:`~.kept.KeptRows`), so that
        :meth:`close` summarises them without reading flight.csv back: the same summary,
        rounded as the file (the offline flight's; a long live flight would hold gigabytes).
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
        keep_rows: bool = False,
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
        self._row_text = self._build_row_text()
        warm_up_writer()  # the compiled writer loads now, not at the first tick
        self._kept = KeptRows() if keep_rows else None
        self._stage_of_code: list[str] = []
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

    def _build_row_text(self) -> RowText:
        """The rows' constant parts per uav: index, system id, group and role."""
        lay = self.layout
        return RowText([f",{uav},{int(self.sysid[uav])},{int(lay.group[uav])},{_ROLE_NAMES[int(lay.role[uav])]},"
                        for uav in range(self._n)])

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
        code = len(self._stage_of_code)
        self._stage_codes[name] = code
        self._stage_of_code.append(name)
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
        write_json(self.log_dir / PLAN_JSON, plan)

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
        # Formatted now, one tick at a time (a compiled writer: ~0.2 ms a tick at 1,000 UAVs,
        # where printf took ~2 ms), so that no flush is one long stretch a live loop's
        # telemetry waits behind.
        self._text.append(format_tick(self._row_text, row, self._stage_of_code[code]))
        if self._kept is not None:
            self._kept.add(row, self._stage_of_code[code])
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

    def close(self, *, summarize_flight: bool = True,
              extra: Mapping[str, Any] | None = None) -> dict[str, Any] | None:
        """Write the remaining rows, close flight.csv and write summary.json.

        The one writer of summary.json: a live flight passes its own sections (``extra``,
        e.g. ``{"live": {...}}``), which are added to the summary before it is written once.

        Returns
        -------
        dict or None
            The summary (:func:`~.analysis.summarize` of the directory, or of the kept rows, with ``extra``; a
            non-finite number in ``extra`` is kept here and written as null), or None when there
            is no plan or ``summarize_flight`` is False. Calling close again returns the same
            summary.
        """
        if self._closed:
            return self.summary
        try:
            self.flush()
        finally:
            self._csv.close()
            self._closed = True
        if summarize_flight and self._plan is not None:
            if self._kept is not None and len(self._kept):
                names = [str(st["name"]) for st in self._plan["stages"]]
                summary = summarize_grid(self._kept.grid(self.layout, self.sysid, names), self._plan)
            else:
                summary = summarize(self.log_dir)
            if extra:
                summary.update(extra)
            self.summary = summary  # in memory as computed (a NaN stays NaN); the file has null
            write_summary(self.log_dir, summary)
        return self.summary

    def __enter__(self) -> FlightRecorder:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        # After an error keep the rows (they are what explains it) but skip the summary:
        # ``summarize(log_dir)`` can still be run on them afterwards.
        self.close(summarize_flight=exc_type is None)
