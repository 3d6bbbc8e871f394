"""Signing what one side sends: its timestamp, one frame, a stream, a batch's rows.

The MAVLink signing specification's sender side, as the MAVLink C library
(``mavlink_sign_packet``) and ArduPilot (``libraries/GCS_MAVLink/GCS_Signing.cpp``) apply it:
a signed frame has bit 0x01 (``MAVLINK_IFLAG_SIGNED``) in ``incompat_flags``, which the CRC
covers, and 13 bytes after the CRC: ``link_id`` (1 byte), ``timestamp`` (6 bytes
little-endian, units of 10 us since 2015-01-01 00:00 UTC) and the signature, the first 6 bytes
of SHA-256(secret_key (32 bytes) + header + payload + CRC + link_id + timestamp). The sender's
timestamp grows by one per frame signed and never falls behind the newest timestamp it
accepted (nor, here, behind the wall clock: ArduPilot moves it up from GPS time).

:class:`SigningClock` is one side's timestamp; :class:`FrameSigner` signs frames one at a time,
:func:`sign_stream` what one sender sends at once, :func:`sign_rows` a batch's rows. SHA-256 is
``hashlib``'s. The receiving side is :mod:`.check`.
"""

from __future__ import annotations

import hashlib
import struct
from collections.abc import Callable, Iterable, Sequence

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ...clock import wall_s
from ..crc import crc16
from ..framing import STX_V2

__all__ = [
    "EPOCH_2015_UNIX_S",
    "IFLAG_SIGNED",
    "KEY_LEN",
    "NEW_STREAM_WINDOW",
    "SIGNATURE_LEN",
    "UNSIGNED_ACCEPTED",
    "FrameSigner",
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
    "signing_timestamp",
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

    def __init__(self, wall: Callable[[], float] = wall_s, initial: int = 0) -> None:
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
