"""MAVLink 2 message signing on the wire: sign frames, check signatures, refuse replays.

The rules are the MAVLink signing specification's, as the MAVLink C library
(``mavlink_sign_packet``, ``mavlink_signature_check``) and ArduPilot
(``libraries/GCS_MAVLink/GCS_Signing.cpp``) apply them:

* a signed frame has bit 0x01 (``MAVLINK_IFLAG_SIGNED``) in ``incompat_flags``, which the CRC
  covers, and 13 bytes after the CRC: ``link_id`` (1 byte), ``timestamp`` (6 bytes
  little-endian, units of 10 us since 2015-01-01 00:00 UTC) and the signature, the first 6
  bytes of SHA-256(secret_key (32 bytes) + header + payload + CRC + link_id + timestamp);
* replays: per stream, a (sysid, compid, link_id) of the sender, a timestamp must be strictly
  newer than the last one accepted from it; a stream not seen before is accepted only if its
  timestamp is at most one minute older than the receiver's own timestamp; the signature is
  checked first, so a forgery never moves a stream's timestamp;
* the sender's timestamp grows by one per frame signed and never falls behind the newest
  timestamp it accepted (nor, here, behind the wall clock: ArduPilot moves it up from GPS time).

:class:`SigningClock` is one side's timestamp, :class:`FrameSigner` signs frames (one at a time,
or a batch's rows), :class:`SignatureCheck` checks them, and :func:`strip_verified` is the fast
receive path: it checks the signed frames of known messages at the start of a datagram and
gives back their unsigned twins for the unsigned fast decoders (:func:`~.framing.scan`, ...),
with :func:`verify_frame` its general twin (``tests/test_signing.py``: they agree). SHA-256 is
``hashlib``'s.
"""

from __future__ import annotations

import enum
import hashlib
import struct
import time
from collections.abc import Callable, Hashable, Iterable, Mapping, Sequence

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from .crc import crc16
from .framing import STX_V2, MessageLayout

__all__ = [
    "EPOCH_2015_UNIX_S",
    "IFLAG_SIGNED",
    "KEY_LEN",
    "NEW_STREAM_WINDOW",
    "SIGNATURE_LEN",
    "UNSIGNED_ACCEPTED",
    "FrameSigner",
    "SignatureCheck",
    "SignatureStatus",
    "SigningClock",
    "all_keys",
    "fixed_signer",
    "frame_signature",
    "is_signed",
    "key_fingerprint",
    "sign_flagged",
    "sign_rows",
    "sign_stream",
    "sign_unsigned",
    "signed_frame_end",
    "signing_timestamp",
    "strip_verified",
    "verify_frame",
]

IFLAG_SIGNED = 0x01
SIGNATURE_LEN = 13
KEY_LEN = 32
#: 2015-01-01 00:00:00 UTC as a UNIX time [s]: the signing timestamp's epoch.
EPOCH_2015_UNIX_S = 1420070400
#: A new stream's timestamp may be this much older than the receiver's own [10 us]: one minute.
NEW_STREAM_WINDOW = 6000 * 1000
#: Messages ArduPilot accepts unsigned once signing is on (``accept_unsigned_callback``):
#: RADIO_STATUS (109) and RADIO (166), which a telemetry radio injects without a key.
UNSIGNED_ACCEPTED = frozenset({109, 166})
_TS_MAX = (1 << 48) - 1
_LINK_TS = struct.Struct("<BQ")


def signing_timestamp(unix_s: float) -> int:
    """The signing timestamp of a UNIX time [s]: 10 us units since 2015-01-01 UTC (0 before)."""
    return max(0, min(_TS_MAX, int((unix_s - EPOCH_2015_UNIX_S) * 100_000)))


class SigningClock:
    """One side's signing timestamp [10 us since 2015-01-01 UTC].

    Parameters
    ----------
    wall : callable () -> float
        UNIX time [s] (injected: tests pass a fake); the timestamp never falls behind it.
    initial : int
        The timestamp to start from (SETUP_SIGNING's ``initial_timestamp``).
    """

    __slots__ = ("_ts", "wall")

    def __init__(self, wall: Callable[[], float] = time.time, initial: int = 0) -> None:
        self.wall = wall
        self._ts = int(initial)

    @property
    def timestamp(self) -> int:
        """Now: the next timestamp to send, at least the wall clock's."""
        return max(self._ts, signing_timestamp(self.wall()))

    def take(self, count: int = 1) -> int:
        """Reserve ``count`` consecutive timestamps for frames to sign; returns the first."""
        ts = self.timestamp
        self._ts = ts + count
        return ts

    def observe(self, timestamp: int) -> None:
        """A timestamp accepted from a peer: ours never falls behind it."""
        if timestamp > self._ts:
            self._ts = timestamp


def is_signed(frame: bytes) -> bool:
    """Whether ``frame`` is a MAVLink 2 frame flagged as signed."""
    return len(frame) > 2 and frame[0] == STX_V2 and bool(frame[2] & IFLAG_SIGNED)


def frame_signature(key: bytes, signed_part: bytes | memoryview) -> bytes:
    """The 6-byte signature of a frame: SHA-256 of the key and ``signed_part`` (the frame from
    its STX through the CRC, the link id and the timestamp), first 6 bytes."""
    h = hashlib.sha256(key)
    h.update(signed_part)
    return h.digest()[:6]


