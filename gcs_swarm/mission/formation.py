"""Formation geometry: the standard configuration, the bijection transform, slot assignment.

Standard configuration (Eq. 3, Eq. 49)
--------------------------------------
The paper's group pattern (Eq. 49) is the co-leader at the origin and six followers at
``(-2,0) (-1,-1) (-1,1) (1,-1) (1,1) (2,0)``: the first ring of the lattice ``{(i, j): i + j even}``
stretched along its first axis (an "ellipse", Sec. II-C). :func:`standard_pattern` generalises it
to any count by taking lattice points in order of the elongated norm ``i^2 + 1.5 j^2`` (then by
angle); for 6 points it is exactly Eq. 49. Patterns are normalised so that the closest two points
are 1 apart; the first axis is *forward* (the formation heading), the second *right*.

The same pattern places the co-leaders around the swarm leader (two levels, Fig. 1a): follower
slots are ``spacing_m * pattern(n)`` relative to their co-leader and co-leader slots
``group_spacing_m * pattern(G)`` relative to the leader, with ``group_spacing_m`` defaulting to
``2 r_group + spacing_m`` so that no two slots of the swarm are closer than ``spacing_m``.

Bijection transform (Eq. 43-47)
-------------------------------
The plane around the leader is split into triangles (sectors) with the leader as a vertex and two
angularly adjacent co-leader slots as the other vertices (Sec. IV-B). In each triangle one linear
map (affine with the leader fixed) takes the virtual (standard) co-leader slots onto the real
ones; together they form a piecewise-linear homeomorphism of the plane (:class:`FanBijection`)
as long as the real co-leaders keep the cyclic order and every sector stays under 180 degrees,
which is checked. Followers' slots are mapped through the triangle that contains their virtual
slot, then scaled about their co-leader by ``group_scale`` (the ``lambda`` of Eq. 43; note the
paper's ``lambda > 1`` *shrinks*, our ``group_scale < 1`` shrinks: ``group_scale = 1/lambda``).

Control in the virtual configuration mapped back with the inverse (Eq. 45-46): every UAV keeps
the matrix of the triangle holding its virtual slot for the whole stage. The nominal gains are
isotropic, so ``T_i^{-1} (-k T_i e) = -k e``: the law computed on virtual coordinates and mapped
back is the law in real coordinates with the mapped targets, which is what the controller
evaluates (``tests/test_mission_formation.py`` checks the identity).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from ..control.assignment import assign_slots
from ..swarm import Role, SwarmLayout

__all__ = [
    "FanBijection",
    "assign_slots",
    "launch_grid",
    "rotation_2d",
    "standard_pattern",
    "swarm_slots",
    "turn_angle_from_chord",
]

FloatArray = NDArray[np.float64]

#: Largest swarm whose launch grid uses the exact (O(N^3)) assignment.
ASSIGN_MAX = 2000

#: Eq. 49: the group pattern (columns are points, last column the co-leader itself).
PAPER_EQ49 = np.array([[-2, -1, -1, 1, 1, 2, 0], [0, -1, 1, -1, 1, 0, 0]], dtype=np.float64)


def standard_pattern(count: int) -> FloatArray:
    """``count`` slots around a centre, shape (count, 2) [forward, right], nearest pair 1 apart.

    For ``count == 6`` the points are the paper's Eq. 49 (divided by sqrt(2)), in its order; up to 5
    a regular polygon (2: abreast, 3: a forward-pointing triangle, 1: one slot behind); from 7 on
    the nearest points of Eq. 49's lattice in the elongated norm.
    """
    if count < 0:
        raise ValueError(f"standard_pattern: count must be >= 0, got {count}")
    if count == 0:
        return np.zeros((0, 2))
    if count == 6:
        return PAPER_EQ49[:, :6].T / math.sqrt(2.0)
    if count <= 5:
        # a regular polygon, no point nearer than 1 to the centre or to another point
        radius = max(1.0, 0.5 / math.sin(math.pi / count)) if count > 1 else 1.0
        first = math.pi / 2 if count == 2 else (math.pi if count == 1 else 0.0)
        ang = first + 2 * math.pi * np.arange(count) / count
        return radius * np.stack((np.cos(ang), np.sin(ang)), axis=1)
    r = math.ceil(math.sqrt(count)) + 2
    while True:
        gi, gj = np.meshgrid(np.arange(-2 * r, 2 * r + 1), np.arange(-2 * r, 2 * r + 1), indexing="ij")
        i = gi.ravel()
        j = gj.ravel()
        keep = ((i + j) % 2 == 0) & ~((i == 0) & (j == 0))
        i, j = i[keep], j[keep]
        norm = i * i + 1.5 * j * j
        ang = np.mod(np.arctan2(j, i), 2 * np.pi)
        order = np.lexsort((ang, norm))
        if norm[order[count - 1]] < (2 * r) ** 2:  # the ring is complete inside the grid
            pts = np.stack((i[order[:count]], j[order[:count]]), axis=1).astype(np.float64)
            return pts / math.sqrt(2.0)
        r *= 2


def rotation_2d(angle_rad: float) -> FloatArray:
    """Rotation from the formation frame (forward, right) to (north, east) for heading ``angle_rad``."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s], [s, c]])


