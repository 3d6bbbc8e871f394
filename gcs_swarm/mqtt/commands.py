"""Commands from ``<prefix>cmd`` and their answers on ``<prefix>cmd/ack`` (sans-IO).

A command is a UTF-8 JSON object (at most 64 KiB)::

    {"id": "op-17", "command": "pause"}                 # hold position
    {"id": "op-18", "command": "resume"}
    {"id": "op-19", "command": "abort", "action": "land"}   # or "rtl"; default "land"
    {"id": "op-20", "command": "next_stage"}
    {"id": "op-21", "command": "load_mission", "path": "missions/demo.yaml"}
    {"id": "op-22", "command": "hold"}      # fleet-wide: every vehicle into its autopilot's hold mode
    {"id": "op-23", "command": "return"}    # fleet-wide RTL, altitudes layered per vehicle
    {"id": "op-24", "command": "land"}      # fleet-wide land where they are
    {"id": "op-25", "command": "kill", "confirm": "kill"}   # force disarm: the motors stop

``id`` is any non-empty string (at most 128 characters) chosen by the sender, unique per
command; ``"v": 1`` may be given and must then be 1. Other fields are refused (a typo such as
``"acton"`` would otherwise be ignored silently). The answer, always with the request's id::

    {"v": 1, "time": ..., "id": "op-17", "command": "pause", "ok": true, "result": {...}}
    {"v": 1, "time": ..., "id": "op-99", "command": "hover", "ok": false,
     "error": "unknown command \\"hover\\" (expected one of: pause, resume, abort, next_stage, load_mission)"}

A malformed or unknown command is answered by the bridge itself and never reaches the ground
station. MQTT QoS 1 delivers at least once: a repeat of the same id with the same body within
:data:`DEDUP_WINDOW_S` is not run again (its ack is re-sent if there is one); the same id with a
different body is refused.
"""

from __future__ import annotations

import enum
import json
import math
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any, Literal

from ..errors import GcsSwarmError
from .payloads import SCHEMA_VERSION, dumps

__all__ = [
    "DEDUP_WINDOW_S",
    "FLEET_COMMANDS",
    "MAX_COMMAND_BYTES",
    "CommandBook",
    "CommandName",
    "CommandRejected",
    "SwarmCommand",
    "ack_payload",
    "parse_command",
]

MAX_COMMAND_BYTES = 65536
MAX_ID_CHARS = 128
DEDUP_WINDOW_S = 60.0


class CommandName(enum.StrEnum):
    """The commands the swarm accepts."""

    PAUSE = "pause"
    RESUME = "resume"
    ABORT = "abort"
    NEXT_STAGE = "next_stage"
    LOAD_MISSION = "load_mission"
    HOLD = "hold"
    RETURN = "return"
    LAND = "land"
    KILL = "kill"


_FIELDS: dict[CommandName, frozenset[str]] = {
    CommandName.PAUSE: frozenset(),
    CommandName.RESUME: frozenset(),
    CommandName.ABORT: frozenset({"action"}),
    CommandName.NEXT_STAGE: frozenset(),
    CommandName.LOAD_MISSION: frozenset({"path"}),
    CommandName.HOLD: frozenset(),
    CommandName.RETURN: frozenset(),
    CommandName.LAND: frozenset(),
    CommandName.KILL: frozenset({"confirm"}),
}
#: the fleet-wide actions (:meth:`gcs_swarm.live.MissionRunner.fleet_action`)
FLEET_COMMANDS = frozenset({CommandName.HOLD, CommandName.RETURN, CommandName.LAND, CommandName.KILL})
_COMMON = ("v", "id", "command")
AbortAction = Literal["land", "rtl"]


class CommandRejected(GcsSwarmError, ValueError):
    """A command payload the bridge refuses; the message is the ack's ``error``.

    Attributes
    ----------
    id : str or None
        The request's id, when it could be read.
    command : str or None
        The command name as sent, when it was a string (an unknown one too: the ack echoes it).
    """

    def __init__(self, message: str, *, id: str | None = None, command: str | None = None) -> None:
        super().__init__(message)
        self.id = id
        self.command = command


@dataclass(frozen=True)
class SwarmCommand:
    """A validated command for the ground station.

    Attributes
    ----------
    id : str
        The sender's request id (echoed in the ack).
    command : CommandName
    action : {"land", "rtl"} or None
        ``abort`` only: land where they are, or return to launch.
    path : str or None
        ``load_mission`` only: the mission file (as sent; not yet checked to exist).
    confirm : bool
        ``kill`` only: ``"confirm": "kill"`` was given (a kill without it is refused).
    received_s : float
        Bridge monotonic clock when it arrived [s].
    """

    id: str
    command: CommandName
    action: AbortAction | None = None
    path: str | None = None
    received_s: float = math.nan
    confirm: bool = False


def _type_name(v: Any) -> str:
    return {dict: "object", list: "array", str: "string", bool: "boolean", type(None): "null",
            int: "number", float: "number"}.get(type(v), type(v).__name__)


