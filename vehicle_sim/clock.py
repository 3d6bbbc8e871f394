"""The simulated clock: sim time runs ``speedup`` times faster than the wall clock."""

from __future__ import annotations

import time

__all__ = ["SimClock"]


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
