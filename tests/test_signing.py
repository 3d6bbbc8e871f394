"""MAVLink 2 signing on literal bytes: our signatures against pymavlink's own implementation
(both ways), the replay rules, wrong keys, the fast path against its general twin, the key
file's permissions and the ground station's accept rule (pure: no sockets)."""

from __future__ import annotations

import json
import os
import stat
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from gcs_swarm.errors import KeyFileError
from gcs_swarm.link.codec import PeerCodec
from gcs_swarm.link.protocol import FleetProtocol
from gcs_swarm.link.signing import LinkSigning
from gcs_swarm.wire import TELEMETRY, AccelSetpointBatch, FrameEncoder, layout
from gcs_swarm.wire.keyfile import KeyEntry, KeyRing, load_keys, save_keys
from gcs_swarm.wire.signing import (
    NEW_STREAM_WINDOW,
    FrameSigner,
    SignatureCheck,
    SignatureStatus,
    SigningClock,
    sign_rows,
    sign_stream,
    sign_unsigned,
    signing_timestamp,
    strip_verified,
    verify_frame,
)

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))
NOW_UNIX = 1_797_000_000.0  # a fixed wall clock (2026-12)


def _wall() -> float:
    return NOW_UNIX


def _pymav(sysid: int, key: bytes | None = None, link_id: int = 0, ts: int | None = None) -> mav.MAVLink:
    m = mav.MAVLink(None, srcSystem=sysid, srcComponent=1)
    m.robust_parsing = True
    if key is not None:
        m.signing.secret_key = key
        m.signing.sign_outgoing = True
        m.signing.link_id = link_id
        m.signing.timestamp = signing_timestamp(NOW_UNIX) if ts is None else ts
    return m


def _send(m: mav.MAVLink, msg: mav.MAVLink_message) -> bytes:
    data = msg.pack(m)
    m.seq = (m.seq + 1) % 256
    return data


def _check(key: bytes = KEY) -> SignatureCheck:
    return SignatureCheck(lambda sysid: key, SigningClock(_wall))


def test_the_timestamp_counts_10us_since_2015() -> None:
    assert signing_timestamp(1420070400.0) == 0
    assert signing_timestamp(1420070401.0) == 100_000
    assert signing_timestamp(0.0) == 0
    clock = SigningClock(_wall)
    first = clock.take(3)
    assert first == signing_timestamp(NOW_UNIX) and clock.take() == first + 3
    clock.observe(first + 1000)
    assert clock.take() == first + 1000  # never behind what it accepted


def test_pymavlink_signatures_verify_here_and_give_the_unsigned_frame() -> None:
    m = _pymav(3, KEY, link_id=2)
    frame = _send(m, m.local_position_ned_encode(1234, 1.0, -2.0, -10.0, 0.5, 0.0, -0.25))
    assert frame[2] == 1 and len(frame) == 12 + frame[1] + 13
    status, twin = verify_frame(frame, layout("LOCAL_POSITION_NED").crc_extra, _check())
    assert status is SignatureStatus.OK
    plain = _pymav(3)
    plain.seq = m.seq - 1
    assert twin == plain.local_position_ned_encode(1234, 1.0, -2.0, -10.0, 0.5, 0.0, -0.25).pack(plain)


def test_our_signatures_verify_in_pymavlink() -> None:
    clock = SigningClock(_wall)
    enc = FrameEncoder(255, 190, signer=FrameSigner(lambda: KEY, 4, clock))
    frames = [enc.pack("HEARTBEAT", (6, 8, 0, 0, 4, 3)),  # our layouts
              enc.encode(enc.mav.command_long_encode(3, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)),  # pymavlink's
              enc.encode(enc.mav.statustext_encode(4, b"signed"))]
    rx = _pymav(3, KEY, ts=signing_timestamp(NOW_UNIX) - 100)
    rx.signing.sign_outgoing = False
    msgs = rx.parse_buffer(b"".join(frames))
    assert [msg.get_type() for msg in msgs] == ["HEARTBEAT", "COMMAND_LONG", "STATUSTEXT"]
    assert rx.signing.goodsig_count == 3 and rx.signing.badsig_count == 0
    assert msgs[1].command == 400 and msgs[1].target_system == 3
    # the same frames with another key: pymavlink refuses them all
    wrong = _pymav(3, OTHER_KEY, ts=signing_timestamp(NOW_UNIX) - 100)
    got = wrong.parse_buffer(b"".join(frames)) or []
    assert [g for g in got if g.get_type() != "BAD_DATA"] == [] and wrong.signing.badsig_count == 3


