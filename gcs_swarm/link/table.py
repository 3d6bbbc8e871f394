"""The fleet's telemetry table: one row per vehicle, what every snapshot is read from.

:class:`TelemetryTable` holds each vehicle's latest LOCAL_POSITION_NED (position, velocity,
its own time stamp, when it arrived, how many so far), the clock fits and the latest
HEARTBEAT's mode and armed flag, all as arrays, so that :meth:`TelemetryTable.snapshot` is a
few NumPy copies whatever the fleet's size. It is written only by the fleet protocol's intake
(:mod:`.protocol`): a position one at a time (:meth:`~TelemetryTable.note`, kept pending and
moved into the arrays in one assignment when read) or a batch's at once
(:meth:`~TelemetryTable.write`). :class:`FleetTelemetry` is a snapshot.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .events import GpsGlobalOrigin, Heartbeat
from .frames import CommonFrame
from .ordering import GateLimits, PositionGate
from .session import VehicleSession

__all__ = ["FleetTelemetry", "TelemetryTable"]


@dataclass(frozen=True)
class FleetTelemetry:
    """The fleet at one instant, in the common local NED frame.

    Attributes
    ----------
    pos_ned_m, vel_ned_mps : ndarray, shape (N, 3)
        Latest LOCAL_POSITION_NED [m, m/s; common NED]; NaN until a vehicle's origin and
        position are known.
    age_s : ndarray, shape (N,)
        Age of that sample in *vehicle* time [s] (a simulator at speed-up K ages K times
        faster than the wall clock); NaN before the first sample.
    rx_age_s : ndarray, shape (N,)
        Ground-station seconds since it arrived.
    samples : ndarray of int64, shape (N,)
        LOCAL_POSITION_NED samples received from each vehicle since discovery (to measure the
        rate that really arrives, whatever the ground station's own scheduling delays).
    clock_rate : ndarray, shape (N,)
        Each vehicle's clock rate [vehicle s per ground-station s]: K for a simulator at
        speed-up K, ~1 for a real vehicle (1.0 until the clock fit has one).
    stamp_s : ndarray, shape (N,)
        Each latest sample's own time stamp (``time_boot_ms``) [s, that vehicle's clock];
        NaN before the first sample.
    mode : list of str
        Mode from the latest HEARTBEAT ("" before one).
    armed : ndarray of bool, shape (N,)
    time_s : float
        The ground-station time of this snapshot.
    stale_dropped : ndarray of int64, shape (N,)
        LOCAL_POSITION_NED samples dropped so far as older than the vehicle's newest (late,
        reordered or duplicated datagrams; :mod:`gcs_swarm.link.ordering`).
    position_jumps : ndarray of int64, shape (N,)
        Samples flagged so far as out of reach of the vehicle's speed limit, not flown on.
    """

    pos_ned_m: NDArray[np.float64]
    vel_ned_mps: NDArray[np.float64]
    age_s: NDArray[np.float64]
    rx_age_s: NDArray[np.float64]
    mode: list[str]
    armed: NDArray[np.bool_]
    time_s: float
    samples: NDArray[np.int64]
    clock_rate: NDArray[np.float64] | None = None
    stamp_s: NDArray[np.float64] | None = None
    stale_dropped: NDArray[np.int64] | None = None
    position_jumps: NDArray[np.int64] | None = None


class TelemetryTable:
    """The latest telemetry of ``n`` vehicles in their own local NED frames, and the common
    frame that snapshots are given in.

    Parameters
    ----------
    n : int
        Vehicles (rows).
    gate : GateLimits
        What a vehicle's LOCAL_POSITION_NED may move between two samples (:attr:`gate` runs it).
    origin : (lat_deg, lon_deg, alt_m), optional
        The common frame's origin; default vehicle 0's (the leader's) GPS_GLOBAL_ORIGIN.
    """

    def __init__(self, n: int, gate: GateLimits, origin: tuple[float, float, float] | None = None) -> None:
        self.frame = CommonFrame(n)
        if origin is not None:
            self.frame.set_common_origin(*origin)
        self.pending: dict[int, tuple[float, ...]] = {}
        self.pos = np.full((n, 3), np.nan)
        self.vel = np.full((n, 3), np.nan)
        self.stamp_s = np.full(n, np.nan)
        self.rx_s = np.full(n, np.nan)
        self.samples = np.zeros(n, dtype=np.int64)
        # every vehicle's clock fit, (offset, rate, ref) per row (VehicleClock.bind), and its
        # latest HEARTBEAT's mode and armed flag: snapshots read them without a per-vehicle loop
        self.clock_tab = np.full((n, 3), np.nan)
        self.mode = [""] * n
        self.armed = np.zeros(n, dtype=bool)
        #: LOCAL_POSITION_NED samples since the last snapshot, and the first one's arrival [s]
        self.fresh = 0
        self.fresh_first_s = math.inf
        self.gate = PositionGate(n, gate)

    def bind(self, sessions: Sequence[VehicleSession]) -> None:
        """Row ``i`` is ``sessions[i]``'s from now on: its clock and gate publish into the
        table, and the row starts from what the session knows (heartbeat, origin, position)."""
        for i, s in enumerate(sessions):
            s.clock.bind(self.clock_tab, i)
            s.bind_gate(self.gate, i)  # its order and counters so far come along
            if s.heartbeat is not None:
                self.set_heartbeat(i, s.heartbeat)
            if s.origin is not None:
                self.set_origin(i, s.origin)
            lpn = s.local_position
            if lpn is not None:
                self.note(i, lpn.time_boot_ms, lpn.pos_ned_m, lpn.vel_ned_mps, lpn.rx_time_s)

    def note(self, i: int, time_boot_ms: int, pos: tuple[float, float, float],
             vel: tuple[float, float, float], rx_s: float, *, fresh: bool = True) -> None:
        """A LOCAL_POSITION_NED of vehicle ``i`` that its gate took [ms, m, m/s; its local NED;
        arrival s]: pending for the arrays, counted (``fresh``: also as new for the setpoint
        loop, unless it was when it was queued)."""
        self.pending[i] = (time_boot_ms * 1e-3, pos[0], pos[1], pos[2], vel[0], vel[1], vel[2], rx_s)
        self.samples[i] += 1
        if fresh:
            self.fresh_sample(rx_s)

    def fresh_sample(self, rx_s: float) -> None:
        """One more new sample for the setpoint loop, arrived at ``rx_s``."""
        if not self.fresh:
            self.fresh_first_s = rx_s
        self.fresh += 1

    def write(self, rows: NDArray[np.intp], t_ms: NDArray[np.integer], rx_s: NDArray[np.float64],
              pos: NDArray[np.floating], vel: NDArray[np.floating]) -> None:
        """Many samples that the gate took at once (a batch, after the pending ones), one per
        row in ``rows``: stamps [ms], arrivals [s], positions [m] and velocities [m/s]."""
        self.stamp_s[rows] = t_ms * 1e-3
        self.pos[rows] = pos
        self.vel[rows] = vel
        self.rx_s[rows] = rx_s
        self.samples[rows] += 1

    def apply_pending(self) -> None:
        """Move the pending samples into the arrays (one assignment each)."""
        if not self.pending:
            return
        idx = np.fromiter(self.pending.keys(), dtype=np.intp, count=len(self.pending))
        rows = np.array(list(self.pending.values()), dtype=np.float64)
        self.pending.clear()
        self.stamp_s[idx] = rows[:, 0]
        self.pos[idx] = rows[:, 1:4]
        self.vel[idx] = rows[:, 4:7]
        self.rx_s[idx] = rows[:, 7]

    def set_origin(self, i: int, ev: GpsGlobalOrigin) -> None:
        """Vehicle ``i``'s origin (vehicle 0's is the common one, unless one was given)."""
        if self.frame.origin is None and i == 0:  # default: the leader's origin
            self.frame.set_common_origin(ev.lat_deg, ev.lon_deg, ev.alt_m)
        self.frame.set_vehicle_origin(i, ev.lat_deg, ev.lon_deg, ev.alt_m)

    def set_heartbeat(self, i: int, hb: Heartbeat) -> None:
        """Vehicle ``i``'s latest HEARTBEAT: its mode and armed flag."""
        self.mode[i] = hb.mode
        self.armed[i] = hb.armed

    def has_position(self) -> NDArray[np.bool_]:
        """Bool (N,): a LOCAL_POSITION_NED has arrived from the vehicle."""
        self.apply_pending()
        return np.isfinite(self.stamp_s)

    def clock_speed(self) -> float:
        """How much faster than ours the fastest vehicle clock runs (a simulator's speed-up;
        ~1 for real vehicles), within 1..100 (1 before any clock fit)."""
        rates = self.clock_tab[:, 1]
        ok = rates[np.isfinite(rates)]
        return float(min(max(float(ok.max()) if ok.size else 1.0, 1.0), 100.0))

    def vehicle_times_s(self, now_s: float) -> NDArray[np.float64]:
        """Every vehicle's clock [s since its boot] at ground-station time ``now_s``, from its
        clock fit; NaN where not synced yet. Shape (N,)."""
        tab = self.clock_tab
        return tab[:, 0] + tab[:, 1] * (now_s - tab[:, 2])

    def snapshot(self, now_s: float) -> FleetTelemetry:
        """The table at ``now_s`` in the common frame; the samples in it stop being fresh."""
        self.apply_pending()
        self.fresh, self.fresh_first_s = 0, math.inf
        tab = self.clock_tab
        return FleetTelemetry(
            pos_ned_m=self.frame.to_common(self.pos),
            vel_ned_mps=self.frame.vectors_to_common(self.vel.copy()),  # not a view: the table moves on
            age_s=self.vehicle_times_s(now_s) - self.stamp_s,
            stamp_s=self.stamp_s.copy(),
            rx_age_s=now_s - self.rx_s,
            mode=list(self.mode),
            armed=self.armed.copy(),
            time_s=now_s,
            samples=self.samples.copy(),
            clock_rate=np.where(np.isfinite(tab[:, 1]) & (tab[:, 1] > 0), tab[:, 1], 1.0),
            stale_dropped=self.gate.stale_dropped.copy(),
            position_jumps=self.gate.jumps.copy(),
        )
