"""Pure tests of the link layer's numeric parts: clocks, frames, setpoint fast path, endpoints, tlog."""

from __future__ import annotations

import numpy as np
import pymap3d
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink import mavutil

from gcs_swarm.errors import EndpointError
from gcs_swarm.link import TlogWriter, parse_endpoint, parse_endpoints
from gcs_swarm.link.clock import VehicleClock
from gcs_swarm.link.codec import make_codec
from gcs_swarm.link.frames import CommonFrame
from gcs_swarm.wire import (
    TYPE_MASK_ACCEL_ONLY,
    AccelSetpointBatch,
    FrameEncoder,
    crc_mcrf4xx,
    encode_accel_setpoint,
)


# ---------------------------------------------------------------- clocks
@pytest.mark.parametrize("speedup", [1.0, 5.0, 20.0])
def test_clock_tracks_rate_and_offset_under_latency_jitter(speedup):
    rng = np.random.default_rng(1)
    clock = VehicleClock()
    boot_gcs_s = 1000.0  # the vehicle booted at this ground-station time
    for k in range(200):
        sent_gcs = boot_gcs_s + 3.0 + 0.05 * k
        latency = 0.002 + rng.exponential(0.01)  # one-way, always >= 2 ms
        clock.add_sample(speedup * (sent_gcs - boot_gcs_s), sent_gcs + latency)
    now = boot_gcs_s + 14.0
    assert clock.rate == pytest.approx(speedup, rel=2e-3)
    # estimate within the minimum latency, in vehicle time
    assert clock.vehicle_time_s(now) == pytest.approx(speedup * 14.0, abs=speedup * 0.01)
    assert clock.gcs_time_s(clock.vehicle_time_s(now)) == pytest.approx(now)
    assert clock.age_s(speedup * 13.0, now) == pytest.approx(speedup * 1.0, abs=speedup * 0.01)


def test_clock_rate_is_not_fooled_by_a_busy_ground_station():
    # receive times delayed by up to ~100 ms (a loop busy with 1,000 vehicles), at 20 Hz
    rng = np.random.default_rng(7)
    clock = VehicleClock()
    errors = []
    for k in range(200):
        t = 50.0 + 0.05 * k
        clock.add_sample(10.0 + (t - 50.0), t + 0.001 + rng.exponential(0.03))
        if k >= 60:  # after 3 s
            errors.append(clock.vehicle_time_s(t + 0.5) - (10.0 + t + 0.5 - 50.0))
    assert abs(clock.rate - 1.0) < 2e-3
    assert np.max(np.abs(errors)) < 0.025  # half a 20 Hz period, with 30 ms mean latency jitter


def test_clock_follows_a_rate_change_after_rebasing():
    # a simulator that falls behind its speed-up: 10x for 20 s, then 8x
    rng = np.random.default_rng(3)
    clock = VehicleClock(rebase_s=5.0)
    v = 0.0
    for k in range(1200):
        t = 0.05 * k
        v += 0.05 * (10.0 if t < 20.0 else 8.0)
        clock.add_sample(v, t + 0.001 + rng.exponential(0.005))
    assert clock.rate == pytest.approx(8.0, rel=5e-3)
    assert clock.vehicle_time_s(t) == pytest.approx(v, abs=8.0 * 0.01)


def test_clock_survives_a_silence_right_after_rebasing():
    # the fit rebases its baseline after rebase_s; a vehicle that goes silent for longer than
    # anchor_s + min_span_s at any moment around then, and comes back, must be fitted again
    for n_before in range(100, 200):  # 5-10 s of samples at 20 Hz: the rebase falls in there
        clock = VehicleClock(rebase_s=5.0)
        for k in range(n_before):
            t = 0.05 * k
            clock.add_sample(10.0 + 2.0 * t, t + 0.002)
        for j in range(100):
            t = 0.05 * n_before + 10.0 + 0.05 * j  # after 10 s of silence
            clock.add_sample(10.0 + 2.0 * t, t + 0.002)
        assert clock.rate == pytest.approx(2.0, rel=1e-2), n_before
        assert clock.vehicle_time_s(t) == pytest.approx(10.0 + 2.0 * t, abs=0.05), n_before


def test_clock_detects_reboot_and_restarts():
    clock = VehicleClock()
    for k in range(20):
        assert clock.add_sample(100.0 + 0.1 * k, 10.0 + 0.1 * k)
    assert not clock.add_sample(0.5, 12.5)  # time went back 100 s: rebooted
    assert clock.reboots == 1 and clock.vehicle_time_s(12.5) == pytest.approx(0.5)