def test_the_signed_setpoint_batch_is_the_general_path_byte_for_byte_and_pymavlink_accepts_it() -> None:
    n = 5
    batch = AccelSetpointBatch(np.arange(1, n + 1), np.ones(n))
    acc = np.random.default_rng(1).normal(size=(n, 3))
    vel = np.random.default_rng(2).normal(size=(n, 3))
    tms, seq = np.arange(n) * 1000 + 7, np.arange(n) + 40
    keys = [KEY, OTHER_KEY, KEY, KEY, OTHER_KEY]
    flagged = batch.encode_buffer(acc, tms, seq, vel_ned_mps=vel, signed=True)
    plain = batch.encode_buffer(acc, tms, seq, vel_ned_mps=vel)
    fast = sign_rows([flagged[65 * j : 65 * (j + 1)] for j in range(n)], keys, [1] * n, SigningClock(_wall))
    ts0 = signing_timestamp(NOW_UNIX)
    extra = layout("SET_POSITION_TARGET_LOCAL_NED").crc_extra
    general = [sign_unsigned(plain[65 * j : 65 * (j + 1)], extra, keys[j], 1, ts0 + j) for j in range(n)]
    assert fast == general
    for j in range(n):
        rx = _pymav(j + 1, keys[j], ts=ts0 - 1)
        (msg,) = rx.parse_buffer(fast[j])
        assert rx.signing.goodsig_count == 1 and msg.target_system == j + 1
        assert msg.afx == pytest.approx(acc[j, 0], rel=1e-6) and msg.vx == pytest.approx(vel[j, 0], rel=1e-6)


def test_a_replayed_frame_is_refused_and_a_forgery_never_moves_the_stream() -> None:
    m = _pymav(3, KEY)
    first = _send(m, m.heartbeat_encode(2, 3, 0, 0, 4))
    second = _send(m, m.heartbeat_encode(2, 3, 0, 0, 4))
    check = _check()
    assert check.check(first) is SignatureStatus.OK
    assert check.check(first) is SignatureStatus.REPLAY  # captured and sent again
    assert check.check(second) is SignatureStatus.OK
    assert check.check(first) is SignatureStatus.REPLAY  # older than the newest
    # a forgery with a timestamp far ahead (another key): refused, and the stream keeps its own
    f = _pymav(3, OTHER_KEY, ts=signing_timestamp(NOW_UNIX) + 10**9)
    assert check.check(_send(f, f.heartbeat_encode(2, 3, 0, 0, 4))) is SignatureStatus.BAD_SIGNATURE
    assert check.check(_send(m, m.heartbeat_encode(2, 3, 0, 0, 4))) is SignatureStatus.OK
    # another link id is another stream; one more than a minute behind our clock is refused
    old = _pymav(3, KEY, link_id=9, ts=signing_timestamp(NOW_UNIX) - NEW_STREAM_WINDOW - 100)
    assert check.check(_send(old, old.heartbeat_encode(2, 3, 0, 0, 4))) is SignatureStatus.OLD_TIMESTAMP
    fresh = _pymav(3, KEY, link_id=9, ts=signing_timestamp(NOW_UNIX) - NEW_STREAM_WINDOW + 100)
    assert check.check(_send(fresh, fresh.heartbeat_encode(2, 3, 0, 0, 4))) is SignatureStatus.OK


