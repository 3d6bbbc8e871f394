"""Can each stage be flown in its prescribed time within the vehicle limits, and will it be?

A prescribed-time profile that saturates for long both misses its deadline (the transformed
system is no longer the nominal one) and causes collisions (the repulsion cannot stop high
closing speeds), so stages are checked *before* anything flies.
:func:`predict_feasibility` is a pure function of the mission and the fleet's start positions;
:func:`check_feasibility` (what the loader calls) raises if a stage is refused; neither changes
the mission (the loader puts the result on a new one, :meth:`~.mission.Mission.checked`).

1. ``a0`` is chosen (:func:`gcs_swarm.control.timescale.choose_a0`) for the largest slot change
   of the stage, so that the unit residual at the deadline is within the planning tolerance
   (a fifth of the deadline tolerance) with the lowest peak acceleration.
2. **Linear prediction.** The stage is flown with the controller's own linear law
   (:func:`gcs_swarm.control.laws.formation_accel` with the stage's clock) on the error
   coordinates, from the previous stage's formation (the start positions for the first), with
   the airframe's lag and the loop's zero-order hold, while the leader follows its route.
3. **Closed-loop prediction, where the safety terms act.** The linear law is what the controller
   does only while no pair is within the sensing radius and no UAV within an obstacle's reach
   (``safety_distance_m + sensing_band_m``). If the linear paths come that close (with a margin
   for the sampling), the repulsion will bend them: the mission is then predicted by flying the
   controller itself (:class:`gcs_swarm.control.SwarmController`, safety terms and saturation
   included) on the one dynamics model (:class:`gcs_swarm.dynamics.PointMassModel`, which the
   simulator flies too)
   from the start positions, as ``gcs-swarm simulate`` does. A slot held off by an obstacle's
   repulsion then shows as the predicted miss at the deadline.
4. A stage is **refused** (:class:`~gcs_swarm.errors.InfeasibleStageError`, every reason listed,
   each with the value against the limit) if the command ``|a_leader + a_rel|`` exceeds
   ``accel_margin * max_accel_mps2``, the speed exceeds ``speed_margin * max_speed_mps``, the
   predicted error at the deadline exceeds the deadline tolerance, or the predicted paths bring
   two UAVs within the safety radius or a UAV within an obstacle's safety distance.
5. A figure within 20 % of its margin (:data:`NEAR_MISS`) is a **warning**
   (``Mission.warnings``): the mission flies, but a small change may tip it over.

The margins leave room for the safety terms, which are served first.

Over 500 lines because the two predictions (linear, closed-loop) and the refusal and near-miss
texts they feed read the same figures; split, each would need the other's private layout.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from ..control.assignment import assign_slots
from ..control.controller import SwarmController
from ..control.laws import FormationGraph, formation_accel
from ..control.timescale import PrescribedTimeScaling, choose_a0, default_omega_max
from ..dynamics import PointMassModel
from ..errors import InfeasibleStageError

if TYPE_CHECKING:  # the mission module imports this one
    from .mission import Mission

__all__ = [
    "CLOSED_LOOP_BUDGET",
    "NEAR_MISS",
    "Feasibility",
    "Problem",
    "StagePrediction",
    "check_feasibility",
    "describe_obstacle",
    "omega_max_of",
    "predict_feasibility",
]

FloatArray = NDArray[np.float64]

#: A figure within this fraction of its margin is reported as a near miss (a warning).
NEAR_MISS = 0.2
#: Seconds between the linear prediction's samples of separation and clearance (at least).
_SAMPLE_S = 0.25
#: At most this many uav-samples per stage (a 10,000-uav fleet is sampled less often).
_SAMPLE_BUDGET = 2_000_000
#: The closed-loop prediction runs only up to this many uav-ticks (43 uavs x 8,600 ticks for
#: paper_obstacle is 0.37 M); beyond, the near approach is a warning instead (see check_feasibility).
CLOSED_LOOP_BUDGET = 2_000_000


def omega_max_of(mission: Mission) -> float:
    """The cap on the time-scaled natural frequency [rad/s] for this mission."""
    c = mission.spec.control
    if c.omega_max_rad_s is not None:
        return float(c.omega_max_rad_s)
    return default_omega_max(mission.limits.accel_lag_s, 1.0 / c.rate_hz, mission.loop_latency_s)


def describe_obstacle(mission: Mission, index: int) -> str:
    """``obstacle 0 (cylinder at [75, 30])``: index as in plan.json (spheres first), type, centre."""
    ob = mission.obstacles
    n_sph = ob.sphere_radius_m.shape[0]
    if index < n_sph:
        c = ob.sphere_center_ned_m[index]
        kind, where = "sphere", [c[0], c[1], c[2]]
    else:
        c = ob.cylinder_center_ne_m[index - n_sph]
        kind, where = "cylinder", [c[0], c[1]]
    return f"obstacle {index} ({kind} at [{', '.join(f'{x:g}' for x in where)}])"


def _clearance_words(clearance_m: float, mission: Mission, index: int) -> str:
    name = describe_obstacle(mission, index)
    if clearance_m < 0:
        return f"{-clearance_m:.2f} m inside {name}"
    return f"{clearance_m:.2f} m from {name}"


@dataclass
class Problem:
    """One reason to refuse a stage, or a near miss (``warning``)."""

    stage: int
    field: str
    value: Any
    message: str
    kind: str  # "accel", "speed", "deadline", "separation", "clearance"


@dataclass
class StagePrediction:
    """What the check predicts for one stage (the figures ``gcs-swarm check`` prints).

    Attributes
    ----------
    a0 : float
        The stage clock's ``a0`` (Eq. 30).
    change_m : float
        Largest slot change of the stage relative to the leader [m].
    accel_mps2, accel_uav, accel_t_s
        Peak acceleration command [m/s^2], who and when [s into the stage].
    speed_mps, speed_uav, speed_t_s
        Peak speed [m/s], who and when.
    residual_m, residual_uav
        Largest error at the deadline [m] and whose.
    min_separation_m, separation_uavs, separation_t_s
        Smallest predicted distance between two UAVs [m] (inf for one UAV).
    clearance_m, clearance_uav : list
        Per obstacle (plan.json order): the smallest predicted clearance [m] and whose.
    method : str
        ``linear`` or ``closed-loop`` (the figures come from the controller flown with its
        safety terms, see the module docstring).
    """

    index: int
    name: str
    a0: float = math.nan
    change_m: float = 0.0
    accel_mps2: float = 0.0
    accel_uav: int = 0
    accel_t_s: float = 0.0
    speed_mps: float = 0.0
    speed_uav: int = 0
    speed_t_s: float = 0.0
    residual_m: float = 0.0
    residual_uav: int = 0
    min_separation_m: float = math.inf
    separation_uavs: tuple[int, int] = (0, 0)
    separation_t_s: float = 0.0
    clearance_m: list[float] = field(default_factory=list)
    clearance_uav: list[int] = field(default_factory=list)
    method: str = "linear"


@dataclass
class Feasibility:
    """The result of :func:`predict_feasibility`."""

    stages: list[StagePrediction]
    scalings: list[PrescribedTimeScaling]
    refusals: list[Problem]
    warnings: list[Problem]
    closed_loop: bool
    start_ned_m: FloatArray

    @property
    def ok(self) -> bool:
        """True when no stage is refused."""
        return not self.refusals


def _near_safety(mission: Mission, preds: list[StagePrediction], slack_m: list[tuple[float, float]]) -> bool:
    """Do the linear paths come within reach of a safety term (so the repulsion would act)?"""
    reach_ob = mission.obstacles.safety_distance_m + mission.obstacle_band_m
    for p, (slack_ob, slack_pair) in zip(preds, slack_m, strict=True):
        if p.min_separation_m < mission.sensing_radius_m + slack_pair:
            return True
        if p.clearance_m and min(p.clearance_m) < reach_ob + slack_ob:
            return True
    return False


def predict_feasibility(mission: Mission, start_ned_m: ArrayLike | None = None, *,
                        graph: FormationGraph | None = None,
                        closed_loop: bool | None = None) -> Feasibility:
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
    closed_loop : bool, optional
        Force (True) or skip (False) the closed-loop prediction; default: only where the linear
        paths come within reach of a safety term.

    Returns
    -------
    Feasibility
        Per stage its figures and the clock (``scalings``, one
        :class:`~gcs_swarm.control.timescale.PrescribedTimeScaling` per stage) chosen for this
        start; ``refusals`` (empty: admitted) and ``warnings`` (near misses).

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
    k0 = c.nominal_omega_rad_s**2
    b0 = 2.0 * c.zeta * c.nominal_omega_rad_s
    tol = mission.deadline_tolerance_m
    alpha = 1.0 - math.exp(-dt / lim.accel_lag_s) if lim.accel_lag_s > 0 else 1.0
    perm = mission.perm
    rel0 = start - start[0]
    planned = mission.launch_ned_m - mission.launch_ned_m[0]
    if np.any(np.sqrt(((rel0[:, :2] - planned[:, :2]) ** 2).sum(axis=1)) > 0.25 * mission.spacing_m):
        perm = assign_slots(mission.layout, rel0[:, :2], mission.stages[0].slots_virtual_ned_m[:, :2])
    prev = rel0
    preds: list[StagePrediction] = []
    scalings: list[PrescribedTimeScaling] = []
    slack: list[tuple[float, float]] = []
    n_ob = mission.obstacles.count
    for st in mission.stages:
        new = st.slots_virtual_ned_m[perm]
        e = prev - new  # error relative to the leader at the stage start
        e[0] = 0.0
        delta = float(np.sqrt((e * e).sum(axis=1)).max())
        a0, _ = choose_a0(st.duration_s, omega0_rad_s=c.nominal_omega_rad_s, omega_max_rad_s=w_max, zeta=c.zeta,
                          dt_s=dt, accel_lag_s=lim.accel_lag_s, residual_max=0.2 * tol / max(delta, 1e-9))
        scaling = PrescribedTimeScaling(st.duration_s, a0, c.nominal_omega_rad_s, w_max)
        scalings.append(scaling)
        p = StagePrediction(index=st.index, name=st.name, a0=a0, change_m=delta,
                            clearance_m=[math.inf] * n_ob, clearance_uav=[0] * n_ob)
        steps = round(st.duration_s / dt)
        sample = max(1, round(_SAMPLE_S / dt), math.ceil(steps * n / _SAMPLE_BUDGET))
        times = st.t_start_s + dt * np.arange(steps + 1)
        lead_p, lead_v, lead_a, _ = mission.route.states(times)
        v = np.zeros((n, 3))
        acc = np.zeros((n, 3))
        rel_speed = 0.0
        sampled: list[FloatArray] = []
        for m in range(steps):
            ks, bs, cs = scaling.gains(m * dt)
            u = formation_accel(e, v, g, ks * k0, bs * b0, cs)
            tot = u + lead_a[m]
            tot[0] = lead_a[m]
            a_norm = np.einsum("ij,ij->i", tot, tot)
            i = int(a_norm.argmax())
            if a_norm[i] > p.accel_mps2**2:
                p.accel_mps2, p.accel_uav, p.accel_t_s = math.sqrt(a_norm[i]), i, m * dt
            acc += (u - acc) * alpha
            e += v * dt + 0.5 * acc * dt * dt
            v += acc * dt
            e[0] = 0.0
            v[0] = 0.0
            vel = v + lead_v[m + 1]
            v_norm = np.einsum("ij,ij->i", vel, vel)
            i = int(v_norm.argmax())
            if v_norm[i] > p.speed_mps**2:
                p.speed_mps, p.speed_uav, p.speed_t_s = math.sqrt(v_norm[i]), i, (m + 1) * dt
            if m % sample == 0 or m == steps - 1:
                pos = lead_p[m + 1] + new + e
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
            if m % sample == 0:
                rel_speed = max(rel_speed, float(np.sqrt((v * v).sum(axis=1)).max()))
        res = np.sqrt((e * e).sum(axis=1))
        p.residual_uav = int(res.argmax())
        p.residual_m = float(res[p.residual_uav])
        preds.append(p)
        # between two samples a uav moves up to speed x sample time relative to an obstacle, and
        # a pair closes by up to twice the fastest motion relative to the leader (with a margin
        # for the peak falling between the samples where it was measured)
        slack.append((p.speed_mps * sample * dt, 3.0 * rel_speed * sample * dt))
        prev = new

    refusals = _problems(mission, preds, w_max)
    near = not refusals and _near_safety(mission, preds, slack)
    ticks = math.floor(mission.duration_s * c.rate_hz + 1e-9) + 1
    over_budget = n * ticks > CLOSED_LOOP_BUDGET
    run_closed = closed_loop if closed_loop is not None else (near and not over_budget)
    if run_closed:
        _closed_loop(mission, start, scalings, preds)
        refusals = _problems(mission, preds, w_max)
    warnings = _near_misses(mission, preds)
    if near and not run_closed:
        warnings.append(Problem(-1, "stages", None, (
            f"the planned paths come within reach of the safety terms, where the repulsion bends them, "
            f"but {n} uavs x {ticks} ticks is over the closed-loop prediction's budget "
            f"({CLOSED_LOOP_BUDGET:,} uav-ticks): the deadlines are checked on the planned paths only "
            "(gcs-swarm check --closed-loop predicts the flight)"), "budget"))
    return Feasibility(stages=preds, scalings=scalings, refusals=refusals,
                       warnings=warnings, closed_loop=bool(run_closed), start_ned_m=start)


def _clearances(mission: Mission, pos: FloatArray, p: StagePrediction) -> None:
    """Lower ``p``'s per-obstacle clearances with the positions ``pos`` (rows: uav-samples)."""
    n = mission.layout.size
    cl = mission.obstacles.clearances_m(pos)
    who = cl.argmin(axis=0)
    for k in range(cl.shape[1]):
        if cl[who[k], k] < p.clearance_m[k]:
            p.clearance_m[k], p.clearance_uav[k] = float(cl[who[k], k]), int(who[k]) % n


