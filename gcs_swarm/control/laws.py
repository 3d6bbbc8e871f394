"""The paper's control laws (Eq. 7 co-leaders, Eq. 21 followers) in vector-offset form.

Hierarchy and communication (Sec. III-A)
----------------------------------------
* The swarm leader (uav 0) flies its route; it listens to nobody.
* Co-leader ``k`` keeps its slot relative to the swarm leader (the ``U_lea`` term of Eq. 7) and
  talks to the other co-leaders (``U_mut`` and the velocity consensus of Eq. 7) on a ring.
* A follower keeps its slot relative to its own co-leader (``U_lea`` of Eq. 21) and talks to
  the followers of its own group on a ring (``U_mut`` of Eq. 21). The group's graph is the
  paper's Eq. 48: a star from the co-leader plus a ring through the followers; with
  ``mutual_weight = 1`` the follower rows of :attr:`FormationGraph.M` are exactly the follower
  rows of Eq. 48. UAVs of other groups enter a follower's law only as obstacles (the pairwise
  repulsion of :mod:`gcs_swarm.control.repulsion`, which acts between every pair).

Why vector offsets (a choice where the paper is vague)
------------------------------------------------------
Eq. 2 is a potential on scalar distances, ``k/2 (||d|| - l)^2``: its minima include every
rotation and mirror image of the formation, so a swarm can settle rotated. We use the vector
form ``k/2 ||q_i - q_j - (s_i - s_j)||^2`` (``s`` the slots): same gradient magnitude at the
desired distance, a unique minimum, and a *linear* law, which is what makes the prescribed-time
transform of :mod:`gcs_swarm.control.timescale` exact.

Damping (the ``-b q'`` of Eq. 7 / 21) acts on the velocity relative to the parent (leader or
co-leader) and the parent's acceleration is fed forward: absolute damping would make a swarm
moving at ``v`` lag its slots by ``b v / k``.

With ``X_i = q_i - s_i`` (position minus slot relative to the leader), the local law of uav i is

    l_i = -M_i (k_s X + b_s V) + c_s R_i V

where ``M_i`` is row i of ``I_parent + w L_mut`` (own error relative to the parent plus ``w`` times
the mutual offset errors), ``R_i`` picks the velocity relative to the parent, and
``(k_s, b_s, c_s) = (k a'^2, b a', a''/a')`` are the time-scaled gains. The command is cascaded
down the hierarchy, ``u_follower = l_follower + l_coleader + u_leader``, which is the feed-forward of
the parent's acceleration.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from ..compiled import SMALL_FLEET_MAX, formation_accel_dense
from ..swarm import Role, SwarmLayout

__all__ = ["FormationGraph", "formation_accel", "formation_accel_vectorised", "group_laplacian", "ring_edges"]

_NO_ROWS = np.zeros(0, dtype=np.bool_)

FloatArray = NDArray[np.float64]

#: Above this many UAVs the coupling matrices are sparse (CSR); below, dense is faster.
DENSE_MAX = 400


def ring_edges(members: NDArray[np.int64]) -> list[tuple[int, int]]:
    """Undirected ring edges through ``members`` in order (one edge for 2, none for 1)."""
    m = len(members)
    if m < 2:
        return []
    if m == 2:
        return [(int(members[0]), int(members[1]))]
    return [(int(members[i]), int(members[(i + 1) % m])) for i in range(m)]


def group_laplacian(followers: int, mutual_weight: float = 1.0) -> FloatArray:
    """The Laplacian of one group's graph (Eq. 48): co-leader (row 0) to every follower, followers on a ring."""
    n = followers + 1
    L = np.zeros((n, n))
    edges = [(0, i) for i in range(1, n)]
    w_edges = ring_edges(np.arange(1, n))
    for i, j in edges:
        L[i, j] -= 1.0
        L[j, i] -= 1.0
        L[i, i] += 1.0
        L[j, j] += 1.0
    for i, j in w_edges:
        L[i, j] -= mutual_weight
        L[j, i] -= mutual_weight
        L[i, i] += mutual_weight
        L[j, j] += mutual_weight
    return L