def test_a_wrong_key_or_an_altered_frame_is_refused() -> None:
    m = _pymav(3, OTHER_KEY)
    frame = _send(m, m.local_position_ned_encode(10, 1.0, 2.0, 3.0, 0.0, 0.0, 0.0))
    extra = layout("LOCAL_POSITION_NED").crc_extra
    assert verify_frame(frame, extra, _check(KEY))[0] is SignatureStatus.BAD_SIGNATURE
    good = _pymav(3, KEY)
    frame = bytearray(_send(good, good.local_position_ned_encode(10, 1.0, 2.0, 3.0, 0.0, 0.0, 0.0)))
    frame[14] ^= 0x40  # x altered, and the CRC made right again: only the signature tells
    from gcs_swarm.wire import crc16
    crc_end = len(frame) - 13
    frame[crc_end - 2 : crc_end] = crc16(bytes(frame[1 : crc_end - 2]) + bytes((extra,))).to_bytes(2, "little")
    assert verify_frame(bytes(frame), extra, _check(KEY))[0] is SignatureStatus.BAD_SIGNATURE


def test_strip_verified_agrees_with_verify_frame_frame_by_frame() -> None:
    m, forger = _pymav(3, KEY), _pymav(3, OTHER_KEY)
    unsigned = _pymav(3)
    parts = [_send(m, m.local_position_ned_encode(10, 1.0, 2.0, 3.0, 0.0, 0.0, 0.0)),
             _send(forger, forger.local_position_ned_encode(11, 53.0, 2.0, 3.0, 0.0, 0.0, 0.0)),
             _send(m, m.heartbeat_encode(2, 3, 0, 0, 4)),
             _send(unsigned, unsigned.local_position_ned_encode(12, 53.0, 2.0, 3.0, 0.0, 0.0, 0.0)),
             _send(m, m.heartbeat_encode(2, 3, 0, 0, 4))]
    data = b"".join(parts)
    rejected: list[tuple[int, SignatureStatus]] = []
    twins, off = strip_verified(data, TELEMETRY, _check(), lambda s, st: rejected.append((s, st)))
    assert off == sum(map(len, parts[:3]))  # stops at the unsigned frame: the general path's
    assert rejected == [(3, SignatureStatus.BAD_SIGNATURE)]
    general = _check()
    expected = []
    for p in parts[:3]:
        _, twin = verify_frame(p, TELEMETRY[p[7]].crc_extra, general)
        if twin is not None:
            expected.append(twin)
    assert twins == expected


def test_sign_stream_signs_frames_in_the_order_they_leave_and_passes_text() -> None:
    enc = FrameEncoder(3)
    later = enc.pack("HEARTBEAT", (2, 3, 0, 0, 4, 3))
    earlier = enc.pack("HEARTBEAT", (2, 3, 0, 0, 4, 3))
    clock = SigningClock(_wall)
    out = sign_stream(b"boot text\r\n" + earlier + later, FrameSigner(lambda: KEY, 0, clock))
    assert out.startswith(b"boot text\r\n")
    rx = _pymav(255, KEY, ts=signing_timestamp(NOW_UNIX) - 1)
    rx.signing.sign_outgoing = False
    msgs = [x for x in rx.parse_buffer(out[11:]) or [] if x.get_type() == "HEARTBEAT"]
    assert len(msgs) == 2 and rx.signing.goodsig_count == 2
    check = _check()
    assert [check.check(bytes(x.get_msgbuf())) for x in msgs] == [SignatureStatus.OK] * 2


# ---------------------------------------------------------------- the key file


def test_the_key_file_is_written_0600_and_read_back(tmp_path) -> None:
    ring = KeyRing(KeyEntry.new(), {3: KeyEntry.new(), 7: None})
    path = save_keys(ring, tmp_path / "keys.json")
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    back = load_keys(path)
    assert back.key_for(1) == ring.fleet.key and back.key_for(3) == ring.vehicles[3].key
    assert back.key_for(7) is None  # revoked: no key although there is a fleet key
    lines = "\n".join(back.describe())
    assert ring.fleet.key.hex() not in lines and ring.fleet.fingerprint in lines
    assert ring.fleet.key.hex() not in repr(back)


@pytest.mark.parametrize("mode", [0o644, 0o640, 0o604, 0o660])
def test_a_key_file_others_can_read_is_refused(tmp_path, mode: int) -> None:
    path = save_keys(KeyRing(KeyEntry.new()), tmp_path / "keys.json")
    os.chmod(path, mode)
    with pytest.raises(KeyFileError, match=rf"{path}: mode {mode:04o} .*chmod 600"):
        load_keys(path)


