"""MAVLink 2 framing for one vehicle link, and parsing per peer with bad-input counters.

Outgoing: :class:`LinkEncoder` owns the link's sequence number. Rare messages are built with
pymavlink's generated ``*_encode`` methods; the hot telemetry messages go through
:meth:`LinkEncoder.pack`, which precomputes the wire-order struct and CRC extra of a message
class and frames the payload itself. The bytes are identical to pymavlink's (tested), about
5x cheaper, which is what lets one process host a thousand vehicles.

Incoming: :class:`PeerParser` is one pymavlink codec (``robust_parsing=True``) per remote
address, so partial frames never mix between peers. A datagram is a whole unit: a frame cut
short at the end of a datagram is counted as truncated and dropped, so it cannot swallow the
start of the next datagram.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav


def _crc_py(data: bytes) -> int:
    return int(mav.x25crc(data).crc)


_mcrf4xx: Callable[[bytes], int]
try:  # the C CRC pymavlink itself uses when installed
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx
except ImportError:  # pragma: no cover - pure-Python fallback, same result
    _mcrf4xx = _crc_py

__all__ = ["BadInputCounters", "DecodedSetpoint", "LinkEncoder", "PeerParser", "decode_setpoint_frames",
           "setpoint_message"]

_HEADER = struct.Struct("<BBBBBBBHB")


class _FastMessage:
    """Precomputed framing data of one pymavlink message class (no array fields)."""

    __slots__ = ("crc_extra", "msgid", "order", "payload")

    def __init__(self, cls: Any) -> None:
        self.msgid: int = cls.id
        self.crc_extra = bytes([cls.crc_extra])
        self.payload = cls.unpacker  # wire order
        self.order = tuple(cls.fieldnames.index(n) for n in cls.ordered_fieldnames)
        if any(n > 1 for n in cls.array_lengths if n):
            raise ValueError(f"{cls.msgname} has array fields; use pymavlink's encoder")


_FAST: dict[Any, _FastMessage] = {}

# The hot incoming message: the ground station's setpoints.
_SP_CLS = mav.MAVLink_set_position_target_local_ned_message
_SP_NAMES = tuple(_SP_CLS.fieldnames)
_SP_WIRE = struct.Struct(_SP_CLS.unpacker.format)
_SP_WIRE_NAMES = tuple(_SP_CLS.ordered_fieldnames)
_SP_SIZE = _SP_WIRE.size
_SP_EXTRA = bytes([_SP_CLS.crc_extra])
_SP_ID_LO, _SP_ID_MID = _SP_CLS.id & 0xFF, (_SP_CLS.id >> 8) & 0xFF
assert not any(n > 1 for n in _SP_CLS.array_lengths if n)


class LinkEncoder:
    """Frames messages of one system/component on one link (its own sequence numbers).

    Parameters
    ----------
    sysid, compid : int
        Source system and component id.
    """

    def __init__(self, sysid: int, compid: int = 1) -> None:
        self.mav = mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self._sysid = sysid
        self._compid = compid
        self.packets_sent = 0

    def encode(self, msg: mav.MAVLink_message) -> bytes:
        """Frame a pymavlink message (any type) with the next sequence number."""
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) & 0xFF
        self.packets_sent += 1
        return buf

    def pack(self, cls: Any, values: Sequence[Any]) -> bytes:
        """Frame a message of class ``cls`` from ``values`` in ``cls.fieldnames`` order.

        For messages without array fields only; produces exactly pymavlink's bytes.
        """
        fm = _FAST.get(cls)
        if fm is None:
            fm = _FAST[cls] = _FastMessage(cls)
        payload = fm.payload.pack(*[values[j] for j in fm.order]).rstrip(b"\0") or b"\0"
        msgid = fm.msgid
        seq = self.mav.seq
        self.mav.seq = (seq + 1) & 0xFF
        self.packets_sent += 1
        head = _HEADER.pack(253, len(payload), 0, 0, seq, self._sysid, self._compid,
                            msgid & 0xFFFF, msgid >> 16)
        body = head[1:] + payload
        crc = _mcrf4xx(body + fm.crc_extra)
        return head[:1] + body + struct.pack("<H", crc)


@dataclass(slots=True)
class BadInputCounters:
    """Counts of input the vehicle ignored (and of what it accepted).

    Attributes
    ----------
    packets : int
        Valid MAVLink messages received.
    garbage_bytes : int
        Bytes that were not MAVLink at all (skipped, as a real autopilot does).
    bad_crc : int
        Frames whose checksum did not match.
    truncated : int
        Frames cut short at the end of a datagram.
    malformed : int
        Frames with a bad length, bad flags or an undecodable payload.
    unknown_id : int
        Frames with a message id the dialect does not know.
    other_sysid : int
        Messages addressed to another system.
    """

    packets: int = 0
    garbage_bytes: int = 0
    bad_crc: int = 0
    truncated: int = 0
    malformed: int = 0
    unknown_id: int = 0
    other_sysid: int = 0

    def add(self, other: BadInputCounters) -> None:
        """Add ``other`` into this one (fleet totals)."""
        for f in fields(self):
            setattr(self, f.name, getattr(self, f.name) + getattr(other, f.name))

    def as_dict(self) -> dict[str, int]:
        """The counters by name."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @property
    def bad(self) -> int:
        """All bad input (everything except ``packets``)."""
        return sum(v for k, v in self.as_dict().items() if k != "packets")


