"""Which vehicles the controller may fly this tick (pure: arrays in, mask and events out).

A vehicle is *flying* while its telemetry is fresh, it is armed and HEARTBEAT shows the mode
the ground station flies it in (GUIDED / OFFBOARD). Otherwise it is excluded: its setpoints
stop (its own failsafe takes over), and the controller treats its last known position as an
obstacle (``SwarmController.step(..., alive=...)``). The ground station never fights a pilot or
a failsafe: a vehicle that left the flying mode is not switched back; it rejoins by itself
only if it comes back to that mode with fresh telemetry.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np
from numpy.typing import NDArray

__all__ = ["HealthEvent", "HealthTracker", "VehicleCondition"]


class VehicleCondition(StrEnum):
    """Why a vehicle is, or is not, flown by the controller."""

    FLYING = "flying"
    LOST = "lost"  # telemetry stale (link down, vehicle silent)
    MODE_LEFT = "mode_left"  # HEARTBEAT shows another mode: pilot or failsafe took over
    DISARMED = "disarmed"


@dataclass(frozen=True, slots=True)
class HealthEvent:
    """A change of a vehicle's condition at mission / fleet time ``t_s`` [s]."""

    t_s: float
    uav: int
    name: str
    condition: VehicleCondition
    previous: VehicleCondition
    detail: str

    @property
    def kind(self) -> str:
        """``vehicle_lost``, ``vehicle_rejoined``, ``vehicle_mode_left`` or ``vehicle_disarmed``."""
        if self.condition is VehicleCondition.FLYING:
            return "vehicle_rejoined"
        return {"lost": "vehicle_lost", "mode_left": "vehicle_mode_left",
                "disarmed": "vehicle_disarmed"}[self.condition.value]

    def __str__(self) -> str:
        return f"t={self.t_s:.1f}s uav {self.uav} ({self.name}) {self.kind}: {self.detail}"


class HealthTracker:
    """Classify every vehicle each tick and report the changes.

    Parameters
    ----------
    names : list of str
        Vehicle names for the events (``sys3``, ``udp://127.0.0.1:14541/1``...).
    flying_modes : list of str
        Per vehicle, the mode it is flown in (``GUIDED`` on ArduPilot, ``OFFBOARD`` on PX4).
    stale_s : float
        Telemetry older than this [s, vehicle time] marks a vehicle lost.
    rejoin_s : float
        A lost vehicle rejoins when its telemetry is younger than this [s, vehicle time]
        (hysteresis: ``rejoin_s <= stale_s``).
    """

    def __init__(self, names: list[str], flying_modes: list[str], *, stale_s: float = 1.0,
                 rejoin_s: float | None = None) -> None:
        if len(names) != len(flying_modes):
            raise ValueError(f"HealthTracker: {len(names)} names but {len(flying_modes)} modes")
        if not stale_s > 0:
            raise ValueError(f"HealthTracker: stale_s must be > 0, got {stale_s!r}")
        self.names = list(names)
        self.flying_modes = list(flying_modes)
        self.stale_s = float(stale_s)
        self.rejoin_s = float(0.5 * stale_s if rejoin_s is None else rejoin_s)
        n = len(names)
        self.condition = [VehicleCondition.FLYING] * n
        self.flying = np.ones(n, dtype=bool)
        self.lost_count = np.zeros(n, dtype=np.int64)
        self._modes_seen: list[str] | None = None  # the modes ``_in_mode`` was compared for
        self._in_mode = np.zeros(n, dtype=bool)

    def update(self, t_s: float, age_s: NDArray[np.float64], mode: list[str],
               armed: NDArray[np.bool_]) -> list[HealthEvent]:
        """Classify the fleet from one :class:`~gcs_swarm.link.FleetTelemetry`; return the changes.

        Parameters
        ----------
        t_s : float
            Time stamped on the events [s].
        age_s : ndarray, shape (N,)
            Telemetry age [s, vehicle time]; NaN means no telemetry yet (lost).
        mode : list of str
            Mode from the latest HEARTBEAT.
        armed : ndarray of bool, shape (N,)
        """
        age = np.asarray(age_s, dtype=np.float64)
        was_flying = self.flying
        limit = np.where(was_flying, self.stale_s, self.rejoin_s)
        fresh = np.isfinite(age) & (age < limit)
        if mode != self._modes_seen:  # the modes change seldom: compared once a change
            self._in_mode = np.fromiter((m == f for m, f in zip(mode, self.flying_modes, strict=True)),
                                        dtype=bool, count=len(mode))
            self._modes_seen = list(mode)
        in_mode = self._in_mode
        armed = np.asarray(armed, dtype=bool)
        flying = fresh & in_mode & armed
        events: list[HealthEvent] = []
        if flying.all() and was_flying.all():
            return events  # the common case: nothing to look at
        for i in np.flatnonzero((flying != was_flying) | ~flying):
            if not fresh[i]:
                new = VehicleCondition.LOST
                detail = ("no telemetry yet" if not np.isfinite(age[i])
                          else f"telemetry {age[i]:.2f} s old (stale after {self.stale_s:g} s)")
            elif not in_mode[i]:
                new = VehicleCondition.MODE_LEFT
                detail = f"mode {mode[i] or '?'} instead of {self.flying_modes[i]}; not switched back"
            elif not armed[i]:
                new = VehicleCondition.DISARMED
                detail = "disarmed"
            else:
                new = VehicleCondition.FLYING
                detail = f"back in {self.flying_modes[i]} with fresh telemetry"
            old = self.condition[i]
            if new is not old:
                self.condition[i] = new
                if new is VehicleCondition.LOST:
                    self.lost_count[i] += 1
                events.append(HealthEvent(float(t_s), int(i), self.names[i], new, old, detail))
        self.flying = flying
        return events

    def counts(self) -> dict[str, int]:
        """How many vehicles are in each condition."""
        out = {c.value: 0 for c in VehicleCondition}
        for c in self.condition:
            out[c.value] += 1
        return out
