"""Checking what a side receives: signatures, the replay rules, the fast path's strip.

The MAVLink signing specification's receiver side, as the MAVLink C library
(``mavlink_signature_check``) and ArduPilot apply it: per stream, a (sysid, compid, link_id) of
the sender, a timestamp must be strictly newer than the last one accepted from it; a stream not
seen before is accepted only if its timestamp is at most one minute older than the receiver's
own timestamp; the signature is checked first, so a forgery never moves a stream's timestamp.

:class:`SignatureCheck` checks one frame; :func:`strip_verified` is the fast receive path: it
checks the signed frames of known messages at the start of a datagram and gives back their
unsigned twins for the unsigned fast decoders (:func:`~gcs_swarm.wire.framing.scan`, ...), with
:func:`verify_frame` its general twin (``tests/test_signing.py``: they agree).
"""

from __future__ import annotations

import enum
import hashlib
from collections.abc import Callable, Hashable, Mapping

from ..crc import crc16
from ..framing import STX_V2, MessageLayout
from .sign import IFLAG_SIGNED, NEW_STREAM_WINDOW, SIGNATURE_LEN, SigningClock, frame_signature

__all__ = ["SignatureCheck", "SignatureStatus", "signed_frame_end", "strip_verified", "verify_frame"]


class SignatureStatus(enum.Enum):
    """What :meth:`SignatureCheck.check` found."""

    OK = "ok"
    BAD_SIGNATURE = "bad_signature"  # wrong key, or the frame was altered
    REPLAY = "replay"  # not newer than the stream's last timestamp
    OLD_TIMESTAMP = "old_timestamp"  # a new stream more than a minute behind our timestamp
    NO_KEY = "no_key"  # no key for the sender's system id
    TOO_MANY_STREAMS = "too_many_streams"
    MALFORMED = "malformed"  # not a whole signed MAVLink 2 frame


class SignatureCheck:
    """The incoming side: checks signed frames against the sender's key, per-stream replay
    protection (``mavlink_signature_check``).

    Parameters
    ----------
    key_for : callable (sysid) -> bytes or None
        The key frames of a system id must be signed with.
    clock : SigningClock
        Our own timestamp: a new stream is judged against it, and it moves up to every
        timestamp accepted.
    max_streams : int
        Streams remembered at most (the C library's MAVLINK_MAX_SIGNING_STREAMS is 16); a
        stream only starts with a valid signature, so only key holders fill the table.
    """

    def __init__(self, key_for: Callable[[int], bytes | None], clock: SigningClock, *,
                 max_streams: int = 65536) -> None:
        self.key_for = key_for
        self.clock = clock
        self.max_streams = max_streams
        #: The last timestamp accepted per (channel, sysid, compid, link_id) stream.
        self.streams: dict[tuple[Hashable, int, int, int], int] = {}

    def check(self, frame: bytes | memoryview, channel: Hashable = None) -> SignatureStatus:
        """Check one whole signed frame (STX through the signature); on OK the stream and our
        clock move to its timestamp. ``channel`` is where it was received (the C library's
        channel; the ground station's link): two vehicles on two links may share a system
        id, and each is its own stream."""
        n = len(frame)
        if n < 12 + SIGNATURE_LEN or frame[0] != STX_V2 or not frame[2] & IFLAG_SIGNED \
                or n != 12 + frame[1] + SIGNATURE_LEN:
            return SignatureStatus.MALFORMED
        key = self.key_for(frame[5])
        if key is None:
            return SignatureStatus.NO_KEY
        if frame_signature(key, frame[:-6]) != bytes(frame[-6:]):
            return SignatureStatus.BAD_SIGNATURE
        return self.accept(frame[5], frame[6], frame[-13], int.from_bytes(frame[-12:-6], "little"), channel)

    def accept(self, sysid: int, compid: int, link_id: int, timestamp: int,
               channel: Hashable = None) -> SignatureStatus:
        """The replay rules for a frame whose signature verified: OK (the stream and our clock
        move to ``timestamp``), REPLAY, OLD_TIMESTAMP or TOO_MANY_STREAMS. A stream is
        (``channel``, sysid, compid, link_id): see :meth:`check`."""
        stream = (channel, sysid, compid, link_id)
        last = self.streams.get(stream)
        if last is None:
            if len(self.streams) >= self.max_streams:
                return SignatureStatus.TOO_MANY_STREAMS
            if timestamp + NEW_STREAM_WINDOW < self.clock.timestamp:
                return SignatureStatus.OLD_TIMESTAMP
        elif timestamp <= last:
            return SignatureStatus.REPLAY
        self.streams[stream] = timestamp
        self.clock.observe(timestamp)
        return SignatureStatus.OK


