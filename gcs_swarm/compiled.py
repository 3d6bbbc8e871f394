"""Compiled twins of the per-tick loops of a small fleet (numba, cached on disk).

At 43 vehicles a control tick's geometry is a few thousand multiplications, but written with
numpy it is dozens of array calls of ~3 us each: the call overhead, not the arithmetic, was most
of the offline flight's time (issue 20). Each function here is the loop a C programmer would
write, compiled by numba on first use (``cache=True``: once per machine, under ``__pycache__``)
and called by one named function beside its general, vectorised twin, for fleets up to a size
where comparing every pair is cheaper than a k-d tree:

- :func:`pair_repulsion_small` for :func:`gcs_swarm.control.repulsion.pair_repulsion`;
- :func:`separation_small` and :func:`min_clearance_where` (the smallest of
  :meth:`gcs_swarm.control.obstacles.ObstacleSet.clearances_m`) for
  :func:`gcs_swarm.flight.kernel.separation_and_clearance`;
- :func:`formation_accel_dense` for :func:`gcs_swarm.control.laws.formation_accel` (dense graph);
- :func:`near_obstacle_rows` for the controller's ``ObstacleSet.lower_bound_m(p) < reach``;
- :func:`velocity_reference_update` for :meth:`gcs_swarm.control.feedforward.VelocityReference.update`
  (any size: it is one pass over the vehicles);
- :func:`point_mass_step_calm` for :meth:`gcs_swarm.dynamics.PointMassModel.step` in calm air
  (any size).

:func:`warm_up` loads them all before a flight's first tick.

Each twin pair has its equivalence test (the same numbers to rounding, the same pairs and
neighbours). The arithmetic is the twin's, term for term; only the order of summation differs.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["SMALL_FLEET_MAX", "formation_accel_dense", "min_clearance_where",
           "near_obstacle_rows", "pair_repulsion_small", "point_mass_step_calm", "separation_small",
           "velocity_reference_update", "warm_up"]

#: up to this many vehicles the compiled loops compare every pair (4,560 pairs at 96)
SMALL_FLEET_MAX = 96


@njit(cache=True, nogil=True)
def pair_repulsion_small(pos, vel, safety_radius_m, sensing_radius_m, scale_mps2, alive, unc):
    """:func:`~gcs_swarm.control.repulsion.pair_repulsion` by a loop over every pair:
    ``(accel (N, 3), min_dist_m)``. ``alive`` (N,) bool or an empty array (everyone pushed),
    ``unc`` (N,) [m] (finite, >= 0) or an empty array (no uncertainty)."""
    n = pos.shape[0]
    out = np.zeros((n, 3))
    has_alive = alive.shape[0] == n
    has_unc = unc.shape[0] == n
    reach = sensing_radius_m
    if has_unc:
        umax = 0.0
        for i in range(n):
            umax = max(umax, unc[i])
        reach = sensing_radius_m + 2.0 * umax
    band = sensing_radius_m - safety_radius_m
    d_min = math.inf
    for i in range(n):
        for j in range(i + 1, n):
            dx = pos[i, 0] - pos[j, 0]
            dy = pos[i, 1] - pos[j, 1]
            dz = pos[i, 2] - pos[j, 2]
            d_seen = math.sqrt(dx * dx + dy * dy + dz * dz)
            if not d_seen <= reach:  # NaN: not a pair (as the k-d tree)
                continue
            d = d_seen - (unc[i] + unc[j]) if has_unc else d_seen
            if has_unc and not d < sensing_radius_m:
                continue
            if d_seen > 1e-9:
                ux = dx / d_seen
                uy = dy / d_seen
                uz = dz / d_seen
            else:  # coincident: any fixed direction
                ux, uy, uz = 1.0, 0.0, 0.0
            closing = -((vel[i, 0] - vel[j, 0]) * ux + (vel[i, 1] - vel[j, 1]) * uy + (vel[i, 2] - vel[j, 2]) * uz)
            gap = max(d - safety_radius_m, 0.02 * band)
            over = max(sensing_radius_m - d, 0.0)
            bar = scale_mps2 * over * over / (band * gap)
            brk = closing * closing / (2.0 * gap) if closing > 0.0 else 0.0
            if has_alive:
                ai = 1.0 if alive[i] else 0.0
                aj = 1.0 if alive[j] else 0.0
                share = 0.5 if (alive[i] and alive[j]) else 1.0
                mag_i = (bar + share * brk * ai) * ai
                mag_j = (bar + share * brk * aj) * aj
            else:
                mag_i = mag_j = bar + 0.5 * brk
            out[i, 0] += ux * mag_i
            out[i, 1] += uy * mag_i
            out[i, 2] += uz * mag_i
            out[j, 0] -= ux * mag_j
            out[j, 1] -= uy * mag_j
            out[j, 2] -= uz * mag_j
            d_min = min(d_min, d)
    return out, d_min


@njit(cache=True, nogil=True)
def separation_small(pos, flying):
    """:func:`~gcs_swarm.flight.kernel.separation_and_clearance`'s search in one loop: over the
    vehicles that fly and whose position is known (finite), the distance to the nearest other
    known vehicle [m]: ``(distance, i, j, seen)``, the closest such ``i`` (the first among
    equals) and its nearest ``j`` (the lowest index among equals), ``seen`` the number of
    flying known vehicles (``distance`` inf and ``i = j = -1`` with fewer than two known)."""
    n = pos.shape[0]
    known = np.empty(n, dtype=np.bool_)
    n_known = 0
    for i in range(n):
        known[i] = math.isfinite(pos[i, 0]) and math.isfinite(pos[i, 1]) and math.isfinite(pos[i, 2])
        if known[i]:
            n_known += 1
    best = math.inf
    best_i = -1
    best_j = -1
    seen = 0
    for i in range(n):
        if not (flying[i] and known[i]):
            continue
        seen += 1
        if n_known < 2:
            continue
        near = math.inf
        near_j = -1
        for j in range(n):
            if j == i or not known[j]:
                continue
            dx = pos[i, 0] - pos[j, 0]
            dy = pos[i, 1] - pos[j, 1]
            dz = pos[i, 2] - pos[j, 2]
            d2 = dx * dx + dy * dy + dz * dz
            if d2 < near:
                near = d2
                near_j = j
        if near < best:
            best = near
            best_i = i
            best_j = near_j
    return math.sqrt(best), best_i, best_j, seen


@njit(cache=True, nogil=True)
def min_clearance_where(pos, rows, sphere_c, sphere_r, cyl_c, cyl_r, cyl_top):
    """The smallest of :meth:`~gcs_swarm.control.obstacles.ObstacleSet.clearances_m` over the
    rows of ``pos`` (N, 3) where ``rows`` is True and whose position is finite, and every
    obstacle [m] (inf: none), the same cases term for term."""
    best = math.inf
    for a in range(pos.shape[0]):
        if not (rows[a] and math.isfinite(pos[a, 0]) and math.isfinite(pos[a, 1]) and math.isfinite(pos[a, 2])):
            continue
        for s in range(sphere_r.shape[0]):
            dx = pos[a, 0] - sphere_c[s, 0]
            dy = pos[a, 1] - sphere_c[s, 1]
            dz = pos[a, 2] - sphere_c[s, 2]
            best = min(best, math.sqrt(dx * dx + dy * dy + dz * dz) - sphere_r[s])
        for c in range(cyl_r.shape[0]):
            hx = pos[a, 0] - cyl_c[c, 0]
            hy = pos[a, 1] - cyl_c[c, 1]
            dr = math.sqrt(hx * hx + hy * hy) - cyl_r[c]
            dz = cyl_top[c] - pos[a, 2]  # > 0: above the top
            if dz > 0.0:
                clear = np.hypot(dr, dz) if dr > 0.0 else dz
            else:
                clear = dr if dr >= 0.0 else max(dr, dz)
            best = min(best, clear)
    return best


@njit(cache=True, nogil=True)
def velocity_reference_update(t_s, acc_all, v_meas, sel, vel_ref, acc_state, t_state, lead_mps, drag,
                              max_speed_mps, max_lead_mps, max_gap_s):
    """:meth:`~gcs_swarm.control.feedforward.VelocityReference.update` in one loop: updates the
    state arrays (``vel_ref``, ``acc_state``, ``t_state``, ``lead_mps``) of the rows where
    ``sel`` is True in place and returns the feed-forward acceleration (N, 3)."""
    n = acc_all.shape[0]
    ff = acc_all.copy()
    big = np.finfo(np.float64).max
    any_drag = False
    for i in range(n):
        if sel[i] and drag[i] != 0.0:
            any_drag = True
    vm = np.empty(3)
    v = np.empty(3)
    for i in range(n):
        if not sel[i]:
            continue
        finite = True
        for k in range(3):
            x = v_meas[i, k]
            if not math.isfinite(x):
                finite = False
                x = 0.0 if x != x else (big if x > 0 else -big)
            vm[k] = x
        dt = t_s - t_state[i]
        cont = dt >= 0.0 and dt <= max_gap_s and finite
        for k in range(3):
            v[k] = vel_ref[i, k] + acc_state[i, k] * dt if cont else vm[k]
        l0 = v[0] - vm[0]
        l1 = v[1] - vm[1]
        l2 = v[2] - vm[2]
        n2 = l0 * l0 + l1 * l1 + l2 * l2
        lead_mps[i] = math.sqrt(n2)
        if n2 > max_lead_mps * max_lead_mps:
            s = max_lead_mps / math.sqrt(n2)
            l0 *= s
            l1 *= s
            l2 *= s
        v[0] = vm[0] + l0
        v[1] = vm[1] + l1
        v[2] = vm[2] + l2
        n2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
        if n2 > max_speed_mps * max_speed_mps:
            s = max_speed_mps / math.sqrt(n2)
            v[0] *= s
            v[1] *= s
            v[2] *= s
        for k in range(3):
            vel_ref[i, k] = v[k]
            acc_state[i, k] = acc_all[i, k]
            if any_drag:
                ff[i, k] = acc_all[i, k] + drag[i] * v[k]
        t_state[i] = t_s
    return ff


@njit(cache=True, nogil=True)
def point_mass_step_calm(pos, vel, acc_state, cmd, dt, max_accel, max_speed, lag_alpha, drag_lin, drag_quad,
                         ground):
    """:meth:`~gcs_swarm.dynamics.PointMassModel.step` in calm air, in one loop (the state
    arrays in place): the command (non-finite parts as 0) saturated to ``max_accel``, lagged by
    ``lag_alpha`` (<= 0: none), less the air drag; the step integrated, the speed saturated to
    ``max_speed`` and the ground kept."""
    for i in range(pos.shape[0]):
        c0 = cmd[i, 0] if math.isfinite(cmd[i, 0]) else 0.0
        c1 = cmd[i, 1] if math.isfinite(cmd[i, 1]) else 0.0
        c2 = cmd[i, 2] if math.isfinite(cmd[i, 2]) else 0.0
        n2 = c0 * c0 + c1 * c1 + c2 * c2
        if n2 > max_accel * max_accel:
            s = max_accel / math.sqrt(n2)
            c0 *= s
            c1 *= s
            c2 *= s
        if lag_alpha > 0.0:
            acc_state[i, 0] += (c0 - acc_state[i, 0]) * lag_alpha
            acc_state[i, 1] += (c1 - acc_state[i, 1]) * lag_alpha
            acc_state[i, 2] += (c2 - acc_state[i, 2]) * lag_alpha
        else:
            acc_state[i, 0] = c0
            acc_state[i, 1] = c1
            acc_state[i, 2] = c2
        a0 = acc_state[i, 0]
        a1 = acc_state[i, 1]
        a2 = acc_state[i, 2]
        if drag_lin > 0.0 or drag_quad > 0.0:
            v0 = vel[i, 0]
            v1 = vel[i, 1]
            v2 = vel[i, 2]
            d0 = drag_lin * v0
            d1 = drag_lin * v1
            d2 = drag_lin * v2
            if drag_quad > 0.0:
                q = drag_quad * math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
                d0 = d0 + q * v0
                d1 = d1 + q * v1
                d2 = d2 + q * v2
            a0 = a0 - d0
            a1 = a1 - d1
            a2 = a2 - d2
        half = 0.5 * (dt * dt)
        pos[i, 0] += vel[i, 0] * dt + a0 * half
        pos[i, 1] += vel[i, 1] * dt + a1 * half
        pos[i, 2] += vel[i, 2] * dt + a2 * half
        vel[i, 0] += a0 * dt
        vel[i, 1] += a1 * dt
        vel[i, 2] += a2 * dt
        n2 = vel[i, 0] * vel[i, 0] + vel[i, 1] * vel[i, 1] + vel[i, 2] * vel[i, 2]
        if n2 > max_speed * max_speed:
            s = max_speed / math.sqrt(n2)
            vel[i, 0] *= s
            vel[i, 1] *= s
            vel[i, 2] *= s
        if pos[i, 2] > ground[i]:
            pos[i, 2] = ground[i]
            vel[i, 2] = min(vel[i, 2], 0.0)
            acc_state[i, 2] = min(acc_state[i, 2], 0.0)


@njit(cache=True, nogil=True)
def formation_accel_dense(x, v, m_mat, r_mat, cascade, k_s, b_s, c_s, dead):
    """:func:`~gcs_swarm.control.laws.formation_accel` with the graph's dense ``M`` and ``R``
    (N, N), in one loop: ``local = c_s R v - M (k_s x + b_s v)``, zero where ``dead`` (an empty
    array: nobody), plus the cascade parent's ``local``. ``x``, ``v``: (N, D)."""
    n, dims = x.shape
    y = np.empty((n, dims))
    for i in range(n):
        for a in range(dims):
            y[i, a] = k_s * x[i, a] + b_s * v[i, a]
    local = np.empty((n, dims))
    has_dead = dead.shape[0] == n
    for i in range(n):
        for a in range(dims):
            rv = 0.0
            my = 0.0
            for j in range(n):
                rv += r_mat[i, j] * v[j, a]
                my += m_mat[i, j] * y[j, a]
            local[i, a] = 0.0 if (has_dead and dead[i]) else c_s * rv - my
    out = np.empty((n, dims))
    for i in range(n):
        p = cascade[i]
        for a in range(dims):
            out[i, a] = local[i, a] + local[p, a]
    return out


