"""The MAVLink parameter protocol with one vehicle, sans-IO: PARAM_REQUEST_READ and PARAM_SET,
each confirmed by the PARAM_VALUE the vehicle answers with, and retried on silence.

    params = ParamProtocol(codec, target_system=1)
    op, frames = params.read("FS_GCS_ENABLE", now_s)         # PARAM_REQUEST_READ, to send
    events = params.receive(param_value_msg, now_s)           # ParamValue, then ParamFinished
    op, frames = params.set("FS_GCS_ENABLE", 5, now_s)        # PARAM_SET; the echo confirms it
    frames, events = params.poll(now_s)                       # retries; ParamFinished on give-up

The protocol (https://mavlink.io/en/services/parameter.html) has no acknowledgement other than
PARAM_VALUE: a read is answered with the value, a write with the value the parameter has
afterwards (the new one, or the old one when the vehicle refused it). So a write is confirmed
only by an echo of the value asked for; an echo of another value is resent once (it may be a
PARAM_VALUE that was already on its way) and, seen twice, is a refusal (``"REJECTED"``).
Silence is retried with a growing timeout, then ``"TIMEOUT"``.

PARAM_VALUE names no request, so an answer to an earlier frame of the same name (a read resent
on a slow link is answered once per send) can arrive while the next operation waits, with the
value from before a write. Each frame sent is remembered per name for ``late_s`` (default: the
longest wait for one answer; an answer later than that is taken for what waits now, as without
this), and each PARAM_VALUE is taken as the answer to the oldest one remembered. A write is not
judged by answers to frames sent before its first, and a read takes none to a frame sent before
the last write of its name began (an earlier read's answer is as good as its own), unless it
shows the value written: that confirms a write whenever it comes, and a read after a write. A
lost frame is thus waited for only while an answer differs from what was written. (On a host
too slow for 1,000 vehicles a read resent twice left two answers with the old value on their
way, and the write after it was judged REJECTED; a read-back could take the old value alike.)

Values travel in PARAM_VALUE's float ``param_value``: ArduPilot casts integers to float
(MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST), PX4 copies the integer's bytes into it
(PARAM_ENCODE_BYTEWISE); :attr:`ParamProtocol.bytewise` says which (the session sets it from
the autopilot). A write needs the parameter's MAV_PARAM_TYPE: the type of the last PARAM_VALUE
seen for it, so read a parameter before writing it (:meth:`FleetVehicle.set_param` does).

One operation per parameter name is in flight at a time; later ones wait behind it.
"""

from __future__ import annotations

import itertools
import math
import struct
from collections import deque
from dataclasses import dataclass
from typing import Any, Literal

from .codec import PeerCodec, mavlink2

__all__ = ["ParamFinished", "ParamOp", "ParamProtocol", "ParamValue", "decode_param_value",
           "encode_param_value"]

m2 = mavlink2
#: MAV_PARAM_TYPEs that hold integers (their values are encoded per :attr:`ParamProtocol.bytewise`).
INT_TYPES = frozenset({m2.MAV_PARAM_TYPE_UINT8, m2.MAV_PARAM_TYPE_INT8, m2.MAV_PARAM_TYPE_UINT16,
                       m2.MAV_PARAM_TYPE_INT16, m2.MAV_PARAM_TYPE_UINT32, m2.MAV_PARAM_TYPE_INT32})
_NAME_MAX = 16  # PARAM_VALUE.param_id: char[16], NUL-terminated only when shorter
_REJECT_AFTER = 2  # echoes of another value before a write counts as refused


def encode_param_value(value: float, param_type: int, *, bytewise: bool) -> float:
    """``param_value`` as sent for ``value`` of MAV_PARAM_TYPE ``param_type``."""
    if param_type in INT_TYPES:
        if not (math.isfinite(value) and value == int(value)):
            raise ValueError(f"an integer parameter needs an integer value, got {value!r}")
        if bytewise:
            return float(struct.unpack("<f", struct.pack("<i", int(value)))[0])
        return float(int(value))
    return float(value)


def decode_param_value(wire: float, param_type: int, *, bytewise: bool) -> float:
    """The value a received ``param_value`` of MAV_PARAM_TYPE ``param_type`` stands for."""
    if param_type in INT_TYPES and bytewise:
        return float(struct.unpack("<i", struct.pack("<f", wire))[0])
    return float(wire)


def _same(a: float, b: float) -> bool:
    """Equal as the vehicle stores them (float32)."""
    try:
        return struct.pack("<f", a) == struct.pack("<f", b)
    except OverflowError:
        return False


def _name(param_id: Any) -> str:
    if isinstance(param_id, bytes):
        param_id = param_id.decode("ascii", "replace")
    return str(param_id).split("\0", 1)[0]


@dataclass(frozen=True, slots=True)
class ParamValue:
    """PARAM_VALUE, decoded: ``value`` as the parameter holds it (integers as floats)."""

    name: str
    value: float
    param_type: int
    index: int
    count: int
    rx_time_s: float