def _closed_loop(mission: Mission, start: FloatArray, scalings: list[PrescribedTimeScaling],
                 preds: list[StagePrediction]) -> None:
    """Fly the controller on the dynamics model from ``start``; overwrite ``preds``' figures."""
    ctrl = SwarmController(mission.control_plan(scalings))
    model = PointMassModel.at_rest(start, mission.limits)
    rate = mission.control_rate_hz
    dt = 1.0 / rate
    ticks = math.floor(mission.duration_s * rate + 1e-9) + 1
    n = mission.layout.size
    n_ob = mission.obstacles.count
    for p in preds:
        p.method = "closed-loop"
        p.accel_mps2 = p.speed_mps = 0.0
        p.min_separation_m = math.inf
        p.clearance_m = [math.inf] * n_ob
        p.clearance_uav = [0] * n_ob
    best_dt = [math.inf] * len(preds)
    for k in range(ticks):
        t = k * dt
        pos = model.pos_ned_m
        out = ctrl.step(t, pos, model.vel_ned_mps)
        s = out.stage
        if s >= 0:
            p = preds[s]
            st = mission.stages[s]
            ts = t - st.t_start_s
            a = np.sqrt(np.einsum("ij,ij->i", out.accel_ned_mps2, out.accel_ned_mps2))
            i = int(a.argmax())
            if a[i] > p.accel_mps2:
                p.accel_mps2, p.accel_uav, p.accel_t_s = float(a[i]), i, ts
            vn = np.sqrt(np.einsum("ij,ij->i", model.vel_ned_mps, model.vel_ned_mps))
            i = int(vn.argmax())
            if vn[i] > p.speed_mps:
                p.speed_mps, p.speed_uav, p.speed_t_s = float(vn[i]), i, ts
            if n > 1:
                d, j = cKDTree(pos).query(pos, k=2)
                i = int(d[:, 1].argmin())
                if d[i, 1] < p.min_separation_m:
                    p.min_separation_m, p.separation_uavs, p.separation_t_s = float(d[i, 1]), (i, int(j[i, 1])), ts
            if n_ob:
                cl = mission.obstacles.clearances_m(pos)
                who = cl.argmin(axis=0)
                for m in range(n_ob):
                    if cl[who[m], m] < p.clearance_m[m]:
                        p.clearance_m[m], p.clearance_uav[m] = float(cl[who[m], m]), int(who[m])
            # the error at the deadline: the tick nearest it while the stage is in force (as the
            # flight's summary takes it)
            gap = abs(t - st.t_deadline_s)
            if gap <= best_dt[s]:
                best_dt[s] = gap
                i = int(out.err_m.argmax())
                p.residual_m, p.residual_uav = float(out.err_m[i]), i
        model.step(out.accel_ned_mps2, dt)


