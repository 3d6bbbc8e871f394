"""Link shards' batches (issue 24), pure: what a shard sends is what the controller reads back,
several shards' batches merge into one, and of stale setpoints queued for a vehicle only the
newest goes out (a heartbeat riding with one is never dropped)."""

from __future__ import annotations

import pytest

from gcs_swarm.link.codec import mavlink2
from gcs_swarm.shard.batch import (
    DEFAULT_PEER,
    SETPOINT,
    TELEMETRY,
    BatchError,
    decode_batch,
    encode_batch,
    merge_batches,
    newest_setpoints,
)


def _setpoint(sysid: int, t_ms: int) -> bytes:
    mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    msg = mav.set_position_target_local_ned_encode(t_ms, sysid, 1, 1, 0x0C3F, 0, 0, 0, 0, 0, 0, 1.0, 0, 0, 0, 0)
    return bytes(msg.pack(mav))


def _heartbeat() -> bytes:
    mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    return bytes(mav.heartbeat_encode(6, 8, 0, 0, 4).pack(mav))


def test_a_telemetry_batch_reads_back_datagram_for_datagram_with_its_new_peers():
    rows = [(0, 0, b"\xfd" + bytes(range(40)), 1.25), (1, 1, b"abc", 1.5), (0, 0, b"", 1.75)]
    buf = encode_batch(TELEMETRY, shard=3, seq=9, sent_s=2.0, rows=rows,
                       peers=[(0, 0, "127.0.0.1:14540"), (1, 1, "127.0.0.1:14541")])
    b = decode_batch(buf)
    assert (b.kind, b.shard, b.seq, b.sent_s, len(b)) == (TELEMETRY, 3, 9, 2.0, 3)
    assert list(b.datagrams()) == rows
    assert b.peers == {0: (0, "127.0.0.1:14540"), 1: (1, "127.0.0.1:14541")}
    assert b.data(1) == b"abc"


def test_batches_of_two_shards_merge_in_order_each_row_naming_its_shard():
    a = decode_batch(encode_batch(TELEMETRY, shard=0, seq=1, sent_s=1.0, rows=[(0, 0, b"a0", 0.1), (1, 1, b"a1", 0.2)],
                                  peers=[(0, 0, "p"), (1, 1, "q")]))
    b = decode_batch(encode_batch(TELEMETRY, shard=1, seq=5, sent_s=1.5, rows=[(0, 0, b"b0", 0.3)],
                                  peers=[(0, 0, "r")]))
    m = merge_batches([a, b])
    assert m.rows["shard"].tolist() == [0, 0, 1]
    assert [m.data(i) for i in range(3)] == [b"a0", b"a1", b"b0"]
    assert m.peers == {0: (0, "p"), 1: (1, "q"), (1 << 32) | 0: (0, "r")}
    assert m.sent_s == 1.5
    assert len(merge_batches([])) == 0


def test_a_broken_batch_is_refused_naming_what_is_wrong():
    buf = encode_batch(SETPOINT, shard=0, seq=1, sent_s=0.0, rows=[(0, DEFAULT_PEER, b"x" * 10, 0.0)])
    with pytest.raises(BatchError, match=r"cut short|bytes of datagrams"):
        decode_batch(buf[:-3])
    with pytest.raises(BatchError, match="not a gcs-swarm shard batch"):
        decode_batch(b"NATS" + buf[4:])
    with pytest.raises(BatchError, match="shorter than its"):
        decode_batch(b"GSB")


def test_of_queued_setpoints_only_each_vehicles_newest_goes_and_riders_stay():
    hb = _heartbeat()
    old1, old2, new1 = _setpoint(1, 100), _setpoint(2, 100), _setpoint(1, 150)
    rider = _setpoint(2, 150) + hb  # a setpoint carrying the link's HEARTBEAT: never dropped
    queued = [(0, 7, old1), (1, 8, old2), (0, 7, hb), (0, 7, new1), (1, 8, rider)]
    assert newest_setpoints(queued).tolist() == [False, True, True, True, True]
    assert newest_setpoints([(0, 1, old1), (0, 2, old1)]).tolist() == [True, True]  # other peers