@dataclass(frozen=True, slots=True)
class ParamFinished:
    """A parameter read or write reached its end.

    ``result``: ``"OK"``; ``"REJECTED"`` (a write answered with another value, ``value``);
    ``"TIMEOUT"`` (no PARAM_VALUE after every attempt). ``token`` is negative, so it never
    equals a :class:`~.commands.PendingCommand` token (one waiter table serves both).
    """

    token: int
    op: Literal["read", "set"]
    name: str
    result: str
    value: float | None
    requested: float | None
    attempts: int
    rx_time_s: float

    @property
    def ok(self) -> bool:
        return self.result == "OK"


@dataclass(slots=True)
class ParamOp:
    """One read or write in flight (``value``: the value to write; None for a read)."""

    token: int
    op: Literal["read", "set"]
    name: str
    value: float | None = None
    param_type: int | None = None
    attempts: int = 0
    deadline_s: float = -math.inf
    since_s: float = math.inf  # answers to frames sent before it are not this op's (set at its first send)
    written: float | None = None  # a value that finishes it from any answer: the value (last) written
    mismatches: int = 0
    result: str | None = None

    @property
    def done(self) -> bool:
        return self.result is not None


class ParamProtocol:
    """Parameter reads and writes to one vehicle (see the module docstring).

    Parameters
    ----------
    codec : PeerCodec
        Our encoder towards the vehicle (sequence numbers shared with the session's frames).
    target_system, target_component : int
        The vehicle.
    timeout_s, max_attempts, backoff, max_backoff : float, int, float, float
        First wait for PARAM_VALUE [s], sends before ``"TIMEOUT"``, growth of the wait per
        retry and its cap (as a multiple of ``timeout_s``).
    late_s : float, optional
        How long a frame sent may still be answered [s] (see the module docstring); default
        ``timeout_s * max_backoff``.

    Attributes
    ----------
    values : dict of str to ParamValue
        The latest PARAM_VALUE of every parameter seen.
    bytewise : bool
        PX4's integer encoding (see the module docstring); False (ArduPilot's) until set.
    """

    def __init__(self, codec: PeerCodec, *, target_system: int, target_component: int = 1,
                 timeout_s: float = 1.0, max_attempts: int = 5, backoff: float = 1.5,
                 max_backoff: float = 4.0, late_s: float | None = None) -> None:
        if not timeout_s > 0:
            raise ValueError(f"ParamProtocol: timeout_s must be > 0, got {timeout_s}")
        if max_attempts < 1:
            raise ValueError(f"ParamProtocol: max_attempts must be >= 1, got {max_attempts}")
        self.codec = codec
        self.target_system = target_system
        self.target_component = target_component
        self.timeout_s = timeout_s
        self.max_attempts = max_attempts
        self.backoff = max(1.0, backoff)
        self.max_backoff = max(1.0, max_backoff)
        self.late_s = timeout_s * self.max_backoff if late_s is None else late_s
        if not self.late_s >= 0:
            raise ValueError(f"ParamProtocol: late_s must be >= 0, got {late_s}")
        self.bytewise = False
        self.values: dict[str, ParamValue] = {}
        self._tokens = itertools.count(-1, -1)
        self._active: dict[str, ParamOp] = {}
        self._queued: dict[str, deque[ParamOp]] = {}
        self._sent: dict[str, deque[float]] = {}  # per name: when each frame not yet answered went out
        self._written: dict[str, tuple[float, float]] = {}  # per name: the last write's first send, value

    @property
    def busy(self) -> bool:
        """True while a read or write waits for its PARAM_VALUE."""
        return bool(self._active)

    # ------------------------------------------------------------------ operations
    def read(self, name: str, now_s: float) -> tuple[ParamOp, list[bytes]]:
        """PARAM_REQUEST_READ of ``name``; returns the operation and the frames to send now."""
        return self._start(ParamOp(next(self._tokens), "read", _check_name(name)), now_s)

    def set(self, name: str, value: float, now_s: float, *, param_type: int | None = None) -> tuple[ParamOp, list[bytes]]:
        """PARAM_SET ``name`` = ``value``, of ``param_type`` (default: the type of the last
        PARAM_VALUE seen for it). Raises ValueError without a type or for a bad value."""
        name = _check_name(name)
        if param_type is None:
            seen = self.values.get(name)
            if seen is None:
                raise ValueError(f"PARAM_SET {name}: its type is unknown (read it first)")
            param_type = seen.param_type
        value = float(value)
        encode_param_value(value, param_type, bytewise=self.bytewise)  # raises on a bad value
        return self._start(ParamOp(next(self._tokens), "set", name, value, param_type), now_s)

    def _start(self, op: ParamOp, now_s: float) -> tuple[ParamOp, list[bytes]]:
        if op.name in self._active:
            self._queued.setdefault(op.name, deque()).append(op)
            return op, []
        self._active[op.name] = op
        op.attempts = 1
        op.deadline_s = now_s + self.timeout_s
        return op, [self._send(op, now_s)]

    # ------------------------------------------------------------------ bytes in
    def receive(self, msg: Any, now_s: float) -> list[ParamValue | ParamFinished]:
        """Apply one PARAM_VALUE from the vehicle; returns the ParamValue and what it finished.
        Frames a mismatching echo asks to resend wait in the next :meth:`poll`."""
        name = _name(msg.param_id)
        ptype = int(msg.param_type)
        pv = ParamValue(name, decode_param_value(float(msg.param_value), ptype, bytewise=self.bytewise),
                        ptype, int(msg.param_index), int(msg.param_count), now_s)
        self.values[name] = pv
        events: list[ParamValue | ParamFinished] = [pv]
        answers = self._answered(name, now_s)
        op = self._active.get(name)
        if op is None or op.attempts == 0:
            return events
        if op.written is not None and _same(pv.value, op.written):
            events.append(self._finish(op, "OK", pv.value, now_s))
        elif answers < op.since_s:
            pass  # an answer to a frame from before op (or the last write): op's is still to come
        elif op.op == "read":
            events.append(self._finish(op, "OK", pv.value, now_s))
        else:
            op.mismatches += 1
            if op.mismatches >= _REJECT_AFTER or op.attempts >= self.max_attempts:
                events.append(self._finish(op, "REJECTED", pv.value, now_s))
            else:
                op.deadline_s = -math.inf  # resend at the next poll
        return events

    def _finish(self, op: ParamOp, result: str, value: float | None, now_s: float) -> ParamFinished:
        op.result = result
        self._advance(op.name)
        return ParamFinished(op.token, op.op, op.name, result, value, op.value, op.attempts, now_s)

    def _advance(self, name: str) -> None:
        """The active operation on ``name`` is over: the next one queued for it becomes active."""
        del self._active[name]
        queue = self._queued.get(name)
        if queue:
            self._active[name] = queue.popleft()
            if not queue:
                del self._queued[name]

    def cancel(self, op: ParamOp) -> bool:
        """Withdraw ``op`` (its waiter gave up): not sent again; the next one queued for its
        name goes out at the next :meth:`poll`. False if it had already finished."""
        if op.done:
            return False
        op.result = "CANCELLED"
        if self._active.get(op.name) is op:
            self._advance(op.name)
            return True
        queue = self._queued.get(op.name)
        if queue is not None and op in queue:
            queue.remove(op)
            if not queue:
                del self._queued[op.name]
            return True
        return False

    # ------------------------------------------------------------------ time passes
    def poll(self, now_s: float) -> tuple[list[bytes], list[ParamFinished]]:
        """Frames to (re)send now, and the operations that gave up (``"TIMEOUT"``)."""
        return self._due(now_s)

    def _due(self, now_s: float) -> tuple[list[bytes], list[ParamFinished]]:
        frames: list[bytes] = []
        failed: list[ParamFinished] = []
        for first in list(self._active.values()):
            op: ParamOp | None = first
            while op is not None and now_s >= op.deadline_s:
                if op.attempts >= self.max_attempts:
                    failed.append(self._finish(op, "TIMEOUT", None, now_s))
                    op = self._active.get(op.name)  # the next one queued for this name
                    continue
                op.attempts += 1
                op.deadline_s = now_s + self.timeout_s * min(self.backoff ** (op.attempts - 1), self.max_backoff)
                frames.append(self._send(op, now_s))
                break
        return frames, failed

    def _send(self, op: ParamOp, now_s: float) -> bytes:
        """``op``'s frame, remembered as sent at ``now_s``; at its first, what it may take."""
        if op.attempts == 1:
            if op.op == "set":
                assert op.value is not None
                op.since_s, op.written = self._written[op.name] = (now_s, op.value)
            else:
                op.since_s, op.written = self._written.get(op.name, (-math.inf, None))
        sent = self._sent.setdefault(op.name, deque())
        self._expire(sent, now_s)
        sent.append(now_s)
        return self._encode(op)

    def _answered(self, name: str, now_s: float) -> float:
        """When the frame a PARAM_VALUE of ``name`` at ``now_s`` answers went out: the oldest one
        sent within ``late_s`` and not yet answered; ``inf`` when none is (a value nobody asked
        for, or one whose request was forgotten: taken as an answer to what waits now)."""
        sent = self._sent.get(name)
        if not sent:
            return math.inf
        self._expire(sent, now_s)
        return sent.popleft() if sent else math.inf

    def _expire(self, sent: deque[float], now_s: float) -> None:
        while sent and sent[0] < now_s - self.late_s:
            sent.popleft()

    def _encode(self, op: ParamOp) -> bytes:
        c = self.codec.codec
        pid = op.name.encode("ascii")
        if op.op == "read":
            msg = c.param_request_read_encode(self.target_system, self.target_component, pid, -1)
        else:
            assert op.value is not None and op.param_type is not None
            wire = encode_param_value(op.value, op.param_type, bytewise=self.bytewise)
            msg = c.param_set_encode(self.target_system, self.target_component, pid, wire, op.param_type)
        return self.codec.pack(msg)


def _check_name(name: str) -> str:
    if not (isinstance(name, str) and 0 < len(name) <= _NAME_MAX and name.isascii() and "\0" not in name):
        raise ValueError(f"a parameter name is 1..{_NAME_MAX} ASCII characters, got {name!r}")
    return name
