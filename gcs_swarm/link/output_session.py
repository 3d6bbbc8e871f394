"""One MAVLink output, sans-IO: what goes out to the observer, and what it may ask (h11's shape).

    session = OutputSession(spec, vehicles=lambda: cached, cache=frame_cache)
    data = session.outgoing(split_frames(datagram), datagram, now_s)   # to the observer, or None
    replies, routes = session.receive_data(datagram_from_observer, now_s)

**Out.** Every frame the fleet sends goes out as it was received (a signed frame with its
signature: signing is kept end to end, the observer checks it with the vehicle's key), unless
the output's system-id filter (``sysids=``) leaves its sender out or its rate limit (``rate=``,
or the message interval the observer asked for) drops it: at most ``rate`` frames a second of
each message type of each vehicle, in ground-station time.

**In.** What the observer sends never reaches the fleet unless the output is ``rw``:

* reads are answered here, from the ground station's cache (:mod:`.output_cache`), never
  fanned out: PARAM_REQUEST_LIST / PARAM_REQUEST_READ (the parameters the ground station has
  read, with the vehicle's own index and count, as in its PARAM_VALUEs the output forwards: an
  observer sees which it lacks, and asks for those in vain), MISSION_REQUEST_LIST (MISSION_COUNT 0: the swarm flies by setpoints,
  no mission is uploaded), MAV_CMD_REQUEST_MESSAGE, REQUEST_AUTOPILOT_CAPABILITIES,
  REQUEST_PROTOCOL_VERSION, GET_HOME_POSITION (the latest such frame, as received), and
  MAV_CMD_SET_MESSAGE_INTERVAL, which sets this output's rate of that message (the fleet's
  stream rates are the controller's: an observer never changes them); REQUEST_DATA_STREAM is
  kept here alike. Answers made here are unsigned and carry the vehicle's system id;
* the observer's HEARTBEAT, TIMESYNC, SYSTEM_TIME, PING, MISSION_ACK and the like stay here:
  forwarded, an observer's HEARTBEAT would keep the vehicles' GCS-loss failsafe from seeing this
  ground station die; reads the cache cannot answer (mission items, MAVLink FTP, logs) are
  dropped, counted as unanswered (sent on with ``rw``);
* everything else is a command or a write. Read-only (the default), it is refused and counted
  by name, answered where MAVLink has an answer: COMMAND_ACK MAV_RESULT_DENIED for
  COMMAND_LONG / COMMAND_INT, MISSION_ACK MAV_MISSION_DENIED for mission writes, the unchanged
  PARAM_VALUE for PARAM_SET (the parameter protocol's refusal). With ``rw`` it goes to the
  addressed vehicle(s) within the filter as it was received, with the observer's own system id
  (the vehicle's COMMAND_ACK comes back through the output like any frame); an observer using
  the ground station's own system id is refused (both would take the vehicle's answers for
  theirs), SETUP_SIGNING is always refused (only ``gcs-swarm keys`` provisions keys), and so are
  setpoints (SET_POSITION_TARGET_*, SET_ATTITUDE_TARGET): the swarm streams its own to every
  vehicle it flies, and two streams would take turns at the vehicle's controller unseen (a mode
  change takes a vehicle out of the swarm, as a pilot does).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from .codec import GCS_COMPONENT_ID, GCS_SYSTEM_ID, make_codec, mavlink2
from .output_cache import CachedVehicle, FrameCache, RawFrame
from .output_spec import OutputSpec
from .params import ParamValue, encode_param_value

__all__ = ["OutputCounters", "OutputSession"]

m2 = mavlink2
_LOCAL = frozenset({"HEARTBEAT", "TIMESYNC", "SYSTEM_TIME", "PING", "RADIO_STATUS", "RADIO", "STATUSTEXT",
                    "MISSION_ACK", "BAD_DATA", "UNKNOWN"})
#: reads the cache cannot answer: dropped read-only (counted unanswered), sent on with ``rw``
_READS_NOT_CACHED = frozenset({"MISSION_REQUEST", "MISSION_REQUEST_INT", "PARAM_EXT_REQUEST_LIST",
                               "PARAM_EXT_REQUEST_READ", "LOG_REQUEST_LIST", "LOG_REQUEST_DATA",
                               "FILE_TRANSFER_PROTOCOL"})
_MISSION_WRITES = frozenset({"MISSION_COUNT", "MISSION_ITEM", "MISSION_ITEM_INT", "MISSION_CLEAR_ALL",
                             "MISSION_WRITE_PARTIAL_LIST", "MISSION_SET_CURRENT"})
#: setpoints: the swarm streams its own to every vehicle it flies, and two streams would take
#: turns at the vehicle's controller (refused from an ``rw`` output too)
_SETPOINTS = frozenset({"SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT", "SET_ATTITUDE_TARGET"})
#: commands that only ask for a message: answered from the cache (message id: which one)
_REQUESTS = {m2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: m2.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
             m2.MAV_CMD_REQUEST_PROTOCOL_VERSION: 300,  # PROTOCOL_VERSION (not in pymavlink's dialects)
             m2.MAV_CMD_GET_HOME_POSITION: m2.MAVLINK_MSG_ID_HOME_POSITION}
_RATE_SLACK = 0.1  # a frame up to this fraction of a period early still passes (arrival jitter)


@dataclass
class OutputCounters:
    """What one output did (the summary's ``live.outputs``).

    Attributes
    ----------
    frames : int
        Datagrams sent to the observer (the fleet's frames forwarded, and the answers).
    forwarded : int
        Fleet frames forwarded.
    filtered, rate_dropped : int
        Fleet frames left out by the system-id filter, by the rate limit.
    answered : int
        Read requests answered from the cache (one per request).
    unanswered : int
        Reads the cache cannot answer (a parameter never read; not asked of the fleet).
    kept_local : int
        Observer frames kept here by rule (its HEARTBEAT, REQUEST_DATA_STREAM, ...).
    refused : dict of str to int
        Commands and writes refused, by name (``COMMAND_LONG:MAV_CMD_COMPONENT_ARM_DISARM``).
    routed : int
        Frames sent on to the fleet (``rw``), one per vehicle.
    """

    frames: int = 0
    forwarded: int = 0
    filtered: int = 0
    rate_dropped: int = 0
    answered: int = 0
    unanswered: int = 0
    kept_local: int = 0
    refused: dict[str, int] = field(default_factory=dict)
    routed: int = 0

    @property
    def refused_total(self) -> int:
        return sum(self.refused.values())

    def as_dict(self) -> dict[str, Any]:
        return {"frames": self.frames, "forwarded": self.forwarded, "filtered": self.filtered,
                "rate_dropped": self.rate_dropped, "answered": self.answered, "unanswered": self.unanswered,
                "kept_local": self.kept_local, "refused": dict(self.refused), "routed": self.routed}


def _command_name(cmd: int) -> str:
    entry = m2.enums["MAV_CMD"].get(cmd)
    return entry.name if entry is not None else str(cmd)


def _param_name(param_id: Any) -> str:
    text = param_id.decode("ascii", "replace") if isinstance(param_id, bytes) else str(param_id)
    return text.split("\0", 1)[0]


class OutputSession:
    """One output's filter, rate limit and answers (see the module).

    Parameters
    ----------
    spec : OutputSpec
    vehicles : callable () -> sequence of CachedVehicle
        The fleet as known now (empty before discovery).
    cache : FrameCache
        The fleet's latest frames (shared by every output).
    gcs_system, gcs_component : int
        Our own ids (an ``rw`` observer must not use our system id; broadcast answers carry them).
    """

    def __init__(self, spec: OutputSpec, *, vehicles: Callable[[], Sequence[CachedVehicle]], cache: FrameCache,
                 gcs_system: int = GCS_SYSTEM_ID, gcs_component: int = GCS_COMPONENT_ID) -> None:
        self.spec = spec
        self.vehicles = vehicles
        self.cache = cache
        self.gcs = (gcs_system, gcs_component)
        self.counters = OutputCounters()
        #: rate caps the observer set per message id [Hz] (0: that message is off)
        self.intervals_hz: dict[int, float] = {}
        self._next_s: dict[tuple[int, int, int], float] = {}
        self._parser = make_codec()
        self._encoders: dict[tuple[int, int], Any] = {}

    # ------------------------------------------------------------------ the fleet -> the observer
    def outgoing(self, frames: Sequence[RawFrame], datagram: bytes, now_s: float) -> bytes | None:
        """What of a fleet datagram (``frames``: :func:`~.output_cache.split_frames` of it) goes
        to the observer at ``now_s`` [s]: the datagram itself when all of it does, else the
        frames kept joined; None when nothing does."""
        spec = self.spec
        if spec.sysids is None and spec.rate_hz is None and not self.intervals_hz:
            self.counters.forwarded += len(frames)
            return datagram
        kept: list[bytes] = []
        c = self.counters
        for frame, sysid, compid, msgid in frames:
            if msgid >= 0 and not spec.allows(sysid):
                c.filtered += 1
            elif msgid >= 0 and not self._rate_ok(sysid, compid, msgid, now_s):
                c.rate_dropped += 1
            else:
                kept.append(frame)
        c.forwarded += len(kept)
        if len(kept) == len(frames):
            return datagram
        return b"".join(kept) if kept else None

    def _rate_ok(self, sysid: int, compid: int, msgid: int, now_s: float) -> bool:
        rate = self.spec.rate_hz
        asked = self.intervals_hz.get(msgid)
        if asked is not None:
            if asked <= 0:
                return False
            rate = asked if rate is None else min(rate, asked)
        if rate is None:
            return True
        period = 1.0 / rate
        key = (sysid, compid, msgid)
        due = self._next_s.get(key, -1e300)
        if now_s < due - _RATE_SLACK * period:
            return False
        self._next_s[key] = max(due, now_s) + period
        return True

    # ------------------------------------------------------------------ the observer -> us
    def receive_data(self, data: bytes, now_s: float) -> tuple[list[bytes], list[tuple[int, bytes]]]:
        """One datagram from the observer: the frames to answer it with, and (``rw``) the frames
        to send on as (vehicle system id, frame as received)."""
        replies: list[bytes] = []
        routes: list[tuple[int, bytes]] = []
        try:
            msgs = self._parser.parse_buffer(data) or []
        except Exception:  # robust_parsing should prevent it; an observer must never stop the fleet
            self._parser = make_codec()
            msgs = []
        for msg in msgs:
            self._receive(msg, replies, routes)
        return replies, routes

    def _addressed(self, msg: Any) -> list[CachedVehicle]:
        target = getattr(msg, "target_system", 0)
        return [v for v in self.vehicles() if (target == 0 or v.sysid == target) and self.spec.allows(v.sysid)]

    def _receive(self, msg: Any, replies: list[bytes], routes: list[tuple[int, bytes]]) -> None:
        kind = msg.get_type()
        c = self.counters
        if kind in _LOCAL or kind == "REQUEST_DATA_STREAM":
            c.kept_local += 1
            return
        if kind == "PARAM_REQUEST_LIST":
            self._answer(replies, [self._param_value(v, pv) for v in self._addressed(msg) for pv in v.param_list()],
                         any_vehicle=True)
            return
        if kind == "PARAM_REQUEST_READ":
            self._answer(replies, [f for v in self._addressed(msg) if (f := self._param_read(v, msg))])
            return
        if kind == "MISSION_REQUEST_LIST":
            self._answer(replies, [self._encode(v, "mission_count_encode", msg.get_srcSystem(), msg.get_srcComponent(),
                                                0, getattr(msg, "mission_type", 0)) for v in self._addressed(msg)])
            return
        if kind in ("COMMAND_LONG", "COMMAND_INT") and self._command_read(msg, replies):
            return
        if kind in _READS_NOT_CACHED and not self.spec.rw:
            c.unanswered += 1
            return
        name = f"{kind}:{_command_name(msg.command)}" if kind in ("COMMAND_LONG", "COMMAND_INT") else kind
        if self.spec.rw and kind in _SETPOINTS:
            name += " (the swarm streams this vehicle's setpoints: take it out of GUIDED / OFFBOARD first)"
        elif self.spec.rw and kind != "SETUP_SIGNING" and msg.get_srcSystem() != self.gcs[0]:
            targets = self._addressed(msg) if hasattr(msg, "target_system") else []
            if targets:
                frame = msg.get_msgbuf()
                routes.extend((v.sysid, frame) for v in targets)
                c.routed += len(targets)
                return
            name += " (no vehicle of this output addressed)"
        elif self.spec.rw and msg.get_srcSystem() == self.gcs[0]:
            name += f" (source system {self.gcs[0]} is this ground station's own)"
        c.refused[name] = c.refused.get(name, 0) + 1
        replies.extend(self._refusal(msg, kind))

    # ------------------------------------------------------------------ answers
    def _answer(self, replies: list[bytes], frames: list[bytes], *, any_vehicle: bool = False) -> None:
        if frames or any_vehicle:
            self.counters.answered += 1
            replies.extend(frames)
        else:
            self.counters.unanswered += 1

    def _encoder(self, sysid: int, compid: int) -> Any:
        enc = self._encoders.get((sysid, compid))
        if enc is None:
            enc = self._encoders[(sysid, compid)] = make_codec(sysid, compid)
        return enc

    def _encode(self, v: CachedVehicle | None, method: str, *args: Any) -> bytes:
        sysid, compid = (v.sysid, v.compid) if v is not None else self.gcs
        enc = self._encoder(sysid, compid)
        return bytes(getattr(enc, method)(*args).pack(enc))

    def _param_value(self, v: CachedVehicle, pv: ParamValue) -> bytes:
        """PARAM_VALUE of ``pv`` as the vehicle sent it last (its index and count: the same
        numbering as its own PARAM_VALUEs, which the output forwards too)."""
        wire = encode_param_value(pv.value, pv.param_type, bytewise=v.bytewise)
        return self._encode(v, "param_value_encode", pv.name.encode("ascii"), wire, pv.param_type, pv.count,
                            pv.index)

    def _param_read(self, v: CachedVehicle, msg: Any) -> bytes | None:
        if msg.param_index >= 0:
            pv = next((p for p in v.params.values() if p.index == msg.param_index), None)
        else:
            pv = v.params.get(_param_name(msg.param_id))
        return None if pv is None else self._param_value(v, pv)

    def _ack(self, v: CachedVehicle | None, msg: Any, result: int) -> bytes:
        return self._encode(v, "command_ack_encode", msg.command, result, 0, 0, msg.get_srcSystem(),
                            msg.get_srcComponent())

    def _command_read(self, msg: Any, replies: list[bytes]) -> bool:
        """A command that only reads or sets this output's rates: answered here (True)."""
        cmd = msg.command
        if cmd == m2.MAV_CMD_SET_MESSAGE_INTERVAL:
            msgid, interval_us = int(msg.param1), float(msg.param2)
            if interval_us == 0:
                self.intervals_hz.pop(msgid, None)  # the default: as the fleet sends it
            else:
                self.intervals_hz[msgid] = 0.0 if interval_us < 0 else 1e6 / interval_us
            self.counters.answered += 1
            targets: list[CachedVehicle | None] = [*self._addressed(msg)] or [None]
            replies.extend(self._ack(v, msg, m2.MAV_RESULT_ACCEPTED) for v in targets)
            return True
        if cmd == m2.MAV_CMD_REQUEST_MESSAGE:
            msgid = int(msg.param1)
        elif cmd in _REQUESTS:
            msgid = _REQUESTS[cmd]
        else:
            return False
        answered = False
        for v in self._addressed(msg):
            frame = self.cache.latest(v.sysid, msgid)
            replies.append(self._ack(v, msg, m2.MAV_RESULT_ACCEPTED if frame else
                                     m2.MAV_RESULT_TEMPORARILY_REJECTED))
            if frame:
                replies.append(frame)
                answered = True
        if answered:
            self.counters.answered += 1
        else:
            self.counters.unanswered += 1
        return True

    def _refusal(self, msg: Any, kind: str) -> list[bytes]:
        """MAVLink's answer to a refused command or write, from each vehicle addressed."""
        targets: Sequence[CachedVehicle | None] = (self._addressed(msg) if hasattr(msg, "target_system")
                                                   else []) or [None]
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            return [self._ack(v, msg, m2.MAV_RESULT_DENIED) for v in targets]
        if kind in _MISSION_WRITES:
            return [self._encode(v, "mission_ack_encode", msg.get_srcSystem(), msg.get_srcComponent(),
                                 m2.MAV_MISSION_DENIED, getattr(msg, "mission_type", 0)) for v in targets]
        if kind == "PARAM_SET":  # the value it keeps: the parameter protocol's "no"
            kept = [(v, v.params.get(_param_name(msg.param_id))) for v in targets if v is not None]
            return [self._param_value(v, pv) for v, pv in kept if pv is not None]
        return []
