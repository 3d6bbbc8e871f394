"""The simulator's clock: the one module of ``vehicle_sim`` that reads the host's time.

Sim time runs ``speedup`` times faster than the wall clock (:class:`SimClock`); the rest of the
simulator reads the host's time through :func:`monotonic_s`, :func:`loop_s` and :func:`wall_s` here
(``tests/test_clocks.py``). The ground station's side has its own, :mod:`gcs_swarm.clock`."""

from __future__ import annotations

import asyncio
import time

__all__ = ["SimClock", "loop_s", "monotonic_s", "wall_s"]


def monotonic_s() -> float:
    """Monotonic host time [s] (``time.monotonic``)."""
    return time.monotonic()


def loop_s() -> float:
    """The running asyncio event loop's time [s] (what its timers use)."""
    return asyncio.get_running_loop().time()


def wall_s() -> float:
    """Wall-clock time [s since the Unix epoch] (``time.time``)."""
    return time.time()


class SimClock:
    """Simulated seconds since the fleet booted, driven by the monotonic wall clock.

    Parameters
    ----------
    speedup : float
        Simulated seconds per wall second (> 0).
    """

    def __init__(self, speedup: float = 1.0) -> None:
        if not (speedup > 0 and speedup < float("inf")):
            raise ValueError(f"SimClock: speedup must be a positive number, got {speedup!r}")
        self.speedup = float(speedup)
        self._wall0 = time.monotonic()
        self._sim0 = 0.0
        self.unix_at_boot_s = time.time()

    def now(self) -> float:
        """Sim time [s] the wall clock asks for now."""
        return self._sim0 + (time.monotonic() - self._wall0) * self.speedup

    def rebase(self, sim_s: float) -> None:
        """Declare that sim time ``sim_s`` is *now* (used when the simulator fell behind).

        The lost wall time is simply not simulated, as a real lockstep SITL would slow down.
        """
        self._wall0 = time.monotonic()
        self._sim0 = sim_s

    def wall_delay(self, sim_dt_s: float) -> float:
        """Wall seconds that ``sim_dt_s`` simulated seconds take."""
        return sim_dt_s / self.speedup
