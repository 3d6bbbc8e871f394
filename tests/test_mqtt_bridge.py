"""MQTT bridge against a real Mosquitto on a free port of 127.0.0.1.

The live control loop (gcs_swarm/live) is not written yet, so these tests drive the bridge with
:class:`FakeLoop`: the shared point-mass model ticked at 20 Hz that calls the bridge exactly as
the loop will (publish_* every tick, poll_commands, ack) and times every bridge call.
"Pause really stops the swarm" is for the live loop's own tests once it owns a bridge.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
import uuid
from pathlib import Path

import numpy as np
import pytest
from mosquitto import OPERATOR_ACL, Mosquitto, Subscriber, require_mosquitto

from gcs_swarm.errors import MqttBridgeError
from gcs_swarm.mqtt import (
    CommandName,
    MqttBridge,
    MqttConfig,
    SwarmCommand,
    SwarmState,
    VehicleTelemetry,
)
from vehicle_sim.dynamics import PointMassModel

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def broker(tmp_path):
    require_mosquitto()
    with Mosquitto(tmp_path / "broker") as b:
        yield b


def _prefix() -> str:
    return f"test/{uuid.uuid4().hex[:10]}/"


def _config(broker: Mosquitto, **kw) -> MqttConfig:
    kw.setdefault("prefix", _prefix())
    kw.setdefault("swarm_name", "demo")
    kw.setdefault("reconnect_min_s", 0.1)
    kw.setdefault("reconnect_max_s", 0.4)
    return MqttConfig.from_url(broker.url, **kw)


class FakeLoop:
    """Stands in for the live control loop: N point-mass vehicles and a bridge, ticked at ``rate_hz``.

    Every tick it publishes telemetry and swarm state (the bridge rate-limits them), takes the
    commands and acks them; ``pause`` zeroes the commanded acceleration. ``call_s`` records the
    time of every bridge call, to show none of them waits for the broker.
    """

    def __init__(self, bridge: MqttBridge, n: int = 21, rate_hz: float = 20.0) -> None:
        self.bridge = bridge
        self.model = PointMassModel.at_rest(np.column_stack([np.arange(n) * 5.0, np.zeros(n), np.full(n, -10.0)]))
        self.n = n
        self.dt = 1.0 / rate_hz
        self.t = 0.0
        self.paused = False
        self.commands: list[SwarmCommand] = []
        self.call_s: list[float] = []
        self.snapshots: list[tuple[float, np.ndarray]] = []

    def _timed(self, fn, *args, **kw):
        t0 = time.perf_counter()
        out = fn(*args, **kw)
        self.call_s.append(time.perf_counter() - t0)
        return out

    def tick(self) -> None:
        accel = np.zeros((self.n, 3)) if self.paused else np.tile([0.5, 0.0, 0.0], (self.n, 1))
        self.model.step(accel, self.dt)
        self.t += self.dt
        snap = VehicleTelemetry(self.model.pos_ned_m, self.model.vel_ned_mps, ["GUIDED"] * self.n,
                                np.ones(self.n, bool), np.full(self.n, 0.02), sysid=np.arange(self.n) + 1)
        if self._timed(self.bridge.publish_vehicle_telemetry, snap):
            self.snapshots.append((self.t, self.model.pos_ned_m.copy()))
        self._timed(self.bridge.publish_swarm_state,
                    SwarmState(stage=1, progress=min(1.0, self.t / 10), group_err_m=np.zeros(5),
                               min_separation_m=5.0, t_s=self.t, paused=self.paused, vehicles=self.n))
        for cmd in self._timed(self.bridge.poll_commands):
            self.commands.append(cmd)
            if cmd.command is CommandName.PAUSE:
                self.paused = True
            elif cmd.command is CommandName.RESUME:
                self.paused = False
            self._timed(self.bridge.ack, cmd, ok=True, result={"paused": self.paused, "t_s": self.t})

    async def run(self, seconds: float) -> None:
        loop = asyncio.get_running_loop()
        next_t = loop.time()
        for _ in range(round(seconds / self.dt)):
            self.tick()
            next_t += self.dt
            await asyncio.sleep(max(0.0, next_t - loop.time()))


async def test_telemetry_of_every_vehicle_arrives(broker):
    cfg = _config(broker, telemetry_rate_hz=4.0)
    with Subscriber(broker.port, cfg.topics.prefix + "#") as sub:
        async with MqttBridge(cfg) as bridge:
            await bridge.wait_connected(5)
            fake = FakeLoop(bridge, n=21)
            await fake.run(1.5)
            await sub.wait_for(lambda: len(sub.on(cfg.topics.telemetry(20))) >= len(fake.snapshots),
                               what="the last snapshot")
        _, last_pos = fake.snapshots[-1]
        assert 5 <= len(fake.snapshots) <= 7  # 4 Hz over 1.5 s
        for uav in range(21):
            got = [m.json() for m in sub.on(cfg.topics.telemetry(uav))]
            assert len(got) == len(fake.snapshots), f"uav {uav}"
            body = got[-1]
            assert set(body) == {"v", "time", "uav", "sysid", "x", "y", "z", "vx", "vy", "vz",
                                 "lat", "lon", "alt", "mode", "armed", "link_age_s"}
            assert (body["v"], body["uav"], body["sysid"], body["mode"], body["armed"]) == (1, uav, uav + 1, "GUIDED", True)
            assert [body["x"], body["y"], body["z"]] == pytest.approx(last_pos[uav], abs=1e-3)
            assert body["vx"] > 0 and body["link_age_s"] == 0.02
        swarm = [m.json() for m in sub.on(cfg.topics.swarm)]
        assert len(swarm) == len(fake.snapshots) and swarm[-1]["vehicles"] == 21
        assert all(not m.retain for m in sub.messages if "telemetry" in m.topic)
        assert bridge.stats.dropped_telemetry == 0 and bridge.stats.published >= 21 * 5


async def test_commands_round_trip_with_acks(broker):
    cfg = _config(broker)
    with Subscriber(broker.port, [cfg.topics.cmd_ack, cfg.topics.event]) as op:
        async with MqttBridge(cfg) as bridge:
            await bridge.wait_connected(5)
            sent = [
                {"id": "c1", "command": "pause"},
                {"id": "c2", "command": "resume"},
                {"id": "c3", "command": "next_stage"},
                {"id": "c4", "command": "load_mission", "path": "missions/demo.yaml"},
                {"id": "c5", "command": "abort", "action": "rtl"},
            ]
            # Commands through the async iterator, as a task beside the loop would take them.
            async def operator_console():
                async for cmd in bridge.commands():
                    await bridge.ack(cmd, ok=cmd.command is not CommandName.LOAD_MISSION,
                                     result={"seen": cmd.command.value} if cmd.command != "load_mission" else None,
                                     error="no such mission file" if cmd.command == "load_mission" else None)
                    bridge.publish_event("stage_start", stage=3, cause=cmd.id)
                    if cmd.id == "c5":
                        return cmd

            console = asyncio.create_task(operator_console())
            for body in sent:
                op.publish(cfg.topics.cmd, json.dumps(body))
            last = await asyncio.wait_for(console, 5)
            assert last.action == "rtl"
            await op.wait_for(lambda: len(op.on(cfg.topics.cmd_ack)) == 5, what="5 acks")
        acks = {a["id"]: a for a in (m.json() for m in op.on(cfg.topics.cmd_ack))}
        assert acks["c1"] == {"v": 1, "time": acks["c1"]["time"], "id": "c1", "command": "pause",
                              "ok": True, "result": {"seen": "pause"}}
        assert acks["c4"]["ok"] is False and acks["c4"]["error"] == "no such mission file"
        assert [acks[f"c{i}"]["command"] for i in range(1, 6)] == [b["command"] for b in sent]
        events = [m.json() for m in op.on(cfg.topics.event)]
        assert [e["seq"] for e in events] == [0, 1, 2, 3, 4]
        assert [e["cause"] for e in events] == ["c1", "c2", "c3", "c4", "c5"]


async def test_bad_commands_get_error_acks_and_change_nothing(broker):
    cfg = _config(broker)
    bad = {
        "b1": (b'{"id": "b1", "command": "hover"}', 'unknown command "hover"'),
        "b2": (b'{"id": "b2"}', 'missing field "command"'),
        "b3": (b'{"id": "b3", "command": "abort", "action": "crash"}', 'field "action" must be'),
        "b4": (b'{"id": "b4", "command": "pause", "colour": 1}', 'unexpected field "colour"'),
    }
    nameless = [(b'{"command": "pause"}', 'missing field "id"'), (b'{"id": "x", "command"', "bad JSON at char")]
    with Subscriber(broker.port, cfg.topics.cmd_ack) as op:
        async with MqttBridge(cfg) as bridge:
            await bridge.wait_connected(5)
            fake = FakeLoop(bridge, n=3)
            for payload, _ in [*bad.values(), *nameless]:
                op.publish(cfg.topics.cmd, payload)
            op.publish(cfg.topics.cmd, b'{"id": "good", "command": "pause"}')
            await op.wait_for(lambda: len(op.on(cfg.topics.cmd_ack)) == 6, what="6 error acks")
            await fake.run(0.2)  # the loop takes (and acks) only the good one
            await op.wait_for(lambda: len(op.on(cfg.topics.cmd_ack)) == 7, what="7 acks")
        acks = [m.json() for m in op.on(cfg.topics.cmd_ack)]
        by_id = {a["id"]: a for a in acks}
        for cid, (_, words) in bad.items():
            assert by_id[cid]["ok"] is False and words in by_id[cid]["error"], cid
        anon = [a["error"] for a in acks if a["id"] is None]
        assert len(anon) == 2 and all(any(w in e for e in anon) for _, w in nameless)
        # Only the good command reached the loop; the bad ones changed nothing.
        assert [c.id for c in fake.commands] == ["good"] and by_id["good"]["ok"] is True
        assert bridge.stats.commands_rejected == 6 and bridge.stats.commands_received == 7


async def test_repeated_command_id_runs_once(broker):
    cfg = _config(broker)
    body = b'{"id": "once", "command": "next_stage"}'
    with Subscriber(broker.port, cfg.topics.cmd_ack) as op:
        async with MqttBridge(cfg) as bridge:
            await bridge.wait_connected(5)
            op.publish(cfg.topics.cmd, body)
            op.publish(cfg.topics.cmd, body)  # a QoS 1 redelivery before the answer
            await op.wait_for(lambda: bridge.stats.commands_received == 2, what="both copies")
            cmds = bridge.poll_commands()
            assert [c.id for c in cmds] == ["once"]
            bridge.ack(cmds[0], ok=True, result={"stage": 2})
            op.publish(cfg.topics.cmd, body)  # after the answer: the answer again, not the command
            op.publish(cfg.topics.cmd, b'{"id": "once", "command": "pause"}')  # a reused id
            await op.wait_for(lambda: len(op.on(cfg.topics.cmd_ack)) == 3, what="3 acks")
            assert bridge.poll_commands() == []
        a1, a2, a3 = (m.json() for m in op.on(cfg.topics.cmd_ack))
        assert a1 == a2 and a1["result"] == {"stage": 2}
        assert a3["ok"] is False and 'id "once" was already used' in a3["error"]
        assert bridge.stats.commands_duplicate == 2


async def test_status_is_retained_online_then_offline(broker):
    cfg = _config(broker, client_id="gcs-under-test")
    async with MqttBridge(cfg) as bridge:
        await bridge.wait_connected(5)
        with Subscriber(broker.port, cfg.topics.status) as late:  # joins after: gets the retained one
            st = (await late.wait_for(lambda: late.on(cfg.topics.status), what="status"))[0]
            assert st.retain and st.json()["state"] == "online"
            assert st.json()["client_id"] == "gcs-under-test" and st.json()["swarm"] == "demo"
    with Subscriber(broker.port, cfg.topics.status) as after:
        st = (await after.wait_for(lambda: after.on(cfg.topics.status), what="status"))[0]
        assert st.retain and st.json()["state"] == "offline" and st.json()["reason"] == "shutdown"


def test_a_crashed_ground_station_shows_offline(broker, tmp_path):
    """A process that dies without a goodbye: the broker publishes the bridge's last will."""
    cfg = _config(broker)
    script = tmp_path / "gcs.py"
    script.write_text(textwrap.dedent(f"""
        import asyncio, sys
        from gcs_swarm.mqtt import MqttBridge, MqttConfig
        async def main():
            cfg = MqttConfig.from_url({broker.url!r}, prefix={cfg.topics.prefix!r}, swarm_name="crash")
            async with MqttBridge(cfg) as bridge:
                await bridge.wait_connected(10)
                await bridge.publish_event("mission_start")
                print("ready", flush=True)
                await asyncio.sleep(60)
        asyncio.run(main())
    """))
    with Subscriber(broker.port, cfg.topics.status) as sub:
        proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, cwd=REPO)
        try:
            assert proc.stdout.readline().strip() == b"ready"
            deadline = time.monotonic() + 5
            while not sub.on(cfg.topics.status) and time.monotonic() < deadline:
                time.sleep(0.01)
            assert sub.on(cfg.topics.status)[-1].json()["state"] == "online"
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(10)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        deadline = time.monotonic() + 5
        while len(sub.on(cfg.topics.status)) < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        will = sub.on(cfg.topics.status)[-1].json()
        assert will["state"] == "offline" and will["reason"] == "connection lost" and will["swarm"] == "crash"
    with Subscriber(broker.port, cfg.topics.status) as late:  # and it stays: it is retained
        deadline = time.monotonic() + 5
        while not late.on(cfg.topics.status) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert late.on(cfg.topics.status)[0].json()["state"] == "offline"


