"""The flight log's format: file names, columns, and the one JSON writer."""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..swarm import Role

__all__ = ["COLUMNS", "FLIGHT_CSV", "NO_STAGE", "PLAN_JSON", "SUMMARY_JSON", "write_json", "write_summary"]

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

_ROLE_NAMES = tuple(str(r) for r in Role)  # index == Role value
_FORBIDDEN_IN_NAMES = (",", '"', "\n", "\r")

# Tolerances for "the limit was reached": the log keeps 4 decimals of each acceleration
# component and 3 of each velocity component, so a norm read back can differ from the
# controller's by up to ~1e-4 m/s^2 / 1e-3 m/s; 0.1 % of the limit is well above both.
_LIMIT_REACHED_REL = 1e-3


def json_ready(obj: Any) -> Any:
    """``obj`` as plain JSON data: NumPy values as Python ones, NaN and infinities as None."""
    if isinstance(obj, float):  # np.float64 too
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, Mapping):
        return {k: json_ready(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_ready(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_ready(obj.tolist())
    if isinstance(obj, np.generic):
        return json_ready(obj.item())
    return obj


def write_json(path: str | os.PathLike[str], data: Mapping[str, Any]) -> None:
    """Write ``data`` to ``path`` as JSON, atomically, always valid (NaN and infinities: null).

    Written to a temporary file and renamed, so a reader never sees half a document.
    """
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(json_ready(data), indent=2, allow_nan=False) + "\n", encoding="utf-8")
    os.replace(tmp, path)


def write_summary(log_dir: str | os.PathLike[str], summary: Mapping[str, Any]) -> Path:
    """Write ``log_dir/summary.json`` (:func:`write_json`); returns its path."""
    path = Path(log_dir) / SUMMARY_JSON
    write_json(path, summary)
    return path
