"""Issue 23: the map under the web view. Leaflet vendored into the package (no CDN), the tiles
from a local MBTiles / PMTiles file the ground station serves (made here: tests/maptiles.py,
nothing downloaded) or an operator's URL template, and, without tiles, a scaled grid with
latitude / longitude labels. In the real headless Chromium: the swarm of an anchored mission
drawn where it is on the Earth, over tiles fetched from the local file, live and in a replay.
"""

from __future__ import annotations

import asyncio
import json
import sqlite3
from importlib import resources
from pathlib import Path

import numpy as np
import pymap3d
import pytest

pytest.importorskip("aiohttp")
import aiohttp
from maptiles import make_mbtiles, make_pmtiles, tile_range
from test_web import FakeRunner

from gcs_swarm.mission import load_mission
from gcs_swarm.web import LiveView, ReplayView, WebConfig
from gcs_swarm.web.mapscene import live_origin, map_fields
from gcs_swarm.web.tiles import TileError, open_tiles

ROOT = Path(__file__).resolve().parents[1]
GEO = ROOT / "missions" / "quick_demo_geo.yaml"
ORIGIN = (47.397742, 8.545594, 488.0)


@pytest.fixture(scope="module")
def tile_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("tiles")
    mb = make_mbtiles(d / "site.mbtiles", *ORIGIN[:2], radius_m=250.0, zooms=(17, 18))
    return mb, make_pmtiles(d / "site.pmtiles", mb)


@pytest.fixture(scope="module")
def geo_mission():
    return load_mission(GEO, check=False)


def test_leaflet_is_vendored_with_its_licence_and_packaged():
    static = resources.files("gcs_swarm.web").joinpath("static")
    assert "Leaflet 1.9.4" in static.joinpath("leaflet", "leaflet.js").read_text()[:200]
    assert "BSD 2-Clause" in static.joinpath("leaflet", "LICENSE").read_text()
    page = static.joinpath("index.html").read_text()
    assert "leaflet/leaflet.js" in page and "//unpkg" not in page and "cdn" not in page.lower()
    pyproject = (ROOT / "pyproject.toml").read_text()
    assert '"static/leaflet/*", "static/leaflet/images/*"' in pyproject


def test_a_tile_file_serves_xyz_tiles_from_its_tms_rows(tile_files):
    mb, _ = tile_files
    xs, ys = tile_range(*ORIGIN[:2], 50.0, 18)
    x, y = xs[0], ys[0]
    row = sqlite3.connect(mb).execute("SELECT tile_data FROM tiles WHERE zoom_level=18 AND tile_column=? AND tile_row=?",
                                      (x, (1 << 18) - 1 - y)).fetchone()[0]
    for path in tile_files:
        src = open_tiles(str(path))
        assert src is not None and src.info()["url"] == "tiles/{z}/{x}/{y}"
        assert (src.min_zoom, src.max_zoom) == (17, 18)
        data, kind = src.tile(18, x, y)
        assert data == row and kind == "image/png" and data[:4] == b"\x89PNG"
        assert src.tile(18, 0, 0) is None  # not in the file


@pytest.mark.parametrize(("text", "words"), [
    ("http://tiles.local/{z}/{x}.png", "needs {y}"),
    ("/nowhere/site.mbtiles", "no such file"),
    ("site.geojson", "expected a URL template"),
])
def test_a_bad_tiles_value_is_refused_naming_it(text, words):
    with pytest.raises(TileError, match="--tiles") as exc:
        open_tiles(text)
    assert words in str(exc.value) and text in str(exc.value)


def test_a_vector_or_broken_tile_file_is_refused(tmp_path):
    vec = tmp_path / "roads.mbtiles"
    db = sqlite3.connect(vec)
    db.execute("CREATE TABLE metadata (name TEXT, value TEXT)")
    db.execute("CREATE TABLE tiles (zoom_level INTEGER, tile_column INTEGER, tile_row INTEGER, tile_data BLOB)")
    db.execute("INSERT INTO metadata VALUES ('format', 'pbf')")
    db.commit()
    with pytest.raises(TileError, match="'pbf'; the map draws raster tiles"):
        open_tiles(str(vec))
    (tmp_path / "junk.pmtiles").write_bytes(b"not pmtiles")
    with pytest.raises(TileError, match="not a readable PMTiles"):
        open_tiles(str(tmp_path / "junk.pmtiles"))
    with pytest.raises(TileError, match="no such file"):
        LiveView(WebConfig(port=0, tiles=str(tmp_path / "gone.mbtiles")))


def test_the_scene_places_the_mission_frame_on_the_earth(geo_mission, tile_files):
    runner = FakeRunner(geo_mission)
    assert live_origin(runner) == list(ORIGIN)  # the mission's own origin
    plain = FakeRunner(load_mission(ROOT / "missions" / "quick_demo.yaml", check=False))
    assert live_origin(plain) is None  # none until the fleet's frame is known

    class Frame:
        origin = (-35.363261, 149.165230, 584.0)

    class Fleet:
        frame = Frame()

    class Policy:
        offset_ned_m = np.array([10.0, -5.0, -1.0])

    plain.fleet, plain.policy = Fleet(), Policy()  # type: ignore[assignment]
    got = live_origin(plain)
    want = pymap3d.ned2geodetic(10.0, -5.0, -1.0, *Frame.origin)
    assert got is not None and got[:2] == pytest.approx(list(want[:2]), abs=1e-7)
    assert got[2] == pytest.approx(float(want[2]), abs=1e-3)  # the leader's ground, 1 m above the frame's origin
    fields = map_fields(geo_mission, live_origin(runner), open_tiles(str(tile_files[0])))
    assert fields["map"]["origin"] == list(ORIGIN) and fields["map"]["tiles"]["source"] == "site.mbtiles"
    assert "geofence" not in fields  # drawn only when the mission has one
    fenced = map_fields({"geofence": {"polygon_ne_m": [[0, 0], [100, 0], [100, 50]]}}, None, None)
    assert fenced["geofence"] == {"polygon_ne_m": [[0, 0], [100, 0], [100, 50]]}


