"""Map a vehicle's boot clock (``time_boot_ms``) onto the ground station's time base.

A vehicle's clock may run at another rate than ours: a simulator at speed-up ``K`` advances
its ``time_boot_ms`` ``K`` times faster than the wall clock, a real autopilot at rate 1. The
estimate is a line ``vehicle_s = offset + rate * (gcs_s - ref_s)`` fitted to samples:

* the **rate** is the least-squares slope over a sliding window (running sums, O(1) a sample);
* the **offset** takes the sample that arrived fastest: a timestamp can only be older than the
  vehicle's clock at reception, never newer, so ``max(v_i - rate * (t_i - ref))`` is the
  tightest bound (the lower envelope of the latency). TIMESYNC replies enter at the midpoint of
  their round trip, which removes the symmetric part of the latency as well.

So the same ground-station code runs a fleet simulated at speed-up 20 and real vehicles.
No clock of its own: every call takes ``gcs_s`` / ``now_s`` from the caller.
"""

from __future__ import annotations

import math
from collections import deque

__all__ = ["VehicleClock"]


class VehicleClock:
    """Estimate of one vehicle's clock [s since its boot] as a function of ground-station time [s].

    Parameters
    ----------
    window : int
        Samples kept for the fit.
    min_interval_s : float
        Samples closer than this (ground-station time) to the previous one are ignored, which
        bounds the cost at high telemetry rates.
    min_span_s : float
        Below this span of samples the rate is taken as ``nominal_rate``.
    nominal_rate : float
        Rate assumed before there is enough data (1.0: a real vehicle).
    reboot_jump_s : float
        A timestamp this far behind the estimate means the vehicle rebooted: samples are reset.
    """

    def __init__(self, *, window: int = 64, min_interval_s: float = 0.05, min_span_s: float = 0.5,
                 nominal_rate: float = 1.0, reboot_jump_s: float = 2.0) -> None:
        self._samples: deque[tuple[float, float]] = deque()
        self._window = window
        self._min_interval_s = min_interval_s
        self._min_span_s = min_span_s
        self._nominal_rate = nominal_rate
        self._reboot_jump_s = reboot_jump_s
        self._t0 = 0.0  # reference for the running sums, for numeric precision
        self._sums = [0.0, 0.0, 0.0, 0.0, 0.0]  # n, t, v, tt, tv (relative to t0, v0)
        self._v0 = 0.0
        self._last_t = -math.inf
        self._last_v = -math.inf
        self.rate = nominal_rate
        self._offset = math.nan
        self._ref = 0.0
        self.reboots = 0

    @property
    def synced(self) -> bool:
        """True once at least one sample has been taken."""
        return not math.isnan(self._offset)

    def reset(self) -> None:
        """Forget every sample (the vehicle rebooted)."""
        self._samples.clear()
        self._sums = [0.0, 0.0, 0.0, 0.0, 0.0]
        self._last_t = -math.inf
        self._last_v = -math.inf
        self.rate = self._nominal_rate
        self._offset = math.nan

    def add_sample(self, vehicle_s: float, gcs_s: float) -> bool:
        """Record that the vehicle's clock read ``vehicle_s`` at (or just before) ``gcs_s``.

        Returns
        -------
        bool
            False if the sample revealed a reboot (the clock went backwards by more than
            ``reboot_jump_s``): the estimate was reset and restarted from this sample.
        """
        rebooted = False
        if self.synced and vehicle_s < self._last_v - self._reboot_jump_s:
            self.reset()
            self.reboots += 1
            rebooted = True
        if gcs_s - self._last_t < self._min_interval_s or vehicle_s < self._last_v:
            return not rebooted  # too soon, or reordered: nothing new
        if not self._samples:
            self._t0, self._v0 = gcs_s, vehicle_s
        self._last_t, self._last_v = gcs_s, vehicle_s
        self._samples.append((gcs_s, vehicle_s))
        self._accumulate(gcs_s, vehicle_s, +1.0)
        if len(self._samples) > self._window:
            old_t, old_v = self._samples.popleft()
            self._accumulate(old_t, old_v, -1.0)
        self._refit()
        return not rebooted

    def _accumulate(self, t: float, v: float, sign: float) -> None:
        dt, dv = t - self._t0, v - self._v0
        s = self._sums
        s[0] += sign
        s[1] += sign * dt
        s[2] += sign * dv
        s[3] += sign * dt * dt
        s[4] += sign * dt * dv

    def _refit(self) -> None:
        samples = self._samples
        span = samples[-1][0] - samples[0][0]
        n, st, sv, stt, stv = self._sums
        denom = n * stt - st * st
        if span >= self._min_span_s and n >= 3 and denom > 0:
            rate = (n * stv - st * sv) / denom
            if rate > 0:
                self.rate = rate
        ref = samples[-1][0]
        rate = self.rate
        self._ref = ref
        self._offset = max(v - rate * (t - ref) for t, v in samples)

    def vehicle_time_s(self, now_s: float) -> float:
        """The vehicle's clock [s since boot] at ground-station time ``now_s`` (NaN before any sample)."""
        return self._offset + self.rate * (now_s - self._ref)

    def gcs_time_s(self, vehicle_s: float) -> float:
        """The ground-station time [s] at which the vehicle's clock reads ``vehicle_s``."""
        return self._ref + (vehicle_s - self._offset) / self.rate

    def age_s(self, stamp_vehicle_s: float, now_s: float) -> float:
        """How old a vehicle timestamp is at ``now_s``, in vehicle seconds (NaN before sync)."""
        return self.vehicle_time_s(now_s) - stamp_vehicle_s
