"""The keyboard console of ``gcs-swarm fly``: one key makes the whole fleet hold, return or land.

Keys (read from a terminal on stdin, one at a time without Enter):

====  =====================================================================
h     fleet-wide hold (each autopilot's hold mode; then r, l or k)
r     fleet-wide return to launch, altitudes layered per vehicle
l     fleet-wide land where they are
k     kill: asks to confirm; ``K`` (shift-k) within 5 s force-disarms every vehicle
p, c  pause, continue the mission (the ground station holds the formation)
====  =====================================================================

:class:`KeyCommands` is the sans-IO part (a key and the time in, what to do out);
:func:`keyboard_console` reads the terminal (cbreak mode, restored on exit) and calls the
runner. Not a terminal (a pipe, a test, CI): nothing is read.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import sys
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from typing import Any

from ..errors import GcsSwarmError

__all__ = ["KILL_CONFIRM_S", "KeyCommands", "KeyOutcome", "keyboard_console"]

#: How long a kill waits for its confirming key [s].
KILL_CONFIRM_S = 5.0
_ACTIONS = {"h": "hold", "r": "rtl", "l": "land"}
HELP = "keys: h hold, r return, l land, k kill (K to confirm), p pause, c continue"


@dataclass(frozen=True, slots=True)
class KeyOutcome:
    """What a key asks for: a fleet action (``confirm`` for a kill), a runner command, or only a line."""

    action: str | None = None
    confirm: bool = False
    command: str | None = None
    message: str = ""


class KeyCommands:
    """Keys -> what to do (see the module); the kill's confirmation is timed by ``now_s`` [s]."""

    def __init__(self) -> None:
        self._kill_asked_s: float | None = None

    def feed(self, key: str, now_s: float) -> KeyOutcome:
        asked, self._kill_asked_s = self._kill_asked_s, None
        if key == "K":
            if asked is not None and now_s - asked <= KILL_CONFIRM_S:
                return KeyOutcome(action="kill", confirm=True, message="KILL: force-disarming every vehicle")
            return KeyOutcome(message="K confirms a kill: press k first")
        if key == "k":
            self._kill_asked_s = now_s
            return KeyOutcome(message=f"kill stops every motor (airborne vehicles fall): press K within "
                                      f"{KILL_CONFIRM_S:g} s to confirm, any other key to cancel")
        if asked is not None:
            return KeyOutcome(message="kill cancelled")
        if key in _ACTIONS:
            return KeyOutcome(action=_ACTIONS[key], message=f"fleet-wide {_ACTIONS[key]}")
        if key == "p":
            return KeyOutcome(command="pause", message="pause")
        if key == "c":
            return KeyOutcome(command="resume", message="continue")
        if key in ("?", "\n", " "):
            return KeyOutcome(message=HELP)
        return KeyOutcome()


def apply(runner: Any, outcome: KeyOutcome, message: Callable[[str], None]) -> None:
    """Carry ``outcome`` out on ``runner``; an error is said, never raised."""
    if outcome.message:
        message(f"gcs-swarm: {outcome.message}")
    try:
        if outcome.action is not None:
            runner.fleet_action(outcome.action, confirm=outcome.confirm)
        elif outcome.command is not None:
            getattr(runner, outcome.command)()
    except GcsSwarmError as exc:
        message(f"gcs-swarm: {exc}")


@contextlib.asynccontextmanager
async def keyboard_console(runner: Any, *, enabled: bool = True, stream: Any = None) -> AsyncIterator[None]:
    """Read keys from ``stream`` (default stdin) while the block runs, when it is a terminal."""
    stream = sys.stdin if stream is None else stream
    if not enabled or stream is None or not stream.isatty():
        yield
        return
    import termios
    import tty

    fd = stream.fileno()
    saved = termios.tcgetattr(fd)
    keys = KeyCommands()
    loop = asyncio.get_running_loop()
    message = runner.printer.message

    def on_key() -> None:
        data = os.read(fd, 32).decode("utf-8", "replace")
        for ch in data:
            apply(runner, keys.feed(ch, runner.clock.now()), message)

    tty.setcbreak(fd)
    loop.add_reader(fd, on_key)
    message(f"gcs-swarm: {HELP}")
    try:
        yield
    finally:
        loop.remove_reader(fd)
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)
