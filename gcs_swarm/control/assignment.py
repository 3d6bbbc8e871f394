"""Slot assignment: which slot each UAV takes so that the paths do not cross when the swarm forms.

Shared by the mission (the planned assignment, the feasibility check's start off the launch grid)
and the controller (a live start found off the grid), so it lives on the control side.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from ..swarm import Role, SwarmLayout

__all__ = ["assign_slots"]

FloatArray = NDArray[np.float64]


def assign_slots(layout: SwarmLayout, start_rel: FloatArray, slots_rel: FloatArray) -> NDArray[np.int64]:
    """Which virtual slot each uav takes so that paths do not cross when the swarm first forms.

    Two levels of ``scipy.optimize.linear_sum_assignment`` on squared distances (the
    minimum-sum-of-squares assignment, whose straight synchronous paths do not cross; Turpin et
    al., CAPT): groups to co-leader slots by the group's centroid (co-leader and followers move as
    a group), then within each group followers to follower slots.

    Parameters
    ----------
    start_rel, slots_rel : ndarray, shape (N, 2)
        Current positions and the slots of the virtual uavs (identity order), relative to the leader.

    Returns
    -------
    ndarray of int, shape (N,)
        ``perm``: uav ``i`` takes the slot of virtual uav ``perm[i]`` (``perm[0] == 0``).
    """
    n = layout.size
    perm = np.arange(n)
    groups = layout.groups
    members = [np.flatnonzero(layout.group == k) for k in range(groups + 1)]
    fol = [m[layout.role[m] == Role.FOLLOWER] for m in members]
    # groups: centroid of the uavs vs centroid of the slots
    cent_now = np.array([start_rel[members[k]].mean(axis=0) for k in range(1, groups + 1)])
    cent_slot = np.array([slots_rel[members[k]].mean(axis=0) for k in range(1, groups + 1)])
    cost = ((cent_now[:, None, :] - cent_slot[None, :, :]) ** 2).sum(axis=2)
    rows, cols = linear_sum_assignment(cost)
    for g_real, g_slot in zip(rows + 1, cols + 1, strict=True):
        perm[layout.coleader[g_real]] = layout.coleader[g_slot]
        src = fol[g_real]
        dst = fol[g_slot]
        if len(src) == 0:
            continue
        c = ((start_rel[src][:, None, :] - slots_rel[dst][None, :, :]) ** 2).sum(axis=2)
        r2, c2 = linear_sum_assignment(c)
        perm[src[r2]] = dst[c2]
    return perm
