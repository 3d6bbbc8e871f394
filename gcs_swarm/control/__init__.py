"""The swarm controller of the paper (hierarchical potential fields, prescribed time, bijection)."""

from .controller import SwarmController
from .laws import FormationGraph, formation_accel, group_laplacian
from .repulsion import barrier_accel, obstacle_repulsion, pair_repulsion, saturate_with_priority
from .timescale import PrescribedTimeScaling, choose_a0, default_omega_max, unit_response

__all__ = [
    "FormationGraph",
    "PrescribedTimeScaling",
    "SwarmController",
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
