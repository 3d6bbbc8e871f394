"""The web view without a browser: what the page is sent, and a websocket that takes no orders
from strangers.

Pure tests on the messages (scene, frame, replay), then the server on a free port of
127.0.0.1 with a stand-in runner (the same public surface as MissionRunner: snapshot, events,
pause/resume/next_stage/abort, on_tick): a token-holder's pause goes through the MQTT command
path and is acked; garbage, a huge message, a command without the token, a wrong Origin and a
flood each get an error or are dropped, and the runner is never touched; a page that does not
read loses frames, never a tick.
"""

from __future__ import annotations

import asyncio
import base64
import json
import time
from collections import deque
from pathlib import Path

import numpy as np
import pytest

aiohttp = pytest.importorskip("aiohttp")

from gcs_swarm.errors import FlightError  # noqa: E402
from gcs_swarm.flightlog import flight_grid, read_flight, read_plan, summarize  # noqa: E402
from gcs_swarm.live import LiveEvent, LiveSnapshot  # noqa: E402
from gcs_swarm.live.events import EventBus  # noqa: E402
from gcs_swarm.mission import load_mission  # noqa: E402
from gcs_swarm.offline import simulate  # noqa: E402
from gcs_swarm.web import (  # noqa: E402
    LiveView,
    ReplayView,
    WebConfig,
    WebError,
    frame_message,
    live_scene,
    parse_listen,
    replay_data,
    worst_pair,
)

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "missions" / "quick_demo.yaml"


def decode(s: str, dtype: str) -> np.ndarray:
    return np.frombuffer(base64.b64decode(s), dtype=dtype)


class FakeState:
    def __init__(self, n: int) -> None:
        self.pos_ned_m = np.zeros((n, 3))
        self.vel_ned_mps = np.zeros((n, 3))
        self.rx_age_s = np.full(n, 0.05)


class FakeRunner:
    """MissionRunner's public surface, flying nothing: records what it was told to do."""

    def __init__(self, mission=None) -> None:
        self.mission = mission if mission is not None else load_mission(DEMO)
        self.n = self.mission.layout.size
        self.phase = "mission"
        self.bus = EventBus()
        self.events: deque[LiveEvent] = self.bus.record
        self.vehicles: list = []
        self.fleet = None
        self.on_tick = None
        self.calls: list[str] = []
        self.paused = False
        pos = self.mission.launch_ned_m.copy()
        pos[:, 2] = -20.0
        self.pos = pos

    def snapshot(self) -> LiveSnapshot:
        n = self.n
        flying = np.ones(n, dtype=bool)
        flying[3] = False
        st = FakeState(n)
        self.pos = self.pos + np.array([0.02, 0.0, 0.0])  # they move
        st.rx_age_s[3] = 5.0
        return LiveSnapshot(phase=self.phase, t_s=12.5, stage=0, stage_name="form", stage_progress=0.625,
                            stage_count=4, paused=self.paused, pos_ned_m=self.pos, vel_ned_mps=np.zeros((n, 3)),
                            flying=flying, conditions={"flying": n - 1, "lost": 1}, group_err_m=[0.1, 0.2, 0.3, 0.4],
                            min_separation_m=4.0, max_age_s=0.05, fleet_state=st, target_ned_m=self.pos + 0.5)

    def pause(self) -> None:
        self.calls.append("pause")
        self.paused = True
        self.bus.publish(LiveEvent(12.5, "paused", {}))

    def resume(self) -> None:
        self.calls.append("resume")
        self.paused = False

    def next_stage(self) -> int:
        self.calls.append("next_stage")
        raise FlightError("next_stage: 'turn' is the last stage")

    def abort(self, action: str = "land") -> None:
        self.calls.append(f"abort {action}")

    def load_mission(self, path):  # pragma: no cover - not reached in these tests
        self.calls.append("load_mission")
        raise FlightError("no")


# -- pure --------------------------------------------------------------------------------------


def test_listen_addresses_default_to_this_machine_only():
    assert parse_listen("8765") == ("127.0.0.1", 8765)
    assert parse_listen("0.0.0.0:80") == ("0.0.0.0", 80)
    assert parse_listen("[::1]:9000") == ("::1", 9000)
    for bad in ("x", "1:99999", "host:"):
        with pytest.raises(WebError, match="--web"):
            parse_listen(bad)
    assert WebConfig().host == "127.0.0.1"
    assert len(WebConfig().token or "") >= 32 and WebConfig().token != WebConfig().token
    with pytest.raises(WebError, match="rate_hz"):
        WebConfig(rate_hz=50)


