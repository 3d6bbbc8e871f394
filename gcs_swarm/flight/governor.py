"""Safe degradation: when the vehicles cannot follow, fly slower, hold, or stop (pure).

A mission is planned for vehicles that follow their commands over a link of a known delay.
When they do not (saturated, lagging their references, a simulator or SITL that falls behind,
a link slower than planned), flying on at the mission's pace ends in misses and collisions:
measured, the paper's obstacle mission at ``--speedup 10`` on two cores (the simulator 8 s
behind) flew 43 uavs saturated and two of them 0.01 m apart. :class:`FlightGovernor` is told,
once per control frame of the mission, what the frame saw, and answers with what to do:

* **slow** the mission clock (:meth:`~gcs_swarm.flight.timing.MissionClock.retime`) to half its
  pace, then a quarter, while any flying vehicle cannot follow
  (:class:`~gcs_swarm.flight.following.FollowMonitor`) or the telemetry is later than
  :data:`LAG_LIMIT_S` in vehicle time: every demand of the route and of the stages falls with
  the square of the pace, and the formation's bandwidth is de-rated with it (:data:`BANDWIDTH`
  of the plan's cap: a loop whose delay grew past what it was planned for oscillates at the full
  cap whatever the pace); both come back once they follow again for :data:`CLEAR_S`;
* **hold** (pause the mission clock: every vehicle holds where it is inside the collision guard)
  as soon as two vehicles come within :data:`DANGER_SEPARATION` times the safety radius or one
  within the safety distance of an obstacle, or when a quarter of the pace is not enough;
  resumed (ramped, at the slowed pace) once clear for :data:`CLEAR_S`;
* **stop** the flight (the runner lands every vehicle in its autopilot's own mode) when a hold
  does not clear within :data:`HOLD_LIMIT_S`, or after :data:`MAX_HOLDS` holds.

Each decision is an event with its reason and figure. Times are fleet seconds (the vehicles'
clocks). An operator's own pause is left alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["CLEAR_S", "DANGER_SEPARATION", "HOLD_LIMIT_S", "LAG_LIMIT_S", "MAX_HOLDS", "FlightGovernor",
           "GovernorAction"]

#: Two flying vehicles closer than this many safety radii hold the mission at once.
DANGER_SEPARATION = 1.2
#: A median telemetry lag beyond this [s, vehicle time] strains the loop (a lockstep PX4 SIH that
#: stalls shows up to ~0.5 s in a healthy flight, hence no stop on it: the pace is slowed).
LAG_LIMIT_S = 0.3
#: Conditions must stay clear this long [s] before the pace or the mission comes back.
CLEAR_S = 4.0
#: A strain that lasts this long [s] at a pace slows it again (1, 0.5, 0.25, then a hold).
STRAIN_S = 3.0
#: A hold that does not clear within this [s] stops the flight.
HOLD_LIMIT_S = 20.0
#: After this many holds the flight is stopped rather than held again.
MAX_HOLDS = 3
#: The paces a strained mission is flown at, slowest last.
PACES = (1.0, 0.5, 0.25)
#: The share of the plan's frequency cap the formation keeps at each pace.
BANDWIDTH = (1.0, 0.7, 0.5)


@dataclass(frozen=True, slots=True)
class GovernorAction:
    """What the governor decided at one frame: ``kind`` is ``pace`` (retime the clock to
    ``rate``), ``hold``, ``resume`` (ramped, at ``rate``) or ``stop``; ``reason`` says why, in
    words with the figure."""

    kind: str
    rate: float
    reason: str


class FlightGovernor:
    """The safe-degradation state machine of one mission (see the module docstring).

    Parameters
    ----------
    safety_radius_m, safety_distance_m : float
        The mission's no-closer radius between vehicles and clearance to obstacles [m].
    lag_limit_s : float
        The telemetry lag [s, vehicle time] beyond which the loop is strained.
    """

    def __init__(self, *, safety_radius_m: float, safety_distance_m: float, lag_limit_s: float = LAG_LIMIT_S) -> None:
        self.safety_radius_m = float(safety_radius_m)
        self.safety_distance_m = float(safety_distance_m)
        self.lag_limit_s = float(lag_limit_s)
        self.pace = 0  # index into PACES
        #: the pace the mission is flown at when nothing strains it (a takeover's re-timed pace)
        self.base_rate = 1.0
        self.held_since = math.nan
        self.holds = 0
        self._strain_since = math.nan
        self._clear_since = math.nan
        self.hold_reason = ""

    @property
    def holding(self) -> bool:
        return math.isfinite(self.held_since)

    def update(self, t_s: float, *, min_separation_m: float, min_clearance_m: float, not_following: int,
               telemetry_lag_s: float) -> GovernorAction | None:
        """One control frame of the mission at fleet time ``t_s``: the smallest distance between
        two flying vehicles and to an obstacle's surface [m] (inf: none), how many flying vehicles
        cannot follow, the fleet's median telemetry lag [s, vehicle time; NaN: unknown]. Returns
        the action to take now, or None."""
        danger = ""
        if min_separation_m < DANGER_SEPARATION * self.safety_radius_m:
            danger = (f"two vehicles {min_separation_m:.2f} m apart, within {DANGER_SEPARATION:g} x the safety "
                      f"radius {self.safety_radius_m:g} m")
        elif min_clearance_m < self.safety_distance_m:
            danger = (f"a vehicle {min_clearance_m:.2f} m from an obstacle's surface, inside the safety distance "
                      f"{self.safety_distance_m:g} m")
        strain = ""
        if not_following:
            strain = f"{not_following} vehicle(s) cannot follow their commands"
        elif math.isfinite(telemetry_lag_s) and telemetry_lag_s > self.lag_limit_s:
            strain = (f"the telemetry is {telemetry_lag_s:.2f} s late in vehicle time (> {self.lag_limit_s:g} s: a "
                      "link or a simulator falling behind)")
        bad = danger or strain
        if not bad:
            self._strain_since = math.nan
            if not math.isfinite(self._clear_since):
                self._clear_since = t_s
        else:
            self._clear_since = math.nan
            if not math.isfinite(self._strain_since):
                self._strain_since = t_s
        clear_for = t_s - self._clear_since if math.isfinite(self._clear_since) else 0.0

        if self.holding:
            if bad:
                if t_s - self.held_since >= HOLD_LIMIT_S:
                    return GovernorAction("stop", 0.0, f"held for {t_s - self.held_since:.0f} s and still {bad}")
                return None
            if clear_for >= CLEAR_S:
                self.held_since = math.nan
                self._clear_since = t_s  # the pace comes back only after another clear spell
                return GovernorAction("resume", min(PACES[self.pace], self.base_rate), f"clear again for "
                                      f"{clear_for:.0f} s after: {self.hold_reason}")
            return None
        if danger or (strain and self.pace == len(PACES) - 1 and t_s - self._strain_since >= STRAIN_S):
            if self.holds >= MAX_HOLDS:
                return GovernorAction("stop", 0.0, f"{bad}, after {self.holds} holds")
            self.holds += 1
            self.held_since = t_s
            self.hold_reason = bad
            self._strain_since = math.nan
            self.pace = len(PACES) - 1 if not danger else max(self.pace, 1)
            return GovernorAction("hold", 0.0, bad)
        if strain and (self.pace == 0 or t_s - self._strain_since >= STRAIN_S) and self.pace < len(PACES) - 1:
            self.pace += 1
            self._strain_since = t_s
            return GovernorAction("pace", min(PACES[self.pace], self.base_rate), strain)
        if not bad and self.pace > 0 and clear_for >= CLEAR_S:
            self.pace = 0
            self._clear_since = t_s
            return GovernorAction("pace", self.base_rate, f"every vehicle follows again for {CLEAR_S:g} s")
        return None
