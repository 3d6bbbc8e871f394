"""The ground station's LOCAL_POSITION_NED fast path: byte-exact against pymavlink, CRC checked,
and the same effects on the fleet protocol as the general path (pure: literal bytes, no sockets)."""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from gcs_swarm.link import GateLimits
from gcs_swarm.link import intake as intake_module
from gcs_swarm.link.codec import PeerCodec, message
from gcs_swarm.link.protocol import FleetProtocol


def _encoder(sysid: int = 7, compid: int = 1) -> mav.MAVLink:
    m = mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    m.robust_parsing = True
    return m


def _pack(m: mav.MAVLink, msg: mav.MAVLink_message) -> bytes:
    data = msg.pack(m)
    m.seq = (m.seq + 1) % 256  # pack() does not advance the sequence number, send() would
    return data


def _lpn(m: mav.MAVLink, t_ms: int, *xyz_v: float) -> bytes:
    return _pack(m, m.local_position_ned_encode(t_ms, *xyz_v))


@pytest.mark.parametrize("fields", [
    (123456, 1.5, -2.25, -20.0, 0.5, -0.125, 3.0),
    (1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),        # trailing zeros trimmed by MAVLink 2
    (4294967295, 1e6, -1e-6, 7.0, 0.0, 0.0, 0.0),
])
def test_frames_decode_as_pymavlink_decodes(fields: tuple) -> None:
    m = _encoder()
    frame = _lpn(m, *fields)
    gpi = _pack(m, m.global_position_int_encode(fields[0], 1, -2, 3, 4, -5, 6, 0, 0))
    codec = PeerCodec()
    frames, off = codec.frames(frame + gpi + b"tail", (7, 1))
    assert frames == [frame, gpi] and off == len(frame) + len(gpi)
    ref = _encoder(255, 190).parse_buffer(frame + gpi)
    for f, want in zip(frames, ref, strict=True):
        got = message(f)
        assert (got.get_type(), got.get_srcSystem(), got.get_srcComponent(), got.get_seq()) == \
            (want.get_type(), want.get_srcSystem(), want.get_srcComponent(), want.get_seq())
        assert [getattr(got, k) for k in want.get_fieldnames()] == [getattr(want, k) for k in want.get_fieldnames()]
    assert (codec.stats.messages, codec.stats.bytes_received) == (2, len(frame) + len(gpi))  # the tail is not its


