"""The rows a recorder keeps in memory, to summarise a flight without reading flight.csv back.

:class:`KeptRows` holds every tick's numbers as :class:`~.recorder.FlightRecorder` formats them
and arranges them into the :class:`~.reader.FlightGrid` that reading the file back would give:
each column rounded to the decimals flight.csv keeps (:data:`~.format._DECIMALS`), so that
``summarize_grid(kept.grid(...), plan)`` is ``summarize(log_dir)`` without parsing the file
(``tests/test_flightlog.py`` checks they agree). The offline flight keeps its rows (43 uavs x
8,600 ticks: 41 MB); a live flight does not (1,000 uavs for an hour would be gigabytes) and is
summarised from its file.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..swarm import SwarmLayout
from .format import _DECIMALS
from .reader import FlightGrid

__all__ = ["KeptRows"]

# the recorder's row: tick, t, x, y, z, vx, vy, vz, ax, ay, az, err, alive, saturated
_COLUMN_DECIMALS = [_DECIMALS[c] for c in ("t", "x", "y", "z", "vx", "vy", "vz", "ax_cmd", "ay_cmd", "az_cmd", "err")]


class KeptRows:
    """Every recorded tick's row block ``(N, 14)`` and its stage's name."""

    def __init__(self) -> None:
        self._rows: list[NDArray[np.float64]] = []
        self._stages: list[str] = []

    def add(self, row: NDArray[np.float64], stage_name: str) -> None:
        """Keep one tick (``row`` is copied)."""
        self._rows.append(row.copy())
        self._stages.append(stage_name)

    def __len__(self) -> int:
        return len(self._rows)

    def grid(self, layout: SwarmLayout, sysid: NDArray[np.int64], stage_names: list[str]) -> FlightGrid:
        """The :class:`FlightGrid` of the kept ticks, as flight.csv would read back; stages by
        their index in ``stage_names`` (the plan's, -1: none)."""
        n = layout.size
        a = np.stack(self._rows) if self._rows else np.zeros((0, n, 14))
        for col, decimals in enumerate(_COLUMN_DECIMALS, start=1):
            a[:, :, col] = np.round(a[:, :, col], decimals)
        lookup = {name: k for k, name in enumerate(stage_names)}
        return FlightGrid(
            tick=a[:, 0, 0].astype(np.int64), t_s=a[:, 0, 1].copy(),
            stage=np.array([lookup.get(s, -1) for s in self._stages], dtype=np.int64),
            pos_ned_m=a[:, :, 2:5], vel_ned_mps=a[:, :, 5:8], accel_cmd_ned_mps2=a[:, :, 8:11],
            err_m=a[:, :, 11], alive=a[:, :, 12] != 0, saturated=a[:, :, 13] != 0,
            group=np.asarray(layout.group, dtype=np.int64).copy(),
            role=np.asarray(layout.role, dtype=np.int8).copy(), sysid=np.asarray(sysid, dtype=np.int64).copy())
