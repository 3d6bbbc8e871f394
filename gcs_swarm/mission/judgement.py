"""The rules that judge a prediction: every figure against its limit, and what to change.

One copy for both predictions (the loader's linear one, :mod:`.feasibility`, and the closed-loop
flight of ``gcs-swarm check``, :mod:`gcs_swarm.flight.predict`), so a figure over its limit is
refused whichever made it. A stage is refused when its command needs more than
``accel_margin x max_accel_mps2``, its speed more than ``speed_margin x max_speed_mps``, its
deadline is missed by more than the tolerance, two uavs come closer than the safety radius, a
uav closer to an obstacle than its safety distance, or (closed loop) a uav's command stays at the
acceleration limit for longer than :data:`SATURATION_S`. A figure within :data:`NEAR_MISS` of its
limit is a warning. Each message names the figure, the limit, who and when, and the field that
fixes it.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from .prediction import Problem, StagePrediction

if TYPE_CHECKING:
    from .mission import Mission

__all__ = ["BRIEF_S", "NEAR_MISS", "SATURATION_S", "clearance_words", "describe_obstacle", "near_misses", "problems"]

#: A figure within this fraction of its margin is reported as a near miss (a warning).
NEAR_MISS = 0.2
#: A closed-loop command over the acceleration allowance for no longer than this [s] (a deadline's
#: last correction, a gust) is a warning, not a refusal: the plan does not need more than allowed.
BRIEF_S = 0.25
#: A uav's command at the acceleration limit for longer than this [s] refuses the stage: it cannot
#: follow what the laws ask (a vehicle that saturates for long misses its deadline and may not
#: brake in time).
SATURATION_S = 1.0


def describe_obstacle(mission: Mission, index: int) -> str:
    """``obstacle 0 (cylinder at [75, 30], radius 4)``: index as in plan.json (spheres first),
    type, centre [m; north, east (, down)] and radius [m]."""
    ob = mission.obstacles
    n_sph = ob.sphere_radius_m.shape[0]
    if index < n_sph:
        c = ob.sphere_center_ned_m[index]
        kind, where, r = "sphere", [c[0], c[1], c[2]], ob.sphere_radius_m[index]
    else:
        c = ob.cylinder_center_ne_m[index - n_sph]
        kind, where, r = "cylinder", [c[0], c[1]], ob.cylinder_radius_m[index - n_sph]
    return f"obstacle {index} ({kind} at [{', '.join(f'{x:g}' for x in where)}], radius {r:g})"


def clearance_words(clearance_m: float, mission: Mission, index: int) -> str:
    """How close a uav came, telling the obstacle's body from its safety margin."""
    name = describe_obstacle(mission, index)
    sd = mission.obstacles.safety_distance_m
    if clearance_m < 0:
        return f"{-clearance_m:.2f} m inside {name} itself"
    return (f"{clearance_m:.2f} m from the surface of {name}, {sd - clearance_m:.2f} m inside its safety margin "
            f"(safety_distance_m {sd:g})")


def _deadline_fix(mission: Mission, p: StagePrediction) -> str:
    st = mission.stages[p.index]
    later = mission.stages[p.index + 1] if p.index + 1 < len(mission.stages) else None
    room = (later.t_start_s - st.t_deadline_s) if later is not None else math.inf
    more = f" (the next stage starts {room:.1f} s after this deadline)" if math.isfinite(room) else ""
    if st.kind == "restore":
        return (f"; lengthen stages[{st.index}].duration_s or start the restore later "
                f"(stages[{st.index}].t_start_s){more}")
    return f"; lengthen stages[{st.index}].duration_s or make the change smaller{more}"


