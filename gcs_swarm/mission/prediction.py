"""What a prediction of a mission says: per stage its figures, the refusals, the near misses.

The types both predictions fill, the linear one of the mission loader
(:mod:`gcs_swarm.mission.feasibility`) and the closed-loop flight on an autopilot's model
(:mod:`gcs_swarm.flight.predict`, what ``gcs-swarm check`` prints); the rules that judge them are
in :mod:`gcs_swarm.mission.judgement`, one copy for both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..control.detour import DetourSet
from ..control.timescale import PrescribedTimeScaling

__all__ = ["Feasibility", "Problem", "StagePrediction"]


@dataclass
class Problem:
    """One reason to refuse a stage, or a near miss (``warning``).

    ``stage`` is the stage's index (-1: the whole mission), ``field`` the mission file's field to
    change, ``value`` its value, ``message`` the sentence (the figure against its limit and the
    fix), ``kind`` one of ``accel``, ``speed``, ``deadline``, ``separation``, ``clearance``,
    ``saturation``, ``budget``.
    """

    stage: int
    field: str
    value: Any
    message: str
    kind: str


@dataclass
class StagePrediction:
    """What a prediction says of one stage (the figures ``gcs-swarm check`` prints).

    Attributes
    ----------
    a0 : float
        The stage clock's ``a0`` (Eq. 30).
    change_m : float
        Largest slot change of the stage relative to the leader [m].
    accel_mps2, accel_uav, accel_t_s
        Peak acceleration command [m/s^2], who and when [s into the stage].
    speed_mps, speed_uav, speed_t_s
        Peak speed [m/s], who and when.
    residual_m, residual_uav
        Largest error at the deadline [m] and whose.
    min_separation_m, separation_uavs, separation_t_s
        Smallest predicted distance between two UAVs [m] (inf for one UAV).
    clearance_m, clearance_uav : list
        Per obstacle (plan.json order): the smallest predicted clearance [m] and whose.
    saturated_s, saturated_uav
        Longest run of a uav's command at the acceleration limit [s] (closed loop only).
    over_allowance_s : float
        Longest run of a uav's command over the stage's acceleration allowance [s] (closed loop).
    moved_m : float
        How far a detour carries the stage's deadline slots [m] (0 without one).
    method : str
        ``linear`` (the controller's linear laws on the ideal airframe) or ``closed-loop``
        (the flight kernel flying a plant, safety terms and saturation included).
    """

    index: int
    name: str
    a0: float = math.nan
    change_m: float = 0.0
    accel_mps2: float = 0.0
    accel_uav: int = 0
    accel_t_s: float = 0.0
    speed_mps: float = 0.0
    speed_uav: int = 0
    speed_t_s: float = 0.0
    residual_m: float = 0.0
    residual_uav: int = 0
    min_separation_m: float = math.inf
    separation_uavs: tuple[int, int] = (0, 0)
    separation_t_s: float = 0.0
    clearance_m: list[float] = field(default_factory=list)
    clearance_uav: list[int] = field(default_factory=list)
    saturated_s: float = 0.0
    saturated_uav: int = 0
    over_allowance_s: float = 0.0
    moved_m: float = 0.0
    method: str = "linear"


@dataclass
class Feasibility:
    """A prediction of every stage of a mission.

    Attributes
    ----------
    stages : list of StagePrediction
    scalings : list of PrescribedTimeScaling
        The stage clocks chosen for this start.
    refusals, warnings : list of Problem
        What refuses the mission, and the near misses (within 20 % of a margin).
    closed_loop : bool
        The figures are the closed-loop flight's (:mod:`gcs_swarm.flight.predict`).
    start_ned_m : ndarray, shape (N, 3)
        Where the fleet starts the first stage [m; mission NED].
    detours : DetourSet
        The obstacle passages the planner timed (:mod:`gcs_swarm.mission.detours`).
    notes : list of str
        What the planner did (the detours, slots it moved), for the report.
    path_ned_m : ndarray, shape (M, 3), optional
        Where the closed-loop flight went (sampled positions of every uav).
    autopilot : str
        What the figures were predicted on: ``linear`` (the loader's linear prediction), or the
        plant of the closed loop (``arducopter``, ``px4``, ``ideal``).
    """

    stages: list[StagePrediction]
    scalings: list[PrescribedTimeScaling]
    refusals: list[Problem]
    warnings: list[Problem]
    closed_loop: bool
    start_ned_m: NDArray[np.float64]
    detours: DetourSet = field(default_factory=DetourSet)
    notes: list[str] = field(default_factory=list)
    autopilot: str = "linear"
    #: (M, 3) positions the closed-loop flight passed through, sampled [m; mission NED] (the
    #: envelope a geofence is built on, :mod:`gcs_swarm.fence`); None for the linear prediction
    path_ned_m: NDArray[np.float64] | None = None

    @property
    def ok(self) -> bool:
        """True when no stage is refused."""
        return not self.refusals
