"""The detour planner: where the swarm's planned paths meet an obstacle, open the formation around it.

The stages say where the formation is at each deadline; the route says where the leader goes.
Their virtual paths (the linear prediction of :mod:`.feasibility`, what the controller's laws
alone would fly) may pass through an obstacle beside the route. A user could write reshape
stages around it by hand; :func:`plan_detours` does it for them with the map of
:mod:`gcs_swarm.control.detour` (the paper's bijection, timed to the obstacle):

1. **Keep-out.** Each obstacle that reaches the flight level keeps out a disc of radius
   ``R = r + safety_distance_m + sensing_band_m + detour_margin_m`` around its axis (``r`` its
   horizontal radius there): outside it the obstacle's repulsion is silent, so the formation
   flies exactly the map's image, and ``detour_margin_m`` is room for the autopilot's tracking
   error, wind and the telemetry's age.
2. **When.** A passage lasts while any uav's virtual path is within ``R`` of the obstacle
   *along* the route (``|xi| <= R``: the only times a uav could be inside the disc).
   Obstacles whose virtual paths stay outside their discs need nothing.
3. **Where.** Across the route (``eta``, the lateral coordinate, right positive), the plane is
   cut at the obstacles' axes; every uav keeps the side of its path's mean lateral position for
   the whole passage. Each side's piece is shifted just clear of the disc (the outer pieces) or,
   between two obstacles, shifted and compressed into the gate (never below
   :func:`min_scale`, which keeps every pair of one piece outside the sensing radius). When a
   gate is too narrow for the uavs on its natural side, the uavs are moved to the pieces outside
   it (the formation splits around both obstacles); when even that does not fit, the passage is
   refused, naming the obstacles and what to change.
4. **How fast.** The map opens before the passage and closes after it along a smootherstep whose
   peak lateral acceleration is ``detour_accel_frac`` of the stage's acceleration allowance
   (:data:`ACCEL_SHARE`): ``T = sqrt(5.77 D / a)`` for a largest displacement ``D``. Passages
   whose openings would overlap are planned as one (a common frame, every obstacle's disc).

The detours change where each uav flies, not the stages' clocks: the virtual swarm still meets
every deadline in its prescribed time, and the real one meets the deadline's image under the
map (a deadline whose slot sits inside an obstacle's disc is moved out of it, and reported).
Pure: the mission's geometry and its predicted paths in, a :class:`Detours` out.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from ..control.detour import RAMP_PEAK_ACCEL, Detour, DetourSet
from .prediction import Problem

if TYPE_CHECKING:
    from .mission import Mission

__all__ = ["ACCEL_SHARE", "Detours", "keepout_radii_m", "min_scale", "plan_detours"]

FloatArray = NDArray[np.float64]

#: The share of a stage's acceleration allowance (``accel_margin x max_accel_mps2``) a detour's
#: opening may use at its peak: the formation's own laws keep the rest.
ACCEL_SHARE = 0.35
#: The shortest opening [s]: below it the map's jerk is more than an autopilot's shaper passes.
MIN_RAMP_S = 3.0


@dataclass
class Detours:
    """What :func:`plan_detours` found: the detours, the refusals, and notes for the report."""

    detours: DetourSet = field(default_factory=DetourSet)
    problems: list[Problem] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


def min_scale(mission: Mission) -> float:
    """The least lateral compression a detour may give a piece: its closest slots stay outside
    the sensing radius (plus 10 %), where the pair repulsion would bend the formation."""
    return float(min(1.0, 1.1 * mission.sensing_radius_m / min_slot_distance_m(mission)))


def min_slot_distance_m(mission: Mission) -> float:
    """The closest two slots of any stage [m]."""
    from scipy.spatial import cKDTree

    best = math.inf
    n = mission.layout.size
    if n < 2:
        return math.inf
    for st in mission.stages:
        d, _ = cKDTree(st.slots_virtual_ned_m[:, :2]).query(st.slots_virtual_ned_m[:, :2], k=2)
        best = min(best, float(d[:, 1].min()))
    return best


def keepout_radii_m(mission: Mission) -> FloatArray:
    """(M,) each obstacle's keep-out radius around its axis (or centre) at the flight level [m]
    (0 for an obstacle the swarm flies over or under: a cylinder whose top, or a sphere whose
    extent, stays ``detour_margin_m`` below or above the mission altitude)."""
    ob = mission.obstacles
    spec = mission.spec.obstacles
    reach = ob.safety_distance_m + mission.obstacle_band_m + spec.detour_margin_m
    z = -mission.altitude_m
    out = []
    for c, r in zip(ob.sphere_center_ned_m, ob.sphere_radius_m, strict=True):
        dz = abs(float(c[2]) - z)
        grow = float(r) + reach
        out.append(math.sqrt(grow * grow - dz * dz) if dz < grow else 0.0)
    for r, top in zip(ob.cylinder_radius_m, ob.cylinder_top_down_m, strict=True):
        # NED down of the top: the swarm flies over it only well above it
        over = z < float(top) - reach
        out.append(0.0 if over else float(r) + reach)
    return np.array(out, dtype=np.float64)


def _centers_ne(mission: Mission) -> FloatArray:
    ob = mission.obstacles
    return np.concatenate((ob.sphere_center_ned_m[:, :2], ob.cylinder_center_ne_m), axis=0).reshape(-1, 2)


@dataclass
class _Passage:
    obstacles: list[int]
    t_in: float
    t_out: float
    origin: FloatArray
    along: FloatArray
    normal: FloatArray


def plan_detours(mission: Mission, times_s: FloatArray, paths_ned_m: FloatArray) -> Detours:
    """Detours for ``mission`` from its virtual paths (see the module docstring).

    Parameters
    ----------
    times_s : ndarray, shape (S,)
        Sample times [s, mission time], increasing.
    paths_ned_m : ndarray, shape (S, N, 3)
        Where each virtual slot's uav is at each sample on the controller's laws alone
        [m; mission NED] (uav ``i`` flies slot ``i`` under the planned assignment).
    """
    out = Detours()
    ob = mission.obstacles
    if ob.count == 0 or mission.layout.size == 0 or len(times_s) < 2:
        return out
    radii = keepout_radii_m(mission)
    centers = _centers_ne(mission)
    xy = paths_ned_m[:, :, :2]
    dt = float(np.median(np.diff(times_s)))
    passages: list[_Passage] = []
    for k in range(ob.count):
        R = radii[k]
        if R <= 0:
            continue
        rel = xy - centers[k]
        dist = np.sqrt(np.einsum("sni,sni->sn", rel, rel))
        if dist.min() >= R:
            continue  # the virtual paths stay clear: nothing to do
        # the route's direction where the leader passes closest
        s_near = int(np.argmin(dist[:, 0]))
        along = _direction(mission, float(times_s[s_near]))
        normal = np.array([-along[1], along[0]])
        xi = rel @ along
        # the uavs move along the route by up to speed x dt between two samples
        slack = _fastest(mission) * dt
        near = (np.abs(xi) <= R + slack).any(axis=1)
        idx = np.flatnonzero(near)
        passages.append(_Passage([k], float(times_s[idx[0]]) - dt, float(times_s[idx[-1]]) + dt,
                                 centers[k].copy(), along, normal))
    if not passages:
        return out
    passages.sort(key=lambda p: p.t_in)
    detours: list[Detour] = []
    i = 0
    while i < len(passages):
        group = passages[i]
        j = i
        while True:
            det, problems = _layout(mission, group, times_s, xy, radii, centers)
            nxt = passages[j + 1] if j + 1 < len(passages) else None
            if det is not None and nxt is not None and nxt.t_in - _ramp_s(det) < det.t_end_s:
                # the next passage opens before this one has closed: plan both as one
                group = _merge(group, nxt)
                j += 1
                continue
            break
        if det is None:
            out.problems.extend(problems)  # none: the paths were clear after all
        else:
            detours.append(det)
            names = ", ".join(str(k) for k in det.obstacles)
            disp = _largest_displacement(det, times_s, xy, group)
            out.notes.append(f"detour around obstacle{'s' if len(det.obstacles) > 1 else ''} {names}: "
                             f"opens {det.t_start_s:.1f}-{det.t_open_s:.1f} s, closes {det.t_close_s:.1f}-"
                             f"{det.t_end_s:.1f} s, paths moved up to {disp:.1f} m across the route")
        i = j + 1
    # two detours may still touch after the merges (an opening clipped at the mission's start)
    detours.sort(key=lambda d: d.t_start_s)
    for a, b in itertools.pairwise(detours):
        if b.t_start_s < a.t_end_s:
            mid = 0.5 * (a.t_end_s + b.t_start_s)
            out.problems.append(Problem(-1, "obstacles.items", None, (
                f"the detours around obstacles {list(a.obstacles)} and {list(b.obstacles)} would overlap "
                f"at {mid:.1f} s and could not be planned as one; move one of the obstacles' passages "
                "apart along the route, or lengthen the route between them"), "clearance"))
            return out
    out.detours = DetourSet(tuple(detours))
    return out


def _fastest(mission: Mission) -> float:
    return float(mission.limits.max_speed_mps)


def _direction(mission: Mission, t_s: float) -> FloatArray:
    h = mission.route.heading_at(t_s)
    return np.array([math.cos(h), math.sin(h)])


def _merge(a: _Passage, b: _Passage) -> _Passage:
    return _Passage(a.obstacles + b.obstacles, min(a.t_in, b.t_in), max(a.t_out, b.t_out), a.origin, a.along,
                    a.normal)


def _ramp_s(det: Detour) -> float:
    return det.t_open_s - det.t_start_s


def _largest_displacement(det: Detour, times_s: FloatArray, xy: FloatArray, group: _Passage) -> float:
    w = (times_s >= group.t_in) & (times_s <= group.t_out)
    eta = (xy[w] - det.origin_ne_m) @ det.normal_ne  # (S', N)
    p = det.piece_of_slot
    d = (det.scale[p] - 1.0) * (eta - det.center_m[p]) + det.shift_m[p]
    return float(np.abs(d).max()) if d.size else 0.0


def _layout(mission: Mission, group: _Passage, times_s: FloatArray, xy: FloatArray, radii: FloatArray,
            centers: FloatArray) -> tuple[Detour | None, list[Problem]]:
    """The pieces of one passage, their maps and the opening's timing (None and the problems
    when it cannot be flown)."""
    origin, normal = group.origin, group.normal
    w = (times_s >= group.t_in) & (times_s <= group.t_out)
    eta = (xy[w] - origin) @ normal  # (S', N) lateral position of every uav over the passage
    lo, hi = eta.min(axis=0), eta.max(axis=0)
    mid = eta.mean(axis=0)
    # the discs across the route, merged where they overlap
    blocks = sorted(((float((centers[k] - origin) @ normal) - radii[k], float((centers[k] - origin) @ normal)
                      + radii[k], [k]) for k in group.obstacles), key=lambda b: b[0])
    merged: list[list] = []
    for b in blocks:
        if merged and b[0] <= merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], b[1])
            merged[-1][2] = merged[-1][2] + b[2]
        else:
            merged.append([b[0], b[1], list(b[2])])
    kb = len(merged)
    order = np.argsort(mid, kind="stable")
    # the natural cut: each uav on the side of each block's middle its path keeps on average
    splits = np.array([0.5 * (b[0] + b[1]) for b in merged])
    a_min = min_scale(mission)
    best = _fit(order, mid, lo, hi, merged, splits, a_min)
    problems: list[Problem] = []
    if best is None:
        names = ", ".join(str(k) for b in merged for k in b[2])
        widths = [merged[j + 1][0] - merged[j][1] for j in range(kb - 1)]
        gate = f"; the gate between them is {min(widths):.1f} m wide between the keep-out discs" if widths else ""
        problems.append(Problem(-1, f"obstacles.items[{merged[0][2][0]}]", None, (
            f"the swarm cannot pass obstacles {names} at {group.t_in:.1f}-{group.t_out:.1f} s: no split of the "
            f"formation fits between their keep-out discs (radius = obstacle + safety_distance_m + "
            f"sensing_band_m + detour_margin_m){gate}, even compressed to {a_min:.2f} of its width; "
            "move the route away, narrow the formation before the passage (a reshape stage with a smaller "
            "stretch across), or lower detour_margin_m"), "clearance"))
        return None, problems
    piece, scale, center, shift = best
    need = _needed_opening(group, times_s, xy, radii, centers, merged, piece, scale, center, shift)
    # the largest lateral displacement of any uav over the passage sets the opening's length
    disp = float(np.abs((scale[piece] - 1.0) * (eta - center[piece]) + shift[piece]).max())
    c = mission.spec.control
    allowance = c.accel_margin * mission.limits.max_accel_mps2
    if not (need > 0).any():
        return None, []  # the paths clear every disc already: nothing to open
    # the gentlest opening that is in time; if none is, the map opens before the mission does
    # (the fleet forms up on the launch grid's image, Mission.start_ned_m), which costs the
    # stages nothing, rather than a faster opening the stages' own accelerations add to
    ramp = max(MIN_RAMP_S, math.sqrt(RAMP_PEAK_ACCEL * disp / (ACCEL_SHARE * allowance))) if disp > 0 else MIN_RAMP_S
    timing = _fit_ramps(times_s, need, ramp, mission.duration_s)
    if timing is None:
        timing = _fit_ramps(times_s, need, ramp, mission.duration_s, open_at_start=True)
    assert timing is not None  # open from the start always covers a need that exists
    t_start, t_open, t_close, t_end = timing
    det = Detour(t_start_s=t_start, t_open_s=t_open, t_close_s=t_close, t_end_s=t_end,
                 origin_ne_m=origin.copy(), normal_ne=normal.copy(), splits=splits, scale=scale, center_m=center,
                 shift_m=shift, piece_of_slot=piece, obstacles=tuple(sorted(group.obstacles)))
    return det, problems


def _needed_opening(group: _Passage, times_s: FloatArray, xy: FloatArray, radii: FloatArray, centers: FloatArray,
                    blocks: list[list], piece: NDArray[np.int64], scale: FloatArray, center: FloatArray,
                    shift: FloatArray) -> FloatArray:
    """(S,) how open the map must be at each sample for every uav to be outside every keep-out
    disc of the passage: a uav at ``(xi, eta)`` with full displacement ``d`` needs ``beta`` with
    ``eta + beta d`` past the disc's chord at ``xi`` on its own side (0: already outside)."""
    eta = (xy - group.origin) @ group.normal  # (S, N)
    d = (scale[piece] - 1.0) * (eta - center[piece]) + shift[piece]
    need = np.zeros(len(times_s))
    for j, blk in enumerate(blocks):
        left = piece <= j  # the uavs whose piece lies left of this block
        for k in blk[2]:
            rel = xy - centers[k]
            xi = rel @ group.along
            c = float((centers[k] - group.origin) @ group.normal)
            half = np.sqrt(np.maximum(radii[k] * radii[k] - xi * xi, 0.0))
            inside = np.abs(xi) < radii[k]
            with np.errstate(divide="ignore", invalid="ignore"):
                # left: eta + beta d <= c - half; right: eta + beta d >= c + half
                gap = np.where(left[None, :], eta - (c - half), (c + half) - eta)
                push = np.where(left[None, :], -d, d)
                beta = np.where(gap <= 0, 0.0, np.where(push > 1e-9, gap / push, np.inf))
            beta = np.where(inside, beta, 0.0)
            need = np.maximum(need, np.minimum(beta.max(axis=1), 1.0) if beta.size else need)
    return need


