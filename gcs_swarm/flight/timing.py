"""Mission time from the vehicles' clocks (pure: fleet time in, mission time out).

The ground station never uses its own clock for the mission: each vehicle's ``time_boot_ms``
is mapped onto ground-station time (:class:`gcs_swarm.link.VehicleClock`, TIMESYNC /
SYSTEM_TIME), and the *fleet time* is the median, over a few reference vehicles, of their
clocks aligned at the start. A simulator at speed-up K and real vehicles at wall-clock speed
therefore run the same code: the loop's tick period is ``1 / rate_hz`` seconds of fleet time.

:class:`MissionClock` turns fleet time into mission time, and implements pause (the mission
time stops), resume and jumps (``next_stage``).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["FleetTime", "MissionClock"]


class FleetTime:
    """Median of a few vehicles' clocks, aligned on the first: one time base for the fleet.

    Parameters
    ----------
    vehicle_times_s : array_like, shape (M,)
        The reference vehicles' clocks [s since each one's boot] at one instant; vehicles boot
        at different times, so each is shifted to read like the first.
    """

    def __init__(self, vehicle_times_s: ArrayLike) -> None:
        t = np.asarray(vehicle_times_s, dtype=np.float64)
        if t.ndim != 1 or t.size == 0:
            raise ValueError(f"FleetTime: need a 1-D array of vehicle times, got shape {t.shape}")
        ok = np.isfinite(t)
        if not ok.any():
            raise ValueError("FleetTime: no reference vehicle has a synchronised clock")
        ref = t[np.flatnonzero(ok)[0]]
        self.offset_s = np.where(ok, t - ref, np.nan)
        self._last = -math.inf

    def __call__(self, vehicle_times_s: ArrayLike) -> float:
        """The fleet time [s] from the reference vehicles' clocks now (NaN entries are skipped).

        Never decreases: when a clock estimate is corrected backwards (a simulator that fell
        behind slows its clock), the fleet time waits for it instead of running back.
        """
        t = np.asarray(vehicle_times_s, dtype=np.float64) - self.offset_s
        t = t[np.isfinite(t)]
        if not t.size:
            return self._last if math.isfinite(self._last) else math.nan
        self._last = max(self._last, float(np.median(t)))
        return self._last


class MissionClock:
    """Mission time [s] as a function of fleet time [s], with pause, resume and jumps.

    A resume may *ramp*: the mission time's rate ``r = d(mission time) / d(fleet time)`` grows
    linearly from 0 to 1 over ``ramp_s``, so the mission's references (the leader's route)
    start again from rest as smoothly as they started the mission, instead of stepping from a
    standstill to cruise speed. :meth:`rate` gives ``r`` and ``dr/dt`` for the controller.
    """

    def __init__(self) -> None:
        self._origin_s = math.nan  # fleet time at mission time 0 (after any ramp)
        self._paused_at_s: float | None = None  # mission time frozen while paused
        self._ramp: tuple[float, float, float] | None = None  # (fleet s, mission s, ramp s)

    @property
    def started(self) -> bool:
        return math.isfinite(self._origin_s)

    @property
    def paused(self) -> bool:
        return self._paused_at_s is not None

    def start(self, fleet_s: float, mission_s: float = 0.0) -> None:
        """Mission time ``mission_s`` is now (fleet time ``fleet_s``)."""
        if not math.isfinite(fleet_s):
            raise ValueError(f"MissionClock.start: fleet time must be finite, got {fleet_s!r}")
        self._origin_s = fleet_s - mission_s
        self._paused_at_s = None
        self._ramp = None

    def now(self, fleet_s: float) -> float:
        """Mission time at fleet time ``fleet_s`` (NaN before :meth:`start`)."""
        if self._paused_at_s is not None:
            return self._paused_at_s
        u = self._in_ramp(fleet_s)
        if u is not None:
            assert self._ramp is not None
            return self._ramp[1] + u * u / (2.0 * self._ramp[2])
        return fleet_s - self._origin_s

    def _in_ramp(self, fleet_s: float) -> float | None:
        """Fleet seconds since the ramp began (>= 0), or None outside a ramp."""
        ramp = self._ramp
        if ramp is None or fleet_s - ramp[0] >= ramp[2]:
            return None
        return max(fleet_s - ramp[0], 0.0)

    def rate(self, fleet_s: float) -> tuple[float, float]:
        """``(r, dr/dt)``: the mission time's rate [mission s per fleet s] and its derivative
        [1/s] at fleet time ``fleet_s``: (0, 0) while paused, (1, 0) when running normally."""
        if self._paused_at_s is not None:
            return 0.0, 0.0
        u = self._in_ramp(fleet_s)
        if u is not None:
            assert self._ramp is not None
            return u / self._ramp[2], 1.0 / self._ramp[2]
        return 1.0, 0.0

    def pause(self, fleet_s: float) -> None:
        """Stop the mission time where it is (idempotent)."""
        if self._paused_at_s is None:
            self._paused_at_s = self.now(fleet_s)
            self._ramp = None

    def resume(self, fleet_s: float, ramp_s: float = 0.0) -> None:
        """Run the mission time again from where it stopped; with ``ramp_s`` > 0 its rate
        ramps up from 0 to 1 over that many seconds of fleet time (mission time then runs
        ``ramp_s / 2`` behind an unramped resume for good)."""
        if not (math.isfinite(ramp_s) and ramp_s >= 0):
            raise ValueError(f"MissionClock.resume: ramp_s must be >= 0, got {ramp_s!r}")
        if self._paused_at_s is not None:
            t_p = self._paused_at_s
            self.start(fleet_s + 0.5 * ramp_s, t_p)
            if ramp_s > 0:
                self._ramp = (fleet_s, t_p, ramp_s)

    def jump(self, fleet_s: float, mission_s: float) -> None:
        """Set the mission time to ``mission_s`` now (kept paused if paused)."""
        if self._paused_at_s is not None:
            self._paused_at_s = mission_s
        else:
            self.start(fleet_s, mission_s)