class DecodedSetpoint:
    """A SET_POSITION_TARGET_LOCAL_NED decoded by :class:`PeerParser`'s fast path: the fields
    as attributes and the header accessors the autopilot uses, like pymavlink's message."""

    __slots__ = ("_comp", "_seq", "_sys", *_SP_NAMES)
    _sys: int
    _comp: int
    _seq: int

    def get_type(self) -> str:
        return "SET_POSITION_TARGET_LOCAL_NED"

    def get_msgId(self) -> int:
        return _SP_CLS.id

    def get_srcSystem(self) -> int:
        return self._sys

    def get_srcComponent(self) -> int:
        return self._comp

    def get_seq(self) -> int:
        return self._seq


def decode_setpoint_frames(data: bytes) -> tuple[list[tuple[tuple[Any, ...], int, int, int]], int]:
    """Whole, unsigned MAVLink 2 SET_POSITION_TARGET_LOCAL_NED frames with a good CRC at the
    start of ``data`` (the ground station's stream at 20-50 Hz per vehicle), each decoded with
    one ``struct`` call into ``(fields in wire order, srcSystem, srcComponent, seq)``.

    Stops at the first other byte and returns the frames and the offset where it stopped;
    ``data[offset:]`` is for pymavlink, which counts bad CRCs, garbage and truncation.
    """
    out: list[tuple[tuple[Any, ...], int, int, int]] = []
    off = 0
    n = len(data)
    crc = _mcrf4xx
    unpack = _SP_WIRE.unpack
    while (off + 12 <= n and data[off] == 0xFD and data[off + 2] == 0 and data[off + 7] == _SP_ID_LO
           and data[off + 8] == _SP_ID_MID and data[off + 9] == 0):
        plen = data[off + 1]
        end = off + 12 + plen
        if end > n or plen > _SP_SIZE:
            break
        if crc(data[off + 1 : end - 2] + _SP_EXTRA) != data[end - 2] | (data[end - 1] << 8):
            break
        payload = data[off + 10 : end - 2]
        if plen < _SP_SIZE:
            payload += bytes(_SP_SIZE - plen)  # MAVLink 2 trims trailing zero bytes
        out.append((unpack(payload), data[off + 5], data[off + 6], data[off + 4]))
        off = end
    return out, off


def setpoint_message(frame: tuple[tuple[Any, ...], int, int, int]) -> DecodedSetpoint:
    """One frame of :func:`decode_setpoint_frames` as a :class:`DecodedSetpoint`."""
    values, sysid, compid, seq = frame
    m = DecodedSetpoint()
    for name, v in zip(_SP_WIRE_NAMES, values, strict=True):
        setattr(m, name, v)
    m._sys = sysid
    m._comp = compid
    m._seq = seq
    return m


def _decode_setpoints(data: bytes) -> tuple[list[Any], int]:
    """:func:`decode_setpoint_frames` as :class:`DecodedSetpoint` messages."""
    frames, off = decode_setpoint_frames(data)
    return [setpoint_message(f) for f in frames], off


class PeerParser:
    """The pymavlink codec of one remote peer, turning datagrams into messages.

    Parameters
    ----------
    counters : BadInputCounters
        Where to count what was ignored (shared by all peers of a vehicle).
    """

    def __init__(self, counters: BadInputCounters) -> None:
        self._mav = mav.MAVLink(None)
        self._mav.robust_parsing = True
        self.counters = counters

    def feed(self, datagram: bytes) -> list[mav.MAVLink_message]:
        """Parse one datagram; return its valid messages, count the rest."""
        c = self.counters
        p = self._mav
        out, off = _decode_setpoints(datagram)
        c.packets += len(out)
        rest = datagram[off:] if off else datagram
        msgs = (p.parse_buffer(rest) or []) if rest else []
        for m in msgs:
            if isinstance(m, mav.MAVLink_bad_data):
                reason = str(m.reason)
                if reason == "Bad prefix":
                    c.garbage_bytes += len(m.data)
                elif "CRC" in reason:
                    c.bad_crc += 1
                else:
                    c.malformed += 1
            elif isinstance(m, mav.MAVLink_unknown):
                c.unknown_id += 1
            else:
                c.packets += 1
                out.append(m)
        if p.buf_len() > 0:
            # A datagram ends every frame: the rest of this one never comes.
            c.truncated += 1
            p.buf = bytearray()
            p.buf_index = 0
            p.expected_length = mav.HEADER_LEN_V1 + 2
        return out
