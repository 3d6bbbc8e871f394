"""What the setpoint loop publishes: the state of the flight at one tick and the loop's figures.

:class:`LiveSnapshot` is the per-tick state (:meth:`MissionRunner.snapshot
<gcs_swarm.live.runner.MissionRunner.snapshot>`: the status line, MQTT, the web view);
:class:`LoopStats` counts the loop's ticks, steps and setpoints and their latencies (the
flight's ``summary.json`` and ``benchmarks/closed_loop.py``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..link import LinkAnomalies

__all__ = ["LiveSnapshot", "LoopStats"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class LiveSnapshot:
    """The state of the flight at one tick (cheap: arrays are the loop's own, do not modify)."""

    phase: str
    t_s: float
    stage: int
    stage_name: str
    stage_progress: float
    stage_count: int
    paused: bool
    pos_ned_m: FloatArray  # mission frame (N, 3)
    vel_ned_mps: FloatArray
    flying: NDArray[np.bool_]
    conditions: dict[str, int]
    group_err_m: list[float]
    min_separation_m: float
    max_age_s: float
    fleet_state: Any  # the FleetTelemetry of the tick (common frame), for telemetry publishers
    target_ned_m: FloatArray | None = None  # mission frame (N, 3): each one's slot now (the web view)
    link_anomalies: LinkAnomalies | None = None  # the link's counters (status line, MQTT), when due
    # the closest two flying vehicles (i, j) as the kernel found them with min_separation_m, None:
    # fewer than two; True: not known this tick (LoopCommand.closest_pair): find them if needed
    closest_pair: tuple[int, int] | bool | None = True


@dataclass
class LoopStats:
    """Figures of the setpoint loop (for ``benchmarks/closed_loop.py`` and the summary)."""

    ticks: int = 0  # control frames (one per period: health, flight log row, status)
    skipped_ticks: int = 0  # frames not run because the loop was late by a whole period
    steps: int = 0  # controller steps (up to FlyOptions.substeps per period)
    keepalives: int = 0  # setpoints sent without a new sample (telemetry late or lost)
    setpoints: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    fleet_s: float = 0.0  # fleet time the loop ran
    wall_s: float = 0.0
    tick_ms: list[float] = field(default_factory=list)  # per step: state snapshot -> last setpoint sent
    # per step, per vehicle sent a setpoint for a new sample: sample parsed -> setpoint sent
    rx_to_send_ms: list[NDArray[np.float32]] = field(default_factory=list)
    max_gap_fleet_s: float = 0.0  # longest fleet time between two setpoints to a flying vehicle
    # Per tick, the fleet's median of (telemetry age on the vehicle's clock - its receive age)
    # [s, vehicle time]: the link latency on real vehicles; a simulator that cannot keep up
    # with its speed-up (its clock falls behind the estimate, then catches up in open-loop
    # bursts) shows as tenths of a second and more here.
    telemetry_lag_s: list[float] = field(default_factory=list)
    # the fleet's TIMESYNC round trip at start-up [s, vehicle time] (the slowest vehicle's median)
    link_round_trip_s: float = math.nan

    def as_dict(self) -> dict[str, Any]:
        tick = np.asarray(self.tick_ms) if self.tick_ms else np.full(1, np.nan)
        lat = np.concatenate(self.rx_to_send_ms) if self.rx_to_send_ms else np.full(1, np.nan)
        lat = lat[np.isfinite(lat)] if np.isfinite(lat).any() else lat
        rate = self.setpoints / self.fleet_s if self.fleet_s > 0 else self.setpoints * np.nan
        return {
            "ticks": self.ticks, "skipped_ticks": self.skipped_ticks, "steps": self.steps,
            "keepalives": self.keepalives, "fleet_s": self.fleet_s,
            "wall_s": self.wall_s,
            "setpoint_rate_hz": {"min": float(np.min(rate)) if rate.size else math.nan,
                                 "median": float(np.median(rate)) if rate.size else math.nan},
            "tick_ms": {"p50": float(np.percentile(tick, 50)), "p99": float(np.percentile(tick, 99)),
                        "max": float(np.max(tick))},
            "rx_to_send_ms": {"p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99))},
            "max_setpoint_gap_fleet_s": self.max_gap_fleet_s,
            "telemetry_lag_s": _percentiles(self.telemetry_lag_s),
            "link_round_trip_s": self.link_round_trip_s if math.isfinite(self.link_round_trip_s) else None,
        }


def _percentiles(values: Sequence[float]) -> dict[str, float]:
    """``{"p50", "p99", "max"}`` of ``values`` (NaN when empty)."""
    if not values:
        return {"p50": math.nan, "p99": math.nan, "max": math.nan}
    a = np.asarray(values, dtype=np.float64)
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}
