"""The dry run of a mission (``gcs-swarm check``): what a user needs to design it, per stage.

:func:`check_report` turns a resolved mission and its feasibility prediction
(:func:`~gcs_swarm.mission.feasibility.predict_feasibility`) into plain data (``--json``);
:func:`format_check` into the table the command prints.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .feasibility import Feasibility, describe_obstacle
from .formation import rotation_2d
from .mission import Mission

__all__ = ["check_report", "format_check"]


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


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
            "name": st.name, "kind": st.kind, "t_start_s": st.t_start_s, "t_deadline_s": st.t_deadline_s,
            "extent_m": [float(np.ptp(fr[:, 0])), float(np.ptp(fr[:, 1]))],
            "leader_ned_m": [round(float(x), 3) for x in lead],
            "route_heading_deg": math.degrees(mission.route.heading_at(st.t_deadline_s)) % 360.0,
            "formation_heading_deg": math.degrees(st.heading_rad) % 360.0,
            "peak_accel_mps2": p.accel_mps2, "peak_speed_mps": p.speed_mps,
            "predicted_miss_m": p.residual_m, "worst_uav": p.residual_uav,
            "min_separation_m": _finite(p.min_separation_m),
            "separation_uavs": list(p.separation_uavs) if math.isfinite(p.min_separation_m) else None,
            "min_clearance_m": [_finite(x) for x in p.clearance_m],
            "prediction": p.method,
            "status": "refused" if st.index in refused_at else ("warning" if st.index in warned_at else "ok"),
        })
    return {
        "mission": mission.name, "path": mission.path, "uavs": mission.layout.size,
        "duration_s": mission.duration_s,
        "limits": {
            "accel_allowed_mps2": c.accel_margin * lim.max_accel_mps2, "max_accel_mps2": lim.max_accel_mps2,
            "speed_allowed_mps": c.speed_margin * lim.max_speed_mps, "max_speed_mps": lim.max_speed_mps,
            "deadline_tolerance_m": mission.deadline_tolerance_m, "safety_radius_m": mission.safety_radius_m,
            "sensing_radius_m": mission.sensing_radius_m,
            "safety_distance_m": mission.obstacles.safety_distance_m,
            "obstacle_reach_m": mission.obstacles.safety_distance_m + mission.obstacle_band_m,
        },
        "obstacles": [describe_obstacle(mission, k) for k in range(mission.obstacles.count)],
        "stages": stages,
        "closed_loop": result.closed_loop,
        "admitted": result.ok,
        "refusals": [{"stage": p.stage, "field": p.field, "message": p.message} for p in result.refusals],
        "warnings": [{"stage": p.stage, "field": p.field, "message": p.message} for p in result.warnings],
    }


def format_check(report: dict[str, Any]) -> str:
    """The report as a table (what ``gcs-swarm check`` prints)."""
    lim = report["limits"]
    lines = [f"mission {report['mission']}: {report['uavs']} uavs, {report['duration_s']:g} s; "
             f"deadline tolerance {lim['deadline_tolerance_m']:.3f} m, safety radius {lim['safety_radius_m']:g} m"
             + (f", obstacle safety distance {lim['safety_distance_m']:g} m" if report["obstacles"] else "")]
    for k, name in enumerate(report["obstacles"]):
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