def sign_unsigned(frame: bytes, crc_extra: int, key: bytes, link_id: int, timestamp: int) -> bytes:
    """The signed twin of an unsigned MAVLink 2 ``frame``: the signed flag set, the CRC
    computed again (it covers the flag), and the 13-byte signature block appended."""
    if frame[0] != STX_V2 or frame[2] & IFLAG_SIGNED:
        raise ValueError("sign_unsigned: not an unsigned MAVLink 2 frame")
    body = bytes((frame[1], frame[2] | IFLAG_SIGNED)) + frame[3:-2]
    flagged = b"\xfd" + body + crc16(body + bytes((crc_extra,))).to_bytes(2, "little")
    return sign_flagged(flagged, key, link_id, timestamp)


def sign_flagged(frame: bytes, key: bytes, link_id: int, timestamp: int) -> bytes:
    """``frame`` (flagged as signed, its CRC computed with the flag) with its signature block."""
    part = frame + _LINK_TS.pack(link_id & 0xFF, timestamp)[:7]
    return part + frame_signature(key, part)


class FrameSigner:
    """Signs the frames one sender sends on one link.

    Parameters
    ----------
    key_for : callable () -> bytes or None
        The 32-byte secret key now (looked up at each frame: a rotated key takes effect at
        once); None: frames go unsigned.
    link_id : int
        Our link id in the signature block (0..255).
    clock : SigningClock
        Our timestamp (shared by every signer of one station: one clock, never reused).
    """

    __slots__ = ("clock", "key_for", "link_id")

    def __init__(self, key_for: Callable[[], bytes | None], link_id: int, clock: SigningClock) -> None:
        self.key_for = key_for
        self.link_id = link_id & 0xFF
        self.clock = clock

    @property
    def active(self) -> bool:
        """Whether frames are signed now (a key is there)."""
        return self.key_for() is not None

    def sign(self, frame: bytes, crc_extra: int) -> bytes:
        """An unsigned frame, signed (or as it is, without a key)."""
        key = self.key_for()
        if key is None:
            return frame
        return sign_unsigned(frame, crc_extra, key, self.link_id, self.clock.take())


def fixed_signer(key: bytes, link_id: int, clock: SigningClock) -> FrameSigner:
    """A :class:`FrameSigner` with one key (a HEARTBEAT for one key of a link, SETUP_SIGNING
    signed with a vehicle's old key)."""
    def key_for() -> bytes:
        return key
    return FrameSigner(key_for, link_id, clock)


def sign_stream(data: bytes, signer: FrameSigner) -> bytes:
    """Sign every unsigned MAVLink 2 frame in ``data`` (what one sender sends at once, frames
    back to back), in order, so that timestamps grow in the order the frames leave; anything
    else (plain text, MAVLink 1, frames of unknown ids) passes unchanged. As is without a key."""
    key = signer.key_for()
    if key is None or not data:
        return data
    out: list[bytes] = []
    off, n = 0, len(data)
    start = 0
    crc_map = mavlink2.mavlink_map
    frames: list[tuple[int, int, int]] = []  # (off, end, crc_extra) of the frames to sign
    while off + 12 <= n:
        if data[off] != STX_V2:
            off += 1
            continue
        end = off + 12 + data[off + 1]
        flags = data[off + 2]
        if flags == IFLAG_SIGNED and end + SIGNATURE_LEN <= n:
            off = end + SIGNATURE_LEN  # signed already: as it is
            continue
        cls = crc_map.get(data[off + 7] | (data[off + 8] << 8) | (data[off + 9] << 16))
        if end > n or flags or cls is None:
            off += 1
            continue
        frames.append((off, end, cls.crc_extra))
        off = end
    if not frames:
        return data
    ts = signer.clock.take(len(frames))  # consecutive timestamps, in the order they leave
    link = bytes((signer.link_id,))
    sha = hashlib.sha256
    for j, (off, end, extra) in enumerate(frames):
        out.append(data[start:off])
        body = bytes((data[off + 1], IFLAG_SIGNED)) + data[off + 3 : end - 2]
        part = b"\xfd" + body + crc16(body + bytes((extra,))).to_bytes(2, "little") + link \
            + (ts + j).to_bytes(6, "little")
        h = sha(key)
        h.update(part)
        out.append(part + h.digest()[:6])
        start = end
    out.append(data[start:])
    return b"".join(out)


def sign_rows(frames: Sequence[bytes], keys: Sequence[bytes], link_ids: Sequence[int],
              clock: SigningClock) -> list[bytes]:
    """Sign many frames already flagged as signed (a setpoint batch encoded with the flag):
    frame ``j`` with ``keys[j]`` and ``link_ids[j]``, consecutive timestamps in order."""
    n = len(frames)
    ts0 = clock.take(n)
    pack = _LINK_TS.pack
    sha = hashlib.sha256
    out = []
    for j in range(n):
        part = frames[j] + pack(link_ids[j] & 0xFF, ts0 + j)[:7]
        h = sha(keys[j])
        h.update(part)
        out.append(part + h.digest()[:6])
    return out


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


def key_fingerprint(key: bytes) -> str:
    """A short public name of a key (for listings and logs; the key cannot be derived from it)."""
    return hashlib.sha256(b"gcs-swarm key id\0" + key).hexdigest()[:12]


def all_keys(keys: Iterable[bytes | None]) -> list[bytes]:
    """The distinct keys among ``keys`` in first-seen order (None left out)."""
    seen: dict[bytes, None] = {}
    for k in keys:
        if k is not None:
            seen.setdefault(k, None)
    return list(seen)
