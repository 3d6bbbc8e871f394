"""COMMAND_LONG with state: match COMMAND_ACKs to what we sent, retry on silence, give up.

MAVLink's COMMAND_ACK names only the command id, so at most one command per id can be in
flight to a vehicle; later commands with the same id (several SET_MESSAGE_INTERVALs, say)
wait in a queue behind it. Each retry raises the ``confirmation`` field, as the protocol asks.
MAV_RESULT_IN_PROGRESS stops the retries and extends the deadline until the final ACK.

Sans-IO: the tracker never sends; it tells the session which commands to (re)encode, and the
caller passes ``now_s`` in.
"""

from __future__ import annotations

import itertools
import math
from collections import deque
from dataclasses import dataclass

from .codec import mavlink2

__all__ = ["CommandTracker", "PendingCommand", "command_name", "result_name"]

_RESULT_NAMES = {k: v.name for k, v in mavlink2.enums["MAV_RESULT"].items()}
_CMD_NAMES = {k: v.name for k, v in mavlink2.enums["MAV_CMD"].items()}
_IN_PROGRESS = mavlink2.MAV_RESULT_IN_PROGRESS


def result_name(result: int) -> str:
    """``MAV_RESULT_ACCEPTED`` etc. for a MAV_RESULT value."""
    return _RESULT_NAMES.get(result, f"MAV_RESULT({result})")


def command_name(command: int) -> str:
    """``MAV_CMD_COMPONENT_ARM_DISARM`` etc. for a MAV_CMD value."""
    return _CMD_NAMES.get(command, f"MAV_CMD({command})")


@dataclass(slots=True)
class PendingCommand:
    """One COMMAND_LONG we track.

    Attributes
    ----------
    token : int
        Unique handle (per tracker) to match the :class:`~.events.CommandFinished` event.
    command : int
        MAV_CMD value; ``name`` is its name.
    params : tuple of 7 floats
        param1..param7.
    attempts : int
        Times sent so far (the next confirmation value).
    deadline_s : float
        When the current attempt times out (ground-station time).
    in_progress : bool
        The vehicle answered MAV_RESULT_IN_PROGRESS and is still working on it.
    result : str or None
        Final MAV_RESULT name, ``"TIMEOUT"``, or None while pending.
    started_s : float
        When it was created (ground-station time), set by the session.
    """

    token: int
    command: int
    name: str
    params: tuple[float, float, float, float, float, float, float]
    attempts: int = 0
    deadline_s: float = math.inf
    in_progress: bool = False
    result: str | None = None
    started_s: float = -math.inf

    @property
    def done(self) -> bool:
        return self.result is not None