def test_clock_before_any_sample_is_nan():
    assert np.isnan(VehicleClock().vehicle_time_s(5.0))


# ---------------------------------------------------------------- common frame
ORIGINS = [(-35.363261, 149.165230, 584.0), (-35.363100, 149.165500, 586.5), (-35.35, 149.18, 590.0)]


def test_common_frame_matches_pymap3d_through_geodetic():
    lat0, lon0, alt0 = ORIGINS[0]
    frame = CommonFrame(3, extent_m=500.0)
    frame.set_common_origin(lat0, lon0, alt0)
    for i, o in enumerate(ORIGINS):
        frame.set_vehicle_origin(i, *o)
    local = np.array([[10.0, -5.0, -20.0], [100.0, 40.0, -30.0], [-200.0, 150.0, -50.0]])
    common = frame.to_common(local)
    for i, (lat, lon, alt) in enumerate(ORIGINS):
        g = pymap3d.ned2geodetic(*local[i], lat, lon, alt)
        expect = pymap3d.geodetic2ned(*g, lat0, lon0, alt0)
        assert np.allclose(common[i], expect, atol=1e-3), i
    assert frame.rotate  # 1.7 km apart at a 500 m extent: the tilt matters
    assert np.allclose(frame.to_local(common), local, atol=1e-9)
    accel = np.array([[1.0, 0.0, 0.0]] * 3)
    assert np.allclose(frame.vectors_to_common(frame.vectors_to_local(accel)), accel)


def test_common_frame_close_origins_is_one_add():
    frame = CommonFrame(2)
    frame.set_common_origin(*ORIGINS[0])
    frame.set_vehicle_origin(0, *ORIGINS[0])
    frame.set_vehicle_origin(1, -35.363261, 149.165240, 584.0)  # 0.9 m east
    assert not frame.rotate
    out = frame.to_common(np.zeros((2, 3)))
    assert np.allclose(out[0], 0.0) and out[1][1] == pytest.approx(0.908, abs=0.01)


def test_common_frame_unknown_origin_gives_nan_and_bad_origin_raises():
    frame = CommonFrame(2)
    frame.set_common_origin(*ORIGINS[0])
    frame.set_vehicle_origin(0, *ORIGINS[0])
    assert np.isnan(frame.to_common(np.zeros((2, 3)))[1]).all()
    with pytest.raises(ValueError, match="vehicle 1 origin: latitude"):
        frame.set_vehicle_origin(1, 95.0, 0.0, 0.0)


# ---------------------------------------------------------------- setpoint fast path
@settings(max_examples=60, deadline=None)
@given(n=st.integers(1, 60), seed=st.integers(0, 2**32 - 1))
def test_setpoint_batch_is_byte_identical_to_pymavlink(n, seed):
    rng = np.random.default_rng(seed)
    accel = rng.normal(scale=3.0, size=(n, 3))
    accel[rng.random((n, 3)) < 0.1] = 0.0  # zeros must not be truncated away
    tms = rng.integers(0, 2**32, n)
    seq = rng.integers(0, 256, n)
    sysid = rng.integers(1, 256, n)
    compid = rng.integers(0, 256, n)
    frames = AccelSetpointBatch(sysid, compid).encode(accel, tms, seq)
    for i in range(n):
        encoder = FrameEncoder(255, 190)
        encoder.take_seq(int(seq[i]))  # the frame's sequence number is next
        ref = encode_accel_setpoint(encoder, int(sysid[i]), int(compid[i]), int(tms[i]), accel[i])
        assert frames[i] == ref


def test_setpoint_batch_encodes_a_subset_of_rows_byte_identical_to_the_whole():
    rng = np.random.default_rng(5)
    n = 40
    batch = AccelSetpointBatch(np.arange(1, n + 1), np.ones(n, dtype=int))
    accel = rng.normal(size=(n, 3))
    tms = rng.integers(0, 2**32, n)
    seq = rng.integers(0, 256, n)
    whole = batch.encode(accel, tms, seq)
    rows = np.array([3, 0, 39, 17])  # any order: the buffer follows it
    sub = batch.encode_buffer(accel[rows], tms[rows], seq[rows], rows=rows)
    assert sub == b"".join(whole[i] for i in rows)
    assert batch.encode_buffer(np.zeros((0, 3)), [], [], rows=[]) == b""
    with pytest.raises(ValueError, match=r"rows must be within 0\.\.39"):
        batch.encode_buffer(np.zeros((1, 3)), [0], [0], rows=[40])