def test_a_malformed_key_names_the_field_and_never_echoes_the_value(tmp_path) -> None:
    path = tmp_path / "keys.json"
    secret = "ab" * 31 + "zz"  # 64 characters, not hex
    path.write_text(json.dumps({"format": "gcs-swarm-signing-keys", "version": 1,
                                "vehicles": {"4": {"key": secret}}}))
    os.chmod(path, 0o600)
    with pytest.raises(KeyFileError) as err:
        load_keys(path)
    assert "vehicles.4.key" in str(err.value) and secret not in str(err.value)
    with pytest.raises(KeyFileError, match="no such key file"):
        load_keys(tmp_path / "missing.json")


# ---------------------------------------------------------------- the ground station's rule


def _ring() -> KeyRing:
    return KeyRing(KeyEntry(KEY), {5: None})


def test_require_prefer_and_off() -> None:
    signed, unsigned = _pymav(3, KEY), _pymav(3)
    s_hb = _send(signed, signed.heartbeat_encode(2, 3, 0, 0, 4))
    u_hb = _send(unsigned, unsigned.heartbeat_encode(2, 3, 0, 0, 4))
    radio = _send(unsigned, unsigned.radio_status_encode(200, 180, 90, 10, 5, 0, 0))
    five = _pymav(5)
    u5 = _send(five, five.heartbeat_encode(2, 3, 0, 0, 4))
    req = LinkSigning(_ring(), "require", wall=_wall)
    assert req.admit(s_hb, 3, 0) and not req.admit(u_hb, 3, 0) and req.admit(radio, 3, 109)
    assert not req.admit(u5, 5, 0)  # no key for vehicle 5: refused under require
    assert req.rejected[3].unsigned == 1 and req.rejected[5].no_key == 1
    pre = LinkSigning(_ring(), "prefer", wall=_wall)
    assert not pre.admit(u_hb, 3, 0) and pre.admit(u5, 5, 0)  # keyed: must sign; keyless: taken
    off = LinkSigning(_ring(), "off", wall=_wall)
    assert off.admit(u_hb, 3, 0) and off.admit(s_hb, 3, 0) and not off.rejected
    assert "system id 5" in req.refusal(5) and "no key 1" in req.refusal(5)


def test_the_codec_fast_and_general_paths_agree_with_signing() -> None:
    m, forger, plain = _pymav(3, KEY), _pymav(3, OTHER_KEY), _pymav(3)
    data = b"".join([_send(m, m.local_position_ned_encode(10, 1.0, 2.0, 3.0, 0.0, 0.0, 0.0)),
                     _send(m, m.attitude_encode(10, 0.1, 0.2, 0.3, 0, 0, 0)),
                     _send(forger, forger.local_position_ned_encode(11, 53.0, 2.0, 3.0, 0.0, 0.0, 0.0)),
                     _send(m, m.command_ack_encode(400, 0, 0, 0, 255, 190)),
                     _send(plain, plain.heartbeat_encode(2, 3, 0, 0, 4)),
                     _send(m, m.global_position_int_encode(10, 1, 2, 3, 4, 5, 6, 7, 8))])
    out = {}
    for fast in (True, False):
        signing = LinkSigning(_ring(), "require", wall=_wall)
        codec = PeerCodec(fast=fast, signing=signing)
        msgs = codec.feed(data)
        out[fast] = ([(x.get_type(), tuple(getattr(x, f) for f in layout(x.get_type()).fieldnames)) for x in msgs], signing.rejected[3].as_dict(),
                     codec.stats.messages, codec.stats.lost)
    assert out[True] == out[False]
    types = [t for t, _ in out[True][0]]
    assert types == ["LOCAL_POSITION_NED", "ATTITUDE", "COMMAND_ACK", "GLOBAL_POSITION_INT"]
    assert out[True][1]["bad_signature"] == 1 and out[True][1]["unsigned"] == 1


LINK = "udp://127.0.0.1:9"


def _protocol(hot_path: bool) -> tuple[FleetProtocol, LinkSigning]:
    signing = LinkSigning(_ring(), "require", wall=_wall)
    return FleetProtocol(signing=signing, hot_path=hot_path), signing