class CommandTracker:
    """The commands in flight to one vehicle.

    Parameters
    ----------
    timeout_s : float
        Wait this long for the first ACK before resending.
    backoff : float
        Each further attempt waits ``backoff`` times longer (2: 1 s, 2 s, 4 s), so a busy link
        or a swamped vehicle is not buried under retries.
    max_backoff : float
        The growth stops at ``max_backoff`` times ``timeout_s`` (4: 1, 2, 4, 4, 4 s), so a
        command with many attempts on a lossy link still ends in bounded time.
    max_attempts : int
        Give up (result ``"TIMEOUT"``) after this many unanswered sends (K).
    in_progress_timeout_s : float
        After MAV_RESULT_IN_PROGRESS, wait this long for the final ACK.
    """

    def __init__(self, *, timeout_s: float = 1.0, max_attempts: int = 3, backoff: float = 2.0,
                 max_backoff: float = 4.0, in_progress_timeout_s: float = 30.0) -> None:
        if timeout_s <= 0:
            raise ValueError(f"CommandTracker: timeout_s must be > 0, got {timeout_s}")
        if max_attempts < 1:
            raise ValueError(f"CommandTracker: max_attempts must be >= 1, got {max_attempts}")
        if backoff < 1.0:
            raise ValueError(f"CommandTracker: backoff must be >= 1, got {backoff}")
        self.timeout_s = timeout_s
        self.backoff = backoff
        self.max_backoff = max(1.0, max_backoff)
        self.max_attempts = max_attempts
        self.in_progress_timeout_s = in_progress_timeout_s
        self._tokens = itertools.count(1)
        self._active: dict[int, PendingCommand] = {}
        self._queued: dict[int, deque[PendingCommand]] = {}

    def __len__(self) -> int:
        return len(self._active) + sum(len(q) for q in self._queued.values())

    @property
    def busy(self) -> bool:
        """True while a command is in flight (a queued one waits for the one in flight)."""
        return bool(self._active)

    def start(self, command: int, params: tuple[float, ...]) -> PendingCommand:
        """Track a new command; it is sent at the next :meth:`due` (at once unless queued)."""
        p = tuple(float(x) for x in params) + (0.0,) * (7 - len(params))
        if len(p) != 7:
            raise ValueError(f"{command_name(command)}: at most 7 params, got {len(params)}")
        pending = PendingCommand(next(self._tokens), command, command_name(command), p)
        if command in self._active:
            self._queued.setdefault(command, deque()).append(pending)
        else:
            pending.deadline_s = -math.inf  # due now
            self._active[command] = pending
        return pending

    def due(self, now_s: float) -> tuple[list[PendingCommand], list[PendingCommand]]:
        """Commands to send now, and commands that just gave up.

        Returns
        -------
        send : list of PendingCommand
            To encode with ``confirmation = attempts - 1`` (``attempts`` already counts this send).
        failed : list of PendingCommand
            Finished with ``result == "TIMEOUT"``.
        """
        send: list[PendingCommand] = []
        failed: list[PendingCommand] = []
        for command, pending in list(self._active.items()):
            if now_s < pending.deadline_s:
                continue
            if pending.in_progress or pending.attempts >= self.max_attempts:
                pending.result = "TIMEOUT"
                failed.append(pending)
                nxt = self._advance(command)
                if nxt is None:
                    continue
                pending = nxt
            pending.attempts += 1
            pending.deadline_s = now_s + self.timeout_s * min(self.backoff ** (pending.attempts - 1),
                                                              self.max_backoff)
            send.append(pending)
        return send, failed

    def on_ack(self, command: int, result: int, now_s: float) -> PendingCommand | None:
        """Apply a COMMAND_ACK; return the command it finished, if any."""
        pending = self._active.get(command)
        if pending is None or pending.attempts == 0:
            return None  # not ours (another GCS's, or a duplicate ACK of a finished command)
        if result == _IN_PROGRESS:
            pending.in_progress = True
            pending.deadline_s = now_s + self.in_progress_timeout_s
            return None
        pending.result = result_name(result)
        nxt = self._advance(command)
        if nxt is not None:
            nxt.deadline_s = -math.inf
        return pending

    def _advance(self, command: int) -> PendingCommand | None:
        del self._active[command]
        queue = self._queued.get(command)
        if not queue:
            return None
        nxt = queue.popleft()
        if not queue:
            del self._queued[command]
        self._active[command] = nxt
        return nxt

    def cancel(self, pending: PendingCommand, reason: str = "CANCELLED") -> bool:
        """Withdraw ``pending`` (its waiter gave up): it is not sent again, and the next command
        queued behind it is due at once. False if it had already finished."""
        if pending.done:
            return False
        pending.result = reason
        if self._active.get(pending.command) is pending:
            nxt = self._advance(pending.command)
            if nxt is not None:
                nxt.deadline_s = -math.inf
            return True
        queue = self._queued.get(pending.command)
        if queue is not None and pending in queue:
            queue.remove(pending)
            if not queue:
                del self._queued[pending.command]
            return True
        return False

    def cancel_all(self, reason: str) -> list[PendingCommand]:
        """Finish every command with ``result = reason`` (link lost, vehicle rebooted)."""
        out = list(self._active.values())
        for q in self._queued.values():
            out.extend(q)
        for pending in out:
            pending.result = reason
        self._active.clear()
        self._queued.clear()
        return out
