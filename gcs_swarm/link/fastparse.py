"""A fast decoder for the telemetry that dominates a big fleet's downlink.

With 1,000 vehicles each streaming LOCAL_POSITION_NED, GLOBAL_POSITION_INT and ATTITUDE at
10-20 Hz, the ground station parses 30,000-60,000 messages a second; pymavlink's generic
parser (byte-wise state machine, message objects, CRC) then takes most of a core
(``benchmarks/README.md``, "Link layer").
:func:`scan` decodes whole, unsigned MAVLink 2 frames of a few hot message types directly
with ``struct`` (CRC checked with the same CRC-16/MCRF4XX and CRC_EXTRA as pymavlink), and
stops at the first byte it does not handle, so the caller hands the rest of the buffer to
pymavlink: partial frames, garbage, MAVLink 1, signed frames and every other message keep
pymavlink's behaviour. The decoded objects answer the pymavlink message methods the link
layer uses (``get_type()``, ``get_srcSystem()``, ``get_msgbuf()``, field attributes).
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from .crc import crc_mcrf4xx

__all__ = ["FAST_TYPES", "LPN_FRAME", "global_position_at", "local_position", "local_position_frame", "scan"]

_crc: Callable[[bytes], int]
try:  # the C implementation pymavlink itself uses when installed
    from fastcrc.crc16 import mcrf4xx as _crc
except ImportError:  # pragma: no cover - same result, slower
    _crc = crc_mcrf4xx


class FastMessage:
    """A decoded message: header accessors like pymavlink's, fields as attributes."""

    _type = ""
    _id = -1
    _sys: int
    _comp: int
    _seq: int
    _buf: bytes

    def get_type(self) -> str:
        return self._type

    def get_msgId(self) -> int:
        return self._id

    def get_srcSystem(self) -> int:
        return self._sys

    def get_srcComponent(self) -> int:
        return self._comp

    def get_seq(self) -> int:
        return self._seq

    def get_msgbuf(self) -> bytes:
        return self._buf

    def __repr__(self) -> str:
        return f"{self._type} {self.__dict__}"


def _spec(name: str) -> tuple[int, type[FastMessage], struct.Struct, list[str], int]:
    cls = getattr(mavlink2, f"MAVLink_{name.lower()}_message")
    wire = struct.Struct(cls.unpacker.format)
    names = [""] * len(cls.fieldnames)
    for j, k in enumerate(cls.orders):  # field j sits at wire position orders[j]
        names[k] = cls.fieldnames[j]
    fast = type(f"Fast_{name}", (FastMessage,), {"_type": name, "_id": cls.id})
    return cls.id, fast, wire, names, cls.crc_extra


#: Message types decoded here; everything else goes to pymavlink.
FAST_TYPES = ("HEARTBEAT", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "ATTITUDE", "SYSTEM_TIME")
_SPECS = {s[0]: s[1:] for s in (_spec(n) for n in FAST_TYPES)}
for _id, (_cls, _wire, _names, _extra) in _SPECS.items():
    assert all(c not in "sc" and not c.isdigit() for c in _wire.format[1:]), _names  # no arrays


def scan(data: bytes) -> tuple[list[FastMessage], int]:
    """Decode the hot frames at the start of ``data``.

    Returns
    -------
    messages : list
        The frames decoded, in order.
    offset : int
        Where decoding stopped: ``data[offset:]`` (possibly empty) must go to pymavlink.
    """
    out: list[FastMessage] = []
    off = 0
    n = len(data)
    specs = _SPECS
    crc = _crc
    while off + 12 <= n and data[off] == 0xFD and data[off + 2] == 0:
        plen = data[off + 1]
        end = off + 12 + plen
        if end > n:
            break
        spec = specs.get(data[off + 7] | (data[off + 8] << 8) | (data[off + 9] << 16))
        if spec is None:
            break
        cls, wire, names, extra = spec
        if crc(data[off + 1 : end - 2] + bytes((extra,))) != data[end - 2] | (data[end - 1] << 8):
            break  # let pymavlink count it as bad data
        payload = data[off + 10 : end - 2]
        if plen < wire.size:
            payload += bytes(wire.size - plen)  # MAVLink 2 trims trailing zeros
        msg = cls()
        msg.__dict__.update(zip(names, wire.unpack(payload[: wire.size]), strict=True))
        msg._sys = data[off + 5]
        msg._comp = data[off + 6]
        msg._seq = data[off + 4]
        msg._buf = data[off:end]
        out.append(msg)
        off = end
    return out, off


_LPN_ID = mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED
_LPN_CLS, _LPN_WIRE, _LPN_NAMES, _LPN_EXTRA = _SPECS[_LPN_ID]
assert _LPN_NAMES == ["time_boot_ms", "x", "y", "z", "vx", "vy", "vz"], _LPN_NAMES
_LPN_SIZE = _LPN_WIRE.size
_LPN_EXTRA_BYTE = bytes((_LPN_EXTRA,))