def test_frames_leave_to_the_parser_what_they_do_not_handle() -> None:
    m = _encoder()
    frame = _lpn(m, 10, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
    bad = bytearray(frame)
    bad[12] ^= 0x40  # a payload bit flipped in transit
    text = _pack(m, m.statustext_encode(4, b"not hot", 0, 0))
    for data in (bytes(bad), frame[:-1], text, b"", b"\xfd", b"ArduPilot Ready\n" + frame):
        assert PeerCodec().frames(data) == ([], 0), data
    assert PeerCodec().frames(frame, (8, 1)) == ([], 0)  # another vehicle's
    # the general parser then counts the bad CRC and drops it
    codec = PeerCodec()
    assert codec.feed(bytes(bad)) == []
    assert codec.stats.bad_data == 1


LINK = "udp://127.0.0.1:9"


def _fleet_with_one_vehicle() -> tuple[FleetProtocol, mav.MAVLink, tuple[str, int]]:
    proto = FleetProtocol()
    m = _encoder(sysid=7)
    peer = ("127.0.0.1", 14555)
    proto.receive_data(LINK, peer, _pack(m, m.heartbeat_encode(2, 3, 0, 0, 4)), 1.0)
    proto.set_vehicles(list(proto.demux.sessions))
    proto.receive_data(LINK, peer, _pack(m, m.gps_global_origin_encode(-353632610, 1491652300, 584000, 0)), 1.0)
    return proto, m, peer


def _receive(proto: FleetProtocol, peer: tuple[str, int], data: bytes, now_s: float = 2.0) -> bool:
    """One datagram, taken at once (what the pump does outside a burst)."""
    queued = proto.receive_data(LINK, peer, data, now_s)
    proto.flush()
    return queued


def test_fleet_fast_path_same_effects_as_general_path() -> None:
    proto, m, peer = _fleet_with_one_vehicle()
    codec = proto.demux.codec_for(LINK, peer)
    assert _receive(proto, peer, _lpn(m, 1000, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3))  # the peer is hot: queued
    # two frames in one datagram (real links coalesce)
    both = _lpn(m, 1100, 1.5, 2.0, -3.0, 0.1, 0.2, 0.3) + _lpn(m, 1200, 2.0, 2.0, -3.0, 0.1, 0.2, 0.3)
    assert _receive(proto, peer, both)
    st = proto.telemetry(3.0)
    np.testing.assert_allclose(st.pos_ned_m[0], [2.0, 2.0, -3.0])
    assert proto.session(0).local_position.time_boot_ms == 1200
    _lpn(m, 1300, 9.0, 9.0, 9.0, 0.0, 0.0, 0.0)  # encoded, never delivered: a lost datagram
    bad = bytearray(_lpn(m, 1400, 9.0, 9.0, 9.0, 0.0, 0.0, 0.0))
    bad[14] ^= 1
    assert not _receive(proto, peer, bytes(bad))
    st = proto.telemetry(3.0)
    np.testing.assert_allclose(st.pos_ned_m[0], [2.0, 2.0, -3.0])  # the bad frame changed nothing
    assert codec.stats.bad_data == 1
    assert codec.stats.messages == 5  # heartbeat, origin, 3 positions
    assert codec.stats.lost == 0  # the bad frame's seq was not taken
    _receive(proto, peer, _lpn(m, 1500, 3.0, 2.0, -3.0, 0.1, 0.2, 0.3))
    assert codec.stats.lost == 2  # seq 1300's and the bad frame's
    np.testing.assert_allclose(proto.telemetry(3.0).pos_ned_m[0], [3.0, 2.0, -3.0])
    # a frame with GLOBAL_POSITION_INT behind it
    gpi = _pack(m, m.global_position_int_encode(1600, 1, 2, 3, 4, 0, 0, 0, 0))
    _receive(proto, peer, _lpn(m, 1600, 4.0, 2.0, -3.0, 0.0, 0.0, 0.0) + gpi)
    assert proto.session(0).global_position.time_boot_ms == 1600
    np.testing.assert_allclose(proto.telemetry(3.0).pos_ned_m[0], [4.0, 2.0, -3.0])
    # a heartbeat on its own (armed, GUIDED) and a command ACK: same session state as routed
    proto.next_events()
    _receive(proto, peer, _pack(m, m.heartbeat_encode(2, 3, 0x80 | 0x01, 4, 4)))
    assert proto.telemetry(3.0).armed[0] and proto.telemetry(3.0).mode[0] == "GUIDED"
    assert [type(e).__name__ for _, e in proto.next_events()] == ["Heartbeat"]
    assert proto.take_changed() == {0}
    before = codec.stats.messages
    _receive(proto, peer, _pack(m, m.command_ack_encode(400, 0)))
    assert codec.stats.messages == before + 1 and codec.stats.bad_data == 1


def test_fleet_snapshot_reads_every_clock_and_heartbeat_without_asking_the_sessions() -> None:
    """The snapshot takes clocks, modes and armed flags from arrays the sessions publish
    into: they must say what the sessions themselves say, after every kind of update."""
    proto, m, peer = _fleet_with_one_vehicle()
    clock = proto.session(0).clock
    assert np.isnan(proto.vehicle_times_s(100.0)[0]) and not clock.synced  # before any timestamp
    for k in range(30):  # 3 s of samples at 10 Hz: the fit moves its offset and rate
        _receive(proto, peer, _lpn(m, 1000 + 100 * k, 1.0, 2.0, -3.0, 0.0, 0.0, 0.0), 50.0 + 0.1 * k)
        for t in (50.0 + 0.1 * k, 60.0):
            assert proto.vehicle_times_s(t)[0] == pytest.approx(clock.vehicle_time_s(t), abs=1e-12)
    st = proto.telemetry(53.0)
    assert st.clock_rate[0] == pytest.approx(clock.rate)
    assert st.mode == ["STABILIZE"] and not st.armed[0]  # the heartbeat seen before discovery
    _receive(proto, peer, _pack(m, m.heartbeat_encode(2, 3, 0x80 | 0x01, 4, 4)), 53.0)
    st = proto.telemetry(53.0)
    assert st.mode == ["GUIDED"] and st.armed[0]
    # a reboot (the clock runs back) resets the fit: the snapshot says NaN like the session
    _receive(proto, peer, _lpn(m, 10, 1.0, 2.0, -3.0, 0.0, 0.0, 0.0), 53.1)
    assert [type(e).__name__ for _, e in proto.next_events()][-1] == "VehicleRebooted"
    assert proto.vehicle_times_s(60.0)[0] == pytest.approx(clock.vehicle_time_s(60.0), abs=1e-12, nan_ok=True)


def test_fleet_fast_path_ignores_another_system_on_the_same_peer() -> None:
    proto, _, peer = _fleet_with_one_vehicle()
    m = _encoder(sysid=7)
    _receive(proto, peer, _lpn(m, 1000, 1.0, 2.0, -3.0, 0.0, 0.0, 0.0))
    other = _encoder(sysid=8)
    _receive(proto, peer, _lpn(other, 1100, 50.0, 50.0, 50.0, 0.0, 0.0, 0.0))
    np.testing.assert_allclose(proto.telemetry(3.0).pos_ned_m[0], [1.0, 2.0, -3.0])


def test_clock_keeps_the_fastest_sample_of_its_window_incrementally() -> None:
    """The incremental best sample equals the full max over the window after every sample
    (irregular latency, a slow vehicle clock, reboots excluded)."""
    from gcs_swarm.link.clock import VehicleClock

    rng = np.random.default_rng(3)
    clock = VehicleClock()
    t = 100.0
    for k in range(3000):
        t += 0.05 + rng.exponential(0.03)
        vehicle_s = 0.97 * t - 50.0 - rng.exponential(0.02) * (5.0 if k % 97 == 0 else 1.0)
        clock.add_sample(vehicle_s, t)
        if clock.synced:
            rate = clock.rate
            b_t, b_v = max(clock._samples, key=lambda s: s[1] - rate * s[0])
            assert clock._offset == b_v + rate * (clock._ref - b_t)
    assert clock.rate == pytest.approx(0.97, abs=2e-3)


def test_skipping_samples_the_clock_would_ignore_changes_nothing() -> None:
    """The hot path skips ``add_sample`` for a sample before ``next_sample_s`` that is not a
    reboot; a clock fed everything and one fed with that rule agree exactly (20 Hz samples
    with jitter, reordering and a reboot). The session keeps the newest sample: a reordered
    one is dropped and counted, the reboot's first sample is taken."""
    from gcs_swarm.link import VehicleSession
    from gcs_swarm.link.clock import VehicleClock

    rng = np.random.default_rng(5)
    full, skipping = VehicleClock(), VehicleClock()
    session = VehicleSession(sysid=1)
    t, boot = 10.0, 0.0
    skipped = reboots = late = 0
    newest: tuple[int, int] = (-1, -1)  # (time_boot_ms, k) of the newest sample since the boot
    for k in range(2000):
        t += 0.05 + rng.exponential(0.005)
        if k == 1200:
            boot = t - 1.0  # the vehicle rebooted: its clock starts again near 1 s
        vehicle_s = (t - boot) - rng.exponential(0.01) - (0.2 if k % 50 == 7 else 0.0)  # some reordered
        ok_full = full.add_sample(vehicle_s, t)
        if t < skipping.next_sample_s and vehicle_s >= skipping.reboot_below_s:
            skipped += 1
            ok_skip = True
        else:
            ok_skip = skipping.add_sample(vehicle_s, t)
        assert ok_full == ok_skip
        reboots += not ok_full
        assert (full._offset, full.rate, full._ref) == (skipping._offset, skipping.rate, skipping._ref)
        t_ms = int(vehicle_s * 1000)
        taken, events = session.take_local_position(t_ms, (k, 0.0, -1.0), (1.0, 0.0, 0.0), t)
        assert [type(e).__name__ for e in events] == ([] if ok_full else ["VehicleRebooted"])
        assert taken == (t_ms > newest[0] or not ok_full)
        if taken:
            newest = (t_ms, k)
        else:
            late += 1
        assert session.local_position.pos_ned_m == (newest[1], 0.0, -1.0)
    assert skipped > 500 and reboots == 1
    assert session.stale_dropped == late and 30 <= late <= 45, late  # one in 50 is 0.2 s late


def _fleet_of(n: int, *, hot_path: bool = True,
              gate: GateLimits | None = None) -> tuple[FleetProtocol, list[mav.MAVLink], list[tuple[str, int]]]:
    proto = FleetProtocol(record_frames=True, hot_path=hot_path, gate=gate)
    encs = [_encoder(sysid=i + 1) for i in range(n)]
    peers = [("127.0.0.1", 14600 + i) for i in range(n)]
    for m, p in zip(encs, peers, strict=True):
        proto.receive_data(LINK, p, _pack(m, m.heartbeat_encode(2, 3, 0, 0, 4)), 100.0)
    proto.set_vehicles(sorted(proto.demux.sessions, key=lambda k: k[1]))
    for m, p in zip(encs, peers, strict=True):
        proto.receive_data(LINK, p, _pack(m, m.gps_global_origin_encode(-353632610, 1491652300, 584000, 0)), 100.0)
    return proto, encs, peers


def _traffic(encs: list[mav.MAVLink]) -> list[list[tuple[int, bytes]]]:
    """Passes of (vehicle, datagram): what one wake-up of the event loop reads."""
    passes = []
    for k in range(6):
        one = []
        for i, m in enumerate(encs):
            t = 1000 + 50 * k
            d = _lpn(m, t, 1.0 * k + i, -2.0, -10.0 - i, 0.5, -0.25, 0.0 if i == 2 else 0.1)  # 2: trimmed
            if i % 3 == 1:  # a position behind it (on 4: zeros at the end, trimmed; then SYSTEM_TIME)
                d += _pack(m, m.global_position_int_encode(t, 1 + i, 2, 3, 4, 5, 6, 0, 0) if i == 4 else
                           m.global_position_int_encode(t, 1 + i, 2, 3, 4, 5, 6, 7, 8))
                if i == 4:
                    d += _pack(m, m.system_time_encode(1_700_000_000_000_000 + t, t))
            if i == 3 and k == 2:
                d = bytearray(d)
                d[14] ^= 1  # bad CRC: counted and dropped by the general path
                d = bytes(d)
            one.append((i, d))
            if i == len(encs) - 1:  # a second datagram of the same vehicle in the pass, a heartbeat
                one.append((i, _lpn(m, t + 10, 99.0 + k, 0.0, -10.0, 0.0, 0.0, 1.0)))
                one.append((i, _pack(m, m.heartbeat_encode(2, 3, 0x80 | 0x01, 4, 4))))
        if k == 3:
            _lpn(encs[0], 1, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0)  # encoded, never delivered: a seq gap
        passes.append(one)
    return passes


def _by_vehicle(frames: list[tuple[bytes, float]]) -> dict[int, list[tuple[bytes, float]]]:
    out: dict[int, list[tuple[bytes, float]]] = {}
    for f, t in frames:
        out.setdefault(f[5], []).append((bytes(f), t))
    return out


@pytest.mark.parametrize("n", [5, 12])  # fewer than _BATCH_MIN_FRAMES a pass, and a NumPy batch
def test_frames_taken_per_pass_have_the_effects_of_one_by_one(n: int) -> None:
    """The same bytes, flushed once per pass (the pump: a pass's LOCAL_POSITION_NED frames
    decoded together), after every datagram (one by one), and all through the demux (the
    general path): the same table, sessions, events, counters and frames kept."""
    ref, ref_encs, peers = _fleet_of(n)
    bat, bat_encs, _ = _fleet_of(n)
    gen, gen_encs, _ = _fleet_of(n, hot_path=False)
    traffic = _traffic(bat_encs)
    assert traffic == _traffic(ref_encs) == _traffic(gen_encs)
    batches: list[int] = []
    ref_events: list = []
    bat_events: list = []
    gen_events: list = []
    for k, one in enumerate(traffic):
        now = 100.0 + 0.05 * k
        queued = 0
        for j, (i, d) in enumerate(one):
            queued += bat.receive_data(LINK, peers[i], d, now)
            if k >= 1 and j == 0:  # the peers are hot after the first pass: the frame waits
                assert queued == 1 and bat.fresh_samples == 1
            ref.receive_data(LINK, peers[i], d, now)
            ref.flush()
            ref_events += ref.next_events()
            assert not gen.receive_data(LINK, peers[i], d, now)  # never queued
            gen_events += gen.next_events()
        bat.flush()
        bat_events += bat.next_events()
        batches.append(queued)
        a, b, c = ref.telemetry(now), bat.telemetry(now), gen.telemetry(now)
        for f in ("pos_ned_m", "vel_ned_mps", "age_s", "rx_age_s", "samples", "armed", "stamp_s"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
            np.testing.assert_array_equal(getattr(a, f), getattr(c, f), err_msg=f)
        assert a.mode == b.mode == c.mode
    assert b.mode[-1] == "GUIDED"
    assert bat.session(n - 1).local_position.pos_ned_m == (104.0, 0.0, -10.0)  # the pass's newest
    for i in range(n):
        sa, sb, sc = ref.session(i), bat.session(i), gen.session(i)
        assert sa.local_position == sb.local_position == sc.local_position
        assert sa.global_position == sb.global_position == sc.global_position
        stats = [p.demux.codec_for(LINK, peers[i]).stats for p in (ref, bat, gen)]
        assert len({(st.messages, st.lost, st.bytes_received, st.bad_data) for st in stats}) == 1, stats
        clocks = {(s.clock.vehicle_time_s(101.0), s.clock.rate) for s in (sa, sb, sc)}
        assert len(clocks) == 1, clocks
        assert [e for s, e in ref_events if s is sa] == [e for s, e in bat_events if s is sb] == \
               [e for s, e in gen_events if s is sc]
    assert ref.demux.codec_for(LINK, peers[3]).stats.bad_data == 1
    assert ref.demux.codec_for(LINK, peers[0]).stats.lost == 1
    assert _by_vehicle(ref.received_frames()) == _by_vehicle(bat.received_frames()) == \
           _by_vehicle(gen.received_frames())
    big = [q for q in batches if q >= intake_module._BATCH_MIN_FRAMES]
    assert (len(big) > 0) == (n > 8), batches  # both ways of taking a queue were exercised


def test_tlog_write_many_writes_what_write_writes(tmp_path) -> None:
    from gcs_swarm.link.tlog import TlogWriter

    m = _encoder()
    frames = [_lpn(m, 10 * k, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0) for k in range(5)]
    mixed = [*frames[:2], _pack(m, m.heartbeat_encode(2, 3, 0, 0, 4))]
    times = [1.7e9 + 0.0123456 * k for k in range(5)]
    for name, fs in (("same", frames), ("mixed", mixed)):
        with TlogWriter(tmp_path / f"{name}-1.tlog") as one, TlogWriter(tmp_path / f"{name}-n.tlog") as many:
            for f, t in zip(fs, times, strict=False):
                one.write(f, t)
            many.write_many(fs, times[: len(fs)])
            assert one.frames == many.frames == len(fs)
        assert (tmp_path / f"{name}-1.tlog").read_bytes() == (tmp_path / f"{name}-n.tlog").read_bytes()


def test_a_snapshot_does_not_change_when_later_samples_arrive() -> None:
    proto, m, peer = _fleet_with_one_vehicle()
    _receive(proto, peer, _lpn(m, 1000, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3))
    first = proto.telemetry(3.0)
    for k in range(3):
        _receive(proto, peer, _lpn(m, 1100 + 100 * k, 5.0, 5.0, -5.0, 9.0, 9.0, 9.0))
    assert proto.telemetry(3.0).vel_ned_mps[0].tolist() == pytest.approx([9.0, 9.0, 9.0])
    np.testing.assert_allclose(first.pos_ned_m[0], [1.0, 2.0, -3.0])
    np.testing.assert_allclose(first.vel_ned_mps[0], [0.1, 0.2, 0.3], rtol=1e-6)


FORGED, REBOOTS = 2, 3  # in _unordered_traffic; the last vehicle's estimate jumps for good


def _unordered_traffic(encs: list[mav.MAVLink], seed: int) -> list[list[tuple[int, bytes]]]:
    """Passes of (vehicle, datagram) as a network that reorders delivers them: each vehicle's
    20 Hz positions (along north at 4 m/s) held back 0-2 passes at random, some twice. Vehicle
    FORGED sends one forged sample 53 m away at pass 4; the last vehicle's estimate jumps 40 m
    for good at pass 6 (its datagrams in order); vehicle REBOOTS reboots at pass 5 (its clock
    and origin start again; in order, never twice)."""
    rng = np.random.default_rng(seed)
    due: dict[int, list[tuple[int, bytes]]] = {}
    reset = len(encs) - 1
    for k in range(14):
        for i, m in enumerate(encs):
            t = 60_000 + 50 * k if not (i == REBOOTS and k >= 5) else 500 + 50 * (k - 5)
            north = 0.2 * k + (40.0 if i == reset and k >= 6 else 0.0) + (53.0 if i == FORGED and k == 4 else 0.0)
            d = _lpn(m, t, north, float(i), -10.0, 4.0, 0.0, 0.0)
            if i % 3 == 1:  # a position behind it, as in _traffic
                d += _pack(m, m.global_position_int_encode(t, 1 + i, 2, 3, 4, 5, 6, 7, 8))
            hold = 0 if i in (REBOOTS, reset) else int(rng.integers(0, 3))
            due.setdefault(k + hold, []).append((i, d))
            if i != REBOOTS and rng.random() < 0.15:  # delivered twice
                due.setdefault(k + int(rng.integers(0, 3)), []).append((i, d))
    passes = []
    for k in range(max(due) + 1):
        # in rounds of one datagram per vehicle, each round shuffled: a vehicle's second
        # datagram of a pass flushes the queue, so the first round is a batch of its own
        one = [due.get(k, [])[j] for j in rng.permutation(len(due.get(k, [])))]
        seen: dict[int, int] = {}
        nth = [seen.__setitem__(i, seen.get(i, -1) + 1) or seen[i] for i, _ in one]
        passes.append([one[j] for j in np.argsort(nth, kind="stable")])
    return passes


@pytest.mark.parametrize("n", [5, 12])  # fewer than _BATCH_MIN_FRAMES a pass, and a NumPy batch
def test_out_of_order_samples_have_the_same_effects_in_a_batch_and_one_by_one(n: int) -> None:
    """Reordered, repeated, forged, jumped and rebooted samples: the pass's batch, one datagram
    at a time and the demux drop and flag the same samples (the same table, sessions, counters
    and events), the table never goes back but for the reboot, and the counts are the story's."""
    limits = GateLimits(max_speed_mps=10.0)
    ref, ref_encs, peers = _fleet_of(n, gate=limits)
    bat, bat_encs, _ = _fleet_of(n, gate=limits)
    gen, gen_encs, _ = _fleet_of(n, hot_path=False, gate=limits)
    traffic = _unordered_traffic(bat_encs, seed=n)
    assert traffic == _unordered_traffic(ref_encs, seed=n) == _unordered_traffic(gen_encs, seed=n)
    events: list[list] = [[], [], []]
    batches: list[int] = []
    before = None
    for k, one in enumerate(traffic):
        now = 100.0 + 0.05 * k
        queued = 0
        for i, d in one:
            queued += bat.receive_data(LINK, peers[i], d, now)
            ref.receive_data(LINK, peers[i], d, now)
            ref.flush()
            gen.receive_data(LINK, peers[i], d, now)
        bat.flush()
        batches.append(queued)
        for evs, p in zip(events, (ref, bat, gen), strict=True):
            evs += p.next_events()
        a, b, c = ref.telemetry(now), bat.telemetry(now), gen.telemetry(now)
        for f in ("pos_ned_m", "vel_ned_mps", "age_s", "rx_age_s", "samples", "stamp_s", "stale_dropped",
                  "position_jumps"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
            np.testing.assert_array_equal(getattr(a, f), getattr(c, f), err_msg=f)
        if before is not None:
            back = np.flatnonzero(a.stamp_s < before)
            assert set(back.tolist()) <= {REBOOTS}, (k, back)  # only the reboot goes back
        before = a.stamp_s.copy()
    for i in range(n):
        sa, sb, sc = ref.session(i), bat.session(i), gen.session(i)
        assert sa.local_position == sb.local_position == sc.local_position
        assert sa.local_position.time_boot_ms == round(a.stamp_s[i] * 1000)  # the session agrees
        assert sa.global_position == sb.global_position == sc.global_position
        assert [e for s, e in events[0] if s is sa] == [e for s, e in events[1] if s is sb] == \
               [e for s, e in events[2] if s is sc]
    st = ref.telemetry(200.0)
    assert st.stale_dropped.sum() > n  # reordered and repeated ones were dropped
    jumps = st.position_jumps.tolist()
    assert jumps[FORGED] == 1 and jumps[-1] == 2 and sum(jumps) == 3, jumps  # the forgery; the reset's first two
    assert ref.session(FORGED).local_position.pos_ned_m[0] == pytest.approx(0.2 * 13)  # never flew on 53 m
    assert ref.session(n - 1).local_position.pos_ned_m[0] == pytest.approx(40.0 + 0.2 * 13)  # its new track
    rebooted = ref.session(REBOOTS)
    assert rebooted.clock.reboots == 1 and rebooted.local_position.time_boot_ms == 500 + 50 * 8
    assert st.stale_dropped[REBOOTS] == 0 and st.position_jumps[REBOOTS] == 0  # its new origin is no jump
    big = [q for q in batches if q >= intake_module._BATCH_MIN_FRAMES]
    assert (len(big) > 0) == (n > 8), batches  # both ways of taking a queue were exercised