async def test_the_ground_station_serves_leaflet_the_map_script_and_the_files_tiles(tile_files):
    xs, ys = tile_range(*ORIGIN[:2], 50.0, 17)
    async with LiveView(WebConfig(port=0, tiles=str(tile_files[1]))) as view:
        base = f"http://127.0.0.1:{view.port}"
        async with aiohttp.ClientSession() as http:
            for path, kind in (("/leaflet/leaflet.js", "application/javascript"), ("/leaflet/leaflet.css", "text/css"),
                               ("/leaflet/images/layers.png", "image/png"), ("/map.js", "application/javascript"),
                               (f"/tiles/17/{xs[0]}/{ys[0]}", "image/png")):
                async with http.get(base + path) as r:
                    assert r.status == 200 and r.content_type == kind, path
            for path in ("/tiles/17/0/0", "/tiles/17/x/1", "/tiles/40/1/1", "/leaflet/../server.py",
                         "/leaflet/LICENSE.txt"):
                async with http.get(base + path) as r:
                    assert r.status in (400, 404), path
        assert view.tiles is not None and view.tiles.served == 1 and view.tiles.missing == 1


# ---- in the real headless Chromium ---------------------------------------------------------

webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is not installed (the test extra)")
from test_web_browser import Page, browser  # noqa: E402, F401


def _ll(n: float, e: float) -> tuple[float, float]:
    lat, lon, _ = pymap3d.ned2geodetic(n, e, 0.0, *ORIGIN)
    return float(lat), float(lon)


@pytest.mark.slow
async def test_the_live_map_shows_the_swarm_over_tiles_from_the_local_file(browser, geo_mission, tile_files):  # noqa: F811
    runner = FakeRunner(geo_mission)
    page = Page(browser)
    async with LiveView(WebConfig(port=0, tiles=str(tile_files[0]))) as view:
        view.bind(runner)

        async def ticking() -> None:
            while True:
                runner.on_tick(runner)  # type: ignore[misc]
                await asyncio.sleep(0.05)
        ticker = asyncio.create_task(ticking())
        try:
            await page.get(view.url)
            n = geo_mission.layout.size
            await page.wait("the map beside the top view", lambda v: v == "on", "document.body.dataset.map")
            await page.wait("a map marker per vehicle", lambda v: v == str(n), "document.getElementById('map').dataset.markers")
            loaded = await page.wait("tiles drawn", lambda v: v and int(v) >= 4,
                                     "document.getElementById('map').dataset.tilesLoaded", timeout_s=20)
            assert view.tiles is not None and view.tiles.served >= int(loaded)
            # a tile the page could not draw is one beyond the file's 250 m (404), never a broken one
            errors = int(await page.js("document.getElementById('map').dataset.tileErrors"))
            assert errors == view.tiles.missing
            # the leader is drawn where it is on the Earth (the page's tangent plane against pymap3d)
            lead = json.loads(await page.js("document.getElementById('map').dataset.leader"))
            pos = runner.pos[0]
            assert lead == pytest.approx(_ll(pos[0], pos[1]), abs=2e-6)  # ~0.2 m, and the fleet moves
            # the mast, the route and the vehicles are Leaflet layers on the map's panes
            assert await page.js("document.getElementById('map').dataset.obstacles") == "1"
            assert await page.js("document.querySelectorAll('#map .leaflet-tile-loaded').length") >= 4
            assert await page.js("document.getElementById('top').dataset.markers") == str(n)  # the metre view stays
        finally:
            ticker.cancel()
    assert not view.problems, list(view.problems)


@pytest.mark.slow
async def test_the_replay_of_an_anchored_flight_draws_a_lat_lon_grid_without_tiles(browser, tmp_path):  # noqa: F811
    from gcs_swarm.offline import simulate

    simulate(GEO, tmp_path, progress=False)
    assert json.loads((tmp_path / "plan.json").read_text())["origin"] == list(ORIGIN)
    page = Page(browser)
    async with ReplayView(tmp_path, WebConfig(port=0)) as view:
        assert view.meta["map"] == {"origin": list(ORIGIN), "tiles": None}
        await page.get(view.url)
        await page.wait("the map", lambda v: v == "on", "document.body.dataset.map")
        assert await page.js("document.getElementById('map').dataset.kind") == "grid"
        await page.wait("a marker per vehicle", lambda v: v == "10", "document.getElementById('map').dataset.markers")
        lines = int(await page.wait("grid lines", lambda v: v and int(v) >= 4, "document.getElementById('map').dataset.gridLines"))
        labels = await page.js("Array.from(document.querySelectorAll('#map .gridlabel')).map(e => e.textContent)")
        assert len(labels) == lines and any(s.startswith("47.39") for s in labels) and any(s.startswith("8.54") for s in labels)
        # the last deadline: the leader drawn at the logged position
        k = len(view.meta["stages"]) - 1
        await page.js(f"document.querySelector('#deadlines tbody tr[data-stage=\"{k}\"]').click()")
        frame = int(await page.js("document.body.dataset.frame"))
        n_lead, e_lead = await page.js(f"[replay.pos[{frame} * replay.n * 3], replay.pos[{frame} * replay.n * 3 + 1]]")
        lead = json.loads(await page.js("document.getElementById('map').dataset.leader"))
        assert lead == pytest.approx(_ll(n_lead, e_lead), abs=2e-6)