def test_frame_is_compact_typed_arrays_with_the_worst_pair_named():
    runner = FakeRunner()
    snap = runner.snapshot()
    msg = json.loads(frame_message(snap, stale_s=1.0))
    assert msg["type"] == "frame" and msg["stage_name"] == "form" and msg["progress"] == 0.625
    pos = decode(msg["pos"], "<f4").reshape(-1, 3)
    assert np.allclose(pos, snap.pos_ned_m, atol=1e-4)
    assert np.allclose(decode(msg["slot"], "<f4").reshape(-1, 3), snap.pos_ned_m + 0.5, atol=1e-4)
    state = decode(msg["state"], "u1")
    assert state[3] == 1 and (np.delete(state, 3) == 0).all()  # stale and not flying: lost
    d, i, j = worst_pair(snap.pos_ned_m, snap.flying)  # type: ignore[misc]
    assert msg["min_sep"] == {"m": round(d, 3), "uavs": [i, j]} and i < j and 3 not in (i, j)
    p = snap.pos_ned_m[[k for k in range(10) if k != 3]]
    brute = min(np.linalg.norm(a - b) for k, a in enumerate(p) for b in p[k + 1:])
    assert d == pytest.approx(brute)
    assert worst_pair(np.zeros((1, 3)), np.ones(1, bool)) is None


def test_a_thousand_vehicle_frame_is_small_and_cheap():
    n = 1000
    rng = np.random.default_rng(0)
    runner = FakeRunner()
    snap = runner.snapshot()
    pos = rng.uniform(-300, 300, (n, 3))
    from dataclasses import replace
    st = FakeState(n)
    big = replace(snap, pos_ned_m=pos, vel_ned_mps=np.zeros((n, 3)), flying=np.ones(n, bool), fleet_state=st,
                  target_ned_m=pos)
    text = frame_message(big, stale_s=1.0)
    assert len(text) < 50_000
    t0 = time.perf_counter()
    for _ in range(20):
        frame_message(big, stale_s=1.0)
    assert (time.perf_counter() - t0) / 20 < 0.005  # ms, not tens of ms (typically ~0.5 ms)


def test_scene_of_a_mission_has_groups_obstacles_route_and_deadlines():
    m = load_mission(ROOT / "missions" / "paper_obstacle.yaml")
    sc = live_scene(m, operator=True)
    assert sc["n"] == m.layout.size == len(sc["group"]) == len(sc["sysid"])
    assert sc["obstacles"] and all("safety_distance_m" in o for o in sc["obstacles"])
    assert len(sc["route"]) > 100 and sc["route"][0][:2] == [0.0, 0.0]
    assert [s["name"] for s in sc["stages"]] == [s.name for s in m.stages]
    json.dumps(sc)


@pytest.mark.slow
def test_replay_keeps_every_deadline_tick_and_decimates_to_ten_hertz(tmp_path):
    simulate(DEMO, tmp_path, progress=False)
    plan = read_plan(tmp_path)
    grid = flight_grid(read_flight(tmp_path, plan=plan), plan)
    summary = summarize(tmp_path)
    meta, data = replay_data(grid, plan, summary)
    k, n = meta["frames"], meta["n"]
    assert len(data) == k * n * (12 + 4 + 1)
    assert k < grid.ticks / 1.9  # 20 Hz -> 10 Hz
    pos = np.frombuffer(data, "<f4", k * n * 3).reshape(k, n, 3)
    err = np.frombuffer(data, "<f4", k * n, offset=k * n * 12).reshape(k, n)
    for st, s_sum in zip(meta["stages"], summary["stages"], strict=True):
        f = st["frame"]
        assert meta["t"][f] == pytest.approx(s_sum["t_used"], abs=1e-3)
        assert float(err[f].max()) == pytest.approx(s_sum["max_err_m"], abs=1e-6)
    assert np.isfinite(pos).all()


# -- the server --------------------------------------------------------------------------------


