"""A mission anchored to the Earth: its vehicles must stand on their launch slots.

Without an ``origin`` the launch grid is laid over the fleet wherever it stands
(:func:`gcs_swarm.flight.goto.launch_assignment`). A mission with ``origin: {lat_deg, lon_deg,
alt_amsl_m}`` fixes where it flies: the link's common frame is that origin (its positions are
mission NED), each vehicle takes the uav whose launch slot is nearest (the same minimum sum of
squares), and a vehicle farther than :func:`launch_tolerance_m` from its slot refuses the flight
before anything arms, naming it, how far it stands and which way its slot lies: the operator
moves it, or fixes the file.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from ..errors import FlightError

__all__ = ["GROUND_NOTE_M", "anchored_assignment", "ground_note", "launch_tolerance_m"]

#: The smallest tolerance [m]: a GPS without RTK stands a couple of metres off where it is.
MIN_LAUNCH_TOLERANCE_M = 3.0
#: The leader's ground this far [m] above or below the origin's ``alt_amsl_m`` is told: a GPS's
#: altitude is good to a few metres, and the flight is flown from the leader's ground anyway.
GROUND_NOTE_M = 5.0


def ground_note(leader_up_m: float, leader: str) -> str:
    """What the operator is told when the leader stands ``leader_up_m`` [m] above (below:
    negative) the origin's altitude; "" within :data:`GROUND_NOTE_M`. The flight's altitudes are
    above the leader's ground, but a sphere given in ``center_latlon_alt`` (m AMSL) was placed
    about the origin's altitude: that far off, it is that much nearer the swarm, or farther."""
    if not abs(leader_up_m) > GROUND_NOTE_M:
        return ""
    return (f"gcs-swarm: warning: the leader ({leader}) stands {abs(leader_up_m):.1f} m "
            f"{'above' if leader_up_m > 0 else 'below'} the mission's origin alt_amsl_m; altitudes are flown "
            "above its ground, but obstacles given in m AMSL were placed about the origin's: check it")


def launch_tolerance_m(launch_ne_m: ArrayLike) -> float:
    """How far [m] a vehicle may stand from its launch slot: half the closest two slots' distance
    (nearer to another slot than to its own, the assignment would be a guess), at least
    :data:`MIN_LAUNCH_TOLERANCE_M`."""
    grid = np.asarray(launch_ne_m, dtype=np.float64).reshape(-1, 2)
    if len(grid) < 2:
        return MIN_LAUNCH_TOLERANCE_M
    d, _ = cKDTree(grid).query(grid, k=2)
    return max(MIN_LAUNCH_TOLERANCE_M, 0.5 * float(d[:, 1].min()))


def _bearing(dn: float, de: float) -> str:
    names = ["north", "north-east", "east", "south-east", "south", "south-west", "west", "north-west"]
    return names[round(math.degrees(math.atan2(de, dn)) % 360.0 / 45.0) % 8]


def anchored_assignment(ground_ne_m: ArrayLike, launch_ne_m: ArrayLike, names: Sequence[str], *,
                        keep_order: bool = False, tolerance_m: float | None = None) -> NDArray[np.intp]:
    """Which vehicle takes which uav's launch slot, the slots fixed on the Earth.

    Parameters
    ----------
    ground_ne_m : array_like, shape (N, 2)
        Where the vehicles stand [m; north, east of the mission's origin].
    launch_ne_m : array_like, shape (N, 2)
        The launch slots [m; north, east of the mission's origin].
    names : sequence of str
        The vehicles' names (for the error).
    keep_order : bool
        Vehicle ``i`` is uav ``i`` (an explicit ``--sysids`` mapping).
    tolerance_m : float, optional
        Default :func:`launch_tolerance_m`.

    Returns
    -------
    order : ndarray of int, shape (N,)
        uav ``i`` is the vehicle ``order[i]``.

    Raises
    ------
    FlightError
        Naming every vehicle farther than the tolerance from its slot (the farthest first).
    """
    g = np.asarray(ground_ne_m, dtype=np.float64).reshape(-1, 2)
    grid = np.asarray(launch_ne_m, dtype=np.float64).reshape(-1, 2)
    if g.shape != grid.shape:
        raise ValueError(f"anchored_assignment: {len(g)} vehicles for {len(grid)} launch slots")
    tol = launch_tolerance_m(grid) if tolerance_m is None else float(tolerance_m)
    # first the vehicles standing on no slot at all (the assignment would shuffle the others
    # to fill the slot they left)
    near_d, near_k = cKDTree(grid).query(g, k=1)
    stray = [int(v) for v in np.argsort(-near_d) if near_d[v] > tol and not keep_order]
    if stray:
        shown = "; ".join(f"{names[v]} stands {near_d[v]:.1f} m from the nearest launch slot (uav {near_k[v]}'s; it lies "
                          f"{_bearing(*(grid[near_k[v]] - g[v]))})" for v in stray[:10])
        raise FlightError(_refusal(len(stray), tol, shown, len(stray) > 10))
    if keep_order:
        order = np.arange(len(g))
    else:
        cost = ((grid[:, None, :] - g[None, :, :]) ** 2).sum(axis=2)
        rows, cols = linear_sum_assignment(cost)
        order = np.empty(len(g), dtype=np.intp)
        order[rows] = cols
    off = grid - g[order]  # from each vehicle to its slot [m; north, east]
    dist = np.hypot(off[:, 0], off[:, 1])
    far = [int(i) for i in np.argsort(-dist) if dist[i] > tol]
    if far:
        shown = "; ".join(f"{names[order[i]]} stands {dist[i]:.1f} m from the slot of uav {i} "
                          f"(it lies {_bearing(off[i, 0], off[i, 1])})" for i in far[:10])
        raise FlightError(_refusal(len(far), tol, shown, len(far) > 10))
    return order


def _refusal(count: int, tol: float, shown: str, more: bool) -> str:
    return (f"the mission is anchored to the Earth (origin:) and {count} vehicle(s) stand farther than "
            f"{tol:.1f} m from their launch slots: {shown}{' (...)' if more else ''}; move them there, or fix the "
            "mission's origin (gcs-swarm check MISSION --homes-file FILE writes the slots' positions)")
