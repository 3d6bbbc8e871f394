"""MQTT bridge, pure layer: config, command parsing, payloads, outbox and rate limit (no broker)."""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import pymap3d
import pytest

from gcs_swarm.errors import GcsSwarmError, MqttConfigError
from gcs_swarm.mqtt import (
    SCHEMA_VERSION,
    CommandBook,
    CommandName,
    CommandRejected,
    EventKind,
    MqttConfig,
    Outbox,
    Outgoing,
    RateLimiter,
    SwarmState,
    VehicleTelemetry,
    ack_payload,
    add_mqtt_arguments,
    event_payload,
    parse_command,
    status_payload,
    swarm_payload,
)
from gcs_swarm.mqtt.config import PASSWORD_ENV

# -- configuration ---------------------------------------------------------------------------


def test_url_gives_host_port_credentials_and_tls():
    cfg = MqttConfig.from_url("mqtt://op%40lab:p%3Ass@127.0.0.1:1999", swarm_name="demo")
    assert (cfg.host, cfg.port, cfg.username, cfg.tls) == ("127.0.0.1", 1999, "op@lab", False)
    assert cfg.password is not None and cfg.password.get_secret_value() == "p:ss"
    assert "p:ss" not in repr(cfg)
    assert cfg.url == "mqtt://127.0.0.1:1999"
    assert MqttConfig.from_url("mqtt://broker").port == 1883
    tls = MqttConfig.from_url("mqtts://broker")
    assert (tls.port, tls.tls) == (8883, True)
    # Explicit settings win over the URL's; None means "not given".
    over = MqttConfig.from_url("mqtt://a:b@h", username="c", password=None)
    assert over.username == "c" and over.password.get_secret_value() == "b"


def test_topics_default_and_custom_prefix():
    t = MqttConfig.from_url("mqtt://h", swarm_name="demo").topics
    assert t.telemetry(7) == "gcs-swarm/demo/vehicle/7/telemetry"
    assert (t.swarm, t.event, t.status, t.cmd, t.cmd_ack) == (
        "gcs-swarm/demo/swarm", "gcs-swarm/demo/event", "gcs-swarm/demo/status",
        "gcs-swarm/demo/cmd", "gcs-swarm/demo/cmd/ack")
    assert MqttConfig.from_url("mqtt://h", prefix="lab/swarm1").topics.swarm == "lab/swarm1/swarm"
    assert MqttConfig.from_url("mqtt://h", prefix="").topics.swarm == "swarm"


@pytest.mark.parametrize(("url", "settings", "field", "words"), [
    ("http://h", {}, "url", "unsupported scheme 'http'"),
    ("127.0.0.1:1883", {}, "url", "no scheme"),
    ("", {}, "url", "empty broker URL"),
    ("mqtt://h:99999", {}, "url", "bad port"),
    ("mqtt://:1883", {}, "url", "no host"),
    ("mqtt://h/topic", {}, "url", "unexpected path"),
    ("mqtt://h", {"telemetry_rate_hz": -1}, "telemetry_rate_hz", "greater than 0 (got -1)"),
    ("mqtt://h", {"telemetry_rate_hz": "fast"}, "telemetry_rate_hz", "'fast'"),
    ("mqtt://h", {"swarm_name": "a/b"}, "swarm_name", "must not contain '/'"),
    ("mqtt://h", {"swarm_name": "a+"}, "swarm_name", "wildcard"),
    ("mqtt://h", {"prefix": "lab/#"}, "prefix", "wildcard"),
    ("mqtt://h", {"prefix": "$SYS/"}, "prefix", "'$'"),
    ("mqtts://h", {"ca_file": "/no/such/ca.pem"}, "ca_file", "no such file"),
    ("mqtt://h", {"reconnect_min_s": 5, "reconnect_max_s": 1}, "config", "reconnect_max_s"),
    ("mqtt://h", {"colour": "red"}, "colour", "unknown setting"),
])
def test_bad_settings_name_the_setting_and_value(url, settings, field, words):
    with pytest.raises(MqttConfigError) as info:
        MqttConfig.from_url(url, **settings)
    assert info.value.field == field
    assert words in str(info.value)
    assert isinstance(info.value, ValueError) and isinstance(info.value, GcsSwarmError)


