"""Where the vehicles of a fleet start: a grid around one home, or one home per line of a file."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pymap3d

from .errors import SimConfigError

__all__ = ["DEFAULT_HOME", "grid_homes", "load_homes", "parse_home"]

#: ArduPilot SITL's default location (CMAC, Canberra): lat [deg], lon [deg], alt [m AMSL].
DEFAULT_HOME = (-35.363261, 149.165230, 584.0)


def _check(lat: float, lon: float, alt: float, *, path: str | None = None, line: int | None = None,
           text: str = "") -> tuple[float, float, float]:
    for name, v, lo, hi in (("lat", lat, -90.0, 90.0), ("lon", lon, -180.0, 180.0),
                            ("alt", alt, -1000.0, 10000.0)):
        if not (math.isfinite(v) and lo <= v <= hi):
            raise SimConfigError(f"{name} must be within {lo}..{hi}, got {v!r} (in {text!r})",
                                 path=path, line=line, field=name, value=v)
    return lat, lon, alt


def parse_home(text: str) -> tuple[float, float, float]:
    """Parse ``"LAT,LON,ALT"`` [deg, deg, m AMSL]."""
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) != 3:
        raise SimConfigError(f"expected LAT,LON,ALT, got {text!r}", field="--home", value=text)
    try:
        lat, lon, alt = (float(p) for p in parts)
    except ValueError:
        raise SimConfigError(f"expected three numbers LAT,LON,ALT, got {text!r}", field="--home",
                             value=text) from None
    return _check(lat, lon, alt, text=text)


def grid_homes(count: int, home: tuple[float, float, float] = DEFAULT_HOME,
               spacing_m: float = 5.0) -> np.ndarray:
    """Homes of ``count`` vehicles on a square grid, north-east of ``home``.

    Returns an array (count, 3) of lat [deg], lon [deg], alt [m AMSL]; vehicle ``i`` sits
    ``(i // cols) * spacing_m`` north and ``(i % cols) * spacing_m`` east of ``home``.
    """
    if count < 1:
        raise SimConfigError(f"count must be >= 1, got {count}", field="count", value=count)
    if not (math.isfinite(spacing_m) and spacing_m >= 0):
        raise SimConfigError(f"spacing must be >= 0 m, got {spacing_m!r}", field="spacing", value=spacing_m)
    cols = math.ceil(math.sqrt(count))
    i = np.arange(count)
    north = (i // cols) * spacing_m
    east = (i % cols) * spacing_m
    lat, lon, alt = pymap3d.ned2geodetic(north, east, np.zeros(count), *home)
    return np.stack([lat, lon, alt], axis=1)


def load_homes(path: str | Path, count: int) -> np.ndarray:
    """Read one home per vehicle from ``path``; the first ``count`` are used.

    ``.json``: a list of ``[lat, lon, alt]`` or ``{"lat":..., "lon":..., "alt":...}``.
    Anything else: CSV lines ``lat,lon,alt`` (blank lines and ``#`` comments skipped).
    Errors name the file, the line and the bad value.
    """
    p = str(path)
    try:
        text = Path(path).read_text()
    except OSError as e:
        raise SimConfigError(f"cannot read homes file: {e.strerror}", path=p) from None
    rows: list[tuple[float, float, float]] = []
    if p.lower().endswith(".json"):
        try:
            data = json.loads(text)
        except json.JSONDecodeError as e:
            raise SimConfigError(f"not valid JSON: {e.msg}", path=p, line=e.lineno) from None
        if not isinstance(data, list):
            raise SimConfigError("expected a JSON list of homes", path=p, value=type(data).__name__)
        for k, item in enumerate(data):
            where = f"homes[{k}]"
            try:
                if isinstance(item, dict):
                    vals = (float(item["lat"]), float(item["lon"]), float(item["alt"]))
                elif isinstance(item, list) and len(item) == 3:
                    vals = (float(item[0]), float(item[1]), float(item[2]))
                else:
                    raise TypeError
            except (KeyError, TypeError, ValueError):
                raise SimConfigError(f"{where}: expected [lat, lon, alt] or {{lat, lon, alt}}, got {item!r}",
                                     path=p, field=where, value=item) from None
            rows.append(_check(*vals, path=p, text=json.dumps(item)))
    else:
        for lineno, row in enumerate(csv.reader(text.splitlines()), start=1):
            if not row or not "".join(row).strip() or row[0].lstrip().startswith("#"):
                continue
            if len(row) != 3:
                raise SimConfigError(f"expected lat,lon,alt, got {','.join(row)!r}", path=p,
                                     line=lineno, value=row)
            try:
                lat, lon, alt = (float(v) for v in row)
            except ValueError:
                raise SimConfigError(f"expected three numbers lat,lon,alt, got {','.join(row)!r}",
                                     path=p, line=lineno, value=row) from None
            rows.append(_check(lat, lon, alt, path=p, line=lineno, text=",".join(row)))
    if len(rows) < count:
        raise SimConfigError(f"has {len(rows)} homes but {count} vehicles were asked for", path=p,
                             field="count", value=count)
    return np.array(rows[:count], dtype=np.float64)