@pytest.mark.slow
async def test_broker_killed_and_restarted_mid_flight(broker):
    cfg = _config(broker, telemetry_rate_hz=5.0)
    async with MqttBridge(cfg) as bridge:
        await bridge.wait_connected(5)
        fake = FakeLoop(bridge, n=21)
        flight = asyncio.create_task(fake.run(3.0))
        await asyncio.sleep(0.5)
        broker.kill()
        await asyncio.sleep(0.3)
        assert not bridge.connected and bridge.stats.last_error
        during = [bridge.publish_event("vehicle_lost", uav=4), bridge.publish_event("vehicle_rejoined", uav=4)]
        await asyncio.sleep(0.5)
        broker.start()
        # Subscribing blocks the event loop, so the bridge cannot reconnect before it is in place.
        with Subscriber(broker.port, cfg.topics.prefix + "#") as sub:
            await asyncio.wait_for(asyncio.gather(*during), 5)  # events of the outage are delivered
            await flight
            await sub.wait_for(lambda: sub.on(cfg.topics.telemetry(20)), what="telemetry after restart")
            events = [m.json()["kind"] for m in sub.on(cfg.topics.event)]
            assert events == ["vehicle_lost", "vehicle_rejoined"]
            status = sub.on(cfg.topics.status)
            assert status and status[-1].json()["state"] == "online"
        with Subscriber(broker.port, cfg.topics.status) as late:  # re-published retained
            st = await late.wait_for(lambda: late.on(cfg.topics.status), what="retained status")
            assert st[0].retain and st[0].json()["state"] == "online"
        assert bridge.stats.reconnects == 1 and bridge.connected
    # The loop never waited for the broker: ticks all ran, and no bridge call took long.
    assert len(fake.call_s) >= 3 * 60
    worst = max(fake.call_s)
    print(f"max bridge call {worst * 1e3:.2f} ms over {len(fake.call_s)} calls")
    assert worst < 0.05