def test_tls_files_need_tls_and_go_together(tmp_path):
    pem = tmp_path / "ca.pem"
    pem.write_text("not really a certificate")
    with pytest.raises(MqttConfigError, match="need tls=True"):
        MqttConfig.from_url("mqtt://h", ca_file=pem)
    with pytest.raises(MqttConfigError, match="cert_file and key_file go together"):
        MqttConfig.from_url("mqtts://h", cert_file=pem)
    with pytest.raises(MqttConfigError, match="cannot load TLS files"):
        MqttConfig.from_url("mqtts://h", ca_file=pem).ssl_context()
    assert MqttConfig.from_url("mqtt://h").ssl_context() is None


def test_password_never_in_errors():
    with pytest.raises(MqttConfigError) as info:
        MqttConfig.from_url("ftp://user:hunter2@h")
    assert "hunter2" not in str(info.value) and "***" in str(info.value)
    with pytest.raises(MqttConfigError) as info:
        MqttConfig.from_url("mqtt://user:hunter2@h", keepalive_s=0)
    assert "hunter2" not in str(info.value)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser()
    add_mqtt_arguments(p)
    return p


def test_cli_options_round_trip(monkeypatch):
    assert MqttConfig.from_args(_parser().parse_args([])) is None
    args = _parser().parse_args(["--mqtt", "mqtt://127.0.0.1:2000", "--mqtt-username", "gcs",
                                 "--mqtt-rate", "5", "--mqtt-prefix", "lab/", "--mqtt-client-id", "me"])
    monkeypatch.setenv(PASSWORD_ENV, "from-env")
    cfg = MqttConfig.from_args(args, swarm_name="mission1")
    assert cfg is not None
    assert (cfg.port, cfg.username, cfg.telemetry_rate_hz, cfg.client_id) == (2000, "gcs", 5.0, "me")
    assert cfg.password.get_secret_value() == "from-env"
    assert cfg.swarm_name == "mission1" and cfg.topics.prefix == "lab/"
    args = _parser().parse_args(["--mqtt", "mqtt://h", "--mqtt-rate", "0"])
    with pytest.raises(MqttConfigError, match="telemetry_rate_hz"):
        MqttConfig.from_args(args)
    args = _parser().parse_args(["--mqtt", "mqtt://h", "--mqtt-tls", "--mqtt-insecure"])
    cfg = MqttConfig.from_args(args)
    assert cfg.tls and cfg.tls_insecure and cfg.ssl_context().check_hostname is False


# -- commands --------------------------------------------------------------------------------


def test_good_commands_parse():
    assert parse_command(b'{"id": "1", "command": "pause"}').command is CommandName.PAUSE
    assert parse_command('{"id": "2", "command": "resume", "v": 1}').command == "resume"
    assert parse_command(b'{"id": "3", "command": "abort"}').action == "land"  # the default
    assert parse_command(b'{"id": "4", "command": "abort", "action": "rtl"}').action == "rtl"
    assert parse_command(b'{"id": "5", "command": "next_stage"}').command == "next_stage"
    cmd = parse_command(b'{"id": "6", "command": "load_mission", "path": "m.yaml"}', received_s=3.5)
    assert (cmd.id, cmd.path, cmd.received_s) == ("6", "m.yaml", 3.5)


