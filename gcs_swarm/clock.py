"""The ground station's clock: the one module of ``gcs_swarm`` that reads the host's time.

One clock per side (issue 21). This is the ground station's: every part of it (the runner, the
fleet link, the MQTT bridge, the web view, the status line) reads time through these names,
and none imports :mod:`time` or asks the event loop itself (``tests/test_clocks.py``):

* :func:`monotonic_s` [s, ground-station time]: timeouts, rates, ages; the default of every
  ``clock=`` parameter. The runner injects a :class:`Clock` instead: live, the running asyncio
  loop's (:class:`LoopClock`, monotonic), so every timeout, sleep and stamp agrees with the
  loop's timers; tests inject a :class:`ManualClock` (and an event loop whose ``time()`` reads
  it) to fly whole missions in simulated time.
* :func:`wall_s` [s since the Unix epoch]: only where a timestamp leaves the ground station
  (MQTT and web payloads, the tlog, MAVLink signing's timestamps).
* :func:`cpu_cost_s` [s, ``perf_counter``]: only to measure what a computation cost (the
  offline flight's speed, the kernel's share), never to time the flight.

The vehicles' side keeps its own: each vehicle's clock as the ground station estimates it
(:class:`gcs_swarm.link.VehicleClock`, fed with ground-station times from here) and the fleet
and mission time made of them (:mod:`gcs_swarm.flight.timing`): pure, no reading of the host's
time. The simulator's clock is :mod:`vehicle_sim.clock`. This module imports nothing of the
project, so every layer, :mod:`gcs_swarm.wire` included, may use it.
"""

from __future__ import annotations

import asyncio
import math
import time
from typing import Protocol, runtime_checkable

__all__ = ["Clock", "LoopClock", "ManualClock", "cpu_cost_s", "loop_s", "monotonic_s", "wall_s"]


def monotonic_s() -> float:
    """Monotonic ground-station time [s] (``time.monotonic``)."""
    return time.monotonic()


def wall_s() -> float:
    """Wall-clock time [s since the Unix epoch] (``time.time``), for timestamps that leave."""
    return time.time()


def cpu_cost_s() -> float:
    """A high-resolution counter [s] (``time.perf_counter``) to measure what a computation cost."""
    return time.perf_counter()


@runtime_checkable
class Clock(Protocol):
    """Anything with ``now() -> float``: monotonic seconds [s, ground-station time]."""

    def now(self) -> float: ...


class LoopClock:
    """The running asyncio event loop's time [s] (``loop.time()``, monotonic)."""

    def now(self) -> float:
        return asyncio.get_running_loop().time()


def loop_s() -> float:
    """The running asyncio event loop's time [s] (what its timers and ``asyncio.timeout`` use)."""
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
