"""Sans-IO tests: literal MAVLink bytes in, typed events out (no sockets, no clock)."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as m2

from gcs_swarm.errors import CommandError, ModeError
from gcs_swarm.link import (
    AutopilotKind,
    CommandAck,
    CommandFinished,
    DuplicateSystem,
    GlobalPosition,
    GpsGlobalOrigin,
    Heartbeat,
    LocalPosition,
    StatusText,
    UnknownSystem,
    VehicleSession,
)
from gcs_swarm.link.demux import Demux
from gcs_swarm.link.modes import decode_mode, encode_mode


def vehicle(sysid: int = 1, compid: int = 1) -> m2.MAVLink:
    """The vehicle side of the link: pymavlink's own encoder."""
    return m2.MAVLink(None, srcSystem=sysid, srcComponent=compid)


def pack(mav: m2.MAVLink, msg) -> bytes:
    data = msg.pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return data


def hb(mav: m2.MAVLink, *, autopilot=m2.MAV_AUTOPILOT_ARDUPILOTMEGA, custom_mode=4, armed=False) -> bytes:
    base = m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (m2.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    return pack(mav, mav.heartbeat_encode(m2.MAV_TYPE_QUADROTOR, autopilot, base, custom_mode,
                                          m2.MAV_STATE_ACTIVE))


def test_heartbeat_ardupilot_guided_armed():
    s = VehicleSession(sysid=1)
    (ev,) = s.receive_data(hb(vehicle(), custom_mode=4, armed=True), now_s=10.0)
    assert isinstance(ev, Heartbeat)
    assert ev.autopilot is AutopilotKind.ARDUPILOT and ev.mode == "GUIDED" and ev.armed
    assert ev.rx_time_s == 10.0 and s.autopilot is AutopilotKind.ARDUPILOT


@pytest.mark.parametrize(("custom_mode", "name"), [(6 << 16, "OFFBOARD"), ((4 << 16) | (3 << 24), "HOLD"),
                                                   ((4 << 16) | (6 << 24), "LAND"), ((4 << 16) | (5 << 24), "RTL"),
                                                   (3 << 16, "POSCTL")])
def test_heartbeat_px4_modes(custom_mode, name):
    s = VehicleSession(sysid=2)
    (ev,) = s.receive_data(hb(vehicle(2), autopilot=m2.MAV_AUTOPILOT_PX4, custom_mode=custom_mode), 0.0)
    assert ev.autopilot is AutopilotKind.PX4 and ev.mode == name and not ev.armed


def test_mode_tables_round_trip_and_errors():
    for kind, name, custom in [(AutopilotKind.ARDUPILOT, "GUIDED", 4), (AutopilotKind.ARDUPILOT, "LAND", 9),
                               (AutopilotKind.ARDUPILOT, "RTL", 6), (AutopilotKind.ARDUPILOT, "BRAKE", 17),
                               (AutopilotKind.ARDUPILOT, "LOITER", 5), (AutopilotKind.PX4, "OFFBOARD", 6 << 16),
                               (AutopilotKind.PX4, "HOLD", 4 << 16 | 3 << 24)]:
        spec = encode_mode(kind, name.lower())
        assert spec.custom_mode == custom and decode_mode(kind, custom) == name
    assert encode_mode(AutopilotKind.PX4, "OFFBOARD").params == (1.0, 6.0, 0.0)
    assert encode_mode(AutopilotKind.PX4, "AUTO.LOITER").name == "HOLD"
    with pytest.raises(ModeError, match="ArduCopter has no mode 'OFFBOARD'"):
        encode_mode(AutopilotKind.ARDUPILOT, "OFFBOARD")
    assert decode_mode(AutopilotKind.ARDUPILOT, 99) == "MODE(99)"


def test_telemetry_events_in_si_units():
    v = vehicle()
    s = VehicleSession(sysid=1)
    data = b"".join([
        pack(v, v.local_position_ned_encode(5000, 1.0, -2.0, -10.0, 0.5, 0.0, -0.1)),
        pack(v, v.global_position_int_encode(5000, -353632610, 1491652300, 584000, 10000, 50, -20, 0, 0)),
        pack(v, v.gps_global_origin_encode(-353632610, 1491652300, 584000, 0)),
        pack(v, v.statustext_encode(m2.MAV_SEVERITY_WARNING, b"Arm: Need Position Estimate", 0, 0)),
    ])
    lp, gp, origin, st = s.receive_data(data, 1.0)
    assert isinstance(lp, LocalPosition) and lp.pos_ned_m == (1.0, -2.0, -10.0) and lp.time_boot_ms == 5000
    assert isinstance(gp, GlobalPosition) and gp.lat_deg == pytest.approx(-35.363261)
    assert gp.alt_m == pytest.approx(584.0) and gp.relative_alt_m == pytest.approx(10.0)
    assert gp.vel_ned_mps == pytest.approx((0.5, -0.2, 0.0))
    assert isinstance(origin, GpsGlobalOrigin) and origin.lon_deg == pytest.approx(149.16523)
    assert isinstance(st, StatusText) and st.text == "Arm: Need Position Estimate"
    assert s.clock.synced and s.clock.vehicle_time_s(1.0) == pytest.approx(5.0)


def test_bad_bytes_are_counted_and_skipped_never_raised():
    v = vehicle()
    good = hb(v)
    bad_crc = bytearray(hb(v))
    bad_crc[-1] ^= 0xFF
    unknown = bytearray(hb(v))
    unknown[7] = 0xAB  # msgid 0xAB... is not in the dialect
    unknown[8] = 0xCD
    text = b"ArduPilot Ready\r\nInit APM:Copter V4.6\r\n"  # boot chatter on a serial link
    s = VehicleSession(sysid=1)
    events = s.receive_data(text + bytes(bad_crc) + good + bytes(unknown) + hb(v)[:9], 0.0)
    assert [type(e) for e in events] == [Heartbeat]
    st = s.codec.stats
    assert st.bad_data >= 2 and st.unknown_ids == 1 and st.messages == 1
    # the truncated tail completes with the rest of its frame: nothing was lost
    assert s.receive_data(hb(vehicle())[9:], 0.1) == []  # a fresh seq 0 frame's tail: garbage, skipped
    assert st.bad_data >= 3


def test_frames_split_at_every_byte_reassemble():
    v = vehicle()
    stream = hb(v) + pack(v, v.local_position_ned_encode(100, 1, 2, 3, 4, 5, 6)) + hb(v)
    s = VehicleSession(sysid=1)
    events = []
    for i in range(len(stream)):
        events += s.receive_data(stream[i : i + 1], 0.0)
    assert [type(e) for e in events] == [Heartbeat, LocalPosition, Heartbeat]
    assert s.codec.stats.bad_data == 0 and s.codec.stats.lost == 0


def test_sequence_gaps_count_lost_messages():
    v = vehicle()
    frames = [hb(v) for _ in range(10)]
    s = VehicleSession(sysid=1)
    s.receive_data(b"".join(frames[:3] + frames[6:]), 0.0)
    assert s.codec.stats.lost == 3


def test_demux_two_systems_on_one_stream_and_an_unknown_one():
    a, b, c = vehicle(1), vehicle(2), vehicle(7)
    d = Demux(accept=lambda link, sysid, compid: sysid in (1, 2))
    stream = hb(a) + hb(b, autopilot=m2.MAV_AUTOPILOT_PX4, custom_mode=6 << 16) + hb(c) + hb(c) + hb(a)
    out = d.receive_data("udpin://0.0.0.0:14550", ("127.0.0.1", 5000), stream, 1.0)
    kinds = [(s.sysid if s else None, type(e).__name__) for s, e in out]
    assert kinds == [(1, "Heartbeat"), (2, "Heartbeat"), (None, "UnknownSystem"), (1, "Heartbeat")]
    unknown = out[2][1]
    assert isinstance(unknown, UnknownSystem) and unknown.sysid == 7
    assert d.link_stats["udpin://0.0.0.0:14550"].unknown_system_messages == 2
    assert d.sessions[("udpin://0.0.0.0:14550", 2, 1)].heartbeat.mode == "OFFBOARD"
    # a GCS heartbeat (another station on the link) is not a vehicle
    g = vehicle(250, 190)
    gcs_hb = pack(g, g.heartbeat_encode(m2.MAV_TYPE_GCS, m2.MAV_AUTOPILOT_INVALID, 0, 0, 0))
    assert d.receive_data("udpin://0.0.0.0:14550", ("127.0.0.1", 5003), gcs_hb, 1.0) == []


def test_demux_duplicate_sysid_from_two_peers_is_reported_and_kept_apart():
    d = Demux()
    link = "udpin://0.0.0.0:14550"
    d.receive_data(link, ("127.0.0.1", 5000), hb(vehicle(3), custom_mode=4), 1.0)
    out = d.receive_data(link, ("127.0.0.1", 5001), hb(vehicle(3), custom_mode=9), 1.5)
    (ev,) = [e for _, e in out]
    assert isinstance(ev, DuplicateSystem) and ev.sysid == 3
    assert "5000" in ev.first and "5001" in ev.second
    assert d.sessions[(link, 3, 1)].heartbeat.mode == "GUIDED"  # the second one's LAND did not leak in
    # after the first address has been silent for a while, a new address is the same vehicle restarted
    out = d.receive_data(link, ("127.0.0.1", 5001), hb(vehicle(3), custom_mode=9), 10.0)
    assert [type(e) for _, e in out] == [Heartbeat]


def test_demux_duplicate_sysid_behind_one_router_told_apart_by_uid():
    d = Demux()
    link, peer = "udpin://0.0.0.0:14550", ("127.0.0.1", 5760)
    v1, v2 = vehicle(4), vehicle(4)

    def version(mav, uid):
        return pack(mav, mav.autopilot_version_encode(0, 0, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, uid))

    d.receive_data(link, peer, hb(v1) + version(v1, 0x1111), 0.0)
    out = d.receive_data(link, peer, version(v2, 0x2222), 0.2)
    (ev,) = [e for _, e in out]
    assert isinstance(ev, DuplicateSystem) and "1111" in ev.first and "2222" in ev.second


def _sent(session: VehicleSession) -> list:
    codec = m2.MAVLink(None, 1, 1)
    codec.robust_parsing = True
    return codec.parse_buffer(b"".join(session.data_to_send())) or []


def _ack(mav, command, result):
    return pack(mav, mav.command_ack_encode(command, result, 0, 0, 255, 190))


def test_command_ack_matches_pending_command():
    v = vehicle()
    s = VehicleSession(sysid=1)
    s.receive_data(hb(v), 0.0)
    arm = s.arm(0.0)
    (msg,) = _sent(s)
    assert msg.get_type() == "COMMAND_LONG" and msg.command == m2.MAV_CMD_COMPONENT_ARM_DISARM
    assert msg.param1 == 1.0 and msg.target_system == 1 and msg.confirmation == 0
    events = s.receive_data(_ack(v, m2.MAV_CMD_COMPONENT_ARM_DISARM, m2.MAV_RESULT_ACCEPTED), 0.1)
    ack, fin = events
    assert isinstance(ack, CommandAck) and isinstance(fin, CommandFinished)
    assert fin.token == arm.token and fin.ok and fin.attempts == 1 and arm.done


def test_retry_backoff_is_capped_so_many_attempts_end_in_bounded_time():
    # 10 attempts at 0.3 s with x2 backoff would wait 0.3 * (2^10 - 1) = 307 s; capped at 4x
    # the base interval, the last retries wait 1.2 s and the command gives up after 10.5 s
    from gcs_swarm.link.commands import CommandTracker

    tracker = CommandTracker(timeout_s=0.3, max_attempts=10)
    intervals = [tracker.timeout_s * min(tracker.backoff ** k, tracker.max_backoff) for k in range(10)]
    v = vehicle()
    s = VehicleSession(sysid=1, name="udp://127.0.0.1:14540/1", command_timeout_s=0.3, command_attempts=10)
    s.receive_data(hb(v), 0.0)
    s.arm(0.0)
    _sent(s)
    t, sends, done = 0.0, 1, []
    while not done and t < 60.0:
        t = round(t + 0.05, 2)
        done = [e for e in s.poll(t) if isinstance(e, CommandFinished)]
        sends += len(_sent(s))
    assert sends == 10 and done and done[0].result == "TIMEOUT"
    assert t == pytest.approx(sum(intervals), abs=0.06) and sum(intervals) == pytest.approx(10.5)


def test_command_retries_with_confirmation_then_gives_up():
    v = vehicle()
    s = VehicleSession(sysid=1, name="udp://127.0.0.1:14540/1", command_timeout_s=0.5, command_attempts=3)
    s.receive_data(hb(v), 0.0)
    s.set_mode("GUIDED", 0.0)
    confirmations = [m.confirmation for m in _sent(s)]
    assert s.poll(0.4) == [] and _sent(s) == []  # not yet timed out
    s.poll(0.5)  # 2nd attempt, waits 1.0 s (backoff x2)
    confirmations += [m.confirmation for m in _sent(s)]
    assert s.poll(1.4) == [] and _sent(s) == []
    s.poll(1.5)  # 3rd attempt, waits 2.0 s
    confirmations += [m.confirmation for m in _sent(s)]
    assert confirmations == [0, 1, 2]
    assert s.poll(3.4) == []
    (fin,) = s.poll(3.5)
    assert isinstance(fin, CommandFinished) and fin.result == "TIMEOUT" and fin.attempts == 3
    err = s.command_error(fin)
    assert isinstance(err, CommandError) and err.vehicle == "udp://127.0.0.1:14540/1"
    assert err.command == "MAV_CMD_DO_SET_MODE" and err.result == "TIMEOUT"


def test_command_refused_carries_result_and_statustext():
    v = vehicle()
    s = VehicleSession(sysid=1)
    s.receive_data(hb(v), 0.0)
    s.arm(1.0)
    refusal = pack(v, v.statustext_encode(m2.MAV_SEVERITY_CRITICAL, b"Arm: Need Position Estimate", 0, 0))
    events = s.receive_data(refusal + _ack(v, m2.MAV_CMD_COMPONENT_ARM_DISARM, m2.MAV_RESULT_FAILED), 1.1)
    fin = events[-1]
    assert fin.result == "MAV_RESULT_FAILED" and not fin.ok
    assert "Need Position Estimate" in str(s.command_error(fin))


def test_in_progress_stops_retries_until_final_ack():
    v = vehicle()
    s = VehicleSession(sysid=1, command_timeout_s=0.5)
    s.receive_data(hb(v), 0.0)
    s.takeoff(10.0, 0.0)
    _sent(s)
    s.receive_data(_ack(v, m2.MAV_CMD_NAV_TAKEOFF, m2.MAV_RESULT_IN_PROGRESS), 0.1)
    assert s.poll(5.0) == [] and _sent(s) == []  # no resend while the vehicle works on it
    (_, fin) = s.receive_data(_ack(v, m2.MAV_CMD_NAV_TAKEOFF, m2.MAV_RESULT_ACCEPTED), 6.0)
    assert fin.ok and fin.attempts == 1


def test_same_command_id_queues_behind_the_one_in_flight():
    v = vehicle()
    s = VehicleSession(sysid=1)
    s.receive_data(hb(v), 0.0)
    pendings = s.request_telemetry(10.0, 0.0)
    first = _sent(s)
    assert [m.command for m in first] == [m2.MAV_CMD_SET_MESSAGE_INTERVAL, m2.MAV_CMD_REQUEST_MESSAGE]
    assert first[0].param1 == m2.MAVLINK_MSG_ID_LOCAL_POSITION_NED and first[0].param2 == 100000.0
    s.receive_data(_ack(v, m2.MAV_CMD_SET_MESSAGE_INTERVAL, m2.MAV_RESULT_ACCEPTED), 0.1)
    (nxt,) = _sent(s)
    assert nxt.param1 == m2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT and nxt.param2 == 200000.0  # 5 Hz
    assert pendings[0].done and not pendings[1].done


def test_a_withdrawn_command_is_never_resent_and_the_one_queued_behind_it_goes_out():
    # a start-up that failed on another vehicle cancels this one's ARM: its retries must stop
    # (an ARM arriving after the landing would arm a landed vehicle)
    v = vehicle()
    s = VehicleSession(sysid=1, command_timeout_s=0.5, command_attempts=5)
    s.receive_data(hb(v), 0.0)
    arm = s.arm(0.0)
    _sent(s)
    first, second = s.request_telemetry(10.0, 0.0)[:2]  # SET_MESSAGE_INTERVAL: one queued behind another
    _sent(s)
    assert s.withdraw(arm) and arm.result == "CANCELLED"
    assert s.withdraw(second) and not s.withdraw(second)  # a queued one, once
    assert s.withdraw(first)  # in flight: the queue behind it moves on
    sent = [m for t in (0.6, 1.6, 3.6, 8.0) for m in (s.poll(t), _sent(s))[1]]
    commands = [m.command for m in sent]
    assert m2.MAV_CMD_COMPONENT_ARM_DISARM not in commands
    intervals = [m.param1 for m in sent if m.command == m2.MAV_CMD_SET_MESSAGE_INTERVAL]
    assert m2.MAVLINK_MSG_ID_LOCAL_POSITION_NED not in intervals and m2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT not in intervals
    assert m2.MAVLINK_MSG_ID_SYSTEM_TIME in intervals  # the third, next in the queue, was sent
    # an ACK of the withdrawn command's earlier send finishes nothing
    events = s.receive_data(_ack(v, m2.MAV_CMD_COMPONENT_ARM_DISARM, m2.MAV_RESULT_ACCEPTED), 8.1)
    assert not [e for e in events if isinstance(e, CommandFinished)]


def test_px4_takeoff_altitude_is_amsl_and_ardupilot_relative():
    px4, ap = vehicle(1), vehicle(2)
    s_px4, s_ap = VehicleSession(sysid=1), VehicleSession(sysid=2)
    s_px4.receive_data(hb(px4, autopilot=m2.MAV_AUTOPILOT_PX4, custom_mode=4 << 16 | 3 << 24), 0.0)
    with pytest.raises(CommandError, match="NO_HOME"):
        s_px4.takeoff(10.0, 0.0)
    s_px4.receive_data(pack(px4, px4.home_position_encode(473977418, 85455939, 488000, 0, 0, 0,
                                                          [1, 0, 0, 0], 0, 0, 0)), 0.0)
    s_px4.takeoff(10.0, 0.0)
    assert _sent(s_px4)[0].param7 == pytest.approx(498.0)
    s_ap.receive_data(hb(ap), 0.0)
    s_ap.takeoff(10.0, 0.0)
    assert _sent(s_ap)[0].param7 == 10.0


def test_timesync_reply_feeds_the_clock_and_requests_are_answered():
    v = vehicle()
    s = VehicleSession(sysid=1)
    s.timesync(100.0)
    (req,) = _sent(s)
    assert req.tc1 == 0
    events = s.receive_data(pack(v, v.timesync_encode(int(42.0e9), req.ts1)), 100.2)
    assert events[0].vehicle_time_s == pytest.approx(42.0) and events[0].round_trip_s == pytest.approx(0.2)
    assert s.clock.vehicle_time_s(100.1) == pytest.approx(42.0)
    s.receive_data(pack(v, v.timesync_encode(0, 12345)), 101.0)  # the vehicle asks us
    (answer,) = _sent(s)
    assert answer.ts1 == 12345 and answer.tc1 == int(101.0e9)


def test_messages_from_other_components_are_ignored():
    s = VehicleSession(sysid=1)
    cam = vehicle(1, 100)
    assert s.receive_data(hb(cam), 0.0) == [] and s.ignored_messages == 1


def _mixed_stream(seed: int) -> bytes:
    import random

    rng = random.Random(seed)
    v = vehicle(rng.randint(1, 255), 1)
    parts = []
    for _ in range(40):
        k = rng.randrange(8)
        f = rng.uniform
        if k == 0:
            parts.append(hb(v, custom_mode=rng.randrange(2**32), armed=rng.random() < 0.5))
        elif k == 1:
            parts.append(pack(v, v.local_position_ned_encode(rng.randrange(2**32), f(-1e3, 1e3), 0.0, f(-50, 0),
                                                             f(-9, 9), 0.0, 0.0)))
        elif k == 2:
            parts.append(pack(v, v.global_position_int_encode(rng.randrange(2**32), rng.randint(-900000000, 900000000),
                                                              rng.randint(-1800000000, 1800000000), rng.randint(-1000, 10**6),
                                                              0, rng.randint(-300, 300), 0, 0, rng.randrange(36000))))
        elif k == 3:
            parts.append(pack(v, v.attitude_encode(rng.randrange(2**32), f(-3, 3), f(-3, 3), f(-3, 3), 0, 0, 0)))
        elif k == 4:
            parts.append(pack(v, v.system_time_encode(rng.randrange(2**64), rng.randrange(2**32))))
        elif k == 5:
            parts.append(pack(v, v.statustext_encode(4, b"hello", 0, 0)))  # not a fast type
        elif k == 6:
            bad = bytearray(pack(v, v.attitude_encode(1, 0, 0, 0, 0, 0, 0)))
            bad[-2] ^= 0x55  # bad CRC
            parts.append(bytes(bad))
        else:
            parts.append(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 12))))  # garbage
    return b"".join(parts)


