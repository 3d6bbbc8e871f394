"""MAVLink 2 frames of messages without arrays: pack, check and unpack with precomputed layouts.

A :class:`MessageLayout` holds what pymavlink's generated class says about one message (its
id, CRC_EXTRA, wire-order ``struct`` and field names), so that a frame is built or read with one
``struct`` call and one CRC instead of pymavlink's object, per-field loop and pure-Python CRC.
Only whole, unsigned MAVLink 2 frames are decoded; anything else (MAVLink 1, signed frames,
partial frames, garbage, other messages) is left to pymavlink by the caller (signed frames
checked by :mod:`.signing` become unsigned twins these decoders read). A leaf of the package:
signing builds on these layouts, and :mod:`.encoder` on both.

Frame layout: ``0xFD, len, incompat, compat, seq, sysid, compid, msgid (3 bytes LE)``, payload
(trailing zero bytes trimmed, at least one byte kept), CRC-16/MCRF4XX of bytes 1.. of the frame
and the message's CRC_EXTRA.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from .crc import crc16

__all__ = [
    "GCS_COMPONENT_ID",
    "GCS_SYSTEM_ID",
    "HEADER_LEN",
    "STX_V2",
    "MessageLayout",
    "WireMessage",
    "layout",
    "layouts",
    "scan",
    "scan_fields",
]

#: Our own identity on a link: system 255 is the conventional ground station, component 190 is
#: MAV_COMP_ID_MISSIONPLANNER (what autopilots expect from a GCS).
GCS_SYSTEM_ID = 255
GCS_COMPONENT_ID = 190

STX_V2 = 0xFD
HEADER_LEN = 10  # STX to the message id; the 2-byte CRC follows the payload
_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")


class WireMessage:
    """A message decoded by :func:`scan`: its fields as attributes and the header accessors of
    pymavlink's messages (``get_type()``, ``get_srcSystem()``, ``get_msgbuf()``, ...)."""

    _type = ""
    _id = -1
    _layout: MessageLayout

    def __init__(self, sysid: int, compid: int, seq: int, buf: bytes | None, names: Sequence[str],
                 values: Sequence[Any]) -> None:
        self.__dict__.update(zip(names, values, strict=True))
        self._sys = sysid
        self._comp = compid
        self._seq = seq
        self._buf = buf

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
        if self._buf is None:
            lay = self._layout
            self._buf = lay.pack([getattr(self, k) for k in lay.fieldnames], self._seq, self._sys, self._comp)
        return self._buf

    def __repr__(self) -> str:
        fields = {k: v for k, v in self.__dict__.items() if not k.startswith("_")}
        return f"{self._type} {fields}"