def _fit_ramps(times_s: FloatArray, need: FloatArray, ramp_s: float, duration_s: float, *,
               open_at_start: bool = False) -> tuple[float, float, float, float] | None:
    """The opening ``(start, open, close, end)`` [s]: smootherstep ramps of ``ramp_s`` that keep
    the map at least as open as ``need`` at every sample, fully open in between; None when the
    opening would have to start before the mission does, unless ``open_at_start``: then the map
    is open from the start (the fleet starts where it is, the virtual swarm where the map's
    inverse puts it) and only closes."""
    from ..control.detour import ramp as smooth

    idx = np.flatnonzero(need > 0)
    full = np.flatnonzero(need >= 0.999)
    first, last = (int(full[0]), int(full[-1])) if full.size else (int(idx[0]), int(idx[-1]))
    dt = float(np.median(np.diff(times_s))) if len(times_s) > 1 else 0.25
    t_open = float(times_s[first])
    while True:  # open earlier until the ramp covers every earlier need
        t_start = t_open - ramp_s
        if t_start < -1e-9:
            if not open_at_start:
                return None
            t_start = t_open = 0.0
            break
        w = (times_s >= t_start) & (times_s < t_open)
        u = (times_s[w] - t_start) / ramp_s
        if all(smooth(float(x))[0] >= b - 1e-9 for x, b in zip(u, need[w], strict=True)):
            break
        t_open -= dt
    t_close = max(float(times_s[last]), t_open)
    while True:  # close later until the ramp covers every later need
        t_end = t_close + ramp_s
        w = (times_s > t_close) & (times_s <= t_end)
        u = (t_end - times_s[w]) / ramp_s
        if all(smooth(float(x))[0] >= b - 1e-9 for x, b in zip(u, need[w], strict=True)) or t_close > duration_s:
            break
        t_close += dt
    return max(t_start, 0.0), t_open, t_close, t_end


