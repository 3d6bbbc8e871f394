"""A small raster tile file made here, for the map's tests and docs/screenshot.py (no tile is
downloaded): synthetic fields, a track and a grid, seamless across tiles, in an MBTiles 1.3
file (SQLite; TMS rows) and, converted by the ``pmtiles`` package, a PMTiles archive."""

from __future__ import annotations

import io
import math
import sqlite3
from pathlib import Path

import numpy as np
from PIL import Image

__all__ = ["make_mbtiles", "make_pmtiles", "tile_range"]


def tile_range(lat: float, lon: float, radius_m: float, z: int) -> tuple[range, range]:
    """The XYZ tile columns and rows at zoom ``z`` covering ``radius_m`` around (lat, lon)."""
    dlat = math.degrees(radius_m / 6378137.0)
    dlon = dlat / math.cos(math.radians(lat))

    def xy(la: float, lo: float) -> tuple[int, int]:
        n = 1 << z
        x = int((lo + 180.0) / 360.0 * n)
        y = int((1.0 - math.asinh(math.tan(math.radians(la))) / math.pi) / 2.0 * n)
        return x, y
    x0, y0 = xy(lat + dlat, lon - dlon)
    x1, y1 = xy(lat - dlat, lon + dlon)
    return range(x0, x1 + 1), range(y0, y1 + 1)


def _png(z: int, x: int, y: int) -> bytes:
    """One 256 px tile: fields by the world pixel coordinates, so neighbours join seamlessly."""
    n = 256 * (1 << z)
    px = (x * 256 + np.arange(256))[None, :] / n
    py = (y * 256 + np.arange(256))[:, None] / n
    lon = px * 360.0 - 180.0
    lat = np.degrees(np.arctan(np.sinh(np.pi * (1 - 2 * py))))
    # fields ~40 m across (1/2500 deg), shaded by a hash of the field's index
    fi, fj = np.floor(lat * 2500.0), np.floor(lon * 1700.0)
    shade = (np.sin(fi * 12.9898 + fj * 78.233) * 43758.5453) % 1.0
    img = np.empty((256, 256, 3), dtype=np.uint8)
    img[..., 0] = (70 + 50 * shade).astype(np.uint8)
    img[..., 1] = (105 + 60 * shade).astype(np.uint8)
    img[..., 2] = (55 + 25 * shade).astype(np.uint8)
    edge = (np.abs(lat * 2500.0 - np.round(lat * 2500.0)) < 0.02) | (np.abs(lon * 1700.0 - np.round(lon * 1700.0)) < 0.02)
    img[edge] = (150, 140, 110)  # the hedges and tracks between fields
    buf = io.BytesIO()
    Image.fromarray(img, "RGB").save(buf, "PNG", optimize=False)
    return buf.getvalue()


def make_mbtiles(path: str | Path, lat: float, lon: float, *, radius_m: float = 400.0,
                 zooms: tuple[int, ...] = (16, 17, 18)) -> Path:
    """An MBTiles file around (lat, lon) [deg] at ``zooms``; returns its path."""
    p = Path(path)
    p.unlink(missing_ok=True)
    db = sqlite3.connect(p)
    db.execute("CREATE TABLE metadata (name TEXT, value TEXT)")
    db.execute("CREATE TABLE tiles (zoom_level INTEGER, tile_column INTEGER, tile_row INTEGER, tile_data BLOB)")
    db.executemany("INSERT INTO metadata VALUES (?, ?)", [
        ("name", "gcs-swarm test fields"), ("format", "png"), ("type", "baselayer"), ("version", "1.3"),
        ("minzoom", str(min(zooms))), ("maxzoom", str(max(zooms))),
        ("bounds", f"{lon - 0.01},{lat - 0.01},{lon + 0.01},{lat + 0.01}"),
        ("attribution", "synthetic test tiles")])
    for z in zooms:
        xs, ys = tile_range(lat, lon, radius_m, z)
        db.executemany("INSERT INTO tiles VALUES (?, ?, ?, ?)",
                       [(z, x, (1 << z) - 1 - y, _png(z, x, y)) for x in xs for y in ys])
    db.commit()
    db.close()
    return p


def make_pmtiles(path: str | Path, mbtiles: str | Path) -> Path:
    """The same tiles as a PMTiles archive (the ``pmtiles`` package's converter)."""
    from pmtiles.convert import mbtiles_to_pmtiles

    mbtiles_to_pmtiles(str(mbtiles), str(path), None)
    return Path(path)