def _clearance_fix(mission: Mission, index: int, k: int) -> str:
    """What moves a stage's paths out of obstacle ``k``'s safety margin. A restore widens the
    formation again: one that starts beside the obstacle widens into it, and starting it later
    (once the formation has passed) is the fix; a detour passing wider works for every kind."""
    st = mission.stages[index]
    wider = (f"raise obstacles.detour_margin_m ({mission.spec.obstacles.detour_margin_m:g}) so that the detour "
             "passes it wider")
    if st.kind == "restore":
        return (f"start the restore later (stages[{index}].t_start_s {st.t_start_s:g}), once the formation has "
                f"passed it, or {wider}")
    return f"{wider}, or move the route away from it (route.segments)"


def _cause(mission: Mission, p: StagePrediction) -> str:
    """Why a closed-loop stage misses: the safety term that holds its worst uav off its slot."""
    if p.method != "closed-loop":
        return ""
    reach = mission.obstacles.safety_distance_m + mission.obstacle_band_m
    near = [k for k, c in enumerate(p.clearance_m) if c < reach]
    if near:
        k = min(near, key=lambda k: p.clearance_m[k])
        return (f"; the repulsion of {describe_obstacle(mission, k)} holds uavs off their slots (closest "
                f"{p.clearance_m[k]:.2f} m from its surface, within its reach {reach:g} m = safety_distance_m "
                f"{mission.obstacles.safety_distance_m:g} + sensing_band_m {mission.obstacle_band_m:g}); "
                "raise obstacles.detour_margin_m so that the detour keeps the paths out of its reach")
    if p.min_separation_m < mission.sensing_radius_m:
        i, j = p.separation_uavs
        return (f"; the pair repulsion between uavs {i} and {j} ({p.min_separation_m:.2f} m apart, within "
                f"sensing_radius_m {mission.sensing_radius_m:.2f}) holds them off their slots; "
                "spread the slots (fleet.spacing_m, fleet.group_spacing_m)")
    if p.saturated_s > 0.5 * SATURATION_S:
        return (f"; uav {p.saturated_uav} flew at the acceleration limit for {p.saturated_s:.1f} s"
                + _deadline_fix(mission, p))
    return _deadline_fix(mission, p)


def problems(mission: Mission, preds: list[StagePrediction], w_max: float) -> list[Problem]:
    """Every figure over its limit, as refusals (see the module docstring)."""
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
        closed = p.method == "closed-loop"
        if p.accel_mps2 > a_lim * (1.0 + 1e-9) and (not closed or p.over_allowance_s > BRIEF_S):
            held = f", for {p.over_allowance_s:.1f} s" if closed else ""
            out.append(Problem(st.index, f"{fld}.duration_s", st.duration_s, (
                f"{where}: {'the flight commands' if closed else 'needs'} {p.accel_mps2:.2f} m/s^2 > {a_lim:.2f} "
                f"= accel_margin {c.accel_margin:g} x max_accel_mps2 {lim.max_accel_mps2:g} (uav {p.accel_uav}, "
                f"{p.accel_t_s:.1f} s into the stage{held}) to change the formation by up to {p.change_m:.1f} m in "
                f"{st.duration_s:g} s; lengthen stages[{st.index}].duration_s or make the change smaller"), "accel"))
        if closed and p.saturated_s > SATURATION_S:
            out.append(Problem(st.index, fld, st.name, (
                f"{where}: uav {p.saturated_uav}'s command stays at the acceleration limit "
                f"{lim.max_accel_mps2:g} m/s^2 for {p.saturated_s:.1f} s (> {SATURATION_S:g} s): it cannot follow "
                f"the laws{_cause(mission, p)}"), "saturation"))
        if p.speed_mps > v_lim:
            out.append(Problem(st.index, f"{fld}.duration_s", st.duration_s, (
                f"{where}: {'flies' if closed else 'needs'} {p.speed_mps:.2f} m/s > {v_lim:.2f} = speed_margin "
                f"{c.speed_margin:g} x max_speed_mps {lim.max_speed_mps:g} (uav {p.speed_uav}, {p.speed_t_s:.1f} s "
                f"into the stage); lengthen stages[{st.index}].duration_s or make the change smaller"), "speed"))
        if p.residual_m > tol:
            if not closed:
                why = (f"; the loop's frequency cap {w_max:.2f} rad/s cannot close {p.change_m:.1f} m in "
                       f"{st.duration_s:g} s" + _deadline_fix(mission, p))
            else:
                why = _cause(mission, p)
            out.append(Problem(st.index, f"{fld}.duration_s" if not closed else fld,
                               st.duration_s if not closed else st.name, (
                f"{where}: predicted miss {p.residual_m:.3f} m at the deadline (uav {p.residual_uav}) > "
                f"{tol:.3f} = deadline_tolerance_frac {c.deadline_tolerance_frac:g} x spacing_m "
                f"{mission.spacing_m:g}{why}"), "deadline"))
        if p.min_separation_m < mission.safety_radius_m:
            i, j = p.separation_uavs
            out.append(Problem(st.index, fld, st.name, (
                f"{where}: predicted paths bring uavs {i} and {j} {p.min_separation_m:.2f} m apart "
                f"{p.separation_t_s:.1f} s into the stage, < safety_radius_m {mission.safety_radius_m:g}; "
                f"lengthen stages[{st.index}].duration_s, or change the slots (stretch, coleader_slots_m, "
                "group_scale) so that the uavs do not cross"), "separation"))
        sd = mission.obstacles.safety_distance_m
        for k, cl in enumerate(p.clearance_m):
            if cl < sd:
                out.append(Problem(st.index, f"obstacles.items[{k}]", None, (
                    f"{where}: predicted path of uav {p.clearance_uav[k]} comes "
                    f"{clearance_words(cl, mission, k)}; {_clearance_fix(mission, st.index, k)}"), "clearance"))
    return out


