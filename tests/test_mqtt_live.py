"""The MQTT bridge wired to the live ground station, as an operator uses it.

Real parts only: Mosquitto on a free port of 127.0.0.1 (``tests/mosquitto.py``), a ``vehicle-sim``
fleet (10 vehicles, quick_demo) in a child process over loopback UDP at 5x, the live loop
(:func:`fly_demo` with :class:`MqttLink` bound to its runner), and an operator that is a paho
client reading the topics and publishing commands. What the swarm does is read from the MQTT
telemetry (the simulator's reported state, no noise) and the flight log.
"""

from __future__ import annotations

import asyncio
import json
import math
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pymap3d
import pytest
from hostspeed import affordable_speedup
from mosquitto import OPERATOR_ACL, Mosquitto, Subscriber, require_mosquitto

from gcs_swarm.flightlog import read_flight, read_plan, summarize
from gcs_swarm.live import DEMO_HOME, FlyOptions, fly_demo
from gcs_swarm.live.mqtt_link import MqttLink
from gcs_swarm.mqtt import MqttConfig

pytestmark = [pytest.mark.timeout(240), pytest.mark.slow, pytest.mark.flight]  # live missions over MQTT: not in the quick tier
ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "missions" / "quick_demo.yaml"
SPEEDUP = 5.0  # as tests/test_e2e_live.py: at 10x the simulator starves on the shared 2 cores
# (each flight asks hostspeed.affordable_speedup for what the host affords, at most this)
N = 10


@pytest.fixture
def broker(tmp_path):
    require_mosquitto()
    with Mosquitto(tmp_path / "broker") as b:
        yield b


def _config(url: str, **kw) -> MqttConfig:
    kw.setdefault("prefix", f"test/{uuid.uuid4().hex[:10]}/")
    kw.setdefault("swarm_name", "quick_demo")
    kw.setdefault("telemetry_rate_hz", 10.0)
    kw.setdefault("reconnect_min_s", 0.1)
    kw.setdefault("reconnect_max_s", 0.4)
    return MqttConfig.from_url(url, **kw)


def _options(log: Path, speedup: float, **kw) -> FlyOptions:
    return FlyOptions(log_dir=log, stale_s=0.3 * speedup, plots=False, status=False, **kw)


class Operator:
    """What an operator's console sees and does, over its own MQTT connection.

    Its waits are written for a flight at :data:`SPEEDUP` on the reference machine; on a slower
    host the flight flies at a lower speed-up (``hostspeed``), so every wait is stretched by
    ``slack`` = SPEEDUP / the speed-up flown (:meth:`flies_at`): the same wait in vehicle time,
    and as much more wall time for the host's slower ground station. (A 5 s wait at speed-up 1.1
    on a host at 0.17 of the reference failed in a CI rehearsal.)
    """

    def __init__(self, sub: Subscriber, cfg: MqttConfig, *, speedup: float = SPEEDUP) -> None:
        self.sub = sub
        self.t = cfg.topics
        self._n = 0
        self.flies_at(speedup)

    def flies_at(self, speedup: float) -> None:
        """The speed-up the flight this console watches flies at."""
        self.slack = SPEEDUP / speedup

    async def wait(self, check: Callable[[], Any], timeout_s: float = 5.0, what: str = "") -> Any:
        """:meth:`Subscriber.wait_for`, ``timeout_s`` stretched by the slack."""
        return await self.sub.wait_for(check, timeout_s * self.slack, what)

    def events(self, kind: str | None = None) -> list[dict]:
        evs = [m.json() for m in self.sub.on(self.t.event)]
        return [e for e in evs if kind is None or e["kind"] == kind]

    def swarm(self) -> list[dict]:
        return [m.json() for m in self.sub.on(self.t.swarm)]

    def telemetry(self, uav: int) -> list[dict]:
        return [m.json() for m in self.sub.on(self.t.telemetry(uav))]

    def latest(self) -> list[dict]:
        return [self.telemetry(i)[-1] for i in range(N)]

    def ack(self, cid: str) -> dict | None:
        got = [a for a in (m.json() for m in self.sub.on(self.t.cmd_ack)) if a["id"] == cid]
        return got[-1] if got else None

    async def mission_time(self, t_s: float, timeout_s: float = 60.0) -> None:
        def past() -> bool:
            sw = self.swarm()
            return bool(sw) and sw[-1]["t_s"] is not None and sw[-1]["t_s"] >= t_s
        await self.wait(past, timeout_s, f"mission time {t_s} s")

    async def command(self, command: str | bytes, timeout_s: float = 5.0, *, cid: str | None = None,
                      **fields) -> dict:
        """Send a command (a name, or raw bytes whose id is ``cid``: None when unreadable) and
        wait for its answer."""
        if isinstance(command, bytes):
            payload = command
        else:
            self._n += 1
            cid = f"op-{self._n}"
            payload = json.dumps({"id": cid, "command": command, **fields}).encode()
        self.sub.publish(self.t.cmd, payload)
        return await self.wait(lambda: self.ack(cid), timeout_s, f"the answer to {payload!r}")

    async def settled(self, speed_mps: float = 0.2, timeout_s: float = 5.0) -> None:
        def slow() -> bool:
            return all(np.hypot(np.hypot(m["vx"], m["vy"]), m["vz"]) < speed_mps for m in self.latest())
        await self.wait(slow, timeout_s, f"every vehicle slower than {speed_mps} m/s")