async def _recv_until(ws, pred, timeout_s: float = 5.0) -> list[dict]:
    got: list[dict] = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            msg = await ws.receive(timeout=max(0.01, deadline - time.monotonic()))
        except TimeoutError:
            break
        if msg.type != aiohttp.WSMsgType.TEXT:
            got.append({"type": "closed", "code": ws.close_code})
            if pred(got[-1]):
                return got
            break
        got.append(json.loads(msg.data))
        if pred(got[-1]):
            return got
    raise AssertionError(f"not received in {timeout_s} s; got {[g.get('type') for g in got]}")


async def _ticking(view: LiveView, runner: FakeRunner, stop: asyncio.Event) -> None:
    while not stop.is_set():
        assert runner.on_tick is not None
        runner.on_tick(runner)
        await asyncio.sleep(0.01)  # a 100 Hz control loop


async def test_the_token_holder_pauses_the_flight_and_a_viewer_is_refused():
    runner = FakeRunner()
    async with LiveView(WebConfig(port=0)) as view, aiohttp.ClientSession() as http:
        mqtt_ticks = []
        runner.on_tick = mqtt_ticks.append  # the MQTT link bound first: still called
        view.bind(runner)
        stop = asyncio.Event()
        ticker = asyncio.create_task(_ticking(view, runner, stop))
        base = f"http://127.0.0.1:{view.port}"
        page = await (await http.get(base + "/")).text()
        assert 'data-mode="live"' in page and "app.js" in page
        assert view.url.startswith(base + "/?token=")
        async with http.ws_connect(f"{base}/ws") as viewer, \
                http.ws_connect(f"{base}/ws?token={view.token}") as op:
            scene = (await _recv_until(viewer, lambda m: m["type"] == "scene"))[-1]
            assert scene["operator"] is False and scene["n"] == 10
            assert (await _recv_until(op, lambda m: m["type"] == "scene"))[-1]["operator"] is True
            frame = (await _recv_until(viewer, lambda m: m["type"] == "frame"))[-1]
            assert frame["stage_name"] == "form" and len(decode(frame["pos"], "<f4")) == 30

            await viewer.send_str(json.dumps({"id": "v1", "command": "pause"}))
            ack = (await _recv_until(viewer, lambda m: m["type"] == "ack"))[-1]["ack"]
            assert ack["ok"] is False and ack["id"] == "v1" and "read-only" in ack["error"]
            assert runner.calls == []

            await op.send_str(json.dumps({"id": "op-1", "command": "pause"}))
            ack = (await _recv_until(op, lambda m: m["type"] == "ack"))[-1]["ack"]
            assert ack == {"v": 1, "time": ack["time"], "id": "op-1", "command": "pause", "ok": True,
                           "result": {"t_s": 12.5}}
            assert runner.calls == ["pause"]
            # the event reaches every page, the viewer's too, as the MQTT event payload
            ev = (await _recv_until(viewer, lambda m: m["type"] == "event" and m["event"]["kind"] == "paused"))
            assert ev[-1]["event"]["seq"] >= 0
            paused = await _recv_until(viewer, lambda m: m["type"] == "frame" and m["paused"])
            assert paused
            # the runner's own refusal comes back as the ack's error, as over MQTT
            await op.send_str(json.dumps({"id": "op-2", "command": "next_stage"}))
            ack = (await _recv_until(op, lambda m: m["type"] == "ack"))[-1]["ack"]
            assert ack["ok"] is False and "last stage" in ack["error"]
            # a repeat of an answered id is answered again, not run again
            await op.send_str(json.dumps({"id": "op-1", "command": "pause"}))
            again = (await _recv_until(op, lambda m: m["type"] == "ack"))[-1]["ack"]
            assert again["id"] == "op-1" and again["ok"] is True
            assert runner.calls == ["pause", "next_stage"]
        stop.set()
        await ticker
        assert mqtt_ticks and not view.problems