def turn_angle_from_chord(chord_m: float, radius_m: float) -> float:
    """Eq. 40-41: the turning angle [rad] of an arc of radius ``radius_m`` from its chord.

    Law of cosines in the isosceles triangle (centre, start, end):
    ``cos(theta) = (R^2 + R^2 - chord^2) / (2 R^2)``.
    """
    c = (2 * radius_m**2 - chord_m**2) / (2 * radius_m**2)
    return math.acos(max(-1.0, min(1.0, c)))


class FanBijection:
    """Piecewise-linear bijection of the plane, one linear map per leader-centred triangle.

    Parameters
    ----------
    virtual : array_like, shape (G, 2)
        Co-leader slots in the standard (virtual) configuration, relative to the leader [m].
    real : array_like, shape (G, 2)
        The same co-leaders' slots in the real (target) configuration [m].

    With ``G >= 3`` co-leaders surrounding the leader the fan of triangles covers the plane; with
    ``G`` of 1 or 2, or co-leaders on one side only, one global linear map is used (exact for
    two non-collinear co-leaders, a similarity for one). Two co-leaders on one line through the
    leader (two groups abreast, the default pattern) determine no linear map: the line across
    theirs is then kept fixed and each quadrant mapped linearly.
    """

    def __init__(self, virtual: ArrayLike, real: ArrayLike) -> None:
        v = np.asarray(virtual, dtype=np.float64).reshape(-1, 2)
        w = np.asarray(real, dtype=np.float64).reshape(-1, 2)
        if v.shape != w.shape:
            raise ValueError(f"FanBijection: {v.shape[0]} virtual but {w.shape[0]} real co-leader slots")
        if np.any(np.linalg.norm(v, axis=1) < 1e-9) or np.any(np.linalg.norm(w, axis=1) < 1e-9):
            raise ValueError("FanBijection: a co-leader slot coincides with the leader")
        g = v.shape[0]
        ang_v = np.mod(np.arctan2(v[:, 1], v[:, 0]), 2 * np.pi)
        order = np.argsort(ang_v)
        self.order = order
        gaps_v = np.diff(np.concatenate((ang_v[order], [ang_v[order[0]] + 2 * np.pi])))
        if g >= 2 and gaps_v.min() < 1e-6:
            raise ValueError("FanBijection: two co-leader slots lie on the same ray from the leader")
        fan = g >= 3 and gaps_v.max() < np.pi - 1e-9
        if g == 2 and abs(v[0, 0] * v[1, 1] - v[0, 1] * v[1, 0]) < 1e-9 * np.linalg.norm(v[0]) * np.linalg.norm(v[1]):
            # two co-leaders on a line through the leader (the default 2-group pattern, abreast):
            # no linear map is determined by them. The line across theirs, through the leader, is
            # kept fixed: two more rays, mapped to themselves, make a fan of four quadrants
            # (continuous across the fixed line, linear in each quadrant).
            u = v[0] / np.linalg.norm(v[0])
            perp = np.array([-u[1], u[0]]) * 0.5 * (np.linalg.norm(v[0]) + np.linalg.norm(v[1]))
            # each real co-leader must lie on its own side of the fixed line, as its virtual one does
            s_real = [float(np.dot(wk, u)) for wk in w]
            s_virt = [float(np.dot(vk, u)) for vk in v]
            bad = [k for k, (a, b) in enumerate(zip(s_real, s_virt, strict=True)) if a * b <= 0]
            if bad:
                k = bad[0]
                raise ValueError(
                    f"with two groups abreast, each co-leader keeps its side of the line through the leader "
                    f"between them: group {k + 1}'s standard slot is [{v[k, 0]:.3g}, {v[k, 1]:.3g}] "
                    f"(forward, right), its real slot [{w[k, 0]:.3g}, {w[k, 1]:.3g}] is on the other side; "
                    "swap the two slots, or use stretch")
            self.anchors = 2
            v = np.vstack((v, perp, -perp))
            w = np.vstack((w, perp, -perp))
            g = 4
            ang_v = np.mod(np.arctan2(v[:, 1], v[:, 0]), 2 * np.pi)
            order = np.argsort(ang_v)
            self.order = order
            fan = True
        if fan:
            raw = np.arctan2(w[order, 1], w[order, 0])
            ang_w = np.mod(raw - raw[0], 2 * np.pi)
            gaps_w = np.diff(np.concatenate((ang_w, [2 * np.pi])))
            if np.any(np.diff(ang_w) <= 0) or gaps_w.max() >= np.pi - 1e-9:
                raise ValueError(
                    "FanBijection: the real co-leader slots must keep the standard configuration's "
                    "angular order around the leader with every gap under 180 degrees"
                )
            self.start_angle = ang_v[order]
            a = v[order]
            b = np.roll(a, -1, axis=0)
            a2 = w[order]
            b2 = np.roll(a2, -1, axis=0)
            vm = np.stack((a, b), axis=2)  # (G, 2, 2): columns are the triangle's two vertices
            wm = np.stack((a2, b2), axis=2)
            self.to_real = wm @ np.linalg.inv(vm)  # T_k^{-1} of Eq. 46 (virtual -> real)
        else:
            self.start_angle = np.array([0.0])
            if g == 1:
                # similarity taking v0 to w0
                s = np.linalg.norm(w[0]) / np.linalg.norm(v[0])
                rot = math.atan2(w[0, 1], w[0, 0]) - math.atan2(v[0, 1], v[0, 0])
                m = s * rotation_2d(rot)
            else:
                m, *_ = np.linalg.lstsq(v, w, rcond=None)
                m = m.T
            self.to_real = m[None, :, :]
        det = np.linalg.det(self.to_real)
        if np.any(det <= 1e-12):
            raise ValueError("the real co-leader slots fold the plane (a map of zero or negative area): keep "
                             "the co-leaders in the standard configuration's order around the leader, "
                             "none on the same line through it as another")
        self.to_virtual = np.linalg.inv(self.to_real)  # T_k of Eq. 43 (real -> virtual)

    @property
    def triangles(self) -> int:
        """Number of linear pieces."""
        return int(self.to_real.shape[0])

    def sector_of_virtual(self, pts: ArrayLike) -> NDArray[np.int64]:
        """Index of the triangle that holds each virtual point (shape (M,))."""
        p = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
        if self.triangles == 1:
            return np.zeros(p.shape[0], dtype=np.int64)
        ang = np.mod(np.arctan2(p[:, 1], p[:, 0]), 2 * np.pi)
        k = np.searchsorted(self.start_angle, ang, side="right") - 1
        return np.mod(k, self.triangles).astype(np.int64)

    def sector_of_real(self, pts: ArrayLike) -> NDArray[np.int64]:
        """Index of the triangle that holds each real point (shape (M,))."""
        p = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
        if self.triangles == 1:
            return np.zeros(p.shape[0], dtype=np.int64)
        starts = np.einsum("kij,kj->ki", self.to_real, np.stack((np.cos(self.start_angle), np.sin(self.start_angle)), 1))
        raw = np.arctan2(starts[:, 1], starts[:, 0])
        a0 = raw[0]
        st = np.mod(raw - a0, 2 * np.pi)
        ang = np.mod(np.arctan2(p[:, 1], p[:, 0]) - a0, 2 * np.pi)
        k = np.searchsorted(st, ang, side="right") - 1
        return np.mod(k, self.triangles).astype(np.int64)

    def to_real_points(self, pts: ArrayLike, sector: NDArray[np.int64] | None = None) -> FloatArray:
        """Map virtual points to real ones (Eq. 46), each through its triangle."""
        p = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
        k = self.sector_of_virtual(p) if sector is None else sector
        return np.einsum("mij,mj->mi", self.to_real[k], p)

    def to_virtual_points(self, pts: ArrayLike) -> FloatArray:
        """Map real points to virtual ones (Eq. 45), each through its triangle."""
        p = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
        k = self.sector_of_real(p)
        return np.einsum("mij,mj->mi", self.to_virtual[k], p)


