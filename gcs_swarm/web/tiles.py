"""The map under the web view: Leaflet (vendored, no CDN) and the tiles it draws.

The field has no internet, so nothing the page needs comes from elsewhere: Leaflet 1.9.4 is in
``static/leaflet/`` (its BSD-2-Clause LICENSE beside it), and the tiles come from (``--tiles``)

* ``URL``: a template ``http(s)://HOST/.../{z}/{x}/{y}.png`` the page fetches itself (a tile
  server on the field's network, or the internet where there is one);
* ``FILE.mbtiles``: an MBTiles 1.x file (SQLite, raster tiles: png / jpg / webp; TMS rows);
* ``FILE.pmtiles``: a PMTiles v3 archive (raster), read with the ``pmtiles`` package;

a file is served by the ground station itself at ``/tiles/{z}/{x}/{y}`` (XYZ, as Leaflet asks).
Without tiles the page draws a scaled grid with latitude / longitude labels. Vector tiles
(MVT / pbf) are refused by name: Leaflet draws raster tiles.
"""

from __future__ import annotations

import sqlite3
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from aiohttp import web

from ..errors import GcsSwarmError

__all__ = ["MBTilesSource", "PMTilesSource", "TileError", "TileSource", "UrlTiles", "add_map_routes",
           "open_tiles"]

_TYPES = {"png": "image/png", "jpg": "image/jpeg", "jpeg": "image/jpeg", "webp": "image/webp"}
#: The vendored files the page may ask for (nothing else under static/ is served by name).
_LEAFLET = {"leaflet.js": "application/javascript", "leaflet.css": "text/css",
            "images/layers.png": "image/png", "images/layers-2x.png": "image/png",
            "images/marker-icon.png": "image/png", "images/marker-icon-2x.png": "image/png",
            "images/marker-shadow.png": "image/png"}


class TileError(GcsSwarmError, ValueError):
    """A ``--tiles`` value that names no usable tile source (the message says which and why)."""


@dataclass
class TileSource:
    """Where the page's tiles come from: what the page is told (:meth:`info`) and, for a file,
    the tiles themselves (:meth:`tile`). ``served`` counts the tiles sent, ``missing`` the
    requests for tiles the file does not hold."""

    name: str
    min_zoom: int = 0
    max_zoom: int = 19
    attribution: str = ""
    served: int = field(default=0, init=False)
    missing: int = field(default=0, init=False)

    def info(self) -> dict[str, Any]:
        """The scene's ``map.tiles``: the URL template the page fetches, the zooms, the attribution."""
        return {"url": "tiles/{z}/{x}/{y}", "min_zoom": self.min_zoom, "max_zoom": self.max_zoom,
                "attribution": self.attribution, "source": self.name}

    def tile(self, z: int, x: int, y: int) -> tuple[bytes, str] | None:
        """Tile ``z/x/y`` (XYZ: row 0 at the north) and its content type; None if absent."""
        return None


@dataclass
class UrlTiles(TileSource):
    """An operator's URL template: the page fetches the tiles from it directly."""

    def info(self) -> dict[str, Any]:
        return {**super().info(), "url": self.name}


class MBTilesSource(TileSource):
    """A raster MBTiles file (SQLite: ``metadata`` and ``tiles`` tables, TMS rows), read-only."""

    def __init__(self, path: str | Path) -> None:
        p = Path(path)
        if not p.is_file():
            raise TileError(f"--tiles {path}: no such file")
        try:
            self._db = sqlite3.connect(f"{p.resolve().as_uri()}?mode=ro", uri=True, check_same_thread=False)
            meta = dict(self._db.execute("SELECT name, value FROM metadata").fetchall())
            zooms = self._db.execute("SELECT MIN(zoom_level), MAX(zoom_level) FROM tiles").fetchone()
        except sqlite3.DatabaseError as exc:
            raise TileError(f"--tiles {path}: not an MBTiles file ({exc})") from None
        fmt = str(meta.get("format", "png")).lower()
        if fmt not in _TYPES:
            raise TileError(f"--tiles {path}: its tiles are {fmt!r}; the map draws raster tiles (png, jpg, webp)")
        if zooms is None or zooms[0] is None:
            raise TileError(f"--tiles {path}: the file holds no tiles")
        self._type = _TYPES[fmt]
        super().__init__(name=p.name, min_zoom=int(meta.get("minzoom", zooms[0])),
                         max_zoom=int(meta.get("maxzoom", zooms[1])), attribution=str(meta.get("attribution", "")))

    def tile(self, z: int, x: int, y: int) -> tuple[bytes, str] | None:
        row = self._db.execute("SELECT tile_data FROM tiles WHERE zoom_level = ? AND tile_column = ? AND tile_row = ?",
                               (z, x, (1 << z) - 1 - y)).fetchone()
        return None if row is None else (bytes(row[0]), self._type)