@pytest.mark.slow
async def test_hostile_messages_get_an_error_or_are_dropped_and_change_nothing():
    runner = FakeRunner()
    async with LiveView(WebConfig(port=0)) as view, aiohttp.ClientSession() as http:
        view.bind(runner)
        stop = asyncio.Event()
        ticker = asyncio.create_task(_ticking(view, runner, stop))
        base = f"http://127.0.0.1:{view.port}"
        # another web site's script: refused before the upgrade
        with pytest.raises(aiohttp.WSServerHandshakeError) as e:
            await http.ws_connect(f"{base}/ws?token={view.token}", origin="http://evil.example")
        assert e.value.status == 403
        with pytest.raises(aiohttp.WSServerHandshakeError):  # a rebinding name in Host and Origin
            await http.ws_connect(f"{base}/ws", origin=f"http://evil.example:{view.port}",
                                  headers={"Host": f"evil.example:{view.port}"})
        async with http.ws_connect(f"{base}/ws?token={view.token}", origin=base) as op, \
                http.ws_connect(f"{base}/ws?token=guess") as wrong:
            assert any(m["type"] == "error" and "wrong token" in m["error"]
                       for m in await _recv_until(wrong, lambda m: m["type"] == "error"))
            await wrong.send_str(json.dumps({"id": "w1", "command": "abort", "action": "rtl"}))
            ack = (await _recv_until(wrong, lambda m: m["type"] == "ack"))[-1]["ack"]
            assert not ack["ok"] and "read-only" in ack["error"]
            cases = {
                "not json": "bad JSON at char 0",
                '{"id": "g1", "command": "pau': "bad JSON",
                "[1, 2]": "must be a JSON object",
                '{"id": "g2", "command": "hover"}': 'unknown command "hover"',
                '{"id": "g3", "command": "abort", "acton": "rtl"}': 'unexpected field "acton"',
                '{"id": "g4", "command": "abort", "action": "explode"}': 'must be "land" or "rtl"',
                '{"command": "pause"}': 'missing field "id"',
            }
            for text, words in cases.items():
                await op.send_str(text)
                ack = (await _recv_until(op, lambda m: m["type"] == "ack"))[-1]["ack"]
                assert ack["ok"] is False and words in ack["error"], (text, ack)
            await op.send_bytes(b"\x00\xff")
            assert "binary" in (await _recv_until(op, lambda m: m["type"] == "error"))[-1]["error"]
            await asyncio.sleep(2.5)  # the flood limit's bucket refills
            # a flood: the excess is dropped with one error a second, the page stays connected
            for k in range(500):
                await op.send_str(json.dumps({"id": f"f{k}", "command": "hover"}))
            got = await _recv_until(op, lambda m: m["type"] == "error" and "too many" in m["error"])
            acks = [m for m in got if m["type"] == "ack"]
            # a burst of 20, then 10 a second while the 500 arrive
            assert 1 <= len(acks) < 100, len(acks)
            assert max(c.stats.dropped_messages for c in view.clients) >= 400
            await asyncio.sleep(0.3)
            # huge: over 64 KiB closes that connection (1009), nothing else
            huge = json.dumps({"id": "h", "command": "pause", "pad": "x" * 70_000})
            async with http.ws_connect(f"{base}/ws?token={view.token}") as big:
                await big.send_str(huge)
                closed = await _recv_until(big, lambda m: m["type"] == "closed", timeout_s=5)
                assert closed[-1]["code"] == 1009
            assert runner.calls == []
            # ...and the operator's page still works afterwards
            await asyncio.sleep(2.5)
            await op.send_str(json.dumps({"id": "ok-1", "command": "resume"}))
            ack = (await _recv_until(op, lambda m: m["type"] == "ack" and m["ack"]["id"] == "ok-1"))[-1]["ack"]
            assert ack["ok"] is True and runner.calls == ["resume"]
        stop.set()
        await ticker
        assert not view.problems


async def test_a_page_that_does_not_read_loses_frames_never_ticks():
    runner = FakeRunner()
    async with LiveView(WebConfig(port=0)) as view, aiohttp.ClientSession() as http:
        view.bind(runner)
        async with http.ws_connect(f"http://127.0.0.1:{view.port}/ws"):
            while not view.clients:
                await asyncio.sleep(0.01)
            client = next(iter(view.clients))
            # the sender never runs between these ticks: each new frame replaces the last
            t0 = time.perf_counter()
            for _ in range(50):
                view._last_frame_s = -1e9  # due at every tick
                assert runner.on_tick is not None
                runner.on_tick(runner)
            per_tick_ms = (time.perf_counter() - t0) / 50 * 1e3
            assert client.stats.dropped_frames >= 49 and client.frame is not None
            assert per_tick_ms < 5.0
            assert view.frames_made == 50
        # at most rate_hz frames a second at the normal pace
        view.frames_made = 0
        for _ in range(100):
            runner.on_tick(runner)
        assert view.frames_made == 0  # no page connected: no frame made at all


