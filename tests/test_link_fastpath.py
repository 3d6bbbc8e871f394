"""The ground station's LOCAL_POSITION_NED fast path: byte-exact against pymavlink, CRC checked,
and the same effects on the fleet as the general path (pure: literal bytes, no sockets)."""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from gcs_swarm.link import fastparse
from gcs_swarm.link.codec import PeerCodec
from gcs_swarm.link.fleet import FleetLink
from gcs_swarm.link.transports import UdpLink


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
def test_local_position_matches_pymavlink(fields: tuple) -> None:
    frame = _lpn(_encoder(), *fields)
    got = fastparse.local_position(frame + b"tail")
    ref = _encoder(255, 190).parse_buffer(frame)[0]
    assert got is not None
    sysid, compid, seq, vals, end = got
    assert (sysid, compid, seq, end) == (ref.get_srcSystem(), ref.get_srcComponent(), ref.get_seq(), len(frame))
    assert vals == (ref.time_boot_ms, ref.x, ref.y, ref.z, ref.vx, ref.vy, ref.vz)


def test_local_position_refuses_what_it_does_not_handle() -> None:
    m = _encoder()
    frame = _lpn(m, 10, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
    bad = bytearray(frame)
    bad[12] ^= 0x40  # a payload bit flipped in transit
    hb = _pack(m, m.heartbeat_encode(2, 3, 0, 0, 4))
    for data in (bytes(bad), frame[:-1], hb, b"", b"\xfd", b"ArduPilot Ready\n" + frame):
        assert fastparse.local_position(data) is None
    # the general parser then counts the bad CRC and drops it
    codec = PeerCodec()
    assert codec.feed(bytes(bad)) == []
    assert codec.stats.bad_data == 1


def _fleet_with_one_vehicle() -> tuple[FleetLink, UdpLink, mav.MAVLink, tuple[str, int]]:
    link = UdpLink("127.0.0.1", 9)  # never opened: what the fleet sends is dropped and counted
    fleet = FleetLink([link])
    m = _encoder(sysid=7)
    peer = ("127.0.0.1", 14555)
    fleet._on_data(link, _pack(m, m.heartbeat_encode(2, 3, 0, 0, 4)), peer)
    fleet._set_vehicles(list(fleet.demux.sessions))
    fleet._on_data(link, _pack(m, m.gps_global_origin_encode(-353632610, 1491652300, 584000, 0)), peer)
    return fleet, link, m, peer


def test_fleet_fast_path_same_effects_as_general_path() -> None:
    fleet, link, m, peer = _fleet_with_one_vehicle()
    codec = fleet.demux.codec_for(link.name, peer)
    fleet._on_data(link, _lpn(m, 1000, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3), peer)  # general path
    assert (link.name, peer) in fleet._hot
    # two frames in one datagram (real links coalesce), then one lost (seq gap), then a bad CRC
    both = _lpn(m, 1100, 1.5, 2.0, -3.0, 0.1, 0.2, 0.3) + _lpn(m, 1200, 2.0, 2.0, -3.0, 0.1, 0.2, 0.3)
    fleet._on_data(link, both, peer)
    st = fleet.state()
    np.testing.assert_allclose(st.pos_ned_m[0], [2.0, 2.0, -3.0])
    assert fleet.vehicles[0].session.local_position.time_boot_ms == 1200
    _lpn(m, 1300, 9.0, 9.0, 9.0, 0.0, 0.0, 0.0)  # encoded, never delivered: a lost datagram
    bad = bytearray(_lpn(m, 1400, 9.0, 9.0, 9.0, 0.0, 0.0, 0.0))
    bad[14] ^= 1
    fleet._on_data(link, bytes(bad), peer)
    st = fleet.state()
    np.testing.assert_allclose(st.pos_ned_m[0], [2.0, 2.0, -3.0])  # the bad frame changed nothing
    assert codec.stats.bad_data == 1
    assert codec.stats.messages == 5  # heartbeat, origin, 3 positions
    assert codec.stats.lost == 0  # the bad frame's seq was not taken
    fleet._on_data(link, _lpn(m, 1500, 3.0, 2.0, -3.0, 0.1, 0.2, 0.3), peer)
    assert codec.stats.lost == 2  # seq 1300's and the bad frame's
    np.testing.assert_allclose(fleet.state().pos_ned_m[0], [3.0, 2.0, -3.0])
    # a frame with GLOBAL_POSITION_INT behind it: the rest goes through the general path
    gpi = _pack(m, m.global_position_int_encode(1600, 1, 2, 3, 4, 0, 0, 0, 0))
    fleet._on_data(link, _lpn(m, 1600, 4.0, 2.0, -3.0, 0.0, 0.0, 0.0) + gpi, peer)
    assert fleet.vehicles[0].session.global_position.time_boot_ms == 1600
    np.testing.assert_allclose(fleet.state().pos_ned_m[0], [4.0, 2.0, -3.0])
    # a heartbeat on its own (armed, GUIDED) and a command ACK: same session state as routed
    fleet._on_data(link, _pack(m, m.heartbeat_encode(2, 3, 0x80 | 0x01, 4, 4)), peer)
    assert fleet.state().armed[0] and fleet.state().mode[0] == "GUIDED"
    before = codec.stats.messages
    fleet._on_data(link, _pack(m, m.command_ack_encode(400, 0)), peer)
    assert codec.stats.messages == before + 1 and codec.stats.bad_data == 1


def test_fleet_snapshot_reads_every_clock_and_heartbeat_without_asking_the_sessions() -> None:
    """FleetLink.state() takes clocks, modes and armed flags from arrays the sessions publish
    into: they must say what the sessions themselves say, after every kind of update."""
    fleet, link, m, peer = _fleet_with_one_vehicle()
    clock = fleet.vehicles[0].session.clock
    assert np.isnan(fleet.vehicle_times_s(100.0)[0]) and not clock.synced  # before any timestamp
    for k in range(30):  # 3 s of samples at 10 Hz: the fit moves its offset and rate
        fleet.now = lambda k=k: 50.0 + 0.1 * k  # type: ignore[method-assign]
        fleet._on_data(link, _lpn(m, 1000 + 100 * k, 1.0, 2.0, -3.0, 0.0, 0.0, 0.0), peer)
        for t in (50.0 + 0.1 * k, 60.0):
            assert fleet.vehicle_times_s(t)[0] == pytest.approx(clock.vehicle_time_s(t), abs=1e-12)
    st = fleet.state()
    assert st.clock_rate[0] == pytest.approx(clock.rate)
    assert st.mode == ["STABILIZE"] and not st.armed[0]  # the heartbeat seen before discovery
    fleet._on_data(link, _pack(m, m.heartbeat_encode(2, 3, 0x80 | 0x01, 4, 4)), peer)
    st = fleet.state()
    assert st.mode == ["GUIDED"] and st.armed[0]
    # a reboot (the clock runs back) resets the fit: the snapshot says NaN like the session
    fleet._on_data(link, _lpn(m, 10, 1.0, 2.0, -3.0, 0.0, 0.0, 0.0), peer)
    assert fleet.vehicle_times_s(60.0)[0] == pytest.approx(clock.vehicle_time_s(60.0), abs=1e-12, nan_ok=True)


def test_fleet_fast_path_ignores_another_system_on_the_same_peer() -> None:
    fleet, link, _, peer = _fleet_with_one_vehicle()
    m = _encoder(sysid=7)
    fleet._on_data(link, _lpn(m, 1000, 1.0, 2.0, -3.0, 0.0, 0.0, 0.0), peer)
    other = _encoder(sysid=8)
    fleet._on_data(link, _lpn(other, 1100, 50.0, 50.0, 50.0, 0.0, 0.0, 0.0), peer)
    np.testing.assert_allclose(fleet.state().pos_ned_m[0], [1.0, 2.0, -3.0])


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
    with jitter, reordering and a reboot), and so do the sessions' positions."""
    from gcs_swarm.link import VehicleSession
    from gcs_swarm.link.clock import VehicleClock

    rng = np.random.default_rng(5)
    full, skipping = VehicleClock(), VehicleClock()
    session = VehicleSession(sysid=1)
    t, boot = 10.0, 0.0
    skipped = reboots = 0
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
        events = session.take_local_position(int(vehicle_s * 1000), (k, 0.0, -1.0), (1.0, 0.0, 0.0), t)
        assert session.local_position.pos_ned_m == (k, 0.0, -1.0) and session.local_position.rx_time_s == t
        assert [type(e).__name__ for e in events] == ([] if ok_full else ["VehicleRebooted"])
    assert skipped > 500 and reboots == 1