@njit(cache=True, nogil=True)
def near_obstacle_rows(pos, centers_ne, radii, reach_m):
    """(N,) whether :meth:`~gcs_swarm.control.obstacles.ObstacleSet.lower_bound_m` of each
    position (horizontal distance to the nearest obstacle's axis or centre, less its radius)
    is under ``reach_m`` [m]."""
    n = pos.shape[0]
    near = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        best = math.inf
        for k in range(radii.shape[0]):
            dx = pos[i, 0] - centers_ne[k, 0]
            dy = pos[i, 1] - centers_ne[k, 1]
            best = min(best, math.sqrt(dx * dx + dy * dy) - radii[k])
        near[i] = best < reach_m
    return near


def warm_up() -> None:
    """Load every loop of this module now (numba's first call in a process costs ~0.5 s, each
    next loop ~10 ms): a flight calls this before its first tick, so that no live step stalls."""
    p = np.zeros((2, 3))
    p[1, 0] = 10.0
    none = np.zeros(0)
    pair_repulsion_small(p, p, 1.0, 5.0, 1.0, np.zeros(0, dtype=np.bool_), none)
    pair_repulsion_small(p, p, 1.0, 5.0, 1.0, np.ones(2, dtype=np.bool_), np.zeros(2))
    yes = np.ones(2, dtype=np.bool_)
    separation_small(p, yes)
    c3 = np.zeros((0, 3))
    c2 = np.zeros((0, 2))
    min_clearance_where(p, yes, c3, none, c2, none, none)
    velocity_reference_update(0.0, p.copy(), p.copy(), yes, p.copy(), p.copy(), np.zeros(2), np.zeros(2),
                              np.zeros(2), 1.0, 1.0, 1.0)
    point_mass_step_calm(p.copy(), p.copy(), p.copy(), p.copy(), 0.05, 1.0, 1.0, 0.5, 0.0, 0.0, np.zeros(2))
    eye = np.eye(2)
    cascade = np.zeros(2, dtype=np.int64)
    for dims in (3, 1):
        q = np.ascontiguousarray(p[:, :dims])
        formation_accel_dense(q, q, eye, eye, cascade, 1.0, 1.0, 0.0, np.zeros(0, dtype=np.bool_))
        formation_accel_dense(q, q, eye, eye, cascade, 1.0, 1.0, 0.0, yes)
    near_obstacle_rows(p, c2, none, 1.0)
