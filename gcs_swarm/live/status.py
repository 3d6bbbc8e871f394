"""The live status line on stderr (formatting is pure; :class:`StatusPrinter` only writes).

    quick_demo mission [squeeze 2/4 |######----| 57%] t=25.3/58.0s err[m] L0.1 g1 0.4 g2 0.3
    link 10/10 ok, 0 lost, age 0.05s  sep 5.2 m (>= 2)

With link anomalies, the link part counts them (:class:`~gcs_swarm.link.LinkAnomalies`): the
positions dropped as older than the newest and those flagged as out of reach
(:mod:`gcs_swarm.link.ordering`), bad frames, messages of a duplicate system id, intruders'
HEARTBEATs and the parsers of stray peers evicted: ``link 10/10 ok, age 0.05s, 37 late,
1 jump, 3 bad, 12 intruder``.

On a terminal the line is rewritten in place about once per second; into a file or a pipe a
new line is written every ``pipe_interval_s`` (10 s) and on every phase change, so a log does
not fill with progress.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, TextIO

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from ..clock import monotonic_s
from ..link.anomalies import LinkAnomalies

__all__ = ["StatusPrinter", "format_status", "group_errors", "min_separation"]


def min_separation(pos_ned_m: ArrayLike, alive: ArrayLike | None = None) -> float:
    """Smallest distance [m] between two live vehicles (inf with fewer than two)."""
    p = np.asarray(pos_ned_m, dtype=np.float64)
    if alive is not None:
        p = p[np.asarray(alive, dtype=bool)]
    p = p[np.isfinite(p).all(axis=1)]
    if len(p) < 2:
        return math.inf
    d, _ = cKDTree(p).query(p, k=2)
    return float(d[:, 1].min())


def group_errors(err_m: ArrayLike, group: NDArray[np.integer[Any]], alive: ArrayLike | None = None) -> list[float]:
    """Largest tracking error [m] per group 0 (the leader) .. G over live vehicles (NaN if none)."""
    e = np.asarray(err_m, dtype=np.float64)
    ok = np.isfinite(e)
    if alive is not None:
        ok &= np.asarray(alive, dtype=bool)
    g = np.asarray(group, dtype=np.intp)
    out = np.full(int(g.max()) + 1, -np.inf)
    np.maximum.at(out, g[ok], e[ok])  # one pass over the fleet, not one per group
    return np.where(np.isfinite(out), out, np.nan).tolist()


@dataclass(frozen=True, slots=True)
class _Bar:
    width: int = 10

    def __call__(self, fraction: float) -> str:
        f = min(max(fraction, 0.0), 1.0) if math.isfinite(fraction) else 0.0
        full = round(f * self.width)
        return "#" * full + "-" * (self.width - full)


def format_status(*, mission: str, phase: str, t_s: float, duration_s: float, stage: str,
                  stage_index: int, stages: int, stage_progress: float, group_err_m: Sequence[float],
                  flying: int, total: int, lost: int, excluded: int, max_age_s: float,
                  min_sep_m: float, safety_radius_m: float, paused: bool = False,
                  max_groups: int = 8, note: str = "", stale_dropped: int = 0,
                  position_jumps: int = 0, anomalies: LinkAnomalies | None = None,
                  signature_failures: int = 0) -> str:
    """One status line (no newline); ``note`` (the vehicles that cannot follow) goes last.
    ``anomalies``: the link's counters, the non-zero ones shown (without it,
    ``stale_dropped`` / ``position_jumps``: the positions dropped so far as late and flagged
    as jumps); ``signature_failures``: frames with a fleet vehicle's system id refused by
    MAVLink signing (forged, replayed, unsigned), shown when not 0."""
    parts = [f"{mission} {phase}{' PAUSED' if paused else ''}"]
    if stage_index >= 0:
        parts.append(f"[{stage} {stage_index + 1}/{stages} |{_Bar()(stage_progress)}| "
                     f"{100 * min(max(stage_progress, 0.0), 1.0):3.0f}%]")
    if math.isfinite(t_s):
        parts.append(f"t={t_s:.1f}/{duration_s:.1f}s")
    if group_err_m:
        errs = [f"L{group_err_m[0]:.1f}"] + [f"g{g} {e:.1f}" for g, e in enumerate(group_err_m[1:], 1)]
        if len(errs) > max_groups + 1:
            worst = max(range(1, len(group_err_m)), key=lambda g: -math.inf if math.isnan(group_err_m[g])
                        else group_err_m[g])
            errs = [*errs[:1], f"max g{worst} {group_err_m[worst]:.1f}"]
        parts.append("err[m] " + " ".join(errs))
    link = f"link {flying}/{total} ok"
    if lost:
        link += f", {lost} lost"
    if excluded:
        link += f", {excluded} out"
    if math.isfinite(max_age_s):
        link += f", age {max_age_s:.2f}s"
    if anomalies is None:
        anomalies = LinkAnomalies(stale_dropped=stale_dropped, position_jumps=position_jumps)
    brief = anomalies.brief()
    if brief:
        link += ", " + brief
    if signature_failures:
        link += f", {signature_failures} bad sig"
    parts.append(link)
    if math.isfinite(min_sep_m):
        flag = "" if min_sep_m >= safety_radius_m else " BELOW SAFETY RADIUS"
        parts.append(f"sep {min_sep_m:.1f} m (>= {safety_radius_m:g}){flag}")
    if note:
        parts.append(note)
    return " ".join(parts)


class StatusPrinter:
    """Write status lines to ``stream``: in place on a TTY, sparsely into files and pipes.

    Parameters
    ----------
    stream : text stream
        Default ``sys.stderr``.
    interval_s, pipe_interval_s : float
        Wall seconds between lines on a terminal / elsewhere.
    enabled : bool
        False prints nothing.
    """

    def __init__(self, stream: TextIO | None = None, *, interval_s: float = 1.0,
                 pipe_interval_s: float = 10.0, enabled: bool = True) -> None:
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.interval_s = interval_s if self.tty else pipe_interval_s
        self._next = -math.inf
        self._last_key = ""
        self._dirty = False  # a TTY line without its newline

    def due(self, key: str = "") -> bool:
        """True when a line should be printed now (time, or ``key`` (the phase) changed)."""
        return self.enabled and (monotonic_s() >= self._next or key != self._last_key)

    def show(self, line: str, key: str = "") -> None:
        if not self.enabled:
            return
        self._next = monotonic_s() + self.interval_s
        self._last_key = key
        if self.tty:
            self.stream.write("\r\x1b[K" + line)
            self._dirty = True
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def message(self, text: str) -> None:
        """A message on its own line (events, errors), not overwritten by the status."""
        if not self.enabled:
            return
        if self._dirty:
            self.stream.write("\n")
            self._dirty = False
        self.stream.write(text + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self._dirty:
            self.stream.write("\n")
            self.stream.flush()
            self._dirty = False
