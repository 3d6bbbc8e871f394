"""Which vehicles cannot follow their commands, for how long, and by how much (pure).

A vehicle that flies but does not follow is worse than one that is lost: it stays in the
formation's sums while it drags the error up. Two symptoms are watched, per control period:

* **saturated**: its command was cut to the acceleration limit (``ControlOutput.saturated``)
  continuously for ``hold_s`` or more: it is asked for more than the airframe may give;
* **behind its reference**: its velocity trails the velocity reference it is sent
  (:attr:`gcs_swarm.control.feedforward.VelocityReference.lead_mps`) by ``lead_frac`` of the
  anti-windup bound or more, continuously for ``hold_s``: the autopilot does not fly what it is
  told (wind it cannot beat, a weak airframe, a drifting estimate).

:meth:`FollowMonitor.update` returns one event when a vehicle starts not following (kind
``cannot_follow``, with the figure) and one when it follows again (``following``);
:meth:`FollowMonitor.laggards` is the short text for the status line.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["FollowEvent", "FollowMonitor"]


@dataclass(frozen=True, slots=True)
class FollowEvent:
    """A change: ``kind`` is ``cannot_follow`` or ``following``; ``detail`` gives the figures."""

    t_s: float
    uav: int
    name: str
    kind: str
    detail: str


class FollowMonitor:
    """Per-vehicle tracking watch for ``names`` (one per uav).

    Parameters
    ----------
    max_accel_mps2 : float
        The acceleration limit the saturation is measured against (for the message).
    lead_limit_mps : float
        The velocity reference's anti-windup bound [m/s].
    hold_s : float
        How long a symptom must last to count [s].
    lead_frac : float
        The fraction of ``lead_limit_mps`` that counts as "behind".
    """

    def __init__(self, names: list[str], *, max_accel_mps2: float, lead_limit_mps: float,
                 hold_s: float = 2.0, lead_frac: float = 0.8) -> None:
        n = len(names)
        self.names = list(names)
        self.max_accel_mps2 = float(max_accel_mps2)
        self.lead_limit_mps = float(lead_limit_mps)
        self.hold_s = float(hold_s)
        self.lead_frac = float(lead_frac)
        self._sat_since = np.full(n, np.nan)
        self._lead_since = np.full(n, np.nan)
        self.not_following = np.zeros(n, dtype=bool)
        #: the figure of each vehicle's current (or last) episode, for the status line
        self._why = [""] * n
        #: longest saturated run [s] and largest lead [m/s] seen per vehicle
        self.worst_saturated_s = np.zeros(n)
        self.worst_lead_mps = np.zeros(n)

    def update(self, t_s: float, flying: ArrayLike, saturated: ArrayLike | None,
               lead_mps: ArrayLike | None) -> list[FollowEvent]:
        """One control period at ``t_s`` [s]; ``saturated`` (N,) bool and ``lead_mps`` (N,) may be
        None when the phase has none (before the mission, acceleration-only setpoints)."""
        fly = np.asarray(flying, dtype=bool)
        n = len(self.names)
        sat = np.zeros(n, dtype=bool) if saturated is None else np.asarray(saturated, dtype=bool) & fly
        lead = np.zeros(n) if lead_mps is None else np.where(fly, np.asarray(lead_mps, dtype=np.float64), 0.0)
        behind = lead >= self.lead_frac * self.lead_limit_mps
        self._sat_since = np.where(sat, np.where(np.isnan(self._sat_since), t_s, self._sat_since), np.nan)
        self._lead_since = np.where(behind, np.where(np.isnan(self._lead_since), t_s, self._lead_since), np.nan)
        sat_for = np.where(sat, t_s - self._sat_since, 0.0)
        lead_for = np.where(behind, t_s - self._lead_since, 0.0)
        self.worst_saturated_s = np.maximum(self.worst_saturated_s, sat_for)
        self.worst_lead_mps = np.maximum(self.worst_lead_mps, lead)
        bad = (sat_for >= self.hold_s) | (lead_for >= self.hold_s)
        events: list[FollowEvent] = []
        changed = bad != self.not_following
        if not changed.any():  # the common case: nobody starts or stops lagging
            self.not_following = bad
            return []
        for i in np.flatnonzero(bad & ~self.not_following):
            if sat_for[i] >= self.hold_s:
                why = f"saturated for {sat_for[i]:.1f} s at the {self.max_accel_mps2:g} m/s^2 limit"
            else:
                why = f"{lead[i]:.1f} m/s behind its velocity reference for {lead_for[i]:.1f} s"
            self._why[i] = why
            events.append(FollowEvent(t_s, int(i), self.names[i], "cannot_follow", why))
        for i in np.flatnonzero(~bad & self.not_following):
            events.append(FollowEvent(t_s, int(i), self.names[i], "following",
                                      f"follows again (was: {self._why[i]})"))
        self.not_following = bad
        return events

    def laggards(self, limit: int = 3) -> str:
        """``"slow: uav 3 (saturated for 2.4 s ...), uav 7 (...)"`` or ``""``."""
        idx = np.flatnonzero(self.not_following)
        if not idx.size:
            return ""
        items = [f"uav {i} ({self._why[i]})" for i in idx[:limit]]
        more = f" +{idx.size - limit}" if idx.size > limit else ""
        return "slow: " + ", ".join(items) + more
