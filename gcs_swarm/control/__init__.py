"""The swarm controller of the paper (hierarchical potential fields, prescribed time, bijection)."""

from .assignment import assign_slots
from .controller import SwarmController
from .laws import FormationGraph, formation_accel, group_laplacian
from .obstacles import ObstacleSet
from .plan import ControlGains, ControlPlan, LeaderRoute, PlanSource, StagePlan
from .repulsion import barrier_accel, obstacle_repulsion, pair_repulsion, saturate_with_priority
from .timescale import PrescribedTimeScaling, choose_a0, default_omega_max, unit_response

__all__ = [
    "ControlGains",
    "ControlPlan",
    "FormationGraph",
    "LeaderRoute",
    "ObstacleSet",
    "PlanSource",
    "PrescribedTimeScaling",
    "StagePlan",
    "SwarmController",
    "assign_slots",
    "barrier_accel",
    "choose_a0",
    "default_omega_max",
    "formation_accel",
    "group_laplacian",
    "obstacle_repulsion",
    "pair_repulsion",
    "saturate_with_priority",
    "unit_response",
]