def signed_frame_end(data: bytes, off: int = 0) -> int:
    """Where the signed MAVLink 2 frame at ``data[off]`` ends (after its signature), or -1 when
    there is no whole frame flagged as signed there (no CRC or signature checked)."""
    if len(data) < off + 12 + SIGNATURE_LEN or data[off] != STX_V2 or data[off + 2] != IFLAG_SIGNED:
        return -1
    end = off + 12 + data[off + 1] + SIGNATURE_LEN
    return end if end <= len(data) else -1


def verify_frame(frame: bytes, crc_extra: int, check: SignatureCheck,
                 channel: Hashable = None) -> tuple[SignatureStatus, bytes | None]:
    """The general path for one whole frame flagged as signed: CRC (with the flag) and
    signature checked; returns the status and, on OK, the unsigned twin (flag cleared, CRC
    again), the frame as an unsigned decoder reads it."""
    n = len(frame)
    if n < 12 + SIGNATURE_LEN or n != 12 + frame[1] + SIGNATURE_LEN or frame[2] != IFLAG_SIGNED:
        return SignatureStatus.MALFORMED, None
    crc_end = n - SIGNATURE_LEN
    body = frame[1 : crc_end - 2]
    if crc16(body + bytes((crc_extra,))) != int.from_bytes(frame[crc_end - 2 : crc_end], "little"):
        return SignatureStatus.MALFORMED, None
    status = check.check(frame, channel)
    if status is not SignatureStatus.OK:
        return status, None
    plain = bytes((body[0], 0)) + body[2:]
    return status, b"\xfd" + plain + crc16(plain + bytes((crc_extra,))).to_bytes(2, "little")


def strip_verified(data: bytes, known: Mapping[int, MessageLayout], check: SignatureCheck,
                   on_reject: Callable[[int, SignatureStatus], None], *,
                   source: tuple[int, int] | None = None,
                   channel: Hashable = None) -> tuple[list[bytes], int]:
    """The fast receive path with signing on: the whole signed frames of ``known`` messages at
    the start of ``data``, checked, as their unsigned twins.

    Frames that fail the check are dropped and reported to ``on_reject(sysid, status)``; the
    walk stops at the first byte that is not a whole signed frame of a known message (from
    ``source`` = (sysid, compid), when given). ``channel``: where ``data`` was received
    (:meth:`SignatureCheck.check`).

    Returns
    -------
    twins : list of bytes
        The verified frames as unsigned MAVLink 2 frames (flag cleared, CRC again): input for
        the unsigned fast decoders, and nothing else (an unsigned frame in ``data`` is never
        among them).
    offset : int
        ``data[offset:]`` is for the general path (which checks signatures too).
    """
    out: list[bytes] = []
    off = 0
    n = len(data)
    key_for, accept, sha = check.key_for, check.accept, hashlib.sha256
    view = memoryview(data)
    while off + 12 + SIGNATURE_LEN <= n and data[off] == STX_V2 and data[off + 2] == IFLAG_SIGNED:
        plen = data[off + 1]
        end = off + 12 + plen + SIGNATURE_LEN
        if end > n:
            break
        lay = known.get(data[off + 7] | (data[off + 8] << 8) | (data[off + 9] << 16))
        sysid = data[off + 5]
        if lay is None or (source is not None and (sysid, data[off + 6]) != source):
            break
        key = key_for(sysid)
        if key is None:
            break  # no key: the general path's policy
        extra = bytes((lay.crc_extra,))
        crc_end = end - SIGNATURE_LEN
        h = sha(key)
        h.update(view[off : end - 6])
        if h.digest()[:6] != data[end - 6 : end]:
            if crc16(data[off + 1 : crc_end - 2] + extra) != data[crc_end - 2] | (data[crc_end - 1] << 8):
                break  # not a bad signature but a bad frame: the general path counts it
            on_reject(sysid, SignatureStatus.BAD_SIGNATURE)
            off = end
            continue
        status = accept(sysid, data[off + 6], data[crc_end], int.from_bytes(data[crc_end + 1 : end - 6], "little"),
                        channel)
        if status is SignatureStatus.OK:
            plain = bytes((plen, 0)) + data[off + 3 : crc_end - 2]
            out.append(b"\xfd" + plain + crc16(plain + extra).to_bytes(2, "little"))
        else:
            on_reject(sysid, status)
        off = end
    return out, off