def near_misses(mission: Mission, preds: list[StagePrediction]) -> list[Problem]:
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
        if lo * a_lim < p.accel_mps2 <= a_lim:
            out.append(Problem(st.index, fld, st.name, f"{where}: needs {p.accel_mps2:.2f} m/s^2, within "
                               f"{NEAR_MISS:.0%} of the {a_lim:.2f} allowed", "accel"))
        elif p.accel_mps2 > a_lim and p.method == "closed-loop" and p.over_allowance_s <= BRIEF_S:
            out.append(Problem(st.index, fld, st.name, f"{where}: the flight commands {p.accel_mps2:.2f} m/s^2 "
                               f"(uav {p.accel_uav}, {p.accel_t_s:.1f} s into the stage), over the {a_lim:.2f} "
                               f"allowed for {p.over_allowance_s:.2f} s only", "accel"))
        if lo * v_lim < p.speed_mps <= v_lim:
            out.append(Problem(st.index, fld, st.name, f"{where}: needs {p.speed_mps:.2f} m/s, within "
                               f"{NEAR_MISS:.0%} of the {v_lim:.2f} allowed", "speed"))
        if lo * tol < p.residual_m <= tol:
            out.append(Problem(st.index, fld, st.name, f"{where}: predicted miss {p.residual_m:.3f} m at the "
                               f"deadline, within {NEAR_MISS:.0%} of the tolerance {tol:.3f} m"
                               + (_cause(mission, p) if p.method == "closed-loop" else ""), "deadline"))
        r = mission.safety_radius_m
        if r <= p.min_separation_m < hi * r:
            i, j = p.separation_uavs
            out.append(Problem(st.index, fld, st.name, f"{where}: uavs {i} and {j} come {p.min_separation_m:.2f} m "
                               f"apart, within {NEAR_MISS:.0%} of safety_radius_m {r:g}", "separation"))
        sd = mission.obstacles.safety_distance_m
        for k, cl in enumerate(p.clearance_m):
            if sd <= cl < hi * sd:
                out.append(Problem(st.index, fld, st.name, f"{where}: uav {p.clearance_uav[k]} comes "
                                   f"{cl:.2f} m from the surface of {describe_obstacle(mission, k)}, within "
                                   f"{NEAR_MISS:.0%} of safety_distance_m {sd:g}", "clearance"))
    return out