def swarm_slots(
    layout: SwarmLayout,
    coleader_slots: FloatArray,
    follower_slots: FloatArray,
) -> FloatArray:
    """Standard slots of every uav relative to the leader, shape (N, 2) [forward, right; m].

    ``coleader_slots`` (G, 2) relative to the leader, ``follower_slots`` (n, 2) relative to the co-leader.
    """
    n_uav = layout.size
    out = np.zeros((n_uav, 2))
    for k in range(1, layout.groups + 1):
        c = layout.coleader[k]
        out[c] = coleader_slots[k - 1]
        members = np.flatnonzero((layout.group == k) & (layout.role == Role.FOLLOWER))
        out[members] = coleader_slots[k - 1] + follower_slots[: len(members)]
    return out


def launch_grid(slots_ne_m: FloatArray, pitch_m: float) -> FloatArray:
    """Where the fleet hovers before the first stage, shape (N, 2) [north, east; m].

    A square grid of pitch ``pitch_m`` around the leader (at the origin): the ``N - 1`` cells
    nearest the centre, each given to the uav whose first-stage slot (``slots_ne_m``, relative
    to the leader) it is matched to by the minimum-sum-of-squared-distances assignment
    (``scipy.optimize.linear_sum_assignment``). From such a start the synchronous straight paths
    to the slots do not cross (Turpin et al., CAPT), so forming needs no luck. Above
    ``ASSIGN_MAX`` UAVs (the assignment is O(N^3)) the fleet launches in the first formation
    shrunk about the leader to the launch pitch instead (no crossing either: a uniform scaling).
    """
    n = slots_ne_m.shape[0]
    if n == 1:
        return np.zeros((1, 2))
    r = math.ceil(math.sqrt(n)) + 1
    i, j = np.meshgrid(np.arange(-r, r + 1), np.arange(-r, r + 1), indexing="ij")
    cells = np.stack((i.ravel(), j.ravel()), axis=1).astype(np.float64) * pitch_m
    d2 = (cells**2).sum(axis=1)
    order = np.lexsort((np.arctan2(cells[:, 1], cells[:, 0]), d2))
    cells = cells[order[1 : n]]  # skip the centre: the leader's
    out = np.zeros((n, 2))
    if n > ASSIGN_MAX:
        # the O(N^3) assignment does not scale: launch in the first formation shrunk about the
        # leader to the launch pitch; the synchronous paths are then a uniform scaling, which
        # never brings two UAVs closer than the pitch
        d, _ = cKDTree(slots_ne_m).query(slots_ne_m, k=2)
        return slots_ne_m * min(1.0, pitch_m / float(d[:, 1].min()))
    cost = ((slots_ne_m[1:, None, :] - cells[None, :, :]) ** 2).sum(axis=2)
    rows, cols = linear_sum_assignment(cost)
    out[1 + rows] = cells[cols]
    return out
