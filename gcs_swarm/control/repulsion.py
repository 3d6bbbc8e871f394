"""Safety terms: pairwise and obstacle repulsion that grows without bound toward a safety radius.

Eq. 2's quadratic potential is bounded at zero distance, so it cannot keep two UAVs apart on its
own. Each pair closer than a sensing radius ``R`` gets, along the unit vector between them,

    a_bar(d) = A (R - d)^2 / ((R - r) (d - r))          (barrier, -> inf as d -> r, 0 with zero slope at R)
    a_brk(d) = v_c^2 / (2 (d - r))  for v_c > 0         (braking: stop the closing speed v_c before r)

``A`` is the barrier's scale [m/s^2] (``A/2`` half-way through the band). The braking term is what makes "no collision" a property of the law: the
pair's relative speed is brought to zero before the gap closes whenever the needed deceleration
is within the limit, which the mission loader's feasibility check keeps true by refusing stages
whose closing speeds are too high. Each UAV of a live pair takes half of the braking; a UAV
facing a lost (static) one takes all of it. Pairs are found with a k-d tree
(``cKDTree.query_pairs(output_type='ndarray')``), never by enumerating all pairs of a large
swarm; up to :data:`~gcs_swarm.compiled.SMALL_FLEET_MAX` uavs a compiled loop over
every pair is a tenth of the cost (:func:`pair_repulsion` picks; :func:`pair_repulsion_vectorised`
is the general twin, tests/test_control_laws.py checks they agree).

The same two terms act between a UAV and an obstacle surface, with the obstacle's clearance in
place of ``d``, the safety distance in place of ``r`` and ``safety + band`` in place of ``R``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from ..compiled import SMALL_FLEET_MAX, pair_repulsion_small

__all__ = ["barrier_accel", "obstacle_repulsion", "pair_repulsion", "pair_repulsion_vectorised",
           "position_uncertainty_m", "saturate_with_priority"]

_NONE = np.zeros(0)
_NONE_BOOL = np.zeros(0, dtype=np.bool_)

FloatArray = NDArray[np.float64]


def barrier_accel(dist: FloatArray, closing_mps: FloatArray, r_safe: float, r_sense: float,
                  scale_mps2: float) -> FloatArray:
    """Barrier plus braking magnitude [m/s^2] at distances ``dist`` (``r_safe < R = r_sense``)."""
    band = r_sense - r_safe
    gap = np.maximum(dist - r_safe, 0.02 * band)
    over = np.maximum(r_sense - dist, 0.0)
    bar = scale_mps2 * over * over / (band * gap)
    brk = np.where(closing_mps > 0.0, closing_mps * closing_mps / (2.0 * gap), 0.0)
    return bar + brk


def position_uncertainty_m(age_s: ArrayLike, speed_mps: ArrayLike, *, max_accel_mps2: float,
                           jitter_s: ArrayLike = 0.0) -> FloatArray:
    """How far an extrapolated position may be from the truth [m], per vehicle.

    A position ``age_s`` old, carried forward by its velocity, misses what the vehicle's
    acceleration did meanwhile (at most ``max_accel_mps2 * age^2 / 2``), and an age known only
    to within ``jitter_s`` misplaces it by ``speed * jitter`` along its track. NaN ages (no
    telemetry) give 0: such a vehicle is handled as lost, not as uncertain.
    """
    age = np.nan_to_num(np.asarray(age_s, dtype=np.float64), nan=0.0).clip(min=0.0)
    speed = np.nan_to_num(np.asarray(speed_mps, dtype=np.float64), nan=0.0)
    jit = np.asarray(jitter_s, dtype=np.float64)
    out: FloatArray = 0.5 * float(max_accel_mps2) * age * age + np.abs(speed) * jit
    return out


def pair_repulsion(
    pos_ned_m: FloatArray,
    vel_ned_mps: FloatArray,
    *,
    safety_radius_m: float,
    sensing_radius_m: float,
    scale_mps2: float,
    alive: NDArray[np.bool_] | None = None,
    uncertainty_m: FloatArray | None = None,
) -> tuple[FloatArray, float]:
    """Repulsion between every pair closer than ``sensing_radius_m`` [m/s^2; NED].

    Parameters
    ----------
    pos_ned_m, vel_ned_mps : ndarray, shape (N, 3)
        Positions [m] and velocities [m/s] (lost UAVs: their last position, zero velocity).
    alive : ndarray of bool, shape (N,), optional
        Only live UAVs are pushed; a lost one is a static obstacle to the others.
    uncertainty_m : ndarray, shape (N,), optional
        How far each position may be from the truth [m] (telemetry age and jitter): a pair is
        treated as ``u_i + u_j`` closer than it looks, so its barrier and braking start that
        much earlier. Default: none.

    Returns
    -------
    accel : ndarray, shape (N, 3)
        The repulsion on each uav (zero for lost ones).
    min_dist_m : float
        The smallest pair distance within the sensing radius (inf if no pair), less the pair's
        uncertainty where one is given.
    """
    if pos_ned_m.shape[0] <= SMALL_FLEET_MAX:
        u_small = _NONE if uncertainty_m is None else _clean_uncertainty(uncertainty_m)
        a = _NONE_BOOL if alive is None else np.asarray(alive, dtype=np.bool_)
        acc, d_min = pair_repulsion_small(np.asarray(pos_ned_m, dtype=np.float64),
                                          np.asarray(vel_ned_mps, dtype=np.float64), float(safety_radius_m),
                                          float(sensing_radius_m), float(scale_mps2), a, u_small)
        return acc, float(d_min)
    return pair_repulsion_vectorised(pos_ned_m, vel_ned_mps, safety_radius_m=safety_radius_m,
                                     sensing_radius_m=sensing_radius_m, scale_mps2=scale_mps2, alive=alive,
                                     uncertainty_m=uncertainty_m)


def _clean_uncertainty(uncertainty_m: ArrayLike) -> FloatArray:
    """Unknown (NaN) or unbounded uncertainty counts as none; never negative."""
    return np.nan_to_num(np.asarray(uncertainty_m, dtype=np.float64), nan=0.0, posinf=0.0).clip(min=0.0)


def pair_repulsion_vectorised(
    pos_ned_m: FloatArray,
    vel_ned_mps: FloatArray,
    *,
    safety_radius_m: float,
    sensing_radius_m: float,
    scale_mps2: float,
    alive: NDArray[np.bool_] | None = None,
    uncertainty_m: FloatArray | None = None,
) -> tuple[FloatArray, float]:
    """:func:`pair_repulsion` for any number of uavs: a k-d tree finds the pairs."""
    n = pos_ned_m.shape[0]
    out = np.zeros((n, 3))
    u = None
    reach = sensing_radius_m
    if uncertainty_m is not None:
        u = _clean_uncertainty(uncertainty_m)
        reach = sensing_radius_m + 2.0 * float(u.max(initial=0.0))
    pairs = cKDTree(pos_ned_m).query_pairs(reach, output_type="ndarray")
    if pairs.shape[0] == 0:
        return out, float("inf")
    i = pairs[:, 0]
    j = pairs[:, 1]
    d_vec = pos_ned_m[i] - pos_ned_m[j]
    d_seen = np.sqrt(np.einsum("ij,ij->i", d_vec, d_vec))
    d = d_seen if u is None else d_seen - (u[i] + u[j])
    if u is not None:
        near = d < sensing_radius_m
        i, j, d_vec, d_seen, d = i[near], j[near], d_vec[near], d_seen[near], d[near]
        if i.size == 0:
            return out, float("inf")
    safe_d = np.where(d_seen > 1e-9, d_seen, 1.0)
    unit = d_vec / safe_d[:, None]
    unit[d_seen <= 1e-9] = (1.0, 0.0, 0.0)  # coincident: any fixed direction
    closing = -np.einsum("ij,ij->i", vel_ned_mps[i] - vel_ned_mps[j], unit)
    bar_scale = barrier_accel(d, np.zeros_like(d), safety_radius_m, sensing_radius_m, scale_mps2)
    brk = barrier_accel(d, closing, safety_radius_m, sensing_radius_m, 0.0)
    if alive is None:
        share_i = share_j = 0.5 * brk
    else:
        both = alive[i] & alive[j]
        share_i = np.where(both, 0.5, 1.0) * brk * alive[i]
        share_j = np.where(both, 0.5, 1.0) * brk * alive[j]
    mag_i = bar_scale + share_i
    mag_j = bar_scale + share_j
    if alive is not None:
        mag_i = mag_i * alive[i]
        mag_j = mag_j * alive[j]
    # one bincount over flattened (uav, axis) indices accumulates every pair's push
    idx = np.concatenate((i, j))[:, None] * 3 + np.arange(3)
    w = np.concatenate((unit * mag_i[:, None], -unit * mag_j[:, None]))
    pushed: FloatArray = np.bincount(idx.ravel(), weights=w.ravel(), minlength=3 * n).astype(np.float64, copy=False).reshape(n, 3)
    return pushed, float(d.min())


def obstacle_repulsion(
    clearance_m: FloatArray,
    normal_ned: FloatArray,
    vel_ned_mps: FloatArray,
    *,
    safety_distance_m: float,
    band_m: float,
    scale_mps2: float,
) -> FloatArray:
    """Repulsion from obstacle surfaces [m/s^2; NED].

    Parameters
    ----------
    clearance_m : ndarray, shape (N, M)
        Distance from each uav to each obstacle's surface [m] (negative inside).
    normal_ned : ndarray, shape (N, M, 3)
        Outward unit normal of the nearest surface point.
    vel_ned_mps : ndarray, shape (N, 3)
    """
    closing = -np.einsum("nmk,nk->nm", normal_ned, vel_ned_mps)
    mag = barrier_accel(clearance_m, closing, safety_distance_m, safety_distance_m + band_m, scale_mps2)
    mag = np.where(clearance_m < safety_distance_m + band_m, mag, 0.0)
    return np.einsum("nm,nmk->nk", mag, normal_ned)


def saturate_with_priority(
    safety_mps2: FloatArray, formation_mps2: FloatArray, limit_mps2: float
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Combine the safety and formation commands within ``limit_mps2``, safety served first.

    1. The safety command ``s`` is cut to the limit, keeping its direction.
    2. The part of the formation command ``f`` that opposes ``s`` is removed (the formation may
       not undo a safety push), leaving ``f'``.
    3. The largest fraction ``beta in [0, 1]`` of ``f'`` with ``||s + beta f'|| <= limit`` is added.

    With no safety term this is plain direction-preserving saturation of ``f``; with one, the
    output's component along ``s`` is never below ``min(||s||, limit)``.

    Returns
    -------
    accel : ndarray, shape (N, 3)
    saturated : ndarray of bool, shape (N,)
        True where the sum had to be cut (or the formation command was overridden).
    """
    s_norm = np.sqrt(np.einsum("ij,ij->i", safety_mps2, safety_mps2))
    tiny = s_norm <= 1e-12  # no safety term (or one lost in rounding)
    s_unit = np.where(tiny[:, None], 0.0, safety_mps2 / np.where(tiny, 1.0, s_norm)[:, None])
    s_norm = np.where(tiny, 0.0, np.minimum(s_norm, limit_mps2))
    s = s_unit * s_norm[:, None]
    s2 = s_norm * s_norm
    opp = np.minimum(np.einsum("ij,ij->i", formation_mps2, s_unit), 0.0)
    f = formation_mps2 - opp[:, None] * s_unit
    f2 = np.einsum("ij,ij->i", f, f)
    sf = np.einsum("ij,ij->i", s, f)
    lim2 = limit_mps2 * limit_mps2
    # safety alone at the limit leaves no room for the formation, however small its command
    over = (s2 + 2.0 * sf + f2 > lim2 * (1.0 + 1e-12)) | ((s2 >= lim2) & (f2 > 0.0))
    # largest beta with ||s + beta f||^2 = lim^2 (|s| <= lim, so the root is real and >= 0)
    disc = np.maximum(sf * sf - f2 * (s2 - lim2), 0.0)
    root = np.sqrt(disc)
    # the two algebraically equal forms of the root, each free of cancellation on its side:
    # (root - sf) / f2 when sf < 0, (lim2 - s2) / (root + sf) when sf >= 0 (exactly 0 when the
    # safety command alone is at the limit)
    with np.errstate(divide="ignore", invalid="ignore"):
        beta_pos = (lim2 - s2) / np.maximum(root + sf, 1e-300)
        beta_neg = (root - sf) / np.maximum(f2, 1e-300)
    beta = np.where(over, np.where(sf >= 0.0, beta_pos, beta_neg), 1.0)
    beta = np.clip(beta, 0.0, 1.0)
    return s + f * beta[:, None], over | (opp < 0.0)