def _frame_end(data: bytes, off: int, msgid: int, size: int, extra: bytes) -> int:
    """End of the whole, CRC-checked, unsigned MAVLink 2 frame of ``msgid`` (< 256, payload at
    most ``size`` bytes, CRC_EXTRA byte ``extra``) at ``data[off:]``, or -1."""
    n = len(data)
    if (n < off + 12 or data[off] != 0xFD or data[off + 2] != 0 or data[off + 7] != msgid
            or data[off + 8] or data[off + 9]):
        return -1
    plen = data[off + 1]
    end = off + 12 + plen
    if end > n or plen > size:
        return -1
    if _crc(data[off + 1 : end - 2] + extra) != data[end - 2] | (data[end - 1] << 8):
        return -1
    return end


def _lpn_end(data: bytes) -> int:
    return _frame_end(data, 0, _LPN_ID, _LPN_SIZE, _LPN_EXTRA_BYTE)


def local_position(data: bytes) -> tuple[int, int, int, tuple[int, float, float, float, float, float, float], int] | None:
    """The LOCAL_POSITION_NED frame at the start of ``data``, without building a message.

    The ground station's hot path (one per vehicle and control tick): an unsigned MAVLink 2
    frame of id 32 whose CRC (with CRC_EXTRA) checks. Anything else -- another message, a
    partial frame, a bad CRC, a signed or MAVLink 1 frame -- returns None and must go through
    :func:`scan` / pymavlink, which decode or count it as usual.

    Returns
    -------
    (sysid, compid, seq, (time_boot_ms, x, y, z, vx, vy, vz), end) or None
        Fields in wire units [ms, m, m/s; the vehicle's local NED]; ``data[end:]`` is the rest.
    """
    end = _lpn_end(data)
    if end < 0:
        return None
    return data[5], data[6], data[4], _fields(_LPN_WIRE, data, 0, end), end


def _fields(wire: struct.Struct, data: bytes, off: int, end: int) -> tuple[Any, ...]:
    """The payload of the checked frame ``data[off:end]`` unpacked with ``wire`` (MAVLink 2 trims
    a payload's trailing zero bytes: they are put back)."""
    if end - off == 12 + wire.size:
        return wire.unpack_from(data, off + 10)
    return wire.unpack(data[off + 10 : end - 2] + bytes(12 + wire.size - (end - off)))


#: A LOCAL_POSITION_NED frame with its whole payload, as NumPy reads a run of them
#: (:func:`local_position_frame`): header, ``time_boot_ms`` [ms], ``pos`` [m] and ``vel`` [m/s]
#: in the vehicle's local NED, CRC.
LPN_FRAME = np.dtype([("stx", "u1"), ("len", "u1"), ("incompat", "u1"), ("compat", "u1"), ("seq", "u1"),
                      ("sysid", "u1"), ("compid", "u1"), ("msgid", "u1", (3,)), ("time_boot_ms", "<u4"),
                      ("pos", "<f4", (3,)), ("vel", "<f4", (3,)), ("crc", "<u2")])
assert LPN_FRAME.itemsize == 12 + _LPN_SIZE


def local_position_frame(data: bytes, sysid: int, compid: int) -> tuple[bytes, int] | None:
    """The LOCAL_POSITION_NED frame of ``(sysid, compid)`` at the start of ``data``, checked as
    :func:`local_position` checks it, for decoding many at once with :data:`LPN_FRAME`.

    Returns
    -------
    (frame, end) or None
        ``frame``: ``LPN_FRAME.itemsize`` bytes (a payload that MAVLink 2 trimmed is padded
        back with its zeros); ``data[:end]`` is the frame as it came, ``data[end:]`` the rest.
    """
    end = _lpn_end(data)
    if end < 0 or data[5] != sysid or data[6] != compid:
        return None
    if end == 12 + _LPN_SIZE:
        return (data if end == len(data) else data[:end]), end
    return data[: end - 2] + bytes(12 + _LPN_SIZE - end) + data[end - 2 : end], end


_GPI_ID = mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
_GPI_CLS, _GPI_WIRE, _GPI_NAMES, _GPI_EXTRA = _SPECS[_GPI_ID]
assert _GPI_NAMES == ["time_boot_ms", "lat", "lon", "alt", "relative_alt", "vx", "vy", "vz", "hdg"], _GPI_NAMES
_GPI_SIZE = _GPI_WIRE.size
_GPI_EXTRA_BYTE = bytes((_GPI_EXTRA,))


def global_position_at(data: bytes, off: int, sysid: int, compid: int) -> tuple[tuple[int, ...], int] | None:
    """The GLOBAL_POSITION_INT frame of ``(sysid, compid)`` at ``data[off:]`` (checked as
    :func:`local_position` checks its frame), decoded without a message object.

    Returns
    -------
    (fields, end) or None
        ``fields``: (time_boot_ms, lat, lon, alt, relative_alt, vx, vy, vz, hdg) in wire units
        [ms, degE7, degE7, mm, mm, cm/s, cm/s, cm/s, cdeg]; ``data[end:]`` is the rest.
    """
    end = _frame_end(data, off, _GPI_ID, _GPI_SIZE, _GPI_EXTRA_BYTE)
    if end < 0 or data[off + 5] != sysid or data[off + 6] != compid:
        return None
    return _fields(_GPI_WIRE, data, off, end), end