class PMTilesSource(TileSource):
    """A raster PMTiles v3 archive, memory-mapped (the ``pmtiles`` package's reader)."""

    def __init__(self, path: str | Path) -> None:
        try:
            from pmtiles.reader import MmapSource, Reader
            from pmtiles.tile import TileType
        except ImportError:
            raise TileError("--tiles FILE.pmtiles needs the pmtiles package: pip install pmtiles") from None
        p = Path(path)
        try:
            self._file = p.open("rb")
            self._reader = Reader(MmapSource(self._file))
            header = self._reader.header()
        except Exception as exc:  # the reader's own errors (MagicNumberNotFound...) name no builtin
            raise TileError(f"--tiles {path}: not a readable PMTiles v3 archive ({type(exc).__name__}: {exc})") from None
        kind = header.get("tile_type")
        types = {TileType.PNG: "image/png", TileType.JPEG: "image/jpeg", TileType.WEBP: "image/webp"}
        if kind not in types:
            raise TileError(f"--tiles {path}: its tiles are {getattr(kind, 'name', kind)}; the map draws raster "
                            "tiles (png, jpg, webp)")
        self._type = types[kind]
        meta = self._reader.metadata() or {}
        super().__init__(name=p.name, min_zoom=int(header.get("min_zoom", 0)), max_zoom=int(header.get("max_zoom", 19)),
                         attribution=str(meta.get("attribution", "")))

    def tile(self, z: int, x: int, y: int) -> tuple[bytes, str] | None:
        data = self._reader.get(z, x, y)
        return None if data is None else (bytes(data), self._type)


def open_tiles(text: str | None) -> TileSource | None:
    """The tile source ``--tiles TEXT`` names (see the module), None for none.

    Raises
    ------
    TileError
        Naming the value and what is wrong with it.
    """
    if text is None or not str(text).strip():
        return None
    s = str(text).strip()
    if s.startswith(("http://", "https://")):
        missing = [k for k in ("{z}", "{x}", "{y}") if k not in s]
        if missing:
            raise TileError(f"--tiles {s}: a URL template needs {', '.join(missing)} "
                            "(e.g. http://tiles.local/{z}/{x}/{y}.png)")
        return UrlTiles(name=s)
    low = s.lower()
    if low.endswith(".mbtiles"):
        return MBTilesSource(s)
    if low.endswith(".pmtiles"):
        return PMTilesSource(s)
    raise TileError(f"--tiles {s}: expected a URL template http(s)://.../{{z}}/{{x}}/{{y}}.png, a .mbtiles or a "
                    ".pmtiles file")


def _static_bytes(name: str) -> bytes:
    return resources.files("gcs_swarm.web").joinpath("static", name).read_bytes()


def add_map_routes(app: web.Application, source: TileSource | None) -> None:
    """Serve the vendored Leaflet, the page's map script and (a file's) tiles."""
    cache = {"Cache-Control": "max-age=3600"}

    async def leaflet(request: web.Request) -> web.Response:
        name = request.match_info["name"]
        if name not in _LEAFLET:
            raise web.HTTPNotFound()
        return web.Response(body=_static_bytes(f"leaflet/{name}"), content_type=_LEAFLET[name], headers=cache)

    async def map_js(request: web.Request) -> web.Response:
        return web.Response(body=_static_bytes("map.js"), content_type="application/javascript",
                            headers={"Cache-Control": "no-store"})

    async def tile(request: web.Request) -> web.Response:
        try:
            z, x, y = (int(request.match_info[k]) for k in ("z", "x", "y"))
        except ValueError:
            raise web.HTTPBadRequest(text="tiles/{z}/{x}/{y}: integers") from None
        if source is None or not (0 <= z <= 30 and 0 <= x < (1 << z) and 0 <= y < (1 << z)):
            raise web.HTTPNotFound()
        got = source.tile(z, x, y)
        if got is None:
            source.missing += 1
            raise web.HTTPNotFound()
        source.served += 1
        return web.Response(body=got[0], content_type=got[1], headers=cache)

    app.router.add_get("/leaflet/{name:.+}", leaflet)
    app.router.add_get("/map.js", map_js)
    app.router.add_get("/tiles/{z}/{x}/{y}", tile)
