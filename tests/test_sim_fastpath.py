"""The simulator's fast path for the ground station's setpoints: the same messages and counters
as pymavlink's parser (pure: literal bytes)."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from gcs_swarm.wire import WireMessage
from vehicle_sim.codec import BadInputCounters, PeerParser


def _gcs() -> mav.MAVLink:
    return mav.MAVLink(None, srcSystem=255, srcComponent=190)


def _sp(m: mav.MAVLink, *, target: int = 1, mask: int = 0x0C3F, a: tuple = (0.5, -1.25, 0.0)) -> bytes:
    data = m.set_position_target_local_ned_encode(1234, target, 1, mav.MAV_FRAME_LOCAL_NED, mask,
                                                 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, *a, 0.0, 0.0).pack(m)
    m.seq = (m.seq + 1) % 256
    return data


@pytest.mark.parametrize("a", [(0.5, -1.25, 0.0), (0.0, 0.0, 0.0), (3.0e3, -1e-7, 9.81)])
def test_setpoints_decode_like_pymavlink(a: tuple) -> None:
    m = _gcs()
    frame = _sp(m, a=a)
    ref = mav.MAVLink(None)
    ref.robust_parsing = True
    want = ref.parse_buffer(frame)[0]
    c = BadInputCounters()
    got = PeerParser(c).feed(frame)
    assert len(got) == 1 and isinstance(got[0], WireMessage)
    g = got[0]
    assert g.get_type() == want.get_type() and g.get_msgId() == want.get_msgId()
    assert (g.get_srcSystem(), g.get_srcComponent(), g.get_seq()) == (255, 190, want.get_seq())
    assert {k: getattr(g, k) for k in want.fieldnames} == {k: getattr(want, k) for k in want.fieldnames}
    assert c.packets == 1 and c.bad == 0


def test_bad_crc_and_mixed_datagrams_are_counted_as_before() -> None:
    m = _gcs()
    bad = bytearray(_sp(m))
    bad[20] ^= 0x10
    c = BadInputCounters()
    p = PeerParser(c)
    assert p.feed(bytes(bad)) == []
    assert c.bad_crc == 1 and c.packets == 0
    hb = m.heartbeat_encode(6, 8, 0, 0, 0).pack(m)
    two = _sp(m) + hb + _sp(m)  # the fast path stops at the heartbeat, pymavlink does the rest
    got = p.feed(two)
    assert [g.get_type() for g in got] == ["SET_POSITION_TARGET_LOCAL_NED", "HEARTBEAT",
                                          "SET_POSITION_TARGET_LOCAL_NED"]
    assert c.packets == 3
    assert p.feed(_sp(m)[:-3]) == [] and c.truncated == 1