@pytest.mark.parametrize(("payload", "words", "cid"), [
    (b'{"id": "1", "command": "pause"', "bad JSON at char 30", None),
    (b"pause", "bad JSON at char 0", None),
    (b"\xff\xfe", "not UTF-8", None),
    (b"[1, 2]", "must be a JSON object, got array", None),
    (b'{"command": "pause"}', 'missing field "id"', None),
    (b'{"id": 7, "command": "pause"}', 'field "id" must be a string, got number 7', None),
    (b'{"id": "", "command": "pause"}', 'field "id" must have 1..128 characters', None),
    (b'{"id": "a"}', 'missing field "command"', "a"),
    (b'{"id": "a", "command": "hover"}', 'unknown command "hover" (expected one of: pause,', "a"),
    (b'{"id": "a", "command": 3}', "unknown command 3", "a"),
    (b'{"id": "a", "command": "abort", "action": "crash"}', 'field "action" must be "land" or "rtl"', "a"),
    (b'{"id": "a", "command": "abort", "acton": "rtl"}', 'unexpected field "acton" for command "abort"', "a"),
    (b'{"id": "a", "command": "load_mission"}', 'missing field "path"', "a"),
    (b'{"id": "a", "command": "load_mission", "path": ""}', 'field "path" must be a non-empty string', "a"),
    (b'{"id": "a", "command": "pause", "v": 2}', 'unsupported schema version "v": 2', "a"),
    (b"{" + b" " * 70000 + b"}", "payload too large", None),
])
def test_bad_commands_are_refused_with_a_reason(payload, words, cid):
    with pytest.raises(CommandRejected) as info:
        parse_command(payload)
    assert words in str(info.value)
    assert info.value.id == cid


def test_command_book_spots_repeats_and_reused_ids():
    book = CommandBook(window_s=10.0)
    body = b'{"id": "x", "command": "pause"}'
    assert book.check("x", body, 0.0) == "new"
    assert book.check("x", body, 1.0) == "pending"  # QoS 1 redelivery before we answered
    ack = ack_payload("x", "pause", ok=True, time_s=0.0)
    book.answered("x", ack)
    assert book.check("x", body, 2.0) == ack  # answered: send the same answer again
    with pytest.raises(CommandRejected, match='id "x" was already used'):
        book.check("x", b'{"id": "x", "command": "resume"}', 3.0)
    assert book.check("x", body, 20.0) == "new"  # past the window the id is free again
    book.forget("x")
    assert book.check("x", body, 21.0) == "new"


def test_ack_payload_schema():
    ok = json.loads(ack_payload("a", "pause", ok=True, time_s=12.3456, result={"stage": np.int64(2)}))
    assert ok == {"v": SCHEMA_VERSION, "time": 12.346, "id": "a", "command": "pause", "ok": True,
                  "result": {"stage": 2}}
    bad = json.loads(ack_payload(None, None, ok=False, time_s=0, error="bad JSON at char 3"))
    assert bad["ok"] is False and bad["error"] == "bad JSON at char 3" and bad["id"] is None


# -- payloads --------------------------------------------------------------------------------


def _snapshot(n: int = 4, **kw) -> VehicleTelemetry:
    pos = np.arange(n * 3, dtype=float).reshape(n, 3)
    vel = -pos / 10
    return VehicleTelemetry(pos_ned_m=pos, vel_ned_mps=vel, mode=["GUIDED"] * n,
                            armed=np.ones(n, bool), link_age_s=np.full(n, 0.0421), **kw)


def test_telemetry_batch_makes_one_message_per_vehicle():
    batch = _snapshot(3, sysid=[11, 12, 13]).freeze()
    batch.time_s = 100.0
    msgs = [batch.pop() for _ in range(3)]
    assert len(batch) == 0
    uav, raw = msgs[2]
    body = json.loads(raw)
    assert uav == 2
    assert body == {"v": 1, "time": 100.0, "uav": 2, "sysid": 13, "x": 6.0, "y": 7.0, "z": 8.0,
                    "vx": -0.6, "vy": -0.7, "vz": -0.8, "lat": None, "lon": None, "alt": None,
                    "mode": "GUIDED", "armed": True, "link_age_s": 0.042}