async def test_slow_broker_drops_oldest_telemetry_not_events(broker):
    """A stopped broker (SIGSTOP) fills the socket: the queue stays bounded, events survive."""
    cfg = _config(broker, telemetry_rate_hz=20.0, telemetry_queue=3000, keepalive_s=30)
    async with MqttBridge(cfg) as bridge:
        await bridge.wait_connected(5)
        fake = FakeLoop(bridge, n=500)
        os.kill(broker.proc.pid, signal.SIGSTOP)
        try:
            await fake.run(1.0)
            ev = bridge.publish_event("failsafe", reason="test")
            await fake.run(1.0)
            assert bridge.stats.queued <= 3000 + 1
        finally:
            os.kill(broker.proc.pid, signal.SIGCONT)
        with Subscriber(broker.port, cfg.topics.event) as sub:
            await asyncio.wait_for(ev, 10)
            await sub.wait_for(lambda: bridge.stats.queued == 0, timeout_s=10, what="queue drained")
        stats = bridge.stats
    print(f"slow broker: {stats.as_dict()}, max call {max(fake.call_s) * 1e3:.2f} ms")
    assert stats.dropped_telemetry > 0 and stats.dropped_reliable == 0
    assert max(fake.call_s) < 0.05


async def test_unreachable_broker_never_blocks_and_names_the_error():
    from mosquitto import free_port

    cfg = MqttConfig.from_url(f"mqtt://127.0.0.1:{free_port()}", telemetry_rate_hz=10.0,
                              reconnect_min_s=0.05, reconnect_max_s=0.1)
    async with MqttBridge(cfg) as bridge:
        fake = FakeLoop(bridge, n=50)
        await fake.run(0.5)
        with pytest.raises(MqttBridgeError, match=r"not reached in 0.2 s: MqttError: .*[Cc]onnection refused"):
            await bridge.wait_connected(0.2)
        # Only the newest snapshot is kept while there is no broker.
        assert bridge.stats.queued <= 50 + 1
        assert bridge.stats.telemetry_snapshots >= 2
    assert max(fake.call_s) < 0.05



