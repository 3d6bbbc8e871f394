"""The start-up's telemetry check judges the rate a vehicle *sends*, not the rate a lossy link
delivers: the fraction delivered comes from the senders' MAVLink sequence numbers. It also
measures the link's round trip, which the time-scaling cap must allow for."""

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_swarm.link.codec import PeerCodec
from gcs_swarm.live.startup import delivered_fraction


def _frames(n: int) -> list[bytes]:
    enc = mavlink2.MAVLink(None, srcSystem=3, srcComponent=1)
    out = []
    for i in range(n):
        enc.seq = i % 256  # (MAVLink.send advances it; pack alone does not)
        out.append(enc.local_position_ned_encode(i, 0.0, 0.0, -10.0, 0.0, 0.0, 0.0).pack(enc))
    return out


def test_a_link_losing_every_third_frame_delivers_two_thirds_of_them():
    codec = PeerCodec()
    frames = _frames(62)
    codec.feed(frames[0])
    m0, l0 = codec.stats.messages, codec.stats.lost
    for i, f in enumerate(frames[1:], start=1):
        if i % 3:  # frames 3, 6, 9, ... never arrive
            codec.feed(f)
    # frames 1-61 sent after the baseline, 3, 6, ..., 60 lost: 41 of 61 delivered
    assert delivered_fraction(codec.stats, m0, l0) == 41 / 61


def test_a_clean_link_and_a_silent_one_count_as_fully_delivered():
    codec = PeerCodec()
    for f in _frames(10):
        codec.feed(f)
    assert delivered_fraction(codec.stats, 0, 0) == 1.0
    assert delivered_fraction(codec.stats, codec.stats.messages, codec.stats.lost) == 1.0


def test_the_slowest_vehicles_slow_round_trips_in_vehicle_time_set_the_fleets():
    from gcs_swarm.live.startup import link_round_trip_s

    # vehicle 1 has one slow reply among fast ones (it does not count), vehicle 2 is slow
    trips = [[0.010, 0.012, 0.300, 0.011], [0.20, 0.21, 0.19], []]
    assert link_round_trip_s(trips, [1.0, 1.0, 1.0]) == pytest.approx(0.20)
    # a jittery link is planned for its slow round trips: of 8, the third slowest
    jittery = [[0.05, 0.30, 0.10, 0.25, 0.15, 0.35, 0.20, 0.02]]
    assert link_round_trip_s(jittery, 1.0) == pytest.approx(0.25)
    assert link_round_trip_s([[0.1, 0.1, 0.9, 0.1, 0.1, 0.1, 0.1, 0.95]], 1.0) == pytest.approx(0.1)  # two late replies
    # a simulator at speed-up 5: 40 ms of ground-station time is 0.2 s of its own
    assert link_round_trip_s([[0.04, 0.04]], 5.0) == pytest.approx(0.2)
    assert math.isnan(link_round_trip_s([[], []], 1.0))  # nobody answered TIMESYNC


def test_a_round_trip_beyond_what_the_allowance_holds_is_added_to_the_loop_delay():
    from gcs_swarm.control.timescale import (
        LINK_ROUND_TRIP_ALLOWED_S,
        LOOP_LATENCY_S,
        ROUND_TRIP_WEIGHT,
        loop_latency_for,
    )

    assert loop_latency_for(LOOP_LATENCY_S, 0.04) == LOOP_LATENCY_S
    assert loop_latency_for(LOOP_LATENCY_S, math.nan) == LOOP_LATENCY_S
    # each second beyond what the allowance holds costs 2.5 (measured on real ArduCopter SITL:
    # two for one beyond 0.1 s left 50 ms each way 1-4 m off every deadline)
    assert ROUND_TRIP_WEIGHT == 2.5
    assert loop_latency_for(0.3, LINK_ROUND_TRIP_ALLOWED_S + 0.2) == pytest.approx(0.8)