class MessageLayout:
    """The wire layout of one MAVLink message class without array fields.

    Parameters
    ----------
    cls : type
        pymavlink's generated class (``mavlink2.MAVLink_local_position_ned_message``).

    Attributes
    ----------
    name : str
        The message's name (``"LOCAL_POSITION_NED"``).
    msgid, crc_extra : int
        Its id and CRC_EXTRA.
    wire : struct.Struct
        The whole payload (extension fields included) in wire order.
    wire_names : tuple of str
        The field names in wire order (what :meth:`fields` returns).
    fieldnames : tuple of str
        The field names in the message definition's order (what :meth:`pack` takes).
    message_class : type
        The :class:`WireMessage` subclass :func:`scan` makes for it.
    """

    __slots__ = ("_extra", "_id_hi", "_id_lo", "_id_lo16", "_id_mid", "_order", "crc_extra", "fieldnames",
                 "message_class", "msgid", "name", "size", "wire", "wire_names")

    def __init__(self, cls: Any) -> None:
        if any(n > 1 for n in cls.array_lengths):
            raise ValueError(f"MessageLayout: {cls.msgname} has array fields; use pymavlink's encoder")
        self.name: str = cls.msgname
        self.msgid: int = cls.id
        self.crc_extra: int = cls.crc_extra
        self.wire = struct.Struct(cls.unpacker.format)
        self.size = self.wire.size
        self.fieldnames: tuple[str, ...] = tuple(cls.fieldnames)
        self.wire_names: tuple[str, ...] = tuple(cls.ordered_fieldnames)
        self._order = tuple(self.fieldnames.index(n) for n in self.wire_names)
        self._extra = bytes((self.crc_extra,))
        self._id_lo, self._id_mid, self._id_hi = self.msgid & 0xFF, (self.msgid >> 8) & 0xFF, self.msgid >> 16
        self._id_lo16 = self.msgid & 0xFFFF
        self.message_class: type[WireMessage] = type(
            f"Wire_{self.name}", (WireMessage,), {"_type": self.name, "_id": self.msgid, "_layout": self})

    def __repr__(self) -> str:
        return f"MessageLayout({self.name}, id={self.msgid}, {self.size} bytes)"

    def pack(self, values: Sequence[Any], seq: int, sysid: int, compid: int) -> bytes:
        """The MAVLink 2 frame of ``values`` (in :attr:`fieldnames` order) with these header
        fields: exactly the bytes pymavlink's ``msg.pack(mav)`` gives."""
        payload = self.wire.pack(*[values[j] for j in self._order]).rstrip(b"\0") or b"\0"
        body = _HEADER.pack(STX_V2, len(payload), 0, 0, seq & 0xFF, sysid, compid,
                            self._id_lo16, self._id_hi)[1:] + payload
        return b"\xfd" + body + _CRC.pack(crc16(body + self._extra))

    def frame_end(self, data: bytes, off: int = 0, *, whole_payload_only: bool = False) -> int:
        """Where the frame of this message starting at ``data[off]`` ends, or -1 unless it is
        a whole, unsigned MAVLink 2 frame of this id whose CRC checks.

        ``whole_payload_only``: also -1 for a payload longer than :attr:`size` (a newer
        dialect's extensions), for callers that read the frame as a fixed-size record.
        """
        n = len(data)
        if (n < off + 12 or data[off] != STX_V2 or data[off + 2] or data[off + 7] != self._id_lo
                or data[off + 8] != self._id_mid or data[off + 9] != self._id_hi):
            return -1
        plen = data[off + 1]
        end = off + 12 + plen
        if end > n or (whole_payload_only and plen > self.size):
            return -1
        if crc16(data[off + 1 : end - 2] + self._extra) != data[end - 2] | (data[end - 1] << 8):
            return -1
        return end

    def fields(self, data: bytes, off: int, end: int) -> tuple[Any, ...]:
        """The payload of the checked frame ``data[off:end]`` in :attr:`wire_names` order, as
        pymavlink decodes it: trimmed trailing zeros put back, unknown extensions cut off."""
        plen = end - off - 12
        if plen >= self.size:
            return self.wire.unpack_from(data, off + HEADER_LEN)
        return self.wire.unpack(data[off + HEADER_LEN : end - 2] + bytes(self.size - plen))

    def message(self, data: bytes, off: int, end: int) -> WireMessage:
        """The checked frame ``data[off:end]`` as a :class:`WireMessage`."""
        return self.message_class(data[off + 5], data[off + 6], data[off + 4], data[off:end],
                                  self.wire_names, self.fields(data, off, end))

    def message_of(self, fields: Sequence[Any], sysid: int, compid: int, seq: int) -> WireMessage:
        """A frame of :func:`scan_fields` as a :class:`WireMessage` (``get_msgbuf()`` frames it
        again when asked)."""
        return self.message_class(sysid, compid, seq, None, self.wire_names, fields)


_LAYOUTS: dict[int, MessageLayout] = {}


def layout(message: str | type) -> MessageLayout:
    """The (cached) layout of a message, by name (``"HEARTBEAT"``) or pymavlink class."""
    cls: Any = message
    if isinstance(message, str):
        cls = getattr(mavlink2, f"MAVLink_{message.lower()}_message", None)
        if cls is None:
            raise ValueError(f"layout: no MAVLink message named {message!r} in the ardupilotmega dialect")
    got = _LAYOUTS.get(cls.id)
    if got is None:
        got = _LAYOUTS[cls.id] = MessageLayout(cls)
    return got


def layouts(names: Iterable[str]) -> dict[int, MessageLayout]:
    """The layouts of ``names`` by message id, for :func:`scan`."""
    return {lay.msgid: lay for lay in map(layout, names)}


def scan(data: bytes, known: Mapping[int, MessageLayout]) -> tuple[list[WireMessage], int]:
    """Decode the whole, CRC-checked, unsigned MAVLink 2 frames of the ``known`` messages at the
    start of ``data``; stop at the first byte that is not one.

    Returns
    -------
    messages : list of WireMessage
        The frames decoded, in order.
    offset : int
        Where decoding stopped: ``data[offset:]`` (possibly empty) is for pymavlink, which
        decodes every other message and counts bad CRCs, garbage and truncation.
    """
    out: list[WireMessage] = []
    off = 0
    n = len(data)
    while off + 12 <= n and data[off] == STX_V2:
        lay = known.get(data[off + 7] | (data[off + 8] << 8) | (data[off + 9] << 16))
        if lay is None:
            break
        end = lay.frame_end(data, off)
        if end < 0:
            break
        out.append(lay.message(data, off, end))
        off = end
    return out, off


def scan_fields(data: bytes, lay: MessageLayout) -> tuple[list[tuple[tuple[Any, ...], int, int, int]], int]:
    """Like :func:`scan` for a run of one message, without message objects: each frame as
    ``(fields in wire order, sysid, compid, seq)``."""
    out: list[tuple[tuple[Any, ...], int, int, int]] = []
    off = 0
    frame_end, fields = lay.frame_end, lay.fields
    while (end := frame_end(data, off)) > 0:
        out.append((fields(data, off, end), data[off + 5], data[off + 6], data[off + 4]))
        off = end
    return out, off
