"""The live runner's phases and the transitions between them (a declarative table, like h11's).

::

    connecting -> preparing -> takeoff -> formup -> mission -> landing -> done
                      |           |          |      (mission: another one loaded)
                      +-----------+----------+--> landing  (an operator's abort)
                      |                      ^
                      +--> takeover ---------+  (an airborne fleet taken over: fly --resume)
    any phase but done -> failed

:class:`PhaseMachine` holds the current phase and refuses a transition the table does not
list with a :class:`PhaseError` naming both phases and the legal ones.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Literal

from ..errors import FlightError

__all__ = ["TRANSITIONS", "Phase", "PhaseError", "PhaseMachine"]

Phase = Literal["connecting", "preparing", "takeoff", "takeover", "formup", "mission", "landing", "done", "failed"]

#: phase -> the phases it may go to
TRANSITIONS: Mapping[Phase, frozenset[Phase]] = {
    "connecting": frozenset({"preparing", "failed"}),
    "preparing": frozenset({"takeoff", "takeover", "landing", "failed"}),
    "takeoff": frozenset({"formup", "landing", "failed"}),
    "takeover": frozenset({"formup", "landing", "failed"}),
    "formup": frozenset({"mission", "landing", "failed"}),
    "mission": frozenset({"mission", "landing", "failed"}),  # mission -> mission: the next one loaded
    "landing": frozenset({"done", "failed"}),
    "done": frozenset(),
    "failed": frozenset(),
}


class PhaseError(FlightError):
    """A transition the table does not allow (a bug in the runner, not a vehicle's fault)."""


class PhaseMachine:
    """The current phase, changed only along :data:`TRANSITIONS`."""

    def __init__(self, initial: Phase = "connecting") -> None:
        if initial not in TRANSITIONS:
            raise PhaseError(f"unknown phase {initial!r}; phases are {', '.join(TRANSITIONS)}")
        self._phase: Phase = initial

    @property
    def phase(self) -> Phase:
        return self._phase

    def go(self, to: Phase) -> None:
        """Enter ``to``; raises :class:`PhaseError` if the table has no ``phase -> to``."""
        allowed = TRANSITIONS[self._phase]
        if to not in allowed:
            legal = ", ".join(sorted(allowed)) or "none (it is final)"
            raise PhaseError(f"illegal phase transition {self._phase} -> {to}; from {self._phase}: {legal}")
        self._phase = to
