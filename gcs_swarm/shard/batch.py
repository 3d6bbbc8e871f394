"""The messages between link shards and the controller, as NumPy structured arrays (pure).

A shard sends one *telemetry batch* per flush: every datagram its links received since the last
flush, in arrival order, as one row each of :data:`ROW` (which of the shard's links, which peer,
its length, when it arrived [s, the shard's monotonic clock]) with the bytes in one blob behind
the rows. A peer the controller has not seen yet comes with its address once, in the batch's
peer table (:data:`PEER`). The controller sends one *setpoint batch* per event-loop pass the same
way, rows naming the link and the peer to send to (:data:`DEFAULT_PEER`: the link's own remote).

    buf = encode_batch(TELEMETRY, shard=0, seq=7, sent_s=now, rows=[(0, 1, datagram, rx_s)],
                       peers=[(1, 0, "127.0.0.1:14540")])
    batch = decode_batch(buf)                  # Batch: header fields, rows, blob, peers
    for link, peer, data, rx_s in batch.datagrams(): ...
    merged = merge_batches([b0, b1])           # one array over several shards' batches

The bytes are MAVLink frames as they came off the radio (or as the controller's sessions made
them: signed, ordered, stamped); a shard does not decode them, so every per-vehicle rule of the
link (ordering, signing, the keepalives, stale detection) is the one the controller's sessions
apply to a link in the same process. :func:`newest_setpoints` is the one thing a shard reads in
them: of several setpoint datagrams queued for one vehicle, only the newest is worth sending.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..errors import GcsSwarmError

__all__ = ["DEFAULT_PEER", "HEADER", "PEER", "ROW", "SETPOINT", "TELEMETRY", "Batch", "BatchError",
           "decode_batch", "encode_batch", "merge_batches", "newest_setpoints"]

#: Kinds of batch.
TELEMETRY = 1  # shard -> controller: datagrams received
SETPOINT = 2   # controller -> shard: datagrams to send (setpoints, commands, heartbeats)

_MAGIC = b"GSB1"
#: The batch header: who sent it, its sequence number, how many rows and new peers, when [s].
HEADER = np.dtype([("magic", "S4"), ("kind", "u1"), ("pad", "u1"), ("shard", "<u2"), ("seq", "<u4"),
                   ("rows", "<u4"), ("peers", "<u4"), ("pad2", "<u4"), ("sent_s", "<f8")])
#: One datagram: the shard's link index, the peer id, its length [bytes], its arrival [s].
ROW = np.dtype([("link", "<u4"), ("peer", "<u4"), ("length", "<u4"), ("pad", "<u4"), ("rx_s", "<f8")])
#: A peer first seen in this batch: its id, its link, the length of its address text.
PEER = np.dtype([("id", "<u4"), ("link", "<u4"), ("length", "<u4")])
#: The peer id of "the link's own remote" (``Link.send(data, None)``).
DEFAULT_PEER = 0xFFFFFFFF

_SET_POSITION_TARGET_LOCAL_NED = 84


class BatchError(GcsSwarmError, ValueError):
    """A batch that cannot be read (truncated, another format): the message says which part."""


@dataclass(frozen=True)
class Batch:
    """A decoded batch: header fields, its rows (:data:`ROW`, plus ``shard`` when merged), the
    bytes of every row back to back in ``blob`` (row ``i`` at ``offsets[i]``), and the new peers
    (id -> (link, address))."""

    kind: int
    shard: int
    seq: int
    sent_s: float
    rows: NDArray[np.void]
    blob: bytes
    offsets: NDArray[np.int64]
    peers: dict[int, tuple[int, str]]

    def __len__(self) -> int:
        return len(self.rows)

    def data(self, i: int) -> bytes:
        """Row ``i``'s bytes."""
        start = int(self.offsets[i])
        return self.blob[start:start + int(self.rows["length"][i])]

    def datagrams(self) -> Iterator[tuple[int, int, bytes, float]]:
        """``(link, peer, bytes, rx_s)`` of every row, in order."""
        blob = self.blob
        links = self.rows["link"].tolist()
        peers = self.rows["peer"].tolist()
        lengths = self.rows["length"].tolist()
        rx = self.rows["rx_s"].tolist()
        starts = self.offsets.tolist()
        for i in range(len(links)):
            s = starts[i]
            yield links[i], peers[i], blob[s:s + lengths[i]], rx[i]


def encode_batch(kind: int, *, shard: int, seq: int, sent_s: float,
                 rows: Sequence[tuple[int, int, bytes, float]],
                 peers: Sequence[tuple[int, int, str]] = ()) -> bytes:
    """One batch as bytes: ``rows`` are ``(link, peer, data, rx_s)``, ``peers`` the new peers'
    ``(id, link, address)``; ``sent_s`` [s, the sender's monotonic clock]."""
    n = len(rows)
    header = np.zeros(1, dtype=HEADER)
    header[0] = (_MAGIC, kind, 0, shard, seq & 0xFFFFFFFF, n, len(peers), 0, sent_s)
    table = np.zeros(n, dtype=ROW)
    if n:
        links, pids, datas, rxs = zip(*rows, strict=True)
        table["link"] = links
        table["peer"] = pids
        table["length"] = [len(d) for d in datas]
        table["rx_s"] = rxs
        blob = b"".join(datas)
    else:
        blob = b""
    texts = [p[2].encode() for p in peers]
    ptable = np.zeros(len(peers), dtype=PEER)
    if peers:
        ptable["id"] = [p[0] for p in peers]
        ptable["link"] = [p[1] for p in peers]
        ptable["length"] = [len(t) for t in texts]
    return b"".join([header.tobytes(), table.tobytes(), ptable.tobytes(), *texts, blob])