def test_the_hot_path_takes_only_verified_positions_as_the_general_path_does() -> None:
    m, forger, plain = _pymav(3, KEY), _pymav(3, OTHER_KEY), _pymav(3)
    peer = ("127.0.0.1", 14563)
    setup = [_send(m, m.heartbeat_encode(2, 3, 0, 0, 4)),
             _send(m, m.gps_global_origin_encode(-353632610, 1491652300, 584000, 0))]
    traffic = []
    for k in range(12):
        traffic.append(_send(m, m.local_position_ned_encode(100 * k, 0.1 * k, 0.0, -5.0, 1.0, 0.0, 0.0)))
        if k == 4:  # issue 11's forgery from the vehicle's own port: unsigned, then with a wrong key
            traffic.append(_send(plain, plain.local_position_ned_encode(100 * k + 50, 53.0, 0.0, -5.0, 0, 0, 0))
                           + _send(plain, plain.heartbeat_encode(2, 3, 0, 5, 4)))
            traffic.append(_send(forger, forger.local_position_ned_encode(100 * k + 60, 53.0, 0.0, -5.0, 0, 0, 0)))
        if k == 6:
            traffic.append(traffic[-1])  # a captured frame replayed
        if k % 3 == 0:
            traffic.append(traffic[-1] + _send(m, m.global_position_int_encode(100 * k, 1, 2, 3, 4, 5, 6, 7, 8)))
    results = {}
    for hot in (True, False):
        proto, signing = _protocol(hot)
        for d in setup:
            proto.receive_data(LINK, peer, d, 1.0)
        proto.set_vehicles(list(proto.demux.sessions))
        for j, d in enumerate(traffic):
            proto.receive_data(LINK, peer, d, 2.0 + 0.05 * j)
            proto.flush()
        st = proto.telemetry(3.0)
        lpn = proto.session(0).local_position
        assert bool(proto.intake._hot) == hot  # the hot path was taken
        results[hot] = (st.pos_ned_m.tolist(), st.mode, lpn.time_boot_ms, signing.rejected[3].as_dict())
    assert results[True] == results[False]
    pos, mode, t_ms, rejected = results[True]
    assert pos[0][0] == pytest.approx(1.1, abs=1e-6) and t_ms == 1100  # never 53 m
    assert mode == ["STABILIZE"]  # the forged HEARTBEAT's mode 5 (LOITER) never taken
    assert rejected["unsigned"] == 2 and rejected["bad_signature"] == 1 and rejected["replay"] >= 1


def test_vehicles_sharing_a_system_id_on_two_links_are_two_streams_and_a_replay_stays_refused() -> None:
    """A fleet of more than 255 vehicles repeats system ids, one vehicle per link (1,000 in
    benchmarks/closed_loop.py: 35,459 of their frames were refused as replays when the replay
    streams were (sysid, compid, link_id) for the whole ground station). Streams are per link,
    as the C library's are per channel; on one link a frame replayed from another peer is
    still a replay."""
    base = signing_timestamp(NOW_UNIX)
    # vehicle A's clock runs ahead of vehicle B's: interleaved, B's frames look older than A's
    a, b = _pymav(3, KEY, ts=base + 50_000), _pymav(3, KEY, ts=base)
    links = ("udp://127.0.0.1:14541", "udp://127.0.0.1:14542")
    peers = (("127.0.0.1", 14541), ("127.0.0.1", 14542))
    results = {}
    for hot in (True, False):
        proto, signing = _protocol(hot)
        for m, link, peer in zip((a, b), links, peers, strict=True):
            proto.receive_data(link, peer, _send(m, m.heartbeat_encode(2, 3, 0, 0, 4)), 1.0)
            proto.receive_data(link, peer, _send(m, m.gps_global_origin_encode(-353632610, 1491652300, 584000, 0)), 1.0)
        proto.set_vehicles(sorted(proto.demux.sessions))
        last = b""
        for k in range(10):
            for i, (m, link, peer) in enumerate(zip((a, b), links, peers, strict=True)):
                last = _send(m, m.local_position_ned_encode(100 * k, 0.1 * k + 10 * i, 0.0, -5.0, 1.0, 0.0, 0.0))
                proto.receive_data(link, peer, last, 2.0 + 0.05 * k)
                proto.flush()
        assert signing.rejected_total(3) == 0, signing.rejected[3].as_dict()
        # B's last frame captured and sent again on B's link, from another port: a replay
        proto.receive_data(links[1], ("127.0.0.1", 40000), last, 3.0)
        proto.flush()
        st = proto.telemetry(3.0)
        # counted against the vehicle of that link only, not against every vehicle with the id
        assert [signing.rejected_on_link(link, 3) for link in links] == [0, 1]
        results[hot] = (st.pos_ned_m[:, 0].tolist(), signing.rejected[3].as_dict())
    assert results[True] == results[False]
    xs, rejected = results[True]
    assert xs == pytest.approx([0.9, 10.9], abs=1e-6)  # both vehicles' newest positions
    assert rejected["replay"] == 1 and sum(rejected.values()) == 1