@dataclass(frozen=True)
class FormationGraph:
    """The communication graph of a hierarchical swarm as the matrices of the local law.

    Attributes
    ----------
    parent : ndarray of int, shape (N,)
        The uav each uav keeps its slot relative to (0 for the leader itself and co-leaders).
    cascade : ndarray of int, shape (N,)
        The uav whose local term is fed forward (a follower's co-leader; 0 otherwise, whose
        local term is zero).
    M : ndarray or scipy.sparse.csr_matrix, shape (N, N)
        Position/velocity coupling (row 0 zero).
    R : ndarray or scipy.sparse.csr_matrix, shape (N, N)
        Relative-velocity selector ``v_i - v_parent`` (row 0 zero).
    mutual_edges : ndarray of int, shape (E, 2)
        The ``U_mut`` edges (co-leader ring and the follower rings).
    mutual_weight : float
        Weight ``w`` of the mutual terms relative to the parent term.
    """

    parent: NDArray[np.int64]
    cascade: NDArray[np.int64]
    M: FloatArray | sp.csr_matrix
    R: FloatArray | sp.csr_matrix
    mutual_edges: NDArray[np.int64]
    mutual_weight: float

    @classmethod
    def build(cls, layout: SwarmLayout, mutual_weight: float = 0.5) -> FormationGraph:
        if not (np.isfinite(mutual_weight) and mutual_weight >= 0):
            raise ValueError(f"FormationGraph: mutual_weight must be >= 0, got {mutual_weight!r}")
        n = layout.size
        role = layout.role
        parent = np.zeros(n, dtype=np.int64)
        followers = np.flatnonzero(role == Role.FOLLOWER)
        parent[followers] = layout.coleader[layout.group[followers]]
        cascade = parent.copy()
        cascade[role == Role.COLEADER] = 0
        edges: list[tuple[int, int]] = ring_edges(layout.coleader[1:])
        for k in range(1, layout.groups + 1):
            members = np.flatnonzero((layout.group == k) & (role == Role.FOLLOWER))
            edges += ring_edges(members)
        e = np.array(edges, dtype=np.int64).reshape(-1, 2)
        others = np.arange(1, n)
        rows = [others, others]
        cols = [others, parent[others]]
        vals = [np.ones(n - 1), -np.ones(n - 1)]
        r_mat = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))
        if len(e):
            w = mutual_weight
            rows += [e[:, 0], e[:, 1], e[:, 0], e[:, 1]]
            cols += [e[:, 0], e[:, 1], e[:, 1], e[:, 0]]
            vals += [np.full(len(e), w), np.full(len(e), w), np.full(len(e), -w), np.full(len(e), -w)]
        m_mat = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))
        m_mat.sum_duplicates()
        M: FloatArray | sp.csr_matrix = m_mat.toarray() if n <= DENSE_MAX else m_mat
        R: FloatArray | sp.csr_matrix = r_mat.toarray() if n <= DENSE_MAX else r_mat
        return cls(parent=parent, cascade=cascade, M=M, R=R, mutual_edges=e, mutual_weight=float(mutual_weight))

    def dense_M(self) -> FloatArray:
        """``M`` as a dense array (for tests and analysis)."""
        return self.M.toarray() if isinstance(self.M, sp.spmatrix | sp.sparray) else np.asarray(self.M)


def formation_accel(
    x_m: FloatArray,
    v_mps: FloatArray,
    graph: FormationGraph,
    k_s: float,
    b_s: float,
    c_s: float,
    dead: NDArray[np.bool_] | None = None,
) -> FloatArray:
    """The cascaded formation acceleration relative to the leader's [m/s^2; NED].

    Parameters
    ----------
    x_m : ndarray, shape (N, 3)
        Position minus slot (relative to the leader) of each uav [m; NED]; at the formation every
        row equals the leader's row.
    v_mps : ndarray, shape (N, 3)
        Velocity [m/s; NED].
    k_s, b_s, c_s : float
        Time-scaled stiffness [1/s^2], damping [1/s] and the ``a''/a'`` correction [1/s].
    dead : ndarray of bool, shape (N,), optional
        UAVs whose local term is dropped (their followers then track their ideal slot).

    Returns
    -------
    ndarray, shape (N, 3)
        To be added to the leader's acceleration; row 0 is zero.
    """
    if x_m.shape[0] <= SMALL_FLEET_MAX and isinstance(graph.M, np.ndarray) and isinstance(graph.R, np.ndarray):
        # a small swarm's dense graph: one compiled loop (~5 us where these numpy calls took ~25)
        rows = _NO_ROWS if dead is None else np.ascontiguousarray(dead, dtype=np.bool_)
        return formation_accel_dense(np.ascontiguousarray(x_m, dtype=np.float64),
                                     np.ascontiguousarray(v_mps, dtype=np.float64), graph.M, graph.R,
                                     graph.cascade, float(k_s), float(b_s), float(c_s), rows)
    return formation_accel_vectorised(x_m, v_mps, graph, k_s, b_s, c_s, dead)


def formation_accel_vectorised(x_m: FloatArray, v_mps: FloatArray, graph: FormationGraph, k_s: float, b_s: float,
                               c_s: float, dead: NDArray[np.bool_] | None = None) -> FloatArray:
    """:func:`formation_accel` by matrix products (any graph; the general twin)."""
    y = k_s * x_m + b_s * v_mps
    local = c_s * (graph.R @ v_mps) - graph.M @ y
    if dead is not None:
        local[dead] = 0.0
    return local + local[graph.cascade]
