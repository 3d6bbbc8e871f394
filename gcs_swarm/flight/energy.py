"""The energy a mission takes from each vehicle's pack, predicted before take-off (pure).

A multirotor's current is its hover current times its thrust-to-weight ratio to the power
1.5 (momentum theory: induced power ~ thrust^1.5 at a fixed disc area; vehicle-sim's pack,
:mod:`vehicle_sim.battery`, drains by the same law). The flight is its phases: the climb to
the mission altitude, the form-up to the vehicle's start point, the mission (each stage at the
thrust its planned peak acceleration needs, a bound), and the landing; the landing reserve is
the landing's own charge plus a share of the pack. :func:`energy_shortfalls` names every
vehicle whose charge left does not cover it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

if TYPE_CHECKING:
    from ..mission import Mission

__all__ = ["EnergyNeed", "energy_shortfalls", "mission_energy"]

G = 9.80665


@dataclass(frozen=True)
class EnergyNeed:
    """What each vehicle needs [mAh]: ``flight_mah`` (N,) take-off to touch-down,
    ``landing_mah`` the landing's share (in the reserve too), ``duration_s`` the flight's."""

    flight_mah: np.ndarray
    landing_mah: float
    duration_s: float


def mission_energy(mission: Mission, *, hover_current_a: float, to_start_m: ArrayLike | None = None,
                   climb_mps: float = 2.5, land_mps: float = 0.5) -> EnergyNeed:
    """The charge [mAh] each vehicle draws flying ``mission`` (see the module); ``to_start_m``
    (N,) [m] how far each flies horizontally in the form-up (default 0)."""
    n = mission.layout.size
    d = np.zeros(n) if to_start_m is None else np.asarray(to_start_m, dtype=np.float64).reshape(n)
    alt = mission.altitude_m
    cruise = 0.5 * mission.limits.max_speed_mps
    settle_s = 10.0
    t_climb = alt / climb_mps
    t_form = d / cruise + settle_s
    t_land = alt / land_mps + 5.0
    mission_ah = 0.0
    for st in mission.stages:
        a = st.needed_accel_mps2 if math.isfinite(st.needed_accel_mps2) else mission.limits.max_accel_mps2
        ratio = math.hypot(G, a) / G
        mission_ah += hover_current_a * ratio ** 1.5 * st.duration_s / 3600.0
    cover = max(0.0, mission.duration_s - sum(st.duration_s for st in mission.stages))
    mission_ah += hover_current_a * cover / 3600.0  # between the stages: cruise, about hover
    climb_ah = hover_current_a * 1.05 ** 1.5 * t_climb / 3600.0
    form_ah = hover_current_a * t_form / 3600.0
    land_ah = hover_current_a * t_land / 3600.0
    flight = (climb_ah + form_ah + mission_ah + land_ah) * 1000.0
    return EnergyNeed(flight_mah=flight, landing_mah=land_ah * 1000.0,
                      duration_s=float(t_climb + float(np.max(t_form)) + mission.duration_s + t_land))


def energy_shortfalls(need: EnergyNeed, names: list[str], capacity_mah: ArrayLike, remaining_pct: ArrayLike, *,
                      reserve: float) -> list[str]:
    """Per vehicle whose charge left (``capacity * remaining``) is under its flight, the
    landing again and ``reserve`` of its capacity: a line naming it and the figures."""
    cap = np.asarray(capacity_mah, dtype=np.float64)
    left = cap * np.clip(np.asarray(remaining_pct, dtype=np.float64), 0, 100) / 100.0
    want = need.flight_mah + need.landing_mah + reserve * cap
    return [f"{names[i]}: {left[i]:.0f} mAh left ({int(np.asarray(remaining_pct)[i])} % of {cap[i]:.0f}), the "
            f"mission needs {need.flight_mah[i]:.0f} mAh + a {need.landing_mah + reserve * cap[i]:.0f} mAh "
            f"landing reserve" for i in np.flatnonzero(left < want)]