def test_setpoint_decodes_as_acceleration_only_local_ned():
    (frame,) = AccelSetpointBatch([7], [1]).encode([[0.5, -1.0, 0.25]], [123456], [9])
    rx = make_codec()
    (msg,) = rx.parse_buffer(frame)
    assert msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    assert msg.type_mask == TYPE_MASK_ACCEL_ONLY == 0x0C3F and not msg.type_mask & 0x200  # no FORCE
    assert msg.coordinate_frame == 1 and msg.target_system == 7 and msg.time_boot_ms == 123456
    assert (msg.afx, msg.afy, msg.afz) == (0.5, -1.0, 0.25) and msg.get_seq() == 9


def test_setpoint_batch_rejects_bad_shapes():
    batch = AccelSetpointBatch([1, 2], [1, 1])
    with pytest.raises(ValueError, match=r"shape \(2, 3\)"):
        batch.encode(np.zeros((3, 3)), [0, 0], [0, 0])
    with pytest.raises(ValueError, match=r"target_system must be within 0\.\.255"):
        AccelSetpointBatch([300], [1])


def test_crc_matches_known_check_value():
    assert crc_mcrf4xx(b"123456789") == 0x6F91  # CRC-16/MCRF4XX check value


# ---------------------------------------------------------------- endpoints
def test_endpoint_forms():
    eps = parse_endpoints("udp://127.0.0.1:14540-14542, udpin://0.0.0.0:14550 tcp://localhost:5760")
    assert [str(e) for e in eps] == ["udp://127.0.0.1:14540", "udp://127.0.0.1:14541",
                                     "udp://127.0.0.1:14542", "udpin://0.0.0.0:14550", "tcp://localhost:5760"]
    assert [e.port for e in parse_endpoint("tcp://127.0.0.1:5760-5790/10")] == [5760, 5770, 5780, 5790]
    assert parse_endpoint("127.0.0.1:14540")[0].scheme == "udp"
    (s,) = parse_endpoint("serial:///dev/ttyUSB0:921600")
    assert (s.device, s.baud) == ("/dev/ttyUSB0", 921600)
    assert parse_endpoint("serial:/dev/ttyACM0")[0].baud == 57600


@pytest.mark.parametrize(("text", "problem"), [
    ("udp://127.0.0.1:99999", "port 99999 out of range"),
    ("udp://127.0.0.1:14550-14540", "runs backwards"),
    ("ftp://host:21", "unknown scheme 'ftp'"),
    ("udp://127.0.0.1", "expected udp://HOST:PORT"),
    ("tcp://host:abc", "port 'abc' is not a number"),
    ("serial:///dev/ttyUSB0:fast", "baud rate 'fast'"),
    ("", "empty"),
])
def test_bad_endpoints_name_the_endpoint_and_problem(text, problem):
    with pytest.raises(EndpointError, match=problem) as info:
        parse_endpoints([text])
    assert repr(text) in str(info.value)
    assert isinstance(info.value, ValueError) and isinstance(info.value, ConnectionError)


def test_duplicate_endpoint_is_refused():
    with pytest.raises(EndpointError, match="given twice"):
        parse_endpoints(["udp://127.0.0.1:14540-14541", "udp://127.0.0.1:14541"])


# ---------------------------------------------------------------- tlog
def test_tlog_is_readable_by_pymavlink(tmp_path):
    vehicle = make_codec(1, 1)
    frames = []
    for k in range(5):
        msg = vehicle.local_position_ned_encode(1000 * k, float(k), 0, -10, 1, 0, 0)
        frames.append(msg.pack(vehicle))
        vehicle.seq += 1
    frames += AccelSetpointBatch([1], [1]).encode([[0.1, 0.2, 0.3]], [5000], [0])
    path = tmp_path / "flight.tlog"
    with TlogWriter(path) as log:
        for k, f in enumerate(frames):
            log.write(f, 1_700_000_000.0 + 0.1 * k)
    conn = mavutil.mavlink_connection(str(path))
    got = []
    while (m := conn.recv_match()) is not None:
        got.append((m.get_type(), round(m._timestamp, 3)))
    assert got[:5] == [("LOCAL_POSITION_NED", round(1_700_000_000.0 + 0.1 * k, 3)) for k in range(5)]
    assert got[5][0] == "SET_POSITION_TARGET_LOCAL_NED"