# ---------------------------------------------------------------- what the operator sees


def test_the_status_line_shows_refused_frames() -> None:
    from gcs_swarm.live.status import format_status

    kw = dict(mission="m", phase="mission", t_s=1.0, duration_s=2.0, stage="s", stage_index=0, stages=1,
              stage_progress=0.5, group_err_m=[0.1], flying=3, total=3, lost=0, excluded=0,
              max_age_s=0.05, min_sep_m=5.0, safety_radius_m=2.0)
    assert "bad sig" not in format_status(**kw)
    assert "link 3/3 ok, age 0.05s, 40 bad sig" in format_status(**kw, signature_failures=40)


def test_the_keys_command_and_vehicle_sim_refuse_a_readable_key_file(tmp_path, capsys) -> None:
    from gcs_swarm.cli import main as gcs_main
    from vehicle_sim.cli import main as sim_main

    path = tmp_path / "keys.json"
    assert gcs_main(["keys", "generate", "--keys", str(path)]) == 0
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert gcs_main(["keys", "generate", "--keys", str(path), "--sysid", "3"]) == 0
    out = capsys.readouterr().out
    ring = load_keys(path)
    assert ring.fleet.fingerprint in out and ring.fleet.key.hex() not in out
    assert gcs_main(["keys", "generate", "--keys", str(path)]) == 1  # would replace the fleet key
    assert "rotate" in capsys.readouterr().err
    os.chmod(path, 0o644)
    assert gcs_main(["keys", "list", "--keys", str(path)]) == 1
    assert "mode 0644" in capsys.readouterr().err
    assert sim_main(["--count", "1", "--signing-key", str(path)]) == 2
    err = capsys.readouterr().err
    assert "--signing-key" in err and "chmod 600" in err and ring.fleet.key.hex() not in err


# ---------------------------------------------------------------- vehicle-sim as ArduPilot


def _sim_gcs(key: bytes | None) -> mav.MAVLink:
    g = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    if key is not None:
        g.signing.secret_key, g.signing.sign_outgoing = key, True
        # vehicle-sim's signing clock is the wall clock's: a new stream must not be over a minute behind
        g.signing.timestamp = signing_timestamp(time.time()) + 10**5
    return g


def _frame(g: mav.MAVLink, msg: mav.MAVLink_message) -> bytes:
    data = msg.pack(g)
    g.seq = (g.seq + 1) % 256
    return data


