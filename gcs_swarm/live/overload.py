"""Whether the ground station keeps up with its own control loop (pure; the caller passes time).

The swarm controller is a closed loop through the ground station: when its host is so busy that
the loop runs a fraction of its control frames, or flies on telemetry seconds old, the commands
come too late for the law and the separation guard alike. Measured on real ArduCopter SITL (ten
instances on two cores, with another fleet's benchmark on them): the loop ran 17 % of its frames
(setpoints at 3.5 Hz instead of 20) with the telemetry 1.7 s late, and quick_demo flew apart
(deadline errors 23-151 m, two vehicles 0.99 m apart against a 2 m radius). No setpoint scheme
can fly a swarm like that; the autopilots' own modes can hold or land it.

:class:`OverloadWatch` is told, once per control frame, the wall-clock and fleet times and how
many setpoints the median flying vehicle has had so far. Over the last ``window_s`` of wall time
(a full window) it compares the setpoints each vehicle got per second of fleet time with the
control rate, and says the loop is overloaded below ``min_rate_fraction`` of it. Setpoints per
*vehicle* second are what the law and the guard fly on, whatever the cause of the shortfall: a
ground station that computes too slowly, one that skips frames, one that waits on a socket.
(Counting skipped frames instead stopped a healthy PX4 flight: a lockstep PX4 SIH that stalls
and catches up moves the fleet clock in jumps that look like skipped frames; there the vehicles
still got 13 setpoints per vehicle second.) The telemetry's age is only reported
(:attr:`OverloadWatch.lag_s`), not judged: a lockstep PX4 SIH that stalls makes it look 0.5 s
old for seconds of a healthy flight (seven_real, 18.9 setpoints per vehicle second; a version
that stopped at a median of 0.5 s over the window stopped that flight). Ten ArduCopter SITL at
speed-up 4 that ran at 1.7 on two cores kept the ground station at 20 Hz on telemetry 1.0 s old
(p50) and flew two vehicles 0.53 m apart: a simulator that cannot keep its speed-up is not
caught here (a real autopilot runs at its own rate; the start-up's round trip check catches a
slow link). The threshold is far from a healthy loop on a loaded machine and far below what
flying needs.
"""

from __future__ import annotations

import math
from collections import deque

__all__ = ["OverloadWatch"]


class OverloadWatch:
    """The overload verdict of one control loop (see the module docstring).

    Parameters
    ----------
    window_s : float
        Wall-clock window [s] judged at once (a shorter stall never trips it).
    min_run_fraction : float
        Fewer frames run than this fraction of those due is an overload.
    max_lag_s : float
        A median telemetry lag [s, vehicle time] above this is an overload.
    """

    def __init__(self, rate_hz: float, *, window_s: float = 3.0, min_rate_fraction: float = 0.25,
                 min_fleet_s: float = 0.5) -> None:
        if not (rate_hz > 0 and window_s > 0 and 0 < min_rate_fraction <= 1 and min_fleet_s > 0):
            raise ValueError(f"OverloadWatch: rate_hz {rate_hz!r}, window_s {window_s!r}, min_rate_fraction "
                             f"{min_rate_fraction!r}, min_fleet_s {min_fleet_s!r} out of range")
        self.rate_hz = float(rate_hz)
        self.window_s = float(window_s)
        self.min_rate_fraction = float(min_rate_fraction)
        self.min_fleet_s = float(min_fleet_s)
        self._rows: deque[tuple[float, float, float, float]] = deque()  # (wall, fleet, setpoints, lag)
        #: setpoints per vehicle second over the last window, as a fraction of the rate
        self.rate_fraction = 1.0
        #: the median telemetry lag over the last window [s] (reported, not judged)
        self.lag_s = math.nan

    def reset(self) -> None:
        """Forget the window (the loop stopped and starts again: a new phase)."""
        self._rows.clear()
        self.rate_fraction = 1.0
        self.lag_s = math.nan

    def update(self, wall_s: float, fleet_s: float, setpoints: float, lag_s: float = math.nan) -> str | None:
        """A control frame at ``wall_s`` [s, wall clock] and ``fleet_s`` [s, fleet time]; the
        median flying vehicle has had ``setpoints`` so far; ``lag_s`` the fleet's telemetry lag
        [s] then (NaN: unknown). Returns a sentence naming the overload, or None while the loop
        keeps up."""
        rows = self._rows
        rows.append((wall_s, fleet_s, setpoints, lag_s))
        while len(rows) > 1 and wall_s - rows[1][0] >= self.window_s:
            rows.popleft()  # keep the newest row at least window_s old as the window's start
        w0, f0, s0, _ = rows[0]
        if wall_s - w0 < self.window_s or fleet_s - f0 < self.min_fleet_s:
            return None  # not a full window yet
        self.rate_fraction = (setpoints - s0) / (fleet_s - f0) / self.rate_hz
        lags = sorted(r[3] for r in rows if math.isfinite(r[3]))
        self.lag_s = lags[len(lags) // 2] if lags else math.nan
        if self.rate_fraction < self.min_rate_fraction:
            return (f"the ground station cannot keep up with its control loop: its vehicles got "
                    f"{self.rate_fraction * self.rate_hz:.1f} setpoints per second of their own time over the last "
                    f"{self.window_s:g} s of ours, against {self.rate_hz:g} Hz (another process on its cores?)")
        return None