def _fit(order: NDArray[np.intp], mid: FloatArray, lo: FloatArray, hi: FloatArray, blocks: list[list],
         splits: FloatArray, a_min: float) -> tuple[NDArray[np.int64], FloatArray, FloatArray, FloatArray] | None:
    """Cut the uavs (sorted by ``mid``) into the gaps between the blocks: the natural cut at the
    blocks' middles, or, where a gate is too narrow for its uavs, the cuts that move them out of
    it with the smallest total displacement (dynamic programming over the cut positions).
    Returns ``(piece of each uav, scale, center, shift)`` per piece, or None."""
    kb = len(blocks)
    n = len(order)

    def piece(p: int, i: int, j: int) -> tuple[float, float, float, float] | None:
        """Sorted uavs ``i:j`` in gap ``p``: (cost, scale, center, shift), None if they cannot fit."""
        if j <= i:
            return 0.0, 1.0, 0.0, 0.0
        members = order[i:j]
        p_lo, p_hi = float(lo[members].min()), float(hi[members].max())
        left = blocks[p - 1][1] if p > 0 else -math.inf  # the gap this piece must fit in
        right = blocks[p][0] if p < kb else math.inf
        width = p_hi - p_lo
        room = right - left
        a = 1.0
        if width > room:
            if room <= 0 or room / width < a_min:
                return None
            a = room / width
        m = 0.5 * (p_lo + p_hi)
        new_lo, new_hi = m + a * (p_lo - m), m + a * (p_hi - m)
        b = 0.0
        if new_lo < left:
            b = left - new_lo
        elif new_hi > right:
            b = right - new_hi
        d = (a - 1.0) * (mid[members] - m) + b
        return float(np.dot(d, d)), a, m, b

    def assemble(cuts: list[int]) -> tuple[NDArray[np.int64], FloatArray, FloatArray, FloatArray] | None:
        bounds = [0, *cuts, n]
        scale, center, shift = np.ones(kb + 1), np.zeros(kb + 1), np.zeros(kb + 1)
        member = np.zeros(len(mid), dtype=np.int64)
        for p in range(kb + 1):
            r = piece(p, bounds[p], bounds[p + 1])
            if r is None:
                return None
            _, scale[p], center[p], shift[p] = r
            member[order[bounds[p]:bounds[p + 1]]] = p
        return member, scale, center, shift

    m_sorted = mid[order]
    natural = [int(x) for x in np.searchsorted(m_sorted, splits)]
    got = assemble(natural)
    if got is not None or kb == 1 or n > 150:
        return got
    # f[p][j]: the cheapest fit of the first j sorted uavs into pieces 0..p-1 (so that piece p
    # starts at sorted uav j); the cuts never cross (the map keeps the uavs' lateral order)
    inf = math.inf
    f = [[inf] * (n + 1) for _ in range(kb + 2)]
    back = [[-1] * (n + 1) for _ in range(kb + 2)]
    f[0][0] = 0.0
    for p in range(kb + 1):
        for j in range(n + 1):
            for i in range(j + 1):
                if f[p][i] == inf:
                    continue
                r = piece(p, i, j)
                if r is not None and f[p][i] + r[0] < f[p + 1][j]:
                    f[p + 1][j] = f[p][i] + r[0]
                    back[p + 1][j] = i
    if f[kb + 1][n] == inf:
        return None
    cuts = []
    j = n
    for p in range(kb + 1, 0, -1):
        i = back[p][j]
        cuts.append(i)
        j = i
    cuts = cuts[::-1][1:]  # the start of pieces 1..kb
    return assemble(cuts)