def test_vehicle_sim_takes_setup_signing_and_then_refuses_unsigned_input() -> None:
    from vehicle_sim import SimFleet

    fleet = SimFleet(1, seed=1, ekf_delay_s=0.0)
    eng, ap = fleet.engine, fleet.autopilots[0]
    eng.advance(2.0, lambda i, data, t: None)  # booted, EKF ready
    plain, signed, forger = _sim_gcs(None), _sim_gcs(KEY), _sim_gcs(OTHER_KEY)

    def mode_cmd(g: mav.MAVLink, mode: int) -> bytes:
        return _frame(g, g.command_long_encode(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, mode, 0, 0, 0, 0, 0))

    assert eng.receive(0, _frame(plain, plain.setup_signing_encode(1, 1, list(KEY), 5)), ("gcs", 1)) == b""
    assert ap.signing.key == KEY  # in force at once, no reply (ArduPilot sends none)
    reply = eng.receive(0, mode_cmd(plain, 2), ("gcs", 1))  # unsigned ALT_HOLD: refused, no ACK
    assert reply == b"" and ap.mode.name != "ALT_HOLD" and ap.counters.unsigned == 1
    assert eng.receive(0, mode_cmd(forger, 2), ("gcs", 1)) == b"" and ap.counters.bad_signature == 1
    reply = eng.receive(0, mode_cmd(signed, 2), ("gcs", 1))  # signed with the key: taken
    assert ap.mode.name == "ALT_HOLD"
    rx = _pymav(255, KEY, ts=0)
    rx.signing.sign_outgoing = False
    acks = [m for m in rx.parse_buffer(reply) or [] if m.get_type() == "COMMAND_ACK"]
    assert len(acks) == 1 and rx.signing.goodsig_count >= 1 and rx.signing.badsig_count == 0  # signed back
    radio = _frame(plain, plain.radio_status_encode(200, 180, 90, 10, 5, 0, 0))
    before = ap.counters.packets
    eng.receive(0, radio, ("gcs", 1))
    assert ap.counters.packets == before + 1 and ap.counters.unsigned == 1  # RADIO_STATUS unsigned: taken
    replay = mode_cmd(signed, 0)
    eng.receive(0, replay, ("gcs", 1))
    assert ap.mode.name == "STABILIZE"
    eng.receive(0, mode_cmd(signed, 2), ("gcs", 1))
    eng.receive(0, replay, ("gcs", 1))  # the STABILIZE command captured and sent again
    assert ap.mode.name == "ALT_HOLD" and ap.counters.bad_signature == 2
    # an all-zero key with timestamp 0 turns signing off (signed with the current key)
    eng.receive(0, _frame(signed, signed.setup_signing_encode(1, 1, [0] * 32, 0)), ("gcs", 1))
    assert ap.signing.key is None
    eng.receive(0, mode_cmd(plain, 0), ("gcs", 1))
    assert ap.mode.name == "STABILIZE"


def test_vehicle_sim_signed_setpoints_the_fast_way_are_the_general_way() -> None:
    """The setpoint fast path with signing on (verified twins into scan_fields) against the
    general one (the parser, frame by frame): the same setpoint queued, the same counters."""
    from vehicle_sim import SimFleet

    results = []
    for fast in (True, False):
        fleet = SimFleet(1, seed=1, ekf_delay_s=0.0, signing_keys=KeyRing(KeyEntry(KEY)))
        eng, ap = fleet.engine, fleet.autopilots[0]
        eng.advance(2.0, lambda i, data, t: None)  # booted, EKF ready
        g, forger, plain = _sim_gcs(KEY), _sim_gcs(OTHER_KEY), _sim_gcs(None)
        eng.receive(0, _frame(g, g.command_long_encode(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, 4, 0, 0, 0, 0, 0)),
                    ("gcs", 1))
        assert ap.mode.name == "GUIDED"

        def sp(enc: mav.MAVLink, ax: float) -> bytes:
            return _frame(enc, enc.set_position_target_local_ned_encode(
                10, 1, 1, 1, 0x0C3F, 0, 0, 0, 0, 0, 0, ax, 0.0, 0.0, 0, 0))

        datagram = sp(forger, 9.0) + sp(g, 1.5) + sp(plain, 9.0)
        if not fast:  # no fast path: every frame through pymavlink and the vehicle's rule
            ap.signing.strip = lambda data, known: (b"", 0)  # type: ignore[method-assign]
        eng.receive(0, datagram, ("gcs", 1))
        fleet.state.apply_queued()
        results.append((fleet.state.acc_sp[0].tolist(),
                        ap.counters.unsigned, ap.counters.bad_signature, ap._sp_last_s))
    assert results[0] == results[1]
    assert results[0][0] == [1.5, 0.0, 0.0]  # the signed setpoint, never the forged 9 m/s^2
    assert results[0][1] == 1 and results[0][2] == 1