def test_telemetry_unknown_values_are_null_and_global_comes_from_origin():
    snap = _snapshot(2, origin_lla=(47.0, 8.0, 500.0), uav=[5, 9])
    snap.pos_ned_m[1] = np.nan  # no position yet
    batch = snap.freeze()
    first, second = (json.loads(batch.pop()[1]) for _ in range(2))
    lat, lon, alt = pymap3d.ned2geodetic(0.0, 1.0, 2.0, 47.0, 8.0, 500.0)
    assert first["uav"] == 5 and first["lat"] == pytest.approx(lat, abs=1e-7)
    assert first["lon"] == pytest.approx(lon, abs=1e-7) and first["alt"] == pytest.approx(alt, abs=1e-3)
    assert second["uav"] == 9 and second["x"] is None and second["lat"] is None


def test_freeze_copies_and_checks_shapes():
    pos = np.zeros((2, 3))
    batch = VehicleTelemetry(pos, pos, ["A", "B"], [True, False], [0, 0]).freeze()
    pos[:] = 99.0  # the loop reuses its buffer next tick
    assert json.loads(batch.pop()[1])["x"] == 0.0
    with pytest.raises(ValueError, match=r"pos_ned_m: expected shape \(N, 3\), got \(2,\)"):
        VehicleTelemetry([1, 2], pos, ["A"], [1], [0]).freeze()
    with pytest.raises(ValueError, match="mode: expected 2 names, got 1"):
        VehicleTelemetry(pos, pos, ["A"], [1, 1], [0, 0]).freeze()
    with pytest.raises(ValueError, match=r"link_age_s: expected shape \(2,\)"):
        VehicleTelemetry(pos, pos, ["A", "B"], [1, 1], [0]).freeze()
    with pytest.raises(ValueError, match="all of lat_deg, lon_deg, alt_m or none"):
        VehicleTelemetry(pos, pos, ["A", "B"], [1, 1], [0, 0], lat_deg=[1, 2]).freeze()


def test_from_fleet_state_uses_its_attributes():
    class FakeFleetTelemetry:  # the link layer's FleetTelemetry has these attributes
        pos_ned_m = np.ones((2, 3))
        vel_ned_mps = np.zeros((2, 3))
        rx_age_s = np.array([0.1, 0.2])
        mode = ("GUIDED", "LAND")
        armed = np.array([True, False])

    body = json.loads(VehicleTelemetry.from_fleet_state(FakeFleetTelemetry(), sysid=[1, 2]).freeze().pop()[1])
    assert (body["sysid"], body["link_age_s"], body["mode"]) == (1, 0.1, "GUIDED")


def test_swarm_event_and_status_payloads():
    s = json.loads(swarm_payload(SwarmState(stage=2, progress=0.41234, group_err_m=np.array([0.1, np.nan]),
                                            min_separation_m=3.21, t_s=12.0, stage_name="line",
                                            stage_count=4, paused=True, vehicles=9), time_s=5.0))
    assert s == {"v": 1, "time": 5.0, "t_s": 12.0, "stage": 2, "stage_count": 4, "stage_name": "line",
                 "progress": 0.4123, "paused": True, "vehicles": 9, "group_err_m": [0.1, None],
                 "min_separation_m": 3.21}
    e = json.loads(event_payload("vehicle_lost", {"uav": np.int16(3), "pos": np.array([1.0, np.inf])},
                                 time_s=1.0, seq=4))
    assert e == {"v": 1, "time": 1.0, "seq": 4, "kind": "vehicle_lost", "uav": 3, "pos": [1.0, None]}
    assert json.loads(event_payload(EventKind.MISSION_END, {}, time_s=0, seq=0))["kind"] == "mission_end"
    with pytest.raises(ValueError, match="unknown event kind 'stage_begin'"):
        event_payload("stage_begin", {}, time_s=0, seq=0)
    with pytest.raises(ValueError, match=r"reserved by the schema"):
        event_payload("failsafe", {"kind": "x"}, time_s=0, seq=0)
    with pytest.raises(TypeError, match=r"event failsafe\.where: cannot put a object"):
        event_payload("failsafe", {"where": object()}, time_s=0, seq=0)
    st = json.loads(status_payload("offline", time_s=1.0, swarm="demo", client_id="c", reason="shutdown"))
    assert st == {"v": 1, "time": 1.0, "state": "offline", "swarm": "demo", "client_id": "c",
                  "reason": "shutdown"}


