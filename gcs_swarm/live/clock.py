"""The ground station's own clock, injected: monotonic seconds from whoever runs the loop.

The runner and the fleet link read time only through a :class:`Clock`. Live, that is the
running asyncio loop's clock (:class:`LoopClock`: ``loop.time()``, monotonic), so every
timeout, sleep and stamp agrees with the loop's timers. Tests inject a :class:`ManualClock`
(and an event loop whose ``time()`` reads it) to fly whole missions in simulated time.
(Mission time is another thing: it comes from the vehicles' clocks, :mod:`.timing`.)
"""

from __future__ import annotations

import asyncio
import math
from typing import Protocol, runtime_checkable

__all__ = ["Clock", "LoopClock", "ManualClock"]


@runtime_checkable
class Clock(Protocol):
    """Anything with ``now() -> float``: monotonic seconds [s, ground-station time]."""

    def now(self) -> float: ...


class LoopClock:
    """The running asyncio event loop's time [s] (``loop.time()``, monotonic)."""

    def now(self) -> float:
        return asyncio.get_running_loop().time()


class ManualClock:
    """A clock that moves only when told to (tests, simulated time)."""

    def __init__(self, start_s: float = 0.0) -> None:
        if not math.isfinite(start_s):
            raise ValueError(f"ManualClock: start_s must be finite, got {start_s!r}")
        self._now = float(start_s)

    def now(self) -> float:
        return self._now

    def advance(self, seconds: float) -> None:
        """Move the clock ``seconds`` [s] (>= 0) forward."""
        if not (math.isfinite(seconds) and seconds >= 0):
            raise ValueError(f"ManualClock.advance: seconds must be finite and >= 0, got {seconds!r}")
        self._now += seconds
