"""The flight summary as text: what ``gcs-swarm simulate``, ``fly`` and ``demo`` print."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

__all__ = ["format_summary"]


def format_summary(summary: Mapping[str, Any]) -> str:
    """A few human-readable lines of a summary (what ``gcs-swarm simulate`` prints)."""
    fl = summary["flight"]
    lines = [f"mission {summary.get('mission')}: {fl['uavs']} uavs, {fl['ticks']} ticks, "
             f"t = {fl['t_start']:.2f} .. {fl['t_end']:.2f} s"]
    lines.append(f"  {'stage':<16} {'deadline [s]':>12} {'t used [s]':>11} {'max err [m]':>12} "
                 f"{'worst uav':>9} {'formation err [m]':>18}")
    for st in summary["stages"]:
        def num(x: Any, fmt: str) -> str:
            return "-" if x is None else format(x, fmt)
        lines.append(f"  {st['name']:<16} {st['t_deadline']:>12.2f} {num(st.get('t_used'), '.2f'):>11} "
                     f"{num(st.get('max_err_m'), '.4f'):>12} {num(st.get('worst_uav'), 'd'):>9} "
                     f"{num(st.get('max_formation_err_m'), '.4f'):>18}")
    pair = summary.get("min_pairwise_distance")
    if pair:
        flag = "  BELOW THE SAFETY RADIUS" if pair["below_safety_radius"] else ""
        lines.append(f"  min separation {pair['distance_m']:.3f} m (uavs {pair['uavs'][0]} and "
                     f"{pair['uavs'][1]} at t = {pair['t']:.2f} s; safety radius "
                     f"{pair['safety_radius_m']:.2f} m){flag}")
    cl = summary.get("min_obstacle_clearance")
    if cl:
        safety = cl.get("safety_distance_m")
        flag = "  INSIDE AN OBSTACLE" if cl["inside_obstacle"] else (
            "  BELOW THE SAFETY DISTANCE" if cl.get("below_safety_distance") else "")
        lines.append(f"  min obstacle clearance {cl['clearance_m']:.3f} m (uav {cl['uav']}, obstacle "
                     f"{cl['obstacle']} at t = {cl['t']:.2f} s"
                     + (f"; safety distance {safety:.2f} m" if safety is not None else "") + f"){flag}")
    lim = summary["limits"]
    lines.append(
        f"  peak accel command {lim['max_accel_cmd_mps2']:.3f} / {lim['max_accel_mps2']:.3f} m/s^2"
        f"{' (reached)' if lim['accel_limit_reached'] else ''}"
        f"{' EXCEEDED' if lim['accel_limit_exceeded'] else ''}; peak speed "
        f"{lim['max_speed_observed_mps']:.3f} / {lim['max_speed_mps']:.3f} m/s"
        f"{' (reached)' if lim['speed_limit_reached'] else ''}"
        f"{' EXCEEDED' if lim['speed_limit_exceeded'] else ''}; saturated uav-ticks "
        f"{lim['saturated_uav_ticks']} ({lim['ticks_with_saturation']} ticks, "
        f"{lim['uavs_ever_saturated']} uavs)")
    return "\n".join(lines)
