"""Can each stage be flown in its prescribed time within the vehicle limits? (the loader's check)

A prescribed-time profile that saturates for long both misses its deadline (the transformed
system is no longer the nominal one) and causes collisions (the repulsion cannot stop high
closing speeds), so stages are checked *before* anything flies. :func:`predict_feasibility` is a
pure function of the mission and the fleet's start positions; :func:`check_feasibility` (what the
loader calls) raises if a stage is refused; neither changes the mission (the loader puts the
result on a new one, :meth:`~.mission.Mission.checked`).

1. ``a0`` is chosen (:func:`gcs_swarm.control.timescale.choose_a0`) for the largest slot change
   of the stage, so that the unit residual at the deadline is within the planning tolerance
   (a fifth of the deadline tolerance) with the lowest peak acceleration.
2. **The virtual swarm.** Every stage is flown with the controller's own linear law
   (:func:`gcs_swarm.control.laws.formation_accel` with the stage's clock) on the error
   coordinates, from the previous stage's formation (the start positions for the first), with
   the airframe's lag and the loop's zero-order hold, while the leader follows its route;
   between stages the formation holds. These are the paths the controller's laws alone fly.
3. **Detours.** Where those paths meet an obstacle, :func:`gcs_swarm.mission.detours.plan_detours`
   opens the formation around it (the paper's bijection, timed to the obstacle).
4. **The real swarm.** The same flight is carried through the detours' map: real positions,
   velocities and accelerations (the map's own motion included), from which the figures are
   taken and judged (:mod:`.judgement`: the limits, the deadline tolerance, the safety radius and
   distances). A refused stage raises :class:`~gcs_swarm.errors.InfeasibleStageError` naming it.

This is the loader's prediction: linear laws on the ideal airframe, no safety term, no
saturation. What the flight will do on an autopilot, safety terms and saturation included, is
the closed-loop prediction ``gcs-swarm check`` prints (:mod:`gcs_swarm.flight.predict`).
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from ..control.assignment import assign_slots
from ..control.detour import DetourSet
from ..control.laws import FormationGraph, formation_accel
from ..control.timescale import PrescribedTimeScaling, choose_a0, default_omega_max
from ..errors import InfeasibleStageError
from .detours import plan_detours
from .judgement import describe_obstacle, near_misses, problems
from .prediction import Feasibility, Problem, StagePrediction

if TYPE_CHECKING:
    from .mission import Mission

__all__ = [
    "Feasibility",
    "Problem",
    "StagePrediction",
    "check_feasibility",
    "describe_obstacle",
    "omega_max_of",
    "predict_feasibility",
]

FloatArray = NDArray[np.float64]

#: Seconds between the linear prediction's samples of separation and clearance (at least).
_SAMPLE_S = 0.25
#: At most this many uav-samples per stage (a 10,000-uav fleet is sampled less often).
_SAMPLE_BUDGET = 2_000_000


def omega_max_of(mission: Mission) -> float:
    """The cap on the time-scaled natural frequency [rad/s] for this mission."""
    c = mission.spec.control
    if c.omega_max_rad_s is not None:
        return float(c.omega_max_rad_s)
    return default_omega_max(mission.limits.accel_lag_s, 1.0 / c.rate_hz, mission.loop_latency_s)


def predict_feasibility(mission: Mission, start_ned_m: ArrayLike | None = None, *,
                        graph: FormationGraph | None = None, detours: bool = True) -> Feasibility:
    """Predict every stage of ``mission`` from the start positions; list what is refused.

    Pure: the mission is not changed (:meth:`~.mission.Mission.checked` takes the result).

    Parameters
    ----------
    mission : Mission
        A resolved mission (its stages' geometry; clocks are chosen here).
    start_ned_m : array_like, shape (N, 3), optional
        Where the fleet is when the first stage starts [m; the mission's NED frame]; default the
        planned launch grid (``mission.launch_ned_m``). A start off the grid is assigned to the
        first stage's slots as the controller will (:func:`gcs_swarm.control.assign_slots`).
    detours : bool
        Plan detours around obstacles (default); False predicts the laws' own paths.

    Returns
    -------
    Feasibility
        Per stage its figures and the clock (``scalings``, one
        :class:`~gcs_swarm.control.timescale.PrescribedTimeScaling` per stage) chosen for this
        start, the detours, ``refusals`` (empty: admitted) and ``warnings`` (near misses).

    Raises
    ------
    InfeasibleStageError
        ``control.nominal_omega_rad_s`` is not below the loop's frequency cap.
    ValueError
        ``start_ned_m`` does not have shape (N, 3).
    """
    c = mission.spec.control
    lim = mission.limits
    dt = 1.0 / c.rate_hz
    w_max = omega_max_of(mission)
    n = mission.layout.size
    start = (mission.launch_ned_m if start_ned_m is None else np.asarray(start_ned_m, dtype=np.float64)).copy()
    if start.shape != (n, 3):
        raise ValueError(f"predict_feasibility: start_ned_m must have shape ({n}, 3), got {start.shape}")
    if c.nominal_omega_rad_s >= w_max:
        raise InfeasibleStageError(
            f"{c.nominal_omega_rad_s:g} >= {w_max:.3f} rad/s: must be below the loop's cap "
            f"0.5 / (accel_lag_s {lim.accel_lag_s:g} + 1/rate_hz {dt:g})",
            path=mission.path, field="control.nominal_omega_rad_s", value=c.nominal_omega_rad_s)
    g = graph or FormationGraph.build(mission.layout, c.mutual_weight)
    perm = mission.perm
    rel0 = start - start[0]
    planned = mission.launch_ned_m - mission.launch_ned_m[0]
    if np.any(np.sqrt(((rel0[:, :2] - planned[:, :2]) ** 2).sum(axis=1)) > 0.25 * mission.spacing_m):
        perm = assign_slots(mission.layout, rel0[:, :2], mission.stages[0].slots_virtual_ned_m[:, :2])
    scalings = _clocks(mission, rel0, perm, w_max)
    preds, times, paths = _fly(mission, rel0, perm, scalings, g, DetourSet(), sample_paths=True)
    notes: list[str] = []
    plan_problems: list[Problem] = []
    det = DetourSet()
    if detours and mission.obstacles.count:
        found = plan_detours(mission, times, paths)
        plan_problems, notes = found.problems, found.notes
        det = found.detours
        if len(det) and det.active(0.0) is not None:
            plan_problems = plan_problems + _start_clearance(mission, det, start, perm)
        if len(det):
            # the figures are the real swarm's: the virtual one carried through the detours
            preds, _, _ = _fly(mission, rel0, perm, scalings, g, det, sample_paths=False)
    refusals = plan_problems + problems(mission, preds, w_max)
    warnings = near_misses(mission, preds)
    for p in preds:
        if p.moved_m > 0.01:
            notes.append(f"stage '{p.name}': the detour moves its deadline slots up to {p.moved_m:.1f} m")
    return Feasibility(stages=preds, scalings=scalings, refusals=refusals, warnings=warnings, closed_loop=False,
                       start_ned_m=start, detours=det, notes=notes, autopilot="linear")


def _start_clearance(mission: Mission, det: DetourSet, start: FloatArray,
                     perm: NDArray[np.int64]) -> list[Problem]:
    """A detour open from the start moves the launch grid: its image must keep the launch
    grid's own clearance (the safety distance and the repulsion band) to every obstacle."""
    real, _ = det.to_real(0.0, perm, start)
    ob = mission.obstacles
    reach = ob.safety_distance_m + mission.obstacle_band_m
    clear = ob.clearance_m(real)
    i = int(np.argmin(clear))
    if clear[i] >= reach:
        return []
    k = int(np.argmin(ob.clearances_m(real[i:i + 1])[0]))
    d = det.active(0.0)
    names = ", ".join(str(x) for x in d.obstacles) if d is not None else "?"
    return [Problem(0, f"obstacles.items[{k}]", None, (
        f"the swarm reaches obstacle{'s' if d is not None and len(d.obstacles) > 1 else ''} {names} too soon "
        f"after the start to open a detour in flight, and the launch grid, moved aside with the detour "
        f"open from the start, would put uav {i} {clear[i]:.2f} m from {describe_obstacle(mission, k)}, < "
        f"{reach:g} = safety_distance_m {ob.safety_distance_m:g} + sensing_band_m {mission.obstacle_band_m:g}; "
        "move the obstacles or the route's start farther apart"), "clearance")]


def _clocks(mission: Mission, rel0: FloatArray, perm: NDArray[np.int64], w_max: float) -> list[PrescribedTimeScaling]:
    """Each stage's clock (Eq. 30 with its ``a0`` chosen for the stage's largest change)."""
    c = mission.spec.control
    lim = mission.limits
    dt = 1.0 / c.rate_hz
    tol = mission.deadline_tolerance_m
    out = []
    prev = rel0
    for st in mission.stages:
        new = st.slots_virtual_ned_m[perm]
        e = prev - new
        e[0] = 0.0
        delta = float(np.sqrt((e * e).sum(axis=1)).max())
        a0, _ = choose_a0(st.duration_s, omega0_rad_s=c.nominal_omega_rad_s, omega_max_rad_s=w_max, zeta=c.zeta,
                          dt_s=dt, accel_lag_s=lim.accel_lag_s, residual_max=0.2 * tol / max(delta, 1e-9))
        out.append(PrescribedTimeScaling(st.duration_s, a0, c.nominal_omega_rad_s, w_max))
        prev = new
    return out


def _fly(mission: Mission, rel0: FloatArray, perm: NDArray[np.int64], scalings: list[PrescribedTimeScaling],
         g: FormationGraph, det: DetourSet, *,
         sample_paths: bool) -> tuple[list[StagePrediction], FloatArray, FloatArray]:
    """The linear flight of every stage (see the module docstring), carried through ``det``;
    with ``sample_paths`` also the paths at the samples (times (S,), positions (S, N, 3)),
    stages and the holds between them, for the detour planner."""
    c = mission.spec.control
    lim = mission.limits
    dt = 1.0 / c.rate_hz
    n = mission.layout.size
    k0 = c.nominal_omega_rad_s**2
    b0 = 2.0 * c.zeta * c.nominal_omega_rad_s
    alpha = 1.0 - math.exp(-dt / lim.accel_lag_s) if lim.accel_lag_s > 0 else 1.0
    n_ob = mission.obstacles.count
    mapped = len(det) > 0
    slots = perm
    prev = rel0
    preds: list[StagePrediction] = []
    t_samples: list[float] = []
    p_samples: list[FloatArray] = []
    t_done = 0.0
    sample_hold = max(1, round(_SAMPLE_S / dt))

    def hold(t0: float, t1: float, rel: FloatArray) -> None:
        """Samples of the formation holding ``rel`` while the leader flies on, from t0 to t1."""
        if not sample_paths or t1 <= t0 + 1e-9:
            return
        ts = np.arange(t0, t1, sample_hold * dt)
        lp, _, _, _ = mission.route.states(ts)
        for t, q in zip(ts, lp, strict=True):
            t_samples.append(float(t))
            p_samples.append(q + rel)

    for st, scaling in zip(mission.stages, scalings, strict=True):
        hold(t_done, st.t_start_s, prev)
        new = st.slots_virtual_ned_m[perm]
        e = prev - new  # error relative to the leader at the stage start
        e[0] = 0.0
        delta = float(np.sqrt((e * e).sum(axis=1)).max())
        p = StagePrediction(index=st.index, name=st.name, a0=scaling.a0, change_m=delta,
                            clearance_m=[math.inf] * n_ob, clearance_uav=[0] * n_ob)
        steps = round(st.duration_s / dt)
        sample = max(1, sample_hold, math.ceil(steps * n / _SAMPLE_BUDGET))
        times = st.t_start_s + dt * np.arange(steps + 1)
        lead_p, lead_v, lead_a, _ = mission.route.states(times)
        v = np.zeros((n, 3))
        acc = np.zeros((n, 3))
        sampled: list[FloatArray] = []
        for m in range(steps):
            t = float(times[m])
            ks, bs, cs = scaling.gains(m * dt)
            u = formation_accel(e, v, g, ks * k0, bs * b0, cs)
            tot = u + lead_a[m]
            tot[0] = lead_a[m]
            if mapped and det.active(t) is not None:
                tot = det.accel_to_real(t, slots, lead_p[m] + new + e, v + lead_v[m], tot)
            a_norm = np.einsum("ij,ij->i", tot, tot)
            i = int(a_norm.argmax())
            if a_norm[i] > p.accel_mps2**2:
                p.accel_mps2, p.accel_uav, p.accel_t_s = math.sqrt(a_norm[i]), i, m * dt
            acc += (u - acc) * alpha
            e += v * dt + 0.5 * acc * dt * dt
            v += acc * dt
            e[0] = 0.0
            v[0] = 0.0
            t1 = float(times[m + 1])
            pos = lead_p[m + 1] + new + e
            vel = v + lead_v[m + 1]
            if mapped:
                pos, vel_r = det.to_real(t1, slots, pos, vel)
                assert vel_r is not None
                vel = vel_r
            v_norm = np.einsum("ij,ij->i", vel, vel)
            i = int(v_norm.argmax())
            if v_norm[i] > p.speed_mps**2:
                p.speed_mps, p.speed_uav, p.speed_t_s = math.sqrt(v_norm[i]), i, (m + 1) * dt
            if m % sample == 0 or m == steps - 1:
                if sample_paths:
                    t_samples.append(t1)
                    p_samples.append(pos)
                if n > 1:
                    d, j = cKDTree(pos).query(pos, k=2)
                    i = int(d[:, 1].argmin())
                    if d[i, 1] < p.min_separation_m:
                        p.min_separation_m = float(d[i, 1])
                        p.separation_uavs, p.separation_t_s = (i, int(j[i, 1])), (m + 1) * dt
                if n_ob:
                    sampled.append(pos)
                    if len(sampled) * n >= 200_000 or m == steps - 1:
                        _clearances(mission, np.concatenate(sampled), p)
                        sampled.clear()
        t_end = float(times[-1])
        target = lead_p[-1] + new
        here = lead_p[-1] + new + e
        if mapped:
            target_r, _ = det.to_real(t_end, slots, target)
            here_r, _ = det.to_real(t_end, slots, here)
            p.moved_m = float(np.sqrt(((target_r - target) ** 2).sum(axis=1)).max())
        else:
            target_r, here_r = target, here
        res = np.sqrt(((here_r - target_r) ** 2).sum(axis=1))
        p.residual_uav = int(res.argmax())
        p.residual_m = float(res[p.residual_uav])
        preds.append(p)
        prev = new
        t_done = t_end
    hold(t_done, mission.duration_s + 1e-9, prev)
    if sample_paths and t_samples:
        order = np.argsort(np.asarray(t_samples), kind="stable")
        return preds, np.asarray(t_samples)[order], np.asarray(p_samples)[order]
    return preds, np.zeros(0), np.zeros((0, n, 3))


def _clearances(mission: Mission, pos: FloatArray, p: StagePrediction) -> None:
    """Lower ``p``'s per-obstacle clearances with the positions ``pos`` (rows: uav-samples)."""
    n = mission.layout.size
    cl = mission.obstacles.clearances_m(pos)
    who = cl.argmin(axis=0)
    for k in range(cl.shape[1]):
        if cl[who[k], k] < p.clearance_m[k]:
            p.clearance_m[k], p.clearance_uav[k] = float(cl[who[k], k]), int(who[k]) % n


def check_feasibility(mission: Mission, graph: FormationGraph | None = None, *,
                      start_ned_m: ArrayLike | None = None) -> Feasibility:
    """Predict the mission (:func:`predict_feasibility`); raise if a stage is refused.

    Pure: returns the result (:meth:`~.mission.Mission.checked` puts it on a new mission).

    Raises
    ------
    InfeasibleStageError
        Naming the first refused stage's field and value; the message lists every reason
        (``errors`` holds them all).
    """
    result = predict_feasibility(mission, start_ned_m, graph=graph)
    if result.refusals:
        first = result.refusals[0]
        msg = first.message
        if len(result.refusals) > 1:
            msg += f"\n  ({len(result.refusals)} problems; all of them:)\n" + "\n".join(
                f"  - {r.message}" for r in result.refusals)
        err = InfeasibleStageError(msg, path=mission.path, field=first.field, value=first.value)
        err.errors = [(r.field, r.message, r.value) for r in result.refusals]
        raise err
    return result


def with_loop_latency(mission: Mission, latency_s: float, *, start_ned_m: ArrayLike | None = None) -> Mission:
    """``mission`` re-planned for a loop that answers ``latency_s`` [s] late (beyond the
    airframe's lag and the control period): the default time-scaling cap is lowered to
    ``0.5 / (lag + dt + latency_s)`` and every stage's clock is chosen and checked again
    (``start_ned_m`` (N, 3) [m; NED]: where the fleet starts, if not on the launch grid).

    A mission whose ``control.omega_max_rad_s`` is set keeps its cap and is returned as is.

    Raises
    ------
    ValueError
        ``latency_s`` is not a number >= 0.
    InfeasibleStageError
        A stage cannot meet its deadline with the lower cap.
    """
    if not (math.isfinite(latency_s) and latency_s >= 0):
        raise ValueError(f"with_loop_latency: latency_s must be a number >= 0, got {latency_s!r}")
    if mission.spec.control.omega_max_rad_s is not None or latency_s == mission.loop_latency_s:
        return mission
    m = replace(mission, loop_latency_s=float(latency_s), stages=tuple(
        replace(st, scaling=None) for st in mission.stages), feasibility=None, warnings=(),
        detours=DetourSet())
    return m.checked(check_feasibility(m, start_ned_m=start_ned_m))