def _cause(mission: Mission, p: StagePrediction) -> str:
    """Why a closed-loop stage misses: the safety term that holds its worst uav off its slot."""
    if p.method != "closed-loop":
        return ""
    reach = mission.obstacles.safety_distance_m + mission.obstacle_band_m
    near = [k for k, c in enumerate(p.clearance_m) if c < reach]
    if near:
        k = min(near, key=lambda k: p.clearance_m[k])
        return (f"; the repulsion of {describe_obstacle(mission, k)} holds uavs off their slots (closest "
                f"{p.clearance_m[k]:.2f} m, within its reach {reach:g} m = safety_distance_m "
                f"{mission.obstacles.safety_distance_m:g} + sensing_band_m {mission.obstacle_band_m:g}); "
                "move the slots, the route or the obstacle")
    if p.min_separation_m < mission.sensing_radius_m:
        i, j = p.separation_uavs
        return (f"; the pair repulsion between uavs {i} and {j} ({p.min_separation_m:.2f} m apart, within "
                f"sensing_radius_m {mission.sensing_radius_m:.2f}) holds them off their slots")
    return ""


def _problems(mission: Mission, preds: list[StagePrediction], w_max: float) -> list[Problem]:
    c = mission.spec.control
    lim = mission.limits
    tol = mission.deadline_tolerance_m
    a_lim = c.accel_margin * lim.max_accel_mps2
    v_lim = c.speed_margin * lim.max_speed_mps
    out: list[Problem] = []
    for p in preds:
        st = mission.stages[p.index]
        where = f"stage '{st.name}'"
        fld = f"stages[{st.index}]"
        if p.method == "linear" and p.accel_mps2 > a_lim:
            out.append(Problem(st.index, f"{fld}.duration_s", st.duration_s, (
                f"{where}: needs {p.accel_mps2:.2f} m/s^2 > {a_lim:.2f} = accel_margin {c.accel_margin:g} x "
                f"max_accel_mps2 {lim.max_accel_mps2:g} (uav {p.accel_uav}, {p.accel_t_s:.1f} s into the stage) "
                f"to change the formation by up to {p.change_m:.1f} m in {st.duration_s:g} s; "
                "lengthen duration_s or make the change smaller"), "accel"))
        if p.speed_mps > v_lim:
            out.append(Problem(st.index, f"{fld}.duration_s", st.duration_s, (
                f"{where}: needs {p.speed_mps:.2f} m/s > {v_lim:.2f} = speed_margin {c.speed_margin:g} x "
                f"max_speed_mps {lim.max_speed_mps:g} (uav {p.speed_uav}, {p.speed_t_s:.1f} s into the stage); "
                "lengthen duration_s or make the change smaller"), "speed"))
        if p.residual_m > tol:
            if p.method == "linear":
                why = (f"; the loop's frequency cap {w_max:.2f} rad/s cannot close {p.change_m:.1f} m in "
                       f"{st.duration_s:g} s")
            else:
                why = _cause(mission, p)
            out.append(Problem(st.index, f"{fld}.duration_s" if p.method == "linear" else fld,
                               st.duration_s if p.method == "linear" else st.name, (
                f"{where}: predicted miss {p.residual_m:.3f} m at the deadline (uav {p.residual_uav}) > "
                f"{tol:.3f} = deadline_tolerance_frac {c.deadline_tolerance_frac:g} x spacing_m "
                f"{mission.spacing_m:g}{why}"), "deadline"))
        if p.min_separation_m < mission.safety_radius_m:
            i, j = p.separation_uavs
            out.append(Problem(st.index, fld, st.name, (
                f"{where}: predicted paths bring uavs {i} and {j} {p.min_separation_m:.2f} m apart "
                f"{p.separation_t_s:.1f} s into the stage, < safety_radius_m {mission.safety_radius_m:g}; "
                "change the slots or the assignment"), "separation"))
        sd = mission.obstacles.safety_distance_m
        for k, cl in enumerate(p.clearance_m):
            if cl < sd:
                out.append(Problem(st.index, fld, st.name, (
                    f"{where}: predicted path of uav {p.clearance_uav[k]} comes "
                    f"{_clearance_words(cl, mission, k)}, < safety_distance_m {sd:g}; reshape earlier or "
                    "move the route"), "clearance"))
    return out


