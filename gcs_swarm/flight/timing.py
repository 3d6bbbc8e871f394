"""Mission time from the vehicles' clocks (pure: fleet time in, mission time out).

The ground station never uses its own clock for the mission: each vehicle's ``time_boot_ms``
is mapped onto ground-station time (:class:`gcs_swarm.link.VehicleClock`, TIMESYNC /
SYSTEM_TIME), and the *fleet time* is the median, over a few reference vehicles, of their
clocks aligned at the start. A simulator at speed-up K and real vehicles at wall-clock speed
therefore run the same code: the loop's tick period is ``1 / rate_hz`` seconds of fleet time.

:class:`MissionClock` turns fleet time into mission time, and implements pause (the mission
time stops), resume, slowing down (:meth:`MissionClock.retime`) and jumps (``next_stage``).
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
    """Mission time [s] as a function of fleet time [s], with pause, resume, slow-down and jumps.

    The mission time's rate ``r = d(mission time) / d(fleet time)`` is piecewise linear: it
    holds a value, or ramps from one value to another over ``ramp_s`` of fleet time. A resume
    ramps it from 0 to 1 (the mission's references, the leader's route, start again from rest as
    smoothly as they started the mission, instead of stepping from a standstill to cruise
    speed); :meth:`retime` ramps it to a slower (or back to the normal) rate, so that the whole
    mission is flown slower, every demand on the vehicles lower (the ground station's answer to
    vehicles that cannot follow). :meth:`rate` gives ``r`` and ``dr/dt`` for the controller.
    """

    def __init__(self) -> None:
        # the rate's last change: at fleet time t0 the mission time was m0 and the rate r0; it
        # ramps linearly to r1 over ramp_s (0: a step), then holds r1
        self._t0 = math.nan
        self._m0 = 0.0
        self._r0 = 1.0
        self._r1 = 1.0
        self._ramp_s = 0.0
        self._paused_at_s: float | None = None  # mission time frozen while paused
        self._resume_rate = 1.0  # the rate a resume ramps back to

    @property
    def started(self) -> bool:
        return math.isfinite(self._t0)

    @property
    def paused(self) -> bool:
        return self._paused_at_s is not None

    @property
    def target_rate(self) -> float:
        """The rate the clock runs at, or ramps to (1: normal; 0 while paused)."""
        return 0.0 if self.paused else self._r1

    def start(self, fleet_s: float, mission_s: float = 0.0) -> None:
        """Mission time ``mission_s`` is now (fleet time ``fleet_s``), at the normal rate."""
        if not math.isfinite(fleet_s):
            raise ValueError(f"MissionClock.start: fleet time must be finite, got {fleet_s!r}")
        self._set(fleet_s, mission_s, 1.0, 1.0, 0.0)
        self._paused_at_s = None
        self._resume_rate = 1.0

    def _set(self, fleet_s: float, mission_s: float, r0: float, r1: float, ramp_s: float) -> None:
        self._t0, self._m0, self._r0, self._r1, self._ramp_s = float(fleet_s), float(mission_s), r0, r1, ramp_s

    def _running(self, fleet_s: float) -> tuple[float, float, float]:
        """(mission time, rate, rate's derivative) at ``fleet_s`` while running."""
        u = max(fleet_s - self._t0, 0.0)
        r0, r1, T = self._r0, self._r1, self._ramp_s
        if T > 0 and u < T:
            slope = (r1 - r0) / T
            return self._m0 + r0 * u + 0.5 * slope * u * u, r0 + slope * u, slope
        if T > 0:
            return self._m0 + 0.5 * (r0 + r1) * T + r1 * (u - T), r1, 0.0
        return self._m0 + r1 * u, r1, 0.0

    def now(self, fleet_s: float) -> float:
        """Mission time at fleet time ``fleet_s`` (NaN before :meth:`start`)."""
        if self._paused_at_s is not None:
            return self._paused_at_s
        if not self.started:
            return math.nan
        return self._running(fleet_s)[0]

    def rate(self, fleet_s: float) -> tuple[float, float]:
        """``(r, dr/dt)``: the mission time's rate [mission s per fleet s] and its derivative
        [1/s] at fleet time ``fleet_s``: (0, 0) while paused, (1, 0) when running normally."""
        if self._paused_at_s is not None or not self.started:
            return (0.0, 0.0) if self._paused_at_s is not None else (1.0, 0.0)
        _, r, dr = self._running(fleet_s)
        return r, dr

    def pause(self, fleet_s: float) -> None:
        """Stop the mission time where it is (idempotent)."""
        if self._paused_at_s is None:
            self._paused_at_s = self.now(fleet_s)
            self._resume_rate = self._r1

    def resume(self, fleet_s: float, ramp_s: float = 0.0) -> None:
        """Run the mission time again from where it stopped; with ``ramp_s`` > 0 its rate
        ramps up from 0 to the rate it had (1 unless slowed) over that many seconds of fleet
        time (mission time then runs ``ramp_s / 2`` behind an unramped resume for good)."""
        if not (math.isfinite(ramp_s) and ramp_s >= 0):
            raise ValueError(f"MissionClock.resume: ramp_s must be >= 0, got {ramp_s!r}")
        if self._paused_at_s is not None:
            t_p = self._paused_at_s
            self._paused_at_s = None
            r = self._resume_rate
            self._set(fleet_s, t_p, 0.0 if ramp_s > 0 else r, r, ramp_s)

    def retime(self, fleet_s: float, rate: float, ramp_s: float = 0.0) -> None:
        """Ramp the mission time's rate to ``rate`` (in (0, 1]) over ``ramp_s`` of fleet time
        from now (kept for the resume while paused)."""
        if not (math.isfinite(rate) and 0.0 < rate <= 1.0 and math.isfinite(ramp_s) and ramp_s >= 0):
            raise ValueError(f"MissionClock.retime: rate within (0, 1] and ramp_s >= 0 required, got "
                             f"{rate!r}, {ramp_s!r}")
        if self._paused_at_s is not None:
            self._resume_rate = float(rate)
            return
        m, r, _ = self._running(fleet_s)
        self._set(fleet_s, m, r, float(rate), ramp_s)

    def jump(self, fleet_s: float, mission_s: float) -> None:
        """Set the mission time to ``mission_s`` now (kept paused if paused)."""
        if self._paused_at_s is not None:
            self._paused_at_s = mission_s
        else:
            _, r, _ = self._running(fleet_s)
            rest = max(0.0, self._ramp_s - (fleet_s - self._t0)) if self._ramp_s > 0 else 0.0
            self._set(fleet_s, mission_s, r, self._r1, rest)  # a ramp under way goes on
