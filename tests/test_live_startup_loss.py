"""The start-up's telemetry check judges the rate a vehicle *sends*, not the rate a lossy link
delivers: the fraction delivered comes from the senders' MAVLink sequence numbers."""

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
