"""The sans-IO core of a fleet: fixed-rate physics plus the autopilots that are due.

:class:`FleetEngine` owns sim time. :meth:`FleetEngine.advance` steps the vectorised physics at
the fixed rate up to a sim time and calls ``emit(index, bytes, t)`` with what each due autopilot
broadcasts; :meth:`FleetEngine.receive` hands a datagram to one autopilot at the current sim
time. :class:`~vehicle_sim.fleet.SimFleet` drives it from the wall clock and sockets; tests
drive it directly, in memory and deterministically.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable, Sequence

import numpy as np

from .autopilot import Autopilot
from .state import FleetState

__all__ = ["FleetEngine"]

Emit = Callable[[int, bytes, float], None]


class FleetEngine:
    """Physics at ``1 / dt_s`` Hz for ``state`` and service of its ``autopilots``.

    Parameters
    ----------
    state : FleetState
    autopilots : sequence of Autopilot
        ``autopilots[i].index == i``.
    dt_s : float
        Physics step [sim s].
    """

    def __init__(self, state: FleetState, autopilots: Sequence[Autopilot], dt_s: float) -> None:
        if not dt_s > 0:
            raise ValueError(f"FleetEngine: dt_s must be > 0, got {dt_s!r}")
        self.state = state
        self.autopilots = list(autopilots)
        self.dt_s = float(dt_s)
        self.t_s = 0.0
        self._steps = 0
        self.after_step: Callable[[float], None] | None = None

    def service(self, emit: Emit) -> None:
        """Call every autopilot whose wake time has come (at the current sim time)."""
        t = self.t_s
        wake = self.state.wake_s
        if wake.min() > t + 1e-9:
            return
        aps = self.autopilots
        due = np.flatnonzero(wake <= t + 1e-9).tolist()
        self.state.prepare_snapshot(t, due)  # telemetry rows of these vehicles only
        for i in due:
            out = aps[i].step(t)
            if out:
                emit(i, out, t)

    def advance(self, until_s: float, emit: Emit) -> int:
        """Step physics and autopilots until sim time ``until_s``; return the number of steps."""
        n = 0
        dt = self.dt_s
        while (self._steps + 1) * dt <= until_s + 1e-9:
            self.state.step(dt)
            self._steps += 1
            self.t_s = self._steps * dt  # no drift from repeated addition
            self.service(emit)
            if self.after_step is not None:
                self.after_step(self.t_s)
            n += 1
        return n

    def receive(self, i: int, data: bytes, peer: Hashable = None) -> bytes:
        """Give ``data`` from ``peer`` to vehicle ``i`` now; return its reply bytes."""
        return self.autopilots[i].receive(data, self.t_s, peer)