def _near_misses(mission: Mission, preds: list[StagePrediction]) -> list[Problem]:
    """Figures within :data:`NEAR_MISS` of their margin (that are not already refused)."""
    c = mission.spec.control
    lim = mission.limits
    tol = mission.deadline_tolerance_m
    a_lim = c.accel_margin * lim.max_accel_mps2
    v_lim = c.speed_margin * lim.max_speed_mps
    lo, hi = 1.0 - NEAR_MISS, 1.0 + NEAR_MISS
    out: list[Problem] = []
    for p in preds:
        st = mission.stages[p.index]
        where = f"stage '{st.name}'"
        fld = f"stages[{st.index}]"
        if p.method == "linear" and lo * a_lim < p.accel_mps2 <= a_lim:
            out.append(Problem(st.index, fld, st.name, f"{where}: needs {p.accel_mps2:.2f} m/s^2, within "
                               f"{NEAR_MISS:.0%} of the {a_lim:.2f} allowed", "accel"))
        if lo * v_lim < p.speed_mps <= v_lim:
            out.append(Problem(st.index, fld, st.name, f"{where}: needs {p.speed_mps:.2f} m/s, within "
                               f"{NEAR_MISS:.0%} of the {v_lim:.2f} allowed", "speed"))
        if lo * tol < p.residual_m <= tol:
            out.append(Problem(st.index, fld, st.name, f"{where}: predicted miss {p.residual_m:.3f} m at the "
                               f"deadline, within {NEAR_MISS:.0%} of the tolerance {tol:.3f} m"
                               + _cause(mission, p), "deadline"))
        r = mission.safety_radius_m
        if r <= p.min_separation_m < hi * r:
            i, j = p.separation_uavs
            out.append(Problem(st.index, fld, st.name, f"{where}: uavs {i} and {j} come {p.min_separation_m:.2f} m "
                               f"apart, within {NEAR_MISS:.0%} of safety_radius_m {r:g}", "separation"))
        sd = mission.obstacles.safety_distance_m
        for k, cl in enumerate(p.clearance_m):
            if sd <= cl < hi * sd:
                out.append(Problem(st.index, fld, st.name, f"{where}: uav {p.clearance_uav[k]} comes "
                                   f"{_clearance_words(cl, mission, k)}, within {NEAR_MISS:.0%} of "
                                   f"safety_distance_m {sd:g}", "clearance"))
    return out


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
