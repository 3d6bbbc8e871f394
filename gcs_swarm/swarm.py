"""The shape of a swarm and of one controller step: the types every part of gcs_swarm shares.

A swarm of ``N`` UAVs is indexed ``uav = 0 .. N-1`` (unique at any size, unlike MAVLink system
ids, which wrap past 255). The ordering is fixed: ``uav 0`` is the swarm leader, then group 1's
co-leader followed by its followers, then group 2, and so on (the paper's Sec. III-A hierarchy).
Groups are numbered from 1 as in the paper (``B_1 .. B_N``); the leader is in group 0.

Every array is NumPy; positions are in the swarm's common local NED frame [m], velocities
[m/s], accelerations [m/s^2].
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np
from numpy.typing import NDArray

__all__ = ["ControlOutput", "Role", "SwarmLayout"]


class Role(IntEnum):
    """A UAV's place in the hierarchy. ``str(role)`` is the name used in flight logs."""

    LEADER = 0
    COLEADER = 1
    FOLLOWER = 2

    def __str__(self) -> str:
        return self.name.lower()


@dataclass(frozen=True)
class SwarmLayout:
    """Roles and groups of a hierarchical swarm.

    Attributes
    ----------
    role : ndarray of int8, shape (N,)
        :class:`Role` value of each uav.
    group : ndarray of int16, shape (N,)
        Group number of each uav: 0 for the swarm leader, 1..G for the groups.
    coleader : ndarray of int64, shape (G + 1,)
        ``coleader[k]`` is the uav index of group k's co-leader; ``coleader[0]`` is the leader.
    """

    role: NDArray[np.int8]
    group: NDArray[np.int16]
    coleader: NDArray[np.int64]

    @classmethod
    def hierarchical(cls, groups: int, followers_per_group: int) -> SwarmLayout:
        """One leader plus ``groups`` groups of one co-leader and ``followers_per_group`` followers."""
        if groups < 1:
            raise ValueError(f"SwarmLayout: groups must be >= 1, got {groups}")
        if followers_per_group < 0:
            raise ValueError(f"SwarmLayout: followers_per_group must be >= 0, got {followers_per_group}")
        size = 1 + groups * (1 + followers_per_group)
        role = np.full(size, Role.FOLLOWER, dtype=np.int8)
        group = np.zeros(size, dtype=np.int16)
        coleader = np.zeros(groups + 1, dtype=np.int64)
        role[0] = Role.LEADER
        for k in range(1, groups + 1):
            first = 1 + (k - 1) * (1 + followers_per_group)
            coleader[k] = first
            role[first] = Role.COLEADER
            group[first : first + 1 + followers_per_group] = k
        return cls(role=role, group=group, coleader=coleader)

    @property
    def size(self) -> int:
        """Number of UAVs ``N``."""
        return int(self.role.shape[0])

    @property
    def groups(self) -> int:
        """Number of groups ``G``."""
        return int(self.coleader.shape[0] - 1)

    def role_name(self, uav: int) -> str:
        """``"leader"``, ``"coleader"`` or ``"follower"``."""
        return str(Role(int(self.role[uav])))

    def default_sysid(self) -> NDArray[np.int64]:
        """MAVLink system id of each uav under the default mapping: ``uav % 255 + 1``.

        Past 255 vehicles ids repeat; such vehicles are told apart by their link.
        """
        return np.arange(self.size, dtype=np.int64) % 255 + 1


@dataclass(frozen=True)
class ControlOutput:
    """The result of one swarm-controller step.

    Attributes
    ----------
    accel_ned_mps2 : ndarray, shape (N, 3)
        Acceleration command per uav [m/s^2; common local NED], already within the limits.
    target_ned_m : ndarray, shape (N, 3)
        Where each uav should be now (its slot in the current formation) [m; common NED].
    err_m : ndarray, shape (N,)
        Distance from each uav to its target [m].
    stage : int
        Index of the mission stage in force (-1 before the first).
    saturated : ndarray of bool, shape (N,)
        True where the acceleration command was cut to the limit.
    """

    accel_ned_mps2: NDArray[np.float64]
    target_ned_m: NDArray[np.float64]
    err_m: NDArray[np.float64]
    stage: int
    saturated: NDArray[np.bool_]