@pytest.mark.slow
async def test_replay_serves_the_log_with_the_summary(tmp_path):
    simulate(DEMO, tmp_path, progress=False)
    async with ReplayView(tmp_path, WebConfig(port=0)) as view, aiohttp.ClientSession() as http:
        base = f"http://127.0.0.1:{view.port}"
        assert 'data-mode="replay"' in await (await http.get(base + "/")).text()
        meta = await (await http.get(base + "/api/replay/meta.json")).json()
        data = await (await http.get(base + "/api/replay/data.bin")).read()
        assert meta["summary"] == json.loads((tmp_path / "summary.json").read_text())
        assert len(data) == meta["frames"] * meta["n"] * 17
        assert (await http.get(base + "/ws")).status == 404  # nothing to command


# -- the command line --------------------------------------------------------------------------


def test_cli_options_and_a_bad_log_directory(tmp_path, capsys):
    from gcs_swarm.cli import build_parser, main

    p = build_parser()
    a = p.parse_args(["demo", str(DEMO), "--web", "0.0.0.0:9000"])
    assert a.web == "0.0.0.0:9000" and not a.no_web
    assert p.parse_args(["fly", str(DEMO), "--connect", "udp://127.0.0.1:14540"]).web is None
    assert main(["view", str(tmp_path / "nothing")]) == 1
    assert "plan.json" in capsys.readouterr().err


@pytest.mark.slow
def test_cli_view_serves_a_log_until_stopped(tmp_path):
    import signal
    import subprocess
    import sys
    import urllib.request

    simulate(DEMO, tmp_path, progress=False)
    proc = subprocess.Popen([sys.executable, "-m", "gcs_swarm.cli", "view", str(tmp_path), "--web", "127.0.0.1:0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        assert "replay of" in line, line
        url = line.split(" at ")[1].split()[0]
        assert url.startswith("http://127.0.0.1:")
        with urllib.request.urlopen(url + "api/replay/meta.json", timeout=10) as r:
            assert json.loads(r.read())["mission"] == "quick_demo"
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(20) == 0
    said = proc.stderr.read() if proc.stderr is not None else ""
    # a replay commands no vehicle: its interrupt says it stopped, not that vehicles were told to land
    assert "replay stopped" in said and "land" not in said, said


def test_stage_end_carries_the_errors_of_the_stages_last_tick_not_the_next_stages_first():
    from dataclasses import replace

    from gcs_swarm.live.operator import StageEnds

    runner = FakeRunner()
    ends = StageEnds()
    snap = runner.snapshot()
    deadline = runner.mission.stages[0].t_start_s + runner.mission.stages[0].duration_s
    assert ends.update(runner, replace(snap, t_s=deadline - 0.05, stage=0, group_err_m=[0.0, 0.01])) == []
    out = ends.update(runner, replace(snap, t_s=deadline + 0.0, stage=1, group_err_m=[0.0, 9.0]))
    assert out == [("stage_end", deadline, {"stage": 0, "name": runner.mission.stages[0].name,
                                             "group_err_m": [0.0, 0.01]})]
    assert ends.update(runner, replace(snap, t_s=deadline + 0.05, stage=1)) == []  # once


def test_a_stages_end_reaches_the_page_before_the_next_stages_start():
    """Issue 25: the live page got ``stage_end`` of one stage after the next ``stage_start``: the
    events of the tick came first, the stage end it also marked behind them."""
    from dataclasses import replace

    runner = FakeRunner()
    view = LiveView(WebConfig(port=0))
    first = runner.mission.stages[0]
    deadline = first.t_start_s + first.duration_s
    view._events(runner, replace(runner.snapshot(), t_s=deadline - 0.05, stage=0))
    runner.bus.publish(LiveEvent(deadline, "stage_start", {"stage": 1, "name": runner.mission.stages[1].name}))
    view._events(runner, replace(runner.snapshot(), t_s=deadline, stage=1))
    kinds = [json.loads(text)["event"]["kind"] for text in view._history]
    assert kinds[-2:] == ["stage_end", "stage_start"], kinds
