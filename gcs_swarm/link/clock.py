"""Map a vehicle's boot clock (``time_boot_ms``) onto the ground station's time base.

A vehicle's clock may run at another rate than ours: a simulator at speed-up ``K`` advances
its ``time_boot_ms`` ``K`` times faster than the wall clock, a real autopilot at rate 1. The
estimate is a line ``vehicle_s = offset + rate * (gcs_s - ref_s)``.

A timestamp can only be older than the vehicle's clock at reception, never newer, so the
samples that arrived fastest bound the line from below (the lower envelope of the latency):

* the **offset** takes the fastest recent sample, ``max(v_i - rate * (t_i - ref))``;
* the **rate** is the slope between two fast samples far apart: an *anchor* (the fastest of
  the first second, re-anchored every ``rebase_s``) and the fastest recent one. Its error is
  (latency jitter of two fast samples) / span, so it keeps improving as the span grows
  (a least-squares fit over a short window is used only during the first ``min_span_s``).
  A least-squares slope through jittery receive times would be off by several percent over
  a few seconds on a busy ground station, and every percent is 10 ms of age error a second.

TIMESYNC replies enter at the midpoint of their round trip. So the same ground-station code
runs a fleet simulated at speed-up 20 and real vehicles. No clock of its own: every call takes
``gcs_s`` / ``now_s`` from the caller.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

__all__ = ["VehicleClock"]


class VehicleClock:
    """Estimate of one vehicle's clock [s since its boot] as a function of ground-station time [s].

    Parameters
    ----------
    window_s : float
        Ground-station seconds of recent samples kept for the offset.
    min_interval_s : float
        Samples closer than this (ground-station time) to the previous one are ignored, which
        bounds the cost at high telemetry rates.
    min_span_s : float
        Span from the anchor needed before the envelope slope replaces the least-squares one.
    anchor_s : float
        The anchor is the fastest sample of this first stretch of ground-station time.
    rebase_s : float
        Move the anchor to a recent fast sample after this long (follows slow rate changes,
        e.g. a simulator that fell behind its speed-up).
    nominal_rate : float
        Rate assumed before there is any span at all (1.0: a real vehicle).
    reboot_jump_s : float
        A timestamp this far behind the estimate means the vehicle rebooted: samples are reset.
    """

    def __init__(self, *, window_s: float = 2.0, min_interval_s: float = 0.1, min_span_s: float = 2.0,
                 anchor_s: float = 1.0, rebase_s: float = 120.0, nominal_rate: float = 1.0,
                 reboot_jump_s: float = 2.0) -> None:
        self._window_s = window_s
        self._min_interval_s = min_interval_s
        self._min_span_s = min_span_s
        self._anchor_s = anchor_s
        self._rebase_s = rebase_s
        self._nominal_rate = nominal_rate
        self._reboot_jump_s = reboot_jump_s
        # Refresh the envelope slope every 0.5 s, or every 5 % of the span once that is longer
        # (its error is jitter / span, so a refresh moves it less and less; at 1,000 vehicles
        # each refresh costs ~15 us, 2-3 % of a core at 0.5 s).
        self._rate_period_s = 0.5
        self._rate_period_frac = 0.05
        #: A sample before this ground-station time [s] that is not below :attr:`reboot_below_s`
        #: is ignored by :meth:`add_sample` (too soon after the last one): a caller with many
        #: samples may skip the call (the fleet's hot path does).
        self.next_sample_s = -math.inf
        #: A vehicle time [s] below this is a reboot (the clock went back ``reboot_jump_s``).
        self.reboot_below_s = -math.inf
        # the window's samples, ground-station and vehicle times [s] in two deques of floats
        # (not of tuples: 1,000 vehicles would keep ~20,000 young tuples for the collector)
        self._win_t: deque[float] = deque()
        self._win_v: deque[float] = deque()
        self.reboots = 0
        self._table: Any = None
        self._row = 0
        self.reset()

    def bind(self, table: Any, row: int) -> None:
        """Publish the fit into ``table[row] = (offset, rate, ref)`` whenever it changes.

        ``table`` is an (N, 3) float array shared by a fleet, so that every vehicle's clock
        can be read at once: ``offset + rate * (now_s - ref)`` is :meth:`vehicle_time_s`
        (NaN before sync). :class:`gcs_swarm.link.FleetLink` uses it for its snapshots.
        """
        self._table, self._row = table, row
        self._publish()

    def _publish(self) -> None:
        if self._table is not None:
            self._table[self._row] = (self._offset, self.rate, self._ref)

    @property
    def synced(self) -> bool:
        """True once at least one sample has been taken."""
        return not math.isnan(self._offset)

    def reset(self) -> None:
        """Forget every sample (the vehicle rebooted)."""
        self._win_t.clear()
        self._win_v.clear()
        self._best: tuple[float, float] | None = None  # fastest sample of the window (see _refit)
        self._best_rate = math.nan
        self._first_t = math.nan
        self._early: list[tuple[float, float]] = []  # the first anchor_s of samples: the anchor
        self._enveloped = False  # the envelope slope has taken over from least squares
        self._rate_t = -math.inf  # when the envelope slope was last refreshed
        self._ls: list[tuple[float, float]] = []  # the first min_span_s of samples, for the LS slope
        self._last_t = -math.inf
        self._last_v = -math.inf
        self.next_sample_s = -math.inf
        self.reboot_below_s = -math.inf
        self.rate = self._nominal_rate
        self._offset = math.nan
        self._ref = 0.0
        self._publish()

    def add_sample(self, vehicle_s: float, gcs_s: float) -> bool:
        """Record that the vehicle's clock read ``vehicle_s`` at (or just before) ``gcs_s``.

        Returns
        -------
        bool
            False if the sample revealed a reboot (the clock went backwards by more than
            ``reboot_jump_s``): the estimate was reset and restarted from this sample.
        """
        rebooted = False
        if self.synced and vehicle_s < self.reboot_below_s:
            self.reset()
            self.reboots += 1
            rebooted = True
        if gcs_s < self.next_sample_s or vehicle_s < self._last_v:
            return not rebooted  # too soon, or reordered: nothing new
        self._last_t, self._last_v = gcs_s, vehicle_s
        self.next_sample_s = gcs_s + self._min_interval_s
        self.reboot_below_s = vehicle_s - self._reboot_jump_s
        win_t, win_v = self._win_t, self._win_v
        win_t.append(gcs_s)
        win_v.append(vehicle_s)
        while gcs_s - win_t[0] > self._window_s:
            win_t.popleft()
            win_v.popleft()
        if math.isnan(self._first_t):
            self._first_t = gcs_s
        self._refit(gcs_s, vehicle_s)
        return not rebooted

    def _refit(self, t: float, v: float) -> None:
        since_first = t - self._first_t
        if since_first <= self._min_span_s and len(self._ls) < 400:
            self._ls.append((t, v))
        if since_first <= self._anchor_s:
            self._early.append((t, v))
        rate = self.rate
        if (since_first > self._anchor_s + self._min_span_s
                and t - self._rate_t >= max(self._rate_period_s, self._rate_period_frac * since_first)):
            self._rate_t = t
            # Envelope slope; the fastest sample of each end is judged with the rate itself,
            # so iterate twice from the previous estimate (it converges at once).
            for _ in range(2):
                a_t, a_v = max(self._early, key=lambda s: s[1] - rate * s[0])
                b_t, b_v = self._fastest(rate)
                if b_t - a_t < self._min_span_s:
                    break
                rate = (b_v - a_v) / (b_t - a_t)
                self._enveloped = True
            if b_t - a_t > self._rebase_s:
                # start a fresh baseline from this sample, keeping the rate meanwhile (the sample
                # itself opens it: a vehicle silent for longer than the anchor right after a
                # rebase would otherwise come back to an empty baseline)
                self._early = [(t, v)]
                self._first_t = t
        elif not self._enveloped and len(self._ls) >= 3 and self._ls[-1][0] - self._ls[0][0] >= 0.2:
            rate = _ls_slope(self._ls)
        if rate > 0 and math.isfinite(rate):
            self.rate = rate
        rate = self.rate
        # The fastest sample of the window, kept incrementally: while the rate and the previous
        # best stand, only the new sample can beat it (same result as the max over the window,
        # earliest on ties; the full max cost ~5 us a sample, 10 % of a 1,000-vehicle GCS).
        best = self._best
        if best is None or rate != self._best_rate or best[0] < self._win_t[0]:
            best = self._fastest(rate)
        elif v - rate * t > best[1] - rate * best[0]:
            best = (t, v)
        self._best, self._best_rate = best, rate
        b_t, b_v = best
        self._ref = t
        self._offset = b_v + rate * (t - b_t)
        if self._table is not None:
            self._table[self._row] = (self._offset, rate, t)

    @property
    def _samples(self) -> list[tuple[float, float]]:
        """The window's samples as (ground-station s, vehicle s), oldest first."""
        return list(zip(self._win_t, self._win_v, strict=True))

    def _fastest(self, rate: float) -> tuple[float, float]:
        """The window's sample with the least latency at ``rate`` (the earliest on ties)."""
        return max(zip(self._win_t, self._win_v, strict=True), key=lambda s: s[1] - rate * s[0])

    def vehicle_time_s(self, now_s: float) -> float:
        """The vehicle's clock [s since boot] at ground-station time ``now_s`` (NaN before any sample)."""
        return self._offset + self.rate * (now_s - self._ref)

    def gcs_time_s(self, vehicle_s: float) -> float:
        """The ground-station time [s] at which the vehicle's clock reads ``vehicle_s``."""
        return self._ref + (vehicle_s - self._offset) / self.rate

    def age_s(self, stamp_vehicle_s: float, now_s: float) -> float:
        """How old a vehicle timestamp is at ``now_s``, in vehicle seconds (NaN before sync)."""
        return self.vehicle_time_s(now_s) - stamp_vehicle_s


def _ls_slope(points: list[tuple[float, float]]) -> float:
    n = len(points)
    t0, v0 = points[0]
    st = sv = stt = stv = 0.0
    for t, v in points:
        dt, dv = t - t0, v - v0
        st += dt
        sv += dv
        stt += dt * dt
        stv += dt * dv
    denom = n * stt - st * st
    return (n * stv - st * sv) / denom if denom > 0 else math.nan