async def test_password_and_acl_keep_unauthorised_clients_out(tmp_path):
    require_mosquitto()
    prefix = _prefix()
    users = {"gcs": "gcs-pw", "operator": "op-pw", "viewer": "view-pw"}
    with Mosquitto(tmp_path / "broker", users=users, acl=OPERATOR_ACL.format(prefix=prefix)) as b:
        url = f"mqtt://gcs:gcs-pw@127.0.0.1:{b.port}"
        cfg = MqttConfig.from_url(url, prefix=prefix, reconnect_min_s=0.1, reconnect_max_s=0.2)
        wrong = MqttConfig.from_url(url, prefix=prefix, password="nope", reconnect_min_s=0.1, reconnect_max_s=0.2)
        async with MqttBridge(wrong) as intruder:
            with pytest.raises(MqttBridgeError, match=r"(?i)not authori[sz]ed|bad user name or password"):
                await intruder.wait_connected(1.0)
        async with MqttBridge(cfg) as bridge:
            await bridge.wait_connected(5)
            with Subscriber(b.port, prefix + "#", username="viewer", password="view-pw") as viewer, \
                    Subscriber(b.port, prefix + "cmd/ack", username="operator", password="op-pw") as operator:
                viewer.publish(prefix + "cmd", b'{"id": "v1", "command": "abort"}')  # dropped by the ACL
                operator.publish(prefix + "cmd", b'{"id": "o1", "command": "pause"}')
                await operator.wait_for(lambda: bridge.stats.commands_received >= 1, what="operator's command")
                await asyncio.sleep(0.3)  # time for the viewer's command too, were it delivered
                cmds = bridge.poll_commands()
                assert [c.id for c in cmds] == ["o1"]
                bridge.ack(cmds[0], ok=True)
                await operator.wait_for(lambda: operator.on(prefix + "cmd/ack"), what="ack")
                await viewer.wait_for(lambda: viewer.on(prefix + "cmd/ack"), what="ack (viewer)")
                assert [m.json()["id"] for m in operator.on(prefix + "cmd/ack")] == ["o1"]
                assert [m.json()["id"] for m in viewer.on(prefix + "cmd/ack")] == ["o1"]
                assert bridge.stats.commands_received == 1
                # The viewer still sees the swarm.
                fake = FakeLoop(bridge, n=3)
                fake.tick()
                await viewer.wait_for(lambda: viewer.on(prefix + "vehicle/2/telemetry"), what="telemetry")


async def test_tls_with_a_self_signed_broker(tmp_path):
    require_mosquitto()
    with Mosquitto(tmp_path / "broker", tls=True) as b:
        cfg = MqttConfig.from_url(b.url, ca_file=b.ca_file, prefix=_prefix(), reconnect_min_s=0.1,
                                  reconnect_max_s=0.2)
        untrusted = MqttConfig.from_url(b.url, prefix=_prefix(), reconnect_min_s=0.1, reconnect_max_s=0.2)
        async with MqttBridge(untrusted) as bridge:
            with pytest.raises(MqttBridgeError, match="CERTIFICATE_VERIFY_FAILED"):
                await bridge.wait_connected(1.0)
        with Subscriber(b.port, cfg.topics.prefix + "#", ca_file=b.ca_file) as sub:
            async with MqttBridge(cfg) as bridge:
                await bridge.wait_connected(5)
                FakeLoop(bridge, n=4).tick()
                await sub.wait_for(lambda: sub.on(cfg.topics.telemetry(3)), what="telemetry over TLS")