async def _fly(link: MqttLink, log: Path, seed: int, **kw) -> tuple[asyncio.Task, float]:
    """The demo flight as a task, and the speed-up it flies at (wall seconds = sim seconds / it)."""
    speedup = affordable_speedup(SPEEDUP)
    return asyncio.create_task(fly_demo(DEMO, _options(log, speedup, **kw), speedup=speedup, seed=seed,
                                        runner_hook=link.bind)), speedup


def _assert_flown_well(log: Path) -> dict:
    s = summarize(log)
    tol = read_plan(log)["deadline_tolerance_m"]
    for st in s["stages"]:
        assert st["max_formation_err_m"] <= tol, (st["name"], st["max_formation_err_m"], tol)
    assert not s["min_pairwise_distance"]["below_safety_radius"], s["min_pairwise_distance"]
    return s


async def test_operator_watches_the_flight_pauses_and_resumes_it_and_bad_commands_change_nothing(
        broker, tmp_path):
    cfg = _config(broker.url)
    log = tmp_path / "log"
    bad_mission = tmp_path / "bad.yaml"
    bad_mission.write_text("name: bad\naltitude_m: -5\n")
    with Subscriber(broker.port, cfg.topics.prefix + "#") as sub:
        op = Operator(sub, cfg)
        async with MqttLink(cfg) as link:
            await link.bridge.wait_connected(5)
            with Subscriber(broker.port, cfg.topics.status) as late:  # a console that joins later
                st = (await late.wait_for(lambda: late.on(cfg.topics.status), what="status"))[0]
                assert st.retain and st.json()["state"] == "online" and st.json()["swarm"] == "quick_demo"
            flight, speedup = await _fly(link, log, seed=21, on_exit="hold")  # landing: the next test
            op.flies_at(speedup)
            # A command before the mission runs gets an answer, not silence.
            early = await op.command("pause", timeout_s=20)
            assert early["ok"] is False and "no mission is running" in early["error"]

            await op.mission_time(22.0)  # in "squeeze"
            # pause: every vehicle stops and holds, the mission clock stops
            ack = await op.command("pause")
            assert ack["ok"] is True
            await op.settled(0.2)
            held = np.array([[m["x"], m["y"], m["z"]] for m in op.latest()])
            n_swarm = len(op.swarm())
            await asyncio.sleep(3.0 / speedup)  # 3 s of sim time
            now = np.array([[m["x"], m["y"], m["z"]] for m in op.latest()])
            assert np.abs(now - held).max() < 0.3, np.abs(now - held).max()
            assert all(np.hypot(np.hypot(m["vx"], m["vy"]), m["vz"]) < 0.2 for m in op.latest())
            paused = op.swarm()[n_swarm:]
            assert len(paused) >= 4 and all(s["paused"] for s in paused)
            assert max(s["t_s"] for s in paused) - min(s["t_s"] for s in paused) < 1e-3  # frozen
            assert not flight.done()

            assert (await op.command("resume"))["ok"] is True
            await op.mission_time(paused[-1]["t_s"] + 2.0, timeout_s=5)
            assert not op.swarm()[-1]["paused"]
            # Malformed, unknown and impossible commands: error acks naming the problem.
            answers = {
                "bad JSON at char": await op.command(b'{"id": "m1", "command": "pau'),
                'unknown command "hover"': await op.command(b'{"id": "m2", "command": "hover"}', cid="m2"),
                'unexpected field "acton"': await op.command(
                    b'{"id": "m3", "command": "abort", "acton": "rtl"}', cid="m3"),
                f"{tmp_path / 'missing.yaml'}: cannot read the mission file": await op.command(
                    "load_mission", path=str(tmp_path / "missing.yaml")),
                f"{bad_mission}": await op.command("load_mission", path=str(bad_mission)),
                "needs 43 vehicles, the fleet has 10": await op.command(
                    "load_mission", path=str(ROOT / "missions" / "paper_turn.yaml")),
                # not a MissionError: the loader's own ValueError, answered (the tick goes on)
                "embedded null byte": await op.command("load_mission", path="bad\x00name.yaml"),
            }
            for words, ack in answers.items():
                assert ack["ok"] is False and words in ack["error"], (words, ack)
            t_before = op.swarm()[-1]["t_s"]
            await op.mission_time(min(t_before + 1.5, 57.0))  # ...and the mission goes on, unchanged
            assert not op.swarm()[-1]["paused"] and not op.events("mission_loaded")
            assert not op.events("vehicle_lost") and not flight.done()

            runner = await asyncio.wait_for(flight, 120 * op.slack)
            await op.wait(lambda: op.events("mission_end"), what="mission_end")
        assert not link.problems, list(link.problems)
        await op.wait(lambda: sub.on(cfg.topics.status)[-1].json()["state"] == "offline", what="offline")

    # The mission still finished, and flew well, the pause included.
    assert [e.kind for e in runner.events if e.kind in ("paused", "resumed", "mission_end")] == [
        "paused", "resumed", "mission_end"]
    rows = read_flight(log)
    assert rows["t"].max() >= 57.9
    # Every deadline met, the paused stage's included: the resume ramps the mission clock up
    # (the route restarts from rest), so the formation is not jolted. Safety holds throughout.
    s = summarize(log)
    assert not s["min_pairwise_distance"]["below_safety_radius"], s["min_pairwise_distance"]
    tol = read_plan(log)["deadline_tolerance_m"]
    assert all(st["max_formation_err_m"] <= tol for st in s["stages"]), (s["stages"], tol)
    # Events in order: stage starts and ends (the prescribed-time deadlines), mission end.
    kinds = [(e["kind"], e.get("stage")) for e in op.events()
             if e["kind"] in ("mission_start", "stage_start", "stage_end", "mission_end")]
    assert kinds == [("mission_start", None), ("stage_start", 0), ("stage_end", 0), ("stage_start", 1),
                     ("stage_end", 1), ("stage_start", 2), ("stage_end", 2), ("stage_start", 3),
                     ("stage_end", 3), ("mission_end", None)], kinds
    every = [e["kind"] for e in op.events()]
    assert every[0] == "readiness", every[:5]  # the readiness board, before anything is flown
    assert [k for k in every if k in ("fleet_ready", "armed", "formed_up")][:3] == ["fleet_ready", "armed", "formed_up"]
    assert every.index("fleet_ready") < every.index("armed") < every.index("formed_up") < every.index("mission_start")
    assert [e["seq"] for e in op.events()] == list(range(len(op.events())))
    ends = op.events("stage_end")
    assert all(len(e["group_err_m"]) == 4 and e["t_s"] >= 20.0 for e in ends)
    # Telemetry of every vehicle, the whole flight long (take-off too), with WGS-84
    # filled in from the common frame's origin (the leader's home).
    for uav in range(N):
        msgs = op.telemetry(uav)
        assert msgs and all(m["sysid"] == uav + 1 for m in msgs), uav
        flying = [m for m in msgs if m["z"] is not None and m["z"] < -19.0]
        assert len(flying) > 50, (uav, len(flying))
        for m in flying[:: max(1, len(flying) // 10)]:
            lat, lon, alt = pymap3d.ned2geodetic(m["x"], m["y"], m["z"], *DEMO_HOME)
            assert (m["lat"], m["lon"]) == pytest.approx((lat, lon), abs=1e-6), m  # ~0.1 m
            assert m["alt"] == pytest.approx(alt, abs=2e-3), m  # published to the mm
            assert m["alt"] == pytest.approx(DEMO_HOME[2] - m["z"], abs=0.01)
    # seen on the ground before take-off (the very first messages may precede the first
    # position, published as null)
    known_z = [m["z"] for m in op.telemetry(0) if m["z"] is not None]
    assert known_z and max(known_z[:5]) > -1.0
    swarm = op.swarm()
    assert {s["stage_name"] for s in swarm} == {"form", "squeeze", "restore", "turn"}
    assert all(s["vehicles"] == N and s["stage_count"] == 4 for s in swarm)
    with Subscriber(broker.port, cfg.topics.status) as late:  # offline is retained
        st = (await late.wait_for(lambda: late.on(cfg.topics.status), what="status"))[0]
        assert st.retain and st.json()["state"] == "offline" and st.json()["reason"] == "shutdown"



async def test_next_stage_and_abort_land_the_swarm_and_a_viewer_cannot_command_it(tmp_path):
    require_mosquitto()
    prefix = f"test/{uuid.uuid4().hex[:10]}/"
    users = {"gcs": "gcs-pw", "operator": "op-pw", "viewer": "view-pw"}
    with Mosquitto(tmp_path / "broker", users=users, acl=OPERATOR_ACL.format(prefix=prefix)) as b:
        cfg = _config(f"mqtt://gcs:gcs-pw@127.0.0.1:{b.port}", prefix=prefix)
        with Subscriber(b.port, prefix + "#", username="operator", password="op-pw") as osub, \
                Subscriber(b.port, prefix + "#", username="viewer", password="view-pw") as vsub:
            op, viewer = Operator(osub, cfg), Operator(vsub, cfg)
            async with MqttLink(cfg) as link:
                await link.bridge.wait_connected(5)
                flight, speedup = await _fly(link, tmp_path / "log", seed=22)
                op.flies_at(speedup)
                await op.mission_time(5.0)
                # The viewer sees everything but its commands never reach the ground station.
                for body in (b'{"id": "v1", "command": "pause"}', b'{"id": "v2", "command": "abort"}'):
                    vsub.publish(prefix + "cmd", body)
                await op.mission_time(op.swarm()[-1]["t_s"] + 3.0)
                assert link.bridge.stats.commands_received == 0
                assert op.ack("v1") is None and op.ack("v2") is None
                assert not op.swarm()[-1]["paused"] and not op.events("abort")
                assert viewer.telemetry(N - 1) and viewer.swarm()

                # next_stage: the mission clock jumps to "squeeze" (t = 20 s)
                t0 = op.swarm()[-1]["t_s"]
                ack = await op.command("next_stage")
                assert ack["ok"] is True and ack["result"]["stage"] == 1, ack
                await op.wait(lambda: op.events("stage_start")[-1]["stage"] == 1, what="stage 1")
                assert op.events("next_stage")[-1]["name"] == "squeeze"
                assert op.events("stage_end")[-1]["stage"] == 0  # "form" was cut short
                await op.mission_time(20.0, timeout_s=2.0)  # the swarm state shows the jump at once
                assert t0 < 15.0

                # abort: every vehicle lands where it is; the mission does not end normally
                await op.mission_time(24.0)
                ack = await op.command("abort")
                assert ack["ok"] is True and ack["result"]["action"] == "land"
                n_before = [len(op.telemetry(i)) for i in range(N)]
                runner = await asyncio.wait_for(flight, 120 * op.slack)
                await op.wait(lambda: op.events("landed"), what="landed")
                # events go out before telemetry (never queued behind it), so "landed" can
                # arrive before the final telemetry that shows it: wait for that telemetry
                def landed_in_telemetry() -> bool:
                    return all(m["armed"] is False and m["z"] > -0.5 for m in op.latest())
                await op.wait(landed_in_telemetry, what="telemetry of every vehicle disarmed on the ground")
                assert not link.problems, list(link.problems)
        kinds = [e.kind for e in runner.events]
        assert "abort" in kinds and "landed" in kinds and "mission_end" not in kinds
        assert read_flight(tmp_path / "log")["t"].max() < 40.0  # the mission was cut short
        for i in range(N):  # the descent was seen: the link publishes while the setpoint loop is off
            descent = [m["z"] for m in op.telemetry(i)[n_before[i]:] if -18.0 < m["z"] < -2.0]
            assert len(descent) >= 3, (i, descent)
        assert [m.json()["id"] for m in osub.on(prefix + "cmd/ack")] == ["op-1", "op-2"]


async def test_broker_killed_and_restarted_mid_flight_leaves_the_flight_unaffected(broker, tmp_path):
    cfg = _config(broker.url)
    log = tmp_path / "log"
    async with MqttLink(cfg) as link:
        await link.bridge.wait_connected(5)
        with Subscriber(broker.port, cfg.topics.prefix + "#") as sub:
            flight, speedup = await _fly(link, log, seed=23, on_exit="hold")  # no landing: saves ~4 s
            await Operator(sub, cfg, speedup=speedup).mission_time(15.0)
        broker.kill()
        await asyncio.sleep(6.0 / speedup)  # ~6 s of mission time without a broker: "squeeze" starts meanwhile
        assert not link.bridge.connected and not flight.done()
        broker.start()
        with Subscriber(broker.port, cfg.topics.prefix + "#") as sub:
            op = Operator(sub, cfg, speedup=speedup)
            await op.wait(lambda: sub.on(cfg.topics.status), what="status after the restart")
            assert sub.on(cfg.topics.status)[-1].json()["state"] == "online"
            # the event of the outage is delivered once the broker is back
            await op.wait(lambda: any(e["stage"] == 1 for e in op.events("stage_start")), what="stage 1")
            await op.wait(lambda: op.telemetry(N - 1), what="telemetry after the restart")
            ack = await op.command("load_mission", path="missing.yaml")  # commands are answered again
            assert ack["ok"] is False and "missing.yaml: cannot read the mission file" in ack["error"]
            runner = await asyncio.wait_for(flight, 120 * op.slack)
            await op.wait(lambda: op.events("mission_end"), what="mission_end")
        with Subscriber(broker.port, cfg.topics.status) as late:
            st = (await late.wait_for(lambda: late.on(cfg.topics.status), what="retained status"))[0]
            assert st.retain and st.json()["state"] == "online"
        assert link.bridge.stats.reconnects == 1 and link.bridge.stats.dropped_reliable == 0
        assert not link.problems, list(link.problems)
    # The flight did not notice: every deadline met, setpoints at the control rate without a gap.
    _assert_flown_well(log)
    live = runner.summary["live"]
    assert live["setpoint_rate_hz"]["min"] > 0.9 * 20.0
    assert live["max_setpoint_gap_fleet_s"] < 1.0
    assert read_flight(log)["t"].max() >= 57.9
    assert math.isfinite(live["tick_ms"]["p99"])