def parse_command(payload: bytes | bytearray | str, *, received_s: float = math.nan) -> SwarmCommand:
    """Validate one ``<prefix>cmd`` payload.

    Raises
    ------
    CommandRejected
        With a message naming the problem (``bad JSON at char 12: ...``, ``missing field "id"``,
        ``unknown command "x" ...``) and the id/command when they could be read.
    """
    if isinstance(payload, bytes | bytearray):
        if len(payload) > MAX_COMMAND_BYTES:
            raise CommandRejected(f"payload too large ({len(payload)} bytes, at most {MAX_COMMAND_BYTES})")
        try:
            text = bytes(payload).decode("utf-8")
        except UnicodeDecodeError as e:
            raise CommandRejected(f"payload is not UTF-8 text (bad byte at {e.start})") from None
    else:
        text = payload
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as e:
        raise CommandRejected(f"bad JSON at char {e.pos}: {e.msg}") from None
    if not isinstance(obj, dict):
        raise CommandRejected(f"a command must be a JSON object, got {_type_name(obj)}")
    raw_id = obj.get("id")
    cid = raw_id if isinstance(raw_id, str) and 0 < len(raw_id) <= MAX_ID_CHARS else None
    if "id" not in obj:
        raise CommandRejected('missing field "id"')
    if cid is None:
        if isinstance(raw_id, str):
            raise CommandRejected(f'field "id" must have 1..{MAX_ID_CHARS} characters, got {len(raw_id)}')
        raise CommandRejected(f'field "id" must be a string, got {_type_name(raw_id)} {json.dumps(raw_id)[:40]}')
    if "v" in obj and obj["v"] != SCHEMA_VERSION:
        raise CommandRejected(f'unsupported schema version "v": {json.dumps(obj["v"])[:20]} '
                              f"(this ground station speaks {SCHEMA_VERSION})", id=cid)
    if "command" not in obj:
        raise CommandRejected('missing field "command"', id=cid)
    raw = obj["command"]
    try:
        name = CommandName(raw)
    except ValueError:
        shown = json.dumps(raw)[:40]
        # the ack echoes the name as sent (a string), so that the sender sees which of its commands
        raise CommandRejected(f"unknown command {shown} (expected one of: "
                              f"{', '.join(c.value for c in CommandName)})", id=cid,
                              command=raw[:MAX_ID_CHARS] if isinstance(raw, str) else None) from None
    allowed = _FIELDS[name]
    extra = sorted(set(obj) - allowed - set(_COMMON))
    if extra:
        raise CommandRejected(f'unexpected field "{extra[0]}" for command "{name.value}" '
                              f"(allowed: {', '.join([*_COMMON[1:], *sorted(allowed)])})",
                              id=cid, command=name.value)
    action: AbortAction | None = None
    path: str | None = None
    if name is CommandName.ABORT:
        act = obj.get("action", "land")
        if act not in ("land", "rtl"):
            raise CommandRejected(f'field "action" must be "land" or "rtl", got {json.dumps(act)[:40]}',
                                  id=cid, command=name.value)
        action = act
    elif name is CommandName.LOAD_MISSION:
        if "path" not in obj:
            raise CommandRejected('missing field "path"', id=cid, command=name.value)
        p = obj["path"]
        if not isinstance(p, str) or not p.strip():
            raise CommandRejected(f'field "path" must be a non-empty string, got {json.dumps(p)[:40]}',
                                  id=cid, command=name.value)
        path = p
    elif name is CommandName.KILL and obj.get("confirm") != "kill":
        raise CommandRejected('kill stops every motor (an airborne vehicle falls): give "confirm": "kill"',
                              id=cid, command=name.value)
    return SwarmCommand(id=cid, command=name, action=action, path=path, received_s=received_s,
                        confirm=name is CommandName.KILL)


def ack_payload(id: str | None, command: str | None, *, ok: bool, time_s: float,
                result: Any = None, error: str | None = None) -> bytes:
    """The ``<prefix>cmd/ack`` payload (``result`` when ok, ``error`` otherwise)."""
    body: dict[str, Any] = {"v": SCHEMA_VERSION, "time": round(time_s, 3), "id": id,
                            "command": command, "ok": ok}
    if ok:
        body["result"] = result if result is not None else {}
    else:
        body["error"] = error or "failed"
    return dumps(body, where="ack result")


@dataclass
class _Entry:
    body: bytes
    t_s: float
    ack: bytes | None = None


class CommandBook:
    """Recent command ids: spots QoS 1 redeliveries and id reuse (sans-IO, clock passed in).

    ``check`` returns ``"new"`` (run it), ``"pending"`` (a repeat of one not yet answered:
    ignore), or the stored ack bytes (a repeat of an answered one: send them again); it raises
    :class:`CommandRejected` when the id was used for a different body.
    """

    def __init__(self, window_s: float = DEDUP_WINDOW_S, max_ids: int = 1024) -> None:
        self.window_s = window_s
        self.max_ids = max_ids
        self._ids: OrderedDict[str, _Entry] = OrderedDict()

    def _expire(self, now_s: float) -> None:
        while self._ids:
            key, entry = next(iter(self._ids.items()))
            if now_s - entry.t_s <= self.window_s and len(self._ids) <= self.max_ids:
                break
            del self._ids[key]

    def check(self, cid: str, body: bytes, now_s: float) -> str | bytes:
        self._expire(now_s)
        entry = self._ids.get(cid)
        if entry is None:
            self._ids[cid] = _Entry(bytes(body), now_s)
            return "new"
        if entry.body != body:
            raise CommandRejected(f'id "{cid}" was already used for another command in the last '
                                  f"{self.window_s:g} s (use a new id per command)", id=cid)
        return entry.ack if entry.ack is not None else "pending"

    def forget(self, cid: str) -> None:
        """Drop ``cid`` (a command refused before it ran may be sent again with the same id)."""
        self._ids.pop(cid, None)

    def answered(self, cid: str, ack: bytes) -> None:
        entry = self._ids.get(cid)
        if entry is not None:
            entry.ack = ack
