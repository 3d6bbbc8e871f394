"""The web view in a real browser: Debian's headless Chromium driven by Selenium.

The live test flies the quick demo (10 vehicles, `vehicle-sim` in a child process, loopback
UDP, speed-up 3) with the web view bound to the runner; the browser opens the page read-only
and is refused a pause, then opens it with the token, sees every vehicle and the stage progress
move, pauses the flight (checked on the ground station: the runner's snapshot is paused and the
mission clock stands still), resumes it and aborts it (the fleet lands). The replay test opens
a flight log and reads the stage-deadline errors of summary.json off the page.

Chromium and chromedriver come from the Debian packages (``scripts/test`` installs them with
apt-get as root, as it does Mosquitto); nothing downloads a browser build. Without them the
tests are skipped, saying why.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import shutil
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("aiohttp")
webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is not installed (the test extra)")

from gcs_swarm.flightlog import summarize  # noqa: E402
from gcs_swarm.live import FlyOptions, fly_demo  # noqa: E402
from gcs_swarm.offline import simulate  # noqa: E402
from gcs_swarm.web import LiveView, ReplayView, WebConfig  # noqa: E402

pytestmark = pytest.mark.timeout(300)
ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "missions" / "quick_demo.yaml"
SPEEDUP = 3.0
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--window-size=1280,800")


def _find(*names: str) -> str | None:
    for n in names:
        path = shutil.which(n) or (n if Path(n).is_file() else None)
        if path:
            return path
    return None


@pytest.fixture
def browser(tmp_path, monkeypatch):
    """A headless Chromium (Debian's) with a fresh profile, driven through /usr/bin/chromedriver."""
    chromium = _find("/usr/bin/chromium", "chromium")
    driver_bin = _find("/usr/bin/chromedriver", "chromedriver")
    if chromium is None or driver_bin is None:
        pytest.skip("Debian's chromium and chromium-driver are not installed (scripts/test installs them "
                    "with apt-get when run as root; no browser build is downloaded)")
    from selenium.webdriver.chrome.service import Service

    monkeypatch.setenv("SE_OFFLINE", "true")  # Selenium Manager may not fetch anything
    opts = webdriver.ChromeOptions()
    opts.binary_location = chromium
    for flag in CHROMIUM_FLAGS:
        opts.add_argument(flag)
    opts.add_argument(f"--user-data-dir={tempfile.mkdtemp(prefix='chromium-', dir=tmp_path)}")
    # Service with an explicit path: Selenium Manager (which would download a driver) never runs
    driver = webdriver.Chrome(service=Service(executable_path=driver_bin), options=opts)
    driver.set_page_load_timeout(30)
    try:
        yield driver
    finally:
        driver.quit()


class Page:
    """The browser seen from the event loop: every Selenium call runs in a thread."""

    def __init__(self, driver: Any) -> None:
        self.d = driver

    async def get(self, url: str) -> None:
        await asyncio.to_thread(self.d.get, url)

    async def js(self, expr: str) -> Any:
        return await asyncio.to_thread(self.d.execute_script, f"return {expr};")

    async def click(self, element_id: str) -> None:
        await self.js(f"document.getElementById({element_id!r}).click()")

    async def wait(self, what: str, pred: Callable[[Any], bool], expr: str, timeout_s: float = 30.0) -> Any:
        deadline = time.monotonic() + timeout_s
        value = None
        while time.monotonic() < deadline:
            value = await self.js(expr)
            if pred(value):
                return value
            await asyncio.sleep(0.1)
        raise AssertionError(f"{what}: not seen in {timeout_s} s (last {expr} = {value!r})")


def _answer(page: Page) -> str:
    return "[document.getElementById('answer').dataset.ok, document.getElementById('answer').textContent]"


@pytest.mark.slow  # a live flight over UDP with the browser watching it
@pytest.mark.flight
async def test_live_page_sees_the_fleet_pauses_it_with_the_token_and_refuses_without(browser, tmp_path):
    opts = FlyOptions(log_dir=tmp_path / "log", stale_s=1.0, plots=False, status=False, on_exit="land")
    page = Page(browser)
    async with LiveView(WebConfig(port=0)) as view:
        runners: list[Any] = []

        def hook(runner: Any) -> None:
            runners.append(runner)
            view.bind(runner)

        flight = asyncio.create_task(fly_demo(DEMO, opts, speedup=SPEEDUP, seed=31, runner_hook=hook))
        try:
            base = view.url.split("?")[0]
            # read-only: the page shows the flight, and a pause is refused by the ground station
            await page.get(base)
            await page.wait("read-only role", lambda v: v == "false", "document.getElementById('role').dataset.operator")
            await page.wait("mission phase", lambda v: v == "mission", "document.getElementById('phase').dataset.phase",
                            timeout_s=90)
            await page.click("pause")
            ok, text = await page.wait("an answer", lambda v: v[0] in ("true", "false"), _answer(page))
            assert ok == "false" and "read-only" in text, text
            runner = runners[0]
            assert not runner.snapshot().paused

            # with the token: every vehicle drawn, the stage progress moving
            await page.get(view.url)
            await page.wait("operator role", lambda v: v == "true", "document.getElementById('role').dataset.operator")
            n = runner.mission.layout.size
            await page.wait("a marker per vehicle", lambda v: v == str(n), "document.getElementById('top').dataset.markers")
            progress = "[document.getElementById('stage').dataset.stage, document.getElementById('progress').dataset.progress]"
            first = await page.wait("stage progress", lambda v: v[1] not in ("", None), progress)
            await page.wait("the progress to move", lambda v: v != first and v[1] != "", progress, timeout_s=10)

            await page.click("pause")
            ok, text = await page.wait("the pause's answer", lambda v: v[0] in ("true", "false"), _answer(page))
            assert ok == "true", text
            # on the ground station: the next tick's snapshot is paused, the mission clock stands
            deadline = time.monotonic() + 2.0
            while not runner.snapshot().paused and time.monotonic() < deadline:
                await asyncio.sleep(0.02)
            snap = runner.snapshot()
            assert snap.paused and runner.phase == "mission"
            t_paused = snap.t_s
            await asyncio.sleep(1.0)
            assert runner.snapshot().paused and runner.snapshot().t_s == pytest.approx(t_paused, abs=1e-6)
            await page.wait("the page says paused", lambda v: v == "true", "document.body.dataset.paused")
            kinds = await page.js("Array.from(document.querySelectorAll('#events .event')).map(e => e.dataset.kind)")
            assert "paused" in kinds and "mission_start" in kinds, kinds

            await page.click("resume")
            await page.wait("the resume's answer", lambda v: v[0] == "true" and "resume" in v[1], _answer(page))
            await page.wait("unpaused", lambda v: v == "false", "document.body.dataset.paused")
            assert not runner.snapshot().paused

            await page.js("(document.body.dataset.confirm = 'no')")
            await page.click("land")
            await page.wait("the abort's answer", lambda v: v[0] == "true" and "abort" in v[1], _answer(page))
            done = await asyncio.wait_for(flight, 120)
        finally:
            if not flight.done():
                flight.cancel()
                with contextlib.suppress(BaseException):
                    await flight
    kinds = [e.kind for e in done.events]
    assert kinds.count("paused") == 1 and kinds.count("resumed") == 1
    assert "abort" in kinds and "landed" in kinds
    assert not view.problems, list(view.problems)


@pytest.mark.slow
async def test_replay_shows_the_deadline_errors_of_the_summary_and_plays(browser, tmp_path):
    simulate(DEMO, tmp_path, progress=False)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary == json.loads(json.dumps(summarize(tmp_path)))
    page = Page(browser)
    async with ReplayView(tmp_path, WebConfig(port=0)) as view:
        await page.get(view.url)
        rows = await page.wait(
            "the deadline table", lambda v: v and len(v) == len(summary["stages"]),
            "Array.from(document.querySelectorAll('#deadlines tbody tr')).map(r => [r.dataset.maxErr, "
            "r.querySelector('.maxerr').textContent, r.cells[0].textContent])")
        for (raw, shown, name), st in zip(rows, summary["stages"], strict=True):
            assert name == st["name"]
            assert float(raw) == st["max_err_m"] and shown == f"{st['max_err_m']:.4f}"
        # the deadline table comes with the replay's metadata, the markers with its first frame
        # (a later request: it failed once in CI when read at once, '0' for '10')
        await page.wait("a marker per vehicle", lambda v: v == "10", "document.getElementById('top').dataset.markers")
        # jump to each deadline: the page's group errors there are the summary's
        for k, st in enumerate(summary["stages"]):
            await page.js(f"document.querySelector('#deadlines tbody tr[data-stage=\"{k}\"]').click()")
            frame = await page.js("document.body.dataset.frame")
            assert int(frame) == view.meta["stages"][k]["frame"]
            errs = await page.js("Array.from(document.querySelectorAll('#groups td[data-err]')).map(e => Number(e.dataset.err))")
            assert max(errs) == pytest.approx(st["max_err_m"], rel=1e-5, abs=1e-7)
            assert await page.js("document.getElementById('stage').dataset.stage") == str(k)
        # play at 50x from the start: the timeline moves
        await page.js("document.getElementById('scrub').value = 0, document.getElementById('scrub').oninput()")
        await page.js("(document.getElementById('speed').value = '50')")
        await page.click("play")
        await page.wait("playback", lambda v: v is not None and int(v) > 20, "document.body.dataset.frame", timeout_s=10)


@pytest.mark.slow
async def test_a_thousand_vehicles_draw_in_a_few_milliseconds(browser):
    from test_web import FakeRunner

    from gcs_swarm.mission import build_mission

    mission = build_mission({
        "name": "web_1000", "altitude_m": 20, "duration_s": 300,
        "fleet": {"groups": 37, "followers_per_group": 26, "spacing_m": 8, "safety_radius_m": 2,
                  "limits": {"max_accel_mps2": 4, "max_speed_mps": 15}},
        "route": {"speed_mps": 3},
        "stages": [{"name": "form", "kind": "form", "t_start_s": 0, "duration_s": 300}],
    }, path="<web 1000>")
    assert mission.layout.size == 1000
    runner = FakeRunner(mission)
    page = Page(browser)
    async with LiveView(WebConfig(port=0)) as view:
        view.bind(runner)

        async def ticking() -> None:
            while True:
                runner.on_tick(runner)  # type: ignore[misc]
                await asyncio.sleep(0.05)
        ticker = asyncio.create_task(ticking())
        try:
            await page.get(view.url)
            await page.wait("1,000 markers", lambda v: v == "1000", "document.getElementById('top').dataset.markers")
            frames0 = int(await page.js("document.body.dataset.frames"))
            await asyncio.sleep(2.0)
            frames = int(await page.js("document.body.dataset.frames")) - frames0
            # the whole redraw (top view with trails and slots, side view, link strip), 20 times
            ms = await page.js("(() => { const t0 = performance.now(); for (let i = 0; i < 20; i++) "
                               "{ drawTop(); drawSide(); drawHealth(); } return (performance.now() - t0) / 20; })()")
        finally:
            ticker.cancel()
    print(f"1000 UAVs: {frames / 2.0:.1f} frames/s received, redraw {ms:.1f} ms")
    assert frames >= 10  # ~10 a second (the view's rate), on a loaded machine at least 5
    assert ms < 50, ms  # well within one 10 Hz frame (typically a few ms)
