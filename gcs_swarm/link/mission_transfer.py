"""The MAVLink mission protocol with one vehicle, sans-IO: upload and download of one list.

    xfer = MissionTransfer(codec, target_system=1)
    op, frames = xfer.upload(items, mission_type=MAV_MISSION_TYPE_FENCE, now_s=t)  # MISSION_COUNT
    frames = xfer.receive(msg, now_s)      # MISSION_REQUEST_INT -> MISSION_ITEM_INT, ..., MISSION_ACK
    frames = xfer.poll(now_s)              # resends on silence; op.result "TIMEOUT" at the end
    op, frames = xfer.download(mission_type=..., now_s=t)  # MISSION_REQUEST_LIST -> op.items

The protocol (https://mavlink.io/en/services/mission.html): an upload announces the count
(MISSION_COUNT); the vehicle asks for every item by its sequence number (MISSION_REQUEST_INT,
or the older MISSION_REQUEST) and ends with MISSION_ACK (MAV_MISSION_ACCEPTED or the error). A
download asks for the list (MISSION_REQUEST_LIST), is told the count (MISSION_COUNT), asks for
each item (MISSION_REQUEST_INT) and acknowledges the last. The side that waits resends its last
frame after ``timeout_s`` (growing by ``backoff``), at most ``max_attempts`` times, then gives up
with ``"TIMEOUT"``. One transfer at a time; it has no clock of its own.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

from .codec import PeerCodec, mavlink2

__all__ = ["MissionItem", "MissionOp", "MissionTransfer"]

m2 = mavlink2



@dataclass(frozen=True, slots=True)
class MissionItem:
    """One MISSION_ITEM_INT: command, frame, param1..4, x / y [degE7 for global frames], z."""

    command: int
    frame: int
    params: tuple[float, float, float, float]
    x: int
    y: int
    z: float = 0.0


@dataclass(slots=True)
class MissionOp:
    """A transfer in progress; ``result`` ``"OK"``, a MAV_MISSION_RESULT name or ``"TIMEOUT"``
    once it is over; ``items`` what a download received."""

    op: Literal["upload", "download"]
    mission_type: int
    items: list[MissionItem] = field(default_factory=list)
    count: int = -1
    attempts: int = 0
    deadline_s: float = math.inf
    last_frame: bytes = b""
    result: str | None = None

    @property
    def done(self) -> bool:
        return self.result is not None

    @property
    def ok(self) -> bool:
        return self.result == "OK"


class MissionTransfer:
    """Mission uploads and downloads with one vehicle (see the module docstring)."""

    def __init__(self, codec: PeerCodec, *, target_system: int, target_component: int = 1,
                 timeout_s: float = 1.0, max_attempts: int = 5, backoff: float = 1.5) -> None:
        self.codec = codec
        self.target_system = target_system
        self.target_component = target_component
        self.timeout_s = timeout_s
        self.max_attempts = max_attempts
        self.backoff = backoff
        self.op: MissionOp | None = None

    @property
    def busy(self) -> bool:
        return self.op is not None and not self.op.done

    def _start(self, op: MissionOp, frame: bytes, now_s: float) -> tuple[MissionOp, list[bytes]]:
        if self.busy:
            raise RuntimeError("MissionTransfer: one transfer at a time")
        self.op = op
        return op, [self._send(op, frame, now_s)]

    def _send(self, op: MissionOp, frame: bytes, now_s: float, *, fresh: bool = True) -> bytes:
        if fresh:
            op.attempts = 0
        op.attempts += 1
        op.last_frame = frame
        op.deadline_s = now_s + self.timeout_s * self.backoff ** (op.attempts - 1)
        return frame

    def upload(self, items: list[MissionItem], *, mission_type: int, now_s: float) -> tuple[MissionOp, list[bytes]]:
        """Start sending ``items`` as the list of ``mission_type``; returns the op and MISSION_COUNT."""
        op = MissionOp("upload", mission_type, list(items), len(items))
        c = self.codec
        frame = c.pack(c.codec.mission_count_encode(self.target_system, self.target_component, len(items),
                                                    mission_type))
        return self._start(op, frame, now_s)

    def download(self, *, mission_type: int, now_s: float) -> tuple[MissionOp, list[bytes]]:
        """Start reading the list of ``mission_type``; returns the op and MISSION_REQUEST_LIST."""
        op = MissionOp("download", mission_type)
        c = self.codec
        frame = c.pack(c.codec.mission_request_list_encode(self.target_system, self.target_component, mission_type))
        return self._start(op, frame, now_s)

    def poll(self, now_s: float) -> list[bytes]:
        """The resend that is due (or nothing); ends the op with ``"TIMEOUT"`` after the last try."""
        op = self.op
        if op is None or op.done or now_s < op.deadline_s:
            return []
        if op.attempts >= self.max_attempts:
            op.result = "TIMEOUT"
            return []
        return [self._send(op, op.last_frame, now_s, fresh=False)]

    def receive(self, msg: Any, now_s: float) -> list[bytes]:
        """Apply one MISSION_* message from the vehicle; returns the frames to send back."""
        op = self.op
        if op is None or op.done or getattr(msg, "mission_type", 0) != op.mission_type:
            return []
        kind = msg.get_type()
        c = self.codec
        ts, tc = self.target_system, self.target_component
        if op.op == "upload":
            if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
                if not 0 <= msg.seq < op.count:
                    return []
                it = op.items[msg.seq]
                frame = c.pack(c.codec.mission_item_int_encode(
                    ts, tc, msg.seq, it.frame, it.command, 0, 1, *it.params, it.x, it.y, it.z, op.mission_type))
                return [self._send(op, frame, now_s)]
            if kind == "MISSION_ACK":
                op.result = "OK" if msg.type == m2.MAV_MISSION_ACCEPTED else _result_name(msg.type)
            return []
        # download
        if kind == "MISSION_COUNT" and op.count < 0:
            op.count = int(msg.count)
            if op.count == 0:
                op.result = "OK"
                return [c.pack(c.codec.mission_ack_encode(ts, tc, m2.MAV_MISSION_ACCEPTED, op.mission_type))]
            return [self._send(op, c.pack(c.codec.mission_request_int_encode(ts, tc, 0, op.mission_type)), now_s)]
        if kind in ("MISSION_ITEM_INT", "MISSION_ITEM") and msg.seq == len(op.items):
            x, y = (msg.x, msg.y) if kind == "MISSION_ITEM_INT" else (round(msg.x * 1e7), round(msg.y * 1e7))
            op.items.append(MissionItem(int(msg.command), int(msg.frame),
                                        (float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4)),
                                        int(x), int(y), float(msg.z)))
            if len(op.items) == op.count:
                op.result = "OK"
                return [c.pack(c.codec.mission_ack_encode(ts, tc, m2.MAV_MISSION_ACCEPTED, op.mission_type))]
            frame = c.pack(c.codec.mission_request_int_encode(ts, tc, len(op.items), op.mission_type))
            return [self._send(op, frame, now_s)]
        if kind == "MISSION_ACK" and msg.type != m2.MAV_MISSION_ACCEPTED:
            op.result = _result_name(msg.type)
        return []


def _result_name(code: int) -> str:
    entry = m2.enums["MAV_MISSION_RESULT"].get(code)
    return entry.name if entry is not None else f"MAV_MISSION_RESULT {code}"
