"""Take the README's screenshot: the live view of a demo flight, in Debian's headless Chromium.

    .venv/bin/python docs/screenshot.py missions/paper_obstacle.yaml docs/web_view_paper_obstacle.png --at 240
    .venv/bin/python docs/screenshot.py missions/quick_demo_geo.yaml docs/web_view_map.png --at 27 --make-tiles

``--tiles URL|FILE`` is passed to the demo (the map's tiles); ``--make-tiles`` first makes a
small synthetic MBTiles file around the mission's origin (tests/maptiles.py: fields drawn
here, nothing downloaded) and uses it.

Flies the mission with `gcs-swarm demo` (speed-up 5, 50 Hz physics) with the web view on a free
port, opens the printed URL (with the token) and saves the page once the mission time passes
``--at`` seconds, then lets the demo finish. Needs chromium and chromium-driver (apt-get).
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from selenium import webdriver
from selenium.webdriver.chrome.service import Service

FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("mission")
    ap.add_argument("out")
    ap.add_argument("--at", type=float, default=240.0, help="mission time of the screenshot [s]")
    ap.add_argument("--speedup", type=float, default=5.0)
    ap.add_argument("--size", default="1600,1000")
    ap.add_argument("--tiles", default=None, help="the map's tiles (gcs-swarm demo --tiles)")
    ap.add_argument("--make-tiles", action="store_true", help="make a synthetic MBTiles around the origin")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        if a.make_tiles:
            sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
            from maptiles import make_mbtiles

            from gcs_swarm.mission import load_mission
            from gcs_swarm.mission.geo import fixed_origin

            origin = fixed_origin(load_mission(a.mission, check=False))
            if origin is None:
                raise SystemExit(f"{a.mission} has no origin: --make-tiles needs one")
            a.tiles = str(make_mbtiles(Path(d) / "site.mbtiles", origin[0], origin[1], radius_m=500.0,
                                       zooms=(16, 17, 18)))
        demo = subprocess.Popen(
            [sys.executable, "-m", "gcs_swarm.cli", "demo", a.mission, "--speedup", str(a.speedup),
             "--sim-args", "--physics-rate 50", "--web", "127.0.0.1:0", "--log", str(Path(d) / "log"),
             "--no-plots", "--quiet", *(["--tiles", a.tiles] if a.tiles else [])], stdout=subprocess.PIPE, text=True)
        try:
            assert demo.stdout is not None
            url = None
            for line in demo.stdout:
                m = re.search(r"live view at (\S+)", line)
                if m:
                    url = m.group(1)
                    break
            assert url, "the demo printed no URL"
            opts = webdriver.ChromeOptions()
            opts.binary_location = "/usr/bin/chromium"
            for f in (*FLAGS, f"--window-size={a.size}", f"--user-data-dir={Path(d) / 'profile'}"):
                opts.add_argument(f)
            driver = webdriver.Chrome(service=Service("/usr/bin/chromedriver"), options=opts)
            try:
                driver.get(url)
                while True:
                    text = driver.execute_script("return document.getElementById('stagetime').textContent")
                    m = re.search(r"t = ([\d.]+)", text or "")
                    if m and float(m.group(1)) >= a.at:
                        break
                    if demo.poll() is not None:
                        raise SystemExit("the demo ended first")
                    time.sleep(0.1)
                time.sleep(0.3)
                driver.save_screenshot(a.out)
                print(f"wrote {a.out} at {text}")
            finally:
                driver.quit()
        finally:
            demo.terminate()
            demo.wait(60)
    return 0


if __name__ == "__main__":
    sys.exit(main())
