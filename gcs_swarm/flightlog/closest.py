"""The closest approach of two uavs over a whole flight, for a small fleet: a compiled loop.

:func:`~.analysis.summarize` looks for the smallest distance between two alive uavs at any
tick. Its general way is one k-d tree over every tick at once (``analysis._min_pairwise_kdtree``:
0.4 s for the 430 s, 43-uav paper flight); up to
:data:`~gcs_swarm.compiled.SMALL_FLEET_MAX` uavs :func:`closest_pair_small` compares
every pair of every tick in a loop compiled by numba (8,600 ticks x 903 pairs: ~15 ms). Both
find the same distance; among equal distances the loop keeps the earliest tick and the lowest
pair (``tests/test_flightlog.py`` compares them).
"""

from __future__ import annotations

import math

from numba import njit

__all__ = ["closest_pair_small"]


@njit(cache=True, nogil=True)
def closest_pair_small(pos, ok):
    """Over ticks ``k`` and pairs ``i < j`` with ``ok[k, i] and ok[k, j]``, the closest:
    ``(squared distance [m^2], k, i, j)`` (inf and -1s when no tick has two ``ok`` uavs);
    ``pos`` (T, N, 3) [m], ``ok`` (T, N) bool."""
    best = math.inf
    best_k = -1
    best_i = -1
    best_j = -1
    for k in range(pos.shape[0]):
        for i in range(pos.shape[1]):
            if not ok[k, i]:
                continue
            for j in range(i + 1, pos.shape[1]):
                if not ok[k, j]:
                    continue
                dx = pos[k, i, 0] - pos[k, j, 0]
                dy = pos[k, i, 1] - pos[k, j, 1]
                dz = pos[k, i, 2] - pos[k, j, 2]
                d2 = dx * dx + dy * dy + dz * dz
                if d2 < best:
                    best = d2
                    best_k = k
                    best_i = i
                    best_j = j
    return best, best_k, best_i, best_j
