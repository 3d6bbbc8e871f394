"""The dry run of a mission (``gcs-swarm check``): what a user needs to design it, per stage.

:func:`check_report` turns a resolved mission and a prediction of it (the closed-loop flight of
:func:`gcs_swarm.flight.predict.predict_flight`, or the loader's linear one,
:func:`~gcs_swarm.mission.feasibility.predict_feasibility`) into plain data (``--json``: numbers
rounded to what they mean, mm for lengths, cm/s for speeds); :func:`format_check` into the table
the command prints.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .detours import keepout_radii_m
from .formation import rotation_2d
from .geo import format_global, global_report
from .judgement import describe_obstacle
from .mission import Mission
from .prediction import Feasibility, Problem

__all__ = ["check_report", "format_check"]


def _finite(x: float, digits: int = 3) -> float | None:
    return round(float(x), digits) if math.isfinite(x) else None


def _r(x: float, digits: int = 3) -> float:
    return round(float(x), digits)


def _obstacles(mission: Mission) -> list[dict[str, Any]]:
    ob = mission.obstacles
    keep = keepout_radii_m(mission)
    out: list[dict[str, Any]] = []
    for k in range(ob.count):
        n_sph = ob.sphere_radius_m.shape[0]
        if k < n_sph:
            item: dict[str, Any] = {"type": "sphere", "center_ned_m": [_r(x) for x in ob.sphere_center_ned_m[k]],
                                    "radius_m": _r(ob.sphere_radius_m[k])}
        else:
            j = k - n_sph
            top = float(ob.cylinder_top_down_m[j])
            item = {"type": "cylinder", "center_ne_m": [_r(x) for x in ob.cylinder_center_ne_m[j]],
                    "radius_m": _r(ob.cylinder_radius_m[j]), "height_m": _r(-top) if math.isfinite(top) else None}
        out.append({"index": k, **item, "safety_distance_m": _r(ob.safety_distance_m),
                    "keepout_radius_m": _r(keep[k]), "description": describe_obstacle(mission, k)})
    return out


def _problem(p: Problem) -> dict[str, Any]:
    """A refusal or warning for tools: what kind, which stage, the field to change and its value
    (a number rounded to mm / ms), the sentence."""
    value = p.value
    if isinstance(value, float):
        value = _finite(value)
    elif not isinstance(value, str | int | type(None)):
        value = str(value)
    return {"kind": p.kind, "stage": p.stage, "field": p.field, "value": value, "message": p.message}


def check_report(mission: Mission, result: Feasibility) -> dict[str, Any]:
    """Per stage: extent, leader at the deadline, predicted peaks, clearances, separation, status.

    Lengths in metres, NED; headings in degrees from north; ``extent_m`` is the formation's
    length along its heading and its width across it (the planned slots at the deadline).
    """
    c = mission.spec.control
    lim = mission.limits
    refused_at = {p.stage for p in result.refusals}
    warned_at = {p.stage for p in result.warnings}
    stages = []
    for st, p in zip(mission.stages, result.stages, strict=True):
        fr = st.slots_virtual_ned_m[:, :2] @ rotation_2d(st.heading_rad)  # (forward, right)
        lead, _, _, _ = mission.route.state(st.t_deadline_s)
        stages.append({
            "name": st.name, "kind": st.kind, "t_start_s": _r(st.t_start_s, 2), "t_deadline_s": _r(st.t_deadline_s, 2),
            "extent_m": [_r(np.ptp(fr[:, 0]), 2), _r(np.ptp(fr[:, 1]), 2)],
            "leader_ned_m": [_r(x) for x in lead],
            "route_heading_deg": _r(math.degrees(mission.route.heading_at(st.t_deadline_s)) % 360.0, 1),
            "formation_heading_deg": _r(math.degrees(st.heading_rad) % 360.0, 1),
            "peak_accel_mps2": _r(p.accel_mps2, 2), "peak_speed_mps": _r(p.speed_mps, 2),
            "predicted_miss_m": _r(p.residual_m), "worst_uav": p.residual_uav,
            "min_separation_m": _finite(p.min_separation_m),
            "separation_uavs": list(p.separation_uavs) if math.isfinite(p.min_separation_m) else None,
            "min_clearance_m": [_finite(x) for x in p.clearance_m],
            "longest_saturation_s": _r(p.saturated_s, 2),
            "slots_moved_by_detour_m": _r(p.moved_m, 2),
            "prediction": p.method,
            "status": "refused" if st.index in refused_at else ("warning" if st.index in warned_at else "ok"),
        })
    return {
        "mission": mission.name, "path": mission.path, "uavs": mission.layout.size,
        "duration_s": _r(mission.duration_s, 2),
        "predicted_on": result.autopilot,
        "loop_latency_s": _r(mission.loop_latency_s),
        "limits": {
            "accel_allowed_mps2": _r(c.accel_margin * lim.max_accel_mps2, 2), "max_accel_mps2": _r(lim.max_accel_mps2, 2),
            "speed_allowed_mps": _r(c.speed_margin * lim.max_speed_mps, 2), "max_speed_mps": _r(lim.max_speed_mps, 2),
            "deadline_tolerance_m": _r(mission.deadline_tolerance_m), "safety_radius_m": _r(mission.safety_radius_m),
            "sensing_radius_m": _r(mission.sensing_radius_m),
            "safety_distance_m": _r(mission.obstacles.safety_distance_m),
            "obstacle_reach_m": _r(mission.obstacles.safety_distance_m + mission.obstacle_band_m),
        },
        "obstacles": _obstacles(mission),
        "global": global_report(mission),
        "detours": result.detours.to_json(),
        "notes": list(result.notes),
        "stages": stages,
        "closed_loop": result.closed_loop,
        "admitted": result.ok,
        "refusals": [_problem(p) for p in result.refusals],
        "warnings": [_problem(p) for p in result.warnings],
    }


def format_check(report: dict[str, Any]) -> str:
    """The report as a table (what ``gcs-swarm check`` prints)."""
    lim = report["limits"]
    lines = [f"mission {report['mission']}: {report['uavs']} uavs, {report['duration_s']:g} s; "
             f"deadline tolerance {lim['deadline_tolerance_m']:.3f} m, safety radius {lim['safety_radius_m']:g} m"
             + (f", obstacle safety distance {lim['safety_distance_m']:g} m" if report["obstacles"] else "")]
    for k, ob in enumerate(report["obstacles"]):
        name = f"{ob['description']}, kept {ob['keepout_radius_m']:.1f} m from its axis by detours"
        lines.append(f"  {name}" if k else f"  obstacles: {name}")
    head = (f"  {'stage':<14} {'deadline':>8} {'extent L x W':>13} {'leader N, E at deadline':>24} {'hdg':>5} "
            f"{'accel':>11} {'speed':>11} {'miss':>7} {'min sep':>7}")
    obs = len(report["obstacles"])
    head += "".join(f" {'clear ' + str(k):>8}" for k in range(obs)) + "  verdict"
    lines.append(head)
    units = (f"  {'':<14} {'[s]':>8} {'[m]':>13} {'[m]':>24} {'[deg]':>5} {'[m/s^2]':>11} {'[m/s]':>11} "
             f"{'[m]':>7} {'[m]':>7}" + "".join(f" {'[m]':>8}" for _ in range(obs)))
    lines.append(units)

    def f(x: float | None, fmt: str) -> str:
        return "-" if x is None else format(x, fmt)

    for st in report["stages"]:
        ext = f"{st['extent_m'][0]:.1f} x {st['extent_m'][1]:.1f}"
        lead = f"{st['leader_ned_m'][0]:.1f}, {st['leader_ned_m'][1]:.1f}"
        row = (f"  {st['name'][:14]:<14} {st['t_deadline_s']:>8.1f} {ext:>13} {lead:>24} "
               f"{st['route_heading_deg']:>5.0f} "
               f"{st['peak_accel_mps2']:>5.2f}/{lim['accel_allowed_mps2']:<5.2f} "
               f"{st['peak_speed_mps']:>5.2f}/{lim['speed_allowed_mps']:<5.2f} "
               f"{st['predicted_miss_m']:>7.3f} {f(st['min_separation_m'], '.2f'):>7}"
               + "".join(f" {f(c, '.2f'):>8}" for c in st["min_clearance_m"])
               + f"  {st['status']}" + (" (closed loop)" if st["prediction"] == "closed-loop" else ""))
        lines.append(row)
    lines.extend(format_global(report.get("global") or {}))
    for note in report["notes"]:
        lines.append(f"  planned: {note}")
    for w in report["warnings"]:
        lines.append(f"  warning: {w['message']}")
    for r in report["refusals"]:
        lines.append(f"  refused: {r['field']}: {r['message']}")
    if report["admitted"]:
        n = len(report["warnings"])
        lines.append("check: ADMITTED - every stage predicted within its limits"
                     + (f" ({n} near miss{'es' if n > 1 else ''} within 20 % of a margin)" if n else ""))
    else:
        lines.append(f"check: REFUSED - {len(report['refusals'])} problem(s); the mission would not fly")
    return "\n".join(lines)