# -- outbox and rate limit -------------------------------------------------------------------


def _topic(uav: int) -> str:
    return f"v/{uav}"


def test_outbox_sends_reliable_first_and_drops_oldest_telemetry():
    box = Outbox(telemetry_limit=5, reliable_limit=100, telemetry_topic=_topic)
    old = _snapshot(4).freeze()
    new = _snapshot(4).freeze()
    new.time_s = 1.0
    box.put_telemetry(old)
    box.put_telemetry(new)  # 8 > 5: the oldest 3 (old snapshot's uav 0..2) go
    box.put_reliable(Outgoing("event", b"e1", qos=1))
    assert box.dropped_telemetry == 3 and len(box) == 6
    assert box.pop().topic == "event"
    topics = [m.topic for m in iter(box.pop, None)]
    assert topics == ["v/3", "v/0", "v/1", "v/2", "v/3"]
    assert old._rows is not None and len(box) == 0
    # A fully dropped snapshot never had its JSON made.
    box.put_telemetry(_snapshot(4).freeze())
    unsent = box._telemetry[0]
    box.put_telemetry(_snapshot(5).freeze())
    assert unsent._rows is None and box.dropped_telemetry == 7


def test_outbox_retry_goes_first_and_reliable_overflow_is_counted():
    box = Outbox(telemetry_limit=10, reliable_limit=2, telemetry_topic=_topic)
    box.put_reliable(Outgoing("a", b"", qos=1))
    box.put_reliable(Outgoing("b", b"", qos=1))
    box.put_reliable(Outgoing("c", b"", qos=1))
    assert box.dropped_reliable == 1
    first = box.pop()
    box.retry_reliable(first)
    assert [m.topic for m in iter(box.pop, None)] == ["b", "c"]
    box.put_telemetry(Outgoing("swarm", b"s"))
    assert box.clear_telemetry() == 1 and box.pop() is None


def test_rate_limiter_keeps_the_average_rate_despite_jitter():
    rng = np.random.default_rng(1)
    lim = RateLimiter(2.0)
    ticks = np.arange(0, 60, 0.05) + rng.uniform(-0.01, 0.01, 1200)  # a jittery 20 Hz loop
    passed = sum(lim.due(t) for t in ticks)
    assert 119 <= passed <= 121
    assert lim.due(1000.0) and not lim.due(1000.3) and lim.due(1000.5)  # a long gap restarts it
    with pytest.raises(ValueError, match="rate_hz must be > 0"):
        RateLimiter(0.0)
    assert math.isclose(RateLimiter(4.0).period_s, 0.25)


def test_the_ack_of_an_unknown_command_echoes_the_name_that_was_sent():
    """Issue 25: the ack of {"command": "hover"} said "command": null, so an operator's tool could
    not tell which of its commands was refused without keeping every id."""
    with pytest.raises(CommandRejected) as info:
        parse_command(b'{"id": "op-99", "command": "hover"}')
    ack = json.loads(ack_payload(info.value.id, info.value.command, ok=False, time_s=1.0, error=str(info.value)))
    assert (ack["id"], ack["command"], ack["ok"]) == ("op-99", "hover", False), ack
    assert 'unknown command "hover"' in ack["error"]
    with pytest.raises(CommandRejected) as info:
        parse_command(b'{"id": "op-100", "command": 3}')
    assert info.value.command is None  # not a name: nothing to echo