@pytest.mark.parametrize("seed", range(12))
def test_fast_telemetry_decoder_agrees_with_pymavlink(seed):
    import random

    from gcs_swarm.link.codec import PeerCodec

    stream = _mixed_stream(seed)
    rng = random.Random(seed)
    cuts = sorted(rng.sample(range(1, len(stream)), 25))
    chunks = [stream[a:b] for a, b in zip([0, *cuts], [*cuts, len(stream)], strict=True)]
    fast, slow = PeerCodec(fast=True), PeerCodec(fast=False)
    got = [m for c in chunks for m in fast.feed(c)]
    want = [m for c in chunks for m in slow.feed(c)]
    assert [m.get_type() for m in got] == [m.get_type() for m in want]
    for a, b in zip(got, want, strict=True):
        assert (a.get_srcSystem(), a.get_srcComponent(), a.get_seq()) == \
            (b.get_srcSystem(), b.get_srcComponent(), b.get_seq())
        assert bytes(a.get_msgbuf()) == bytes(b.get_msgbuf())
        for name in b.get_fieldnames():
            assert getattr(a, name) == getattr(b, name), (a.get_type(), name)
    assert (fast.stats.messages, fast.stats.lost) == (slow.stats.messages, slow.stats.lost)
    assert fast.stats.bad_data > 0 and slow.stats.bad_data > 0