def decode_batch(buf: bytes | bytearray | memoryview) -> Batch:
    """The :class:`Batch` in ``buf``; :class:`BatchError` naming what is wrong with it."""
    data = bytes(buf)
    if len(data) < HEADER.itemsize:
        raise BatchError(f"batch of {len(data)} bytes: shorter than its {HEADER.itemsize}-byte header")
    h = np.frombuffer(data, dtype=HEADER, count=1)[0]
    if bytes(h["magic"]) != _MAGIC:
        raise BatchError(f"batch starts with {bytes(h['magic'])!r}, not {_MAGIC!r}: not a gcs-swarm shard batch "
                         "(or another version)")
    n, p = int(h["rows"]), int(h["peers"])
    off = HEADER.itemsize
    need = off + n * ROW.itemsize + p * PEER.itemsize
    if len(data) < need:
        raise BatchError(f"batch of {len(data)} bytes cut short: {n} rows and {p} peers need {need}")
    rows = np.frombuffer(data, dtype=ROW, count=n, offset=off)
    off += n * ROW.itemsize
    ptable = np.frombuffer(data, dtype=PEER, count=p, offset=off)
    off += p * PEER.itemsize
    peers: dict[int, tuple[int, str]] = {}
    for pid, link, length in ptable.tolist():
        peers[int(pid)] = (int(link), data[off:off + length].decode(errors="replace"))
        off += length
    lengths = rows["length"].astype(np.int64)
    if len(data) - off != int(lengths.sum()):
        raise BatchError(f"batch rows say {int(lengths.sum())} bytes of datagrams, the batch holds {len(data) - off}")
    offsets = np.zeros(n, dtype=np.int64)
    if n:
        np.cumsum(lengths[:-1], out=offsets[1:])
    return Batch(int(h["kind"]), int(h["shard"]), int(h["seq"]), float(h["sent_s"]), rows,
                 data[off:], offsets, peers)


#: A merged row: a :data:`ROW` with the shard that sent it.
MERGED_ROW = np.dtype([*ROW.descr, ("shard", "<u4")])


def merge_batches(batches: Sequence[Batch]) -> Batch:
    """The batches of several shards (one flush each) as one: rows back to back in the order
    given, each with its ``shard``; offsets into one blob; the peers of all (ids are per shard:
    keyed ``(shard << 32) | id`` here)."""
    n = sum(len(b) for b in batches)
    rows = np.empty(n, dtype=MERGED_ROW)
    offsets = np.empty(n, dtype=np.int64)
    peers: dict[int, tuple[int, str]] = {}
    at = 0
    base = 0
    for b in batches:
        k = len(b)
        for name in ("link", "peer", "length", "pad", "rx_s"):
            rows[name][at:at + k] = b.rows[name]
        rows["shard"][at:at + k] = b.shard
        offsets[at:at + k] = b.offsets + base
        for pid, v in b.peers.items():
            peers[(b.shard << 32) | pid] = v
        at += k
        base += len(b.blob)
    sent = max((b.sent_s for b in batches), default=float("nan"))
    return Batch(batches[0].kind if batches else TELEMETRY, -1, -1, sent, rows,
                 b"".join(b.blob for b in batches), offsets, peers)


def _single_setpoint(data: bytes) -> bool:
    """Whether ``data`` is exactly one SET_POSITION_TARGET_LOCAL_NED frame (MAVLink 1 or 2,
    signed or not): nothing else rides in it (a HEARTBEAT that must not be dropped)."""
    if len(data) < 8:
        return False
    if data[0] == 0xFD:
        size = 12 + data[1] + (13 if data[2] & 0x01 else 0)
        msgid = data[7] | (data[8] << 8) | (data[9] << 16)
    elif data[0] == 0xFE:
        size = 8 + data[1]
        msgid = data[5]
    else:
        return False
    return msgid == _SET_POSITION_TARGET_LOCAL_NED and len(data) == size


def newest_setpoints(datagrams: Sequence[tuple[int, int, bytes]]) -> NDArray[np.bool_]:
    """Which of ``(link, peer, data)`` to send when several setpoint batches queued up: all but
    a setpoint-only datagram (:func:`_single_setpoint`) that a later one to the same link and peer
    replaces (an older setpoint is stale by a tick; commands, heartbeats and anything riding with
    a setpoint are all kept, in order)."""
    keep = np.ones(len(datagrams), dtype=bool)
    seen: set[tuple[int, int]] = set()
    for i in range(len(datagrams) - 1, -1, -1):
        link, peer, data = datagrams[i]
        if _single_setpoint(data):
            if (link, peer) in seen:
                keep[i] = False
            else:
                seen.add((link, peer))
    return keep
