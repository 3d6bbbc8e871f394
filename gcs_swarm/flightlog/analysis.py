"""Flight analysis: the summary of a flight, from flight.csv and plan.json alone."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..compiled import SMALL_FLEET_MAX
from ..errors import FlightLogError
from .closest import closest_pair_small
from .format import _LIMIT_REACHED_REL, FLIGHT_CSV
from .reader import FlightGrid, _is_number, flight_grid, read_flight, read_plan

__all__ = ["obstacle_clearance_m", "stage_deadline_ticks", "summarize", "summarize_grid"]


def obstacle_clearance_m(obstacles: Sequence[Mapping[str, Any]], pos_ned_m: ArrayLike) -> NDArray[np.float64]:
    """Signed distance from each point to each obstacle's surface [m] (< 0 inside).

    The controller's own geometry (:meth:`gcs_swarm.control.ObstacleSet.clearances_m`): what the
    flight is judged against is what it avoided. A cylinder stands on the ground and goes on into
    it, so it has a top (or none: an infinite column) and no bottom face above the ground.

    Parameters
    ----------
    obstacles : sequence of dict
        plan.json's ``obstacles``: ``{"type": "sphere", "center_ned_m": [n, e, d], "radius_m"}``
        or ``{"type": "cylinder", "center_ned_m": [n, e] or [n, e, d], "radius_m",
        "top_down_m": d or null}`` (a vertical cylinder; a null or absent top is unbounded).
        A ``bottom_down_m`` (:func:`~.reader.read_plan` accepts one at or below the start level,
        the ground) changes nothing.
    pos_ned_m : array_like, shape (M, 3)
        Points [m; common local NED].

    Returns
    -------
    ndarray, shape (M, K)
        Column ``k`` is the clearance to obstacle ``k`` (in the order of ``obstacles``).
    """
    from ..control.obstacles import ObstacleSet  # here: keeps `import gcs_swarm` light

    p = np.asarray(pos_ned_m, dtype=np.float64).reshape(-1, 3)
    order = [k for k, ob in enumerate(obstacles) if ob["type"] == "sphere"]
    order += [k for k, ob in enumerate(obstacles) if ob["type"] != "sphere"]
    clearance = ObstacleSet.from_json([dict(ob) for ob in obstacles], safety_distance_m=0.0).clearances_m(p)
    out = np.empty_like(clearance)
    out[:, order] = clearance  # ObstacleSet puts the spheres first
    return out


def _min_pairwise(grid: FlightGrid) -> dict[str, Any] | None:
    """The closest approach of two alive uavs over the whole flight: every pair of every tick
    compared by a compiled loop up to ``SMALL_FLEET_MAX`` uavs (:mod:`.closest`), else
    :func:`_min_pairwise_kdtree`."""
    if grid.uavs > SMALL_FLEET_MAX:
        return _min_pairwise_kdtree(grid)
    pos = np.ascontiguousarray(grid.pos_ned_m, dtype=np.float64)
    ok = np.ascontiguousarray(grid.alive & np.all(np.isfinite(pos), axis=2))
    _, k, a, b = closest_pair_small(pos, ok)
    if k < 0:
        return None
    d = float(np.linalg.norm(pos[k, a] - pos[k, b]))
    return {"distance_m": d, "t": float(grid.t_s[k]), "tick": int(grid.tick[k]), "uavs": [int(a), int(b)]}


def _min_pairwise_kdtree(grid: FlightGrid) -> dict[str, Any] | None:
    """:func:`_min_pairwise` for any number of uavs.

    One k-d tree for all ticks at once: each tick's points are moved to the origin (by their
    bounding box's low corner) and tick ``k`` is shifted by ``k * L`` along north, with ``L``
    more than twice the largest box diagonal ``S``. Two points of one tick are then at most
    ``S`` apart and points of different ticks more than ``L - S > S``, so every point's nearest
    neighbour (``query(k=2)``) lies in its own tick whenever that tick has two points, and the
    smallest nearest-neighbour distance is the flight's minimum pairwise distance.
    """
    from scipy.spatial import cKDTree  # here: keeps `import gcs_swarm` light

    pos = grid.pos_ned_m
    ok = grid.alive & np.all(np.isfinite(pos), axis=2)
    ok &= (ok.sum(axis=1) >= 2)[:, None]
    kk, ii = np.nonzero(ok)
    if kk.size == 0:
        return None
    pts = pos[kk, ii]
    masked = np.where(ok[:, :, None], pos, np.nan)
    used = ok.any(axis=1)
    low = np.zeros((grid.ticks, 3))
    low[used] = np.nanmin(masked[used], axis=1)
    span = np.nanmax(masked[used], axis=1) - low[used]
    diag = float(np.max(np.linalg.norm(span, axis=1)))
    step = 2.0 * diag + 1.0
    shifted = pts - low[kk]
    shifted[:, 0] += kk * step
    dist, nb = cKDTree(shifted).query(shifted, k=2)
    j = int(np.argmin(dist[:, 1]))
    other = int(nb[j, 1])
    k = int(kk[j])
    a, b = int(ii[j]), int(ii[other])
    # Recompute from the logged positions, without the shift's rounding.
    d = float(np.linalg.norm(pos[k, a] - pos[k, b]))
    return {"distance_m": d, "t": float(grid.t_s[k]), "tick": int(grid.tick[k]),
            "uavs": [min(a, b), max(a, b)]}


def stage_deadline_ticks(grid: FlightGrid, plan: Mapping[str, Any]) -> list[int | None]:
    """Per plan stage, the grid tick used for "the error at the deadline" (None: not flown).

    It is the tick nearest the stage's ``t_deadline`` among the ticks *while that stage was in
    force*: at exactly the deadline the next stage may already have started, and the ``err``
    logged then is against the next stage's targets. A log that ends in a stage more than one
    and a half tick periods before its deadline (a ground station killed mid-flight) did not
    reach that deadline: None, not the error of its last tick.
    """
    out: list[int | None] = []
    t = grid.t_s
    period = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    for s_index, st in enumerate(plan["stages"]):
        candidates = np.flatnonzero(grid.stage == s_index)
        if candidates.size == 0:
            out.append(None)
            continue
        if candidates[-1] == t.size - 1 and t[-1] < float(st["t_deadline"]) - 1.5 * period:
            out.append(None)  # the log ends before this stage's deadline
            continue
        near = np.argmin(np.abs(t[candidates] - float(st["t_deadline"])))
        out.append(int(candidates[near]))
    return out


def summarize_grid(grid: FlightGrid, plan: Mapping[str, Any]) -> dict[str, Any]:
    """The summary of a flight (see :func:`summarize`) from its grid and plan."""
    alive = grid.alive & np.all(np.isfinite(grid.pos_ned_m), axis=2)
    summary: dict[str, Any] = {
        "mission": plan.get("mission"),
        # what a deadline is judged against (gcs_swarm.verdict reads it from here)
        "deadline_tolerance_m": plan.get("deadline_tolerance_m"),
        "flight": {
            "ticks": grid.ticks,
            "uavs": grid.uavs,
            "t_start": float(grid.t_s[0]) if grid.ticks else None,
            "t_end": float(grid.t_s[-1]) if grid.ticks else None,
            "min_alive": int(alive.sum(axis=1).min()) if grid.ticks else 0,
            "lost_uavs": [int(i) for i in np.flatnonzero(~alive[-1])] if grid.ticks else [],
        },
    }

    # -- per stage: the error at the deadline --------------------------------------------------
    stages = []
    deadline_ticks = stage_deadline_ticks(grid, plan)
    for s_index, st in enumerate(plan["stages"]):
        entry: dict[str, Any] = {"name": st["name"], "kind": st.get("kind"),
                                 "t_start": float(st["t_start"]), "t_deadline": float(st["t_deadline"])}
        k_or_none = deadline_ticks[s_index]
        if k_or_none is None:
            entry.update({"t_used": None, "max_err_m": None, "note": "stage not in the log"})
            stages.append(entry)
            continue
        k = k_or_none
        a = alive[k]
        err = np.where(a, grid.err_m[k], np.nan)
        entry["t_used"] = float(grid.t_s[k])
        entry["tick_used"] = int(grid.tick[k])
        entry["alive"] = int(a.sum())
        if a.any():
            worst = int(np.nanargmax(err))
            entry["max_err_m"] = float(err[worst])
            entry["worst_uav"] = worst
            entry["mean_err_m"] = float(np.nanmean(err))
            entry["max_err_m_by_group"] = {
                str(int(g)): float(np.nanmax(err[(grid.group == g) & a]))
                for g in np.unique(grid.group[a])}
        else:
            entry["max_err_m"] = None
        # The formation error against the plan: each uav's offset from the swarm leader versus
        # its planned offset at the deadline (independent of how the controller defines err).
        targets = np.asarray(st["targets"], dtype=np.float64)
        if targets.shape[0] == grid.uavs and grid.uavs and a[0]:
            rel = grid.pos_ned_m[k] - grid.pos_ned_m[k, 0]
            ferr = np.where(a, np.linalg.norm(rel - targets, axis=1), np.nan)
            worst_f = int(np.nanargmax(ferr))
            entry["max_formation_err_m"] = float(ferr[worst_f])
            entry["worst_formation_uav"] = worst_f
        else:
            entry["max_formation_err_m"] = None
        stages.append(entry)
    summary["stages"] = stages

    # -- separation ------------------------------------------------------------------------
    safety_radius = float(plan["safety_radius_m"])
    pair = _min_pairwise(grid)
    if pair is not None:
        pair["safety_radius_m"] = safety_radius
        pair["below_safety_radius"] = bool(pair["distance_m"] < safety_radius)
    summary["min_pairwise_distance"] = pair

    # -- obstacle clearance ------------------------------------------------------------------
    obstacles = plan.get("obstacles") or []
    clearance: dict[str, Any] | None = None
    if obstacles and alive.any():
        kk, ii = np.nonzero(alive)
        cl = obstacle_clearance_m(obstacles, grid.pos_ned_m[kk, ii])
        m = int(np.argmin(cl.min(axis=1)))
        ob = int(np.argmin(cl[m]))
        clearance = {"clearance_m": float(cl[m, ob]), "t": float(grid.t_s[kk[m]]),
                     "tick": int(grid.tick[kk[m]]), "uav": int(ii[m]), "obstacle": ob}
        safety = plan.get("safety_distance_m", obstacles[ob].get("safety_distance_m"))
        if _is_number(safety):
            clearance["safety_distance_m"] = float(safety)
            clearance["below_safety_distance"] = bool(clearance["clearance_m"] < float(safety))
        clearance["inside_obstacle"] = bool(clearance["clearance_m"] < 0)
    summary["min_obstacle_clearance"] = clearance

    # -- limits ------------------------------------------------------------------------------
    max_accel = float(plan["max_accel_mps2"])
    max_speed = float(plan["max_speed_mps"])
    acc = np.linalg.norm(grid.accel_cmd_ned_mps2, axis=2)
    spd = np.linalg.norm(grid.vel_ned_mps, axis=2)
    acc_peak = float(np.max(acc[alive])) if alive.any() else 0.0
    spd_peak = float(np.max(spd[alive])) if alive.any() else 0.0
    sat = grid.saturated & alive
    summary["limits"] = {
        "max_accel_mps2": max_accel,
        "max_accel_cmd_mps2": acc_peak,
        "accel_limit_reached": bool(acc_peak >= max_accel * (1 - _LIMIT_REACHED_REL)),
        "accel_limit_exceeded": bool(acc_peak > max_accel * (1 + _LIMIT_REACHED_REL)),
        "max_speed_mps": max_speed,
        "max_speed_observed_mps": spd_peak,
        "speed_limit_reached": bool(spd_peak >= max_speed * (1 - _LIMIT_REACHED_REL)),
        "speed_limit_exceeded": bool(spd_peak > max_speed * (1 + _LIMIT_REACHED_REL)),
        "saturated_uav_ticks": int(sat.sum()),
        "ticks_with_saturation": int(sat.any(axis=1).sum()),
        "uavs_ever_saturated": int(sat.any(axis=0).sum()),
    }
    return summary


def summarize(log_dir: str | os.PathLike[str]) -> dict[str, Any]:
    """Summarise the flight in ``log_dir`` from flight.csv and plan.json alone.

    Returns
    -------
    dict
        ``mission``; ``flight`` (ticks, uavs, t_start, t_end, min_alive, lost_uavs);
        ``stages``: per stage ``t_deadline``, ``t_used`` (the logged tick of that stage nearest
        its deadline), ``max_err_m`` and ``worst_uav`` (the ``err`` column there, alive uavs),
        ``mean_err_m``, ``max_err_m_by_group``, and ``max_formation_err_m`` (offset from the
        leader vs the plan's target); ``min_pairwise_distance`` (``distance_m``, ``t``,
        ``uavs``, ``below_safety_radius``); ``min_obstacle_clearance`` (``clearance_m``, ``t``,
        ``uav``, ``obstacle`` index; None without obstacles); ``limits`` (peak commanded
        acceleration and speed against the plan's limits, counts of saturated uav-ticks).
        Only uavs marked alive with finite positions count.
    """
    log_dir = Path(log_dir)
    plan = read_plan(log_dir)
    rows = read_flight(log_dir, plan=plan)
    if rows.size == 0:
        raise FlightLogError("no rows (the flight recorded no tick)", path=str(log_dir / FLIGHT_CSV), line=2)
    return summarize_grid(flight_grid(rows, plan, path=log_dir / FLIGHT_CSV), plan)
