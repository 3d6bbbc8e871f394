"""The frozen plan the controller flies: slots per stage, stage clocks, limits, obstacles, layout.

The mission (:meth:`gcs_swarm.mission.Mission.control_plan`) builds it after its feasibility
check has chosen each stage's clock; the controller (:class:`~.controller.SwarmController`)
only reads it. ``control/`` never imports ``mission/``: the plan is the one thing that crosses,
and the route is any object with the :class:`LeaderRoute` method.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from ..dynamics import VehicleLimits
from ..swarm import SwarmLayout
from .detour import DetourSet
from .obstacles import ObstacleSet
from .timescale import PrescribedTimeScaling

__all__ = ["ControlGains", "ControlPlan", "LeaderRoute", "PlanSource", "StagePlan"]

FloatArray = NDArray[np.float64]


class LeaderRoute(Protocol):
    """The swarm leader's reference (:class:`gcs_swarm.mission.Route` is one)."""

    def state(self, t_s: float) -> tuple[tuple[float, float, float], tuple[float, float, float],
                                         tuple[float, float, float], float]:
        """``(pos_ned_m, vel_ned_mps, accel_ned_mps2, heading_rad)`` at mission time ``t_s``."""
        ...


@dataclass(frozen=True)
class ControlGains:
    """The control section of a mission, with its defaults resolved.

    Attributes
    ----------
    nominal_omega_rad_s, zeta : float
        The nominal (paper) law's natural frequency [rad/s] and damping.
    leader_omega_rad_s : float
        The leader's route tracking frequency [rad/s] (capped by ``omega_max_rad_s``).
    vertical_omega_rad_s : float
        The frequency that holds the formation's altitude [rad/s], not time-scaled (capped by
        ``omega_max_rad_s``): every stage is flown at one altitude, so the vertical needs a hold
        within the autopilot's vertical bandwidth, not a prescribed-time convergence (at the
        scaled gains, turbulence drove ArduCopter's vertical loop, limited to WPNAV_ACCEL_Z
        1 m/s^2, into a limit cycle in the last seconds of every stage).
    mutual_weight : float
        Co-leader / follower mutual terms (1 = Eq. 48).
    omega_max_rad_s : float
        Cap of the time-scaled natural frequency [rad/s].
    repulsion_mps2 : float
        Scale of the safety barriers [m/s^2].
    """

    nominal_omega_rad_s: float
    zeta: float
    leader_omega_rad_s: float
    mutual_weight: float
    omega_max_rad_s: float
    repulsion_mps2: float
    vertical_omega_rad_s: float = 0.5


@dataclass(frozen=True)
class StagePlan:
    """One stage as the controller flies it (and as ``plan.json`` describes it).

    Attributes
    ----------
    name, kind : str
    t_start_s, duration_s : float
        Start and prescribed time ``T`` [s, mission time].
    slots_virtual_ned_m : ndarray, shape (N, 3)
        Slot of each *virtual* uav relative to the leader [m; NED].
    scaling : PrescribedTimeScaling or None
        The stage's clock (None: nominal gains only).
    heading_rad, group_scale, turn_angle_rad, turn_rate_rad_s : float
        The stage's geometry, for the plan.
    needed_accel_mps2, needed_speed_mps : float
        The feasibility check's predictions, for the plan (NaN: not checked).
    """

    name: str
    kind: str
    t_start_s: float
    duration_s: float
    slots_virtual_ned_m: FloatArray
    scaling: PrescribedTimeScaling | None = None
    heading_rad: float = 0.0
    group_scale: float = 1.0
    turn_angle_rad: float = 0.0
    turn_rate_rad_s: float = 0.0
    needed_accel_mps2: float = float("nan")
    needed_speed_mps: float = float("nan")

    @property
    def t_deadline_s(self) -> float:
        """Deadline [s, mission time]."""
        return self.t_start_s + self.duration_s


@dataclass(frozen=True)
class ControlPlan:
    """Everything :class:`~.controller.SwarmController` reads, frozen.

    Attributes
    ----------
    name : str
        The mission's name.
    layout : SwarmLayout
    limits : VehicleLimits
    gains : ControlGains
    spacing_m, safety_radius_m, sensing_radius_m : float
        Nearest-neighbour spacing, no-closer radius, pair repulsion range [m].
    obstacles : ObstacleSet
    obstacle_band_m : float
        Obstacle repulsion acts within ``safety_distance_m + obstacle_band_m`` [m].
    control_rate_hz, duration_s, deadline_tolerance_m : float
    route : LeaderRoute
    stages : tuple of StagePlan
    launch_ned_m : ndarray, shape (N, 3)
        The launch grid [m; the common NED frame].
    perm : ndarray of int, shape (N,)
        The planned assignment: uav ``i`` takes the slot of virtual uav ``perm[i]``.
    detours : DetourSet
        The obstacle passages the planner timed (:mod:`.detour`; none by default).
    """

    name: str
    layout: SwarmLayout
    limits: VehicleLimits
    gains: ControlGains
    spacing_m: float
    safety_radius_m: float
    sensing_radius_m: float
    obstacles: ObstacleSet
    obstacle_band_m: float
    control_rate_hz: float
    duration_s: float
    deadline_tolerance_m: float
    route: LeaderRoute
    stages: tuple[StagePlan, ...]
    launch_ned_m: FloatArray
    perm: NDArray[np.int64]
    detours: DetourSet = field(default_factory=DetourSet)


class PlanSource(Protocol):
    """Anything that builds a :class:`ControlPlan` (a loaded :class:`gcs_swarm.mission.Mission`)."""

    def control_plan(self) -> ControlPlan:
        """The frozen plan to fly."""
        ...
