"""Can each stage be flown in its prescribed time within the vehicle limits?

A prescribed-time profile that saturates for long both misses its deadline (the transformed
system is no longer the nominal one) and causes collisions (the repulsion cannot stop high
closing speeds), so stages are checked *before* anything flies. For every stage:

1. ``a0`` is chosen (:func:`gcs_swarm.control.timescale.choose_a0`) for the largest slot change
   of the stage, so that the unit residual at the deadline is within the planning tolerance
   (a fifth of the deadline tolerance) with the lowest peak acceleration.
2. The stage is predicted by flying the controller's own linear law
   (:func:`gcs_swarm.control.laws.formation_accel` with the stage's clock) on the error
   coordinates, from the previous stage's formation (the launch grid for the first), with the
   airframe's lag and the loop's zero-order hold, while the leader follows its route.
3. The stage is refused with :class:`~gcs_swarm.errors.InfeasibleStageError`, naming the numbers,
   if the predicted command ``|a_leader + a_rel|`` exceeds ``accel_margin * max_accel_mps2``, the
   predicted speed exceeds ``speed_margin * max_speed_mps``, the predicted error at the deadline
   exceeds the deadline tolerance, or the predicted paths bring two UAVs within the safety radius
   or a UAV within an obstacle's safety distance.

The margins leave room for the safety terms, which are served first.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from ..control.laws import FormationGraph, formation_accel
from ..control.timescale import PrescribedTimeScaling, choose_a0, default_omega_max
from ..errors import InfeasibleStageError
from .mission import Mission

__all__ = ["check_feasibility", "omega_max_of"]


def omega_max_of(mission: Mission) -> float:
    """The cap on the time-scaled natural frequency [rad/s] for this mission."""
    c = mission.spec.control
    if c.omega_max_rad_s is not None:
        return float(c.omega_max_rad_s)
    return default_omega_max(mission.limits.accel_lag_s, 1.0 / c.rate_hz)


def check_feasibility(mission: Mission, graph: FormationGraph | None = None) -> None:
    """Set each stage's clock and predictions; raise InfeasibleStageError on the first bad stage."""
    c = mission.spec.control
    lim = mission.limits
    dt = 1.0 / c.rate_hz
    w_max = omega_max_of(mission)
    if c.nominal_omega_rad_s >= w_max:
        raise InfeasibleStageError(
            f"must be below the loop's cap {w_max:.3f} rad/s (0.5 / (accel_lag_s + 1/rate_hz))",
            path=mission.path, field="control.nominal_omega_rad_s", value=c.nominal_omega_rad_s)
    g = graph or FormationGraph.build(mission.layout, c.mutual_weight)
    k0 = c.nominal_omega_rad_s**2
    b0 = 2.0 * c.zeta * c.nominal_omega_rad_s
    tol = mission.deadline_tolerance_m
    alpha = 1.0 - math.exp(-dt / lim.accel_lag_s) if lim.accel_lag_s > 0 else 1.0
    n = mission.layout.size
    prev = mission.launch_ned_m - mission.launch_ned_m[0]
    for st in mission.stages:
        new = mission.stage_slots_ned_m(st.index)
        e = prev - new  # error relative to the leader at the stage start
        e[0] = 0.0
        delta = float(np.sqrt((e * e).sum(axis=1)).max())
        a0, _ = choose_a0(st.duration_s, omega0_rad_s=c.nominal_omega_rad_s, omega_max_rad_s=w_max, zeta=c.zeta,
                          dt_s=dt, accel_lag_s=lim.accel_lag_s, residual_max=0.2 * tol / max(delta, 1e-9))
        scaling = PrescribedTimeScaling(st.duration_s, a0, c.nominal_omega_rad_s, w_max)
        st.scaling = scaling
        steps = round(st.duration_s / dt)
        times = st.t_start_s + dt * np.arange(steps + 1)
        lead_p, lead_v, lead_a, _ = mission.route.states(times)
        v = np.zeros((n, 3))
        acc = np.zeros((n, 3))
        need_a = need_v = 0.0
        worst_a = worst_v = (0, 0.0)
        min_d = min_c = math.inf
        min_d_at = min_c_at = (0.0, 0, 0)
        sample = max(1, round(1.0 / dt))
        for m in range(steps):
            ks, bs, cs = scaling.gains(m * dt)
            u = formation_accel(e, v, g, ks * k0, bs * b0, cs)
            tot = u + lead_a[m]
            tot[0] = lead_a[m]
            a_norm = np.sqrt((tot * tot).sum(axis=1))
            i = int(a_norm.argmax())
            if a_norm[i] > need_a:
                need_a, worst_a = float(a_norm[i]), (i, m * dt)
            acc += (u - acc) * alpha
            e += v * dt + 0.5 * acc * dt * dt
            v += acc * dt
            e[0] = 0.0
            v[0] = 0.0
            vel = v + lead_v[m + 1]
            v_norm = np.sqrt((vel * vel).sum(axis=1))
            i = int(v_norm.argmax())
            if v_norm[i] > need_v:
                need_v, worst_v = float(v_norm[i]), (i, (m + 1) * dt)
            if m % sample == 0 or m == steps - 1:
                pos = lead_p[m + 1] + new + e
                if n > 1:
                    d, j = cKDTree(pos).query(pos, k=2)
                    i = int(d[:, 1].argmin())
                    if d[i, 1] < min_d:
                        min_d, min_d_at = float(d[i, 1]), ((m + 1) * dt, i, int(j[i, 1]))
                if mission.obstacles.count:
                    cl = mission.obstacles.clearance_m(pos)
                    i = int(cl.argmin())
                    if cl[i] < min_c:
                        min_c, min_c_at = float(cl[i]), ((m + 1) * dt, i, 0)
        resid = float(np.sqrt((e * e).sum(axis=1)).max())
        st.needed_accel_mps2 = need_a
        st.needed_speed_mps = need_v
        st.predicted_residual_m = resid
        st.predicted_min_distance_m = min_d
        st.predicted_min_clearance_m = min_c
        where = f"stage '{st.name}'"
        if need_a > c.accel_margin * lim.max_accel_mps2:
            raise InfeasibleStageError(
                f"{where}: needs {need_a:.2f} m/s^2 (uav {worst_a[0]}, {worst_a[1]:.1f} s into the stage) but may use "
                f"{c.accel_margin * lim.max_accel_mps2:.2f} (accel_margin {c.accel_margin} x max_accel_mps2 "
                f"{lim.max_accel_mps2}) to change the formation by up to {delta:.1f} m in {st.duration_s:g} s; "
                "lengthen duration_s or make the change smaller",
                path=mission.path, field=f"stages[{st.index}].duration_s", value=st.duration_s)
        if need_v > c.speed_margin * lim.max_speed_mps:
            raise InfeasibleStageError(
                f"{where}: needs {need_v:.2f} m/s (uav {worst_v[0]}, {worst_v[1]:.1f} s into the stage) but may use "
                f"{c.speed_margin * lim.max_speed_mps:.2f} (speed_margin {c.speed_margin} x max_speed_mps "
                f"{lim.max_speed_mps}); lengthen duration_s or make the change smaller",
                path=mission.path, field=f"stages[{st.index}].duration_s", value=st.duration_s)
        if resid > tol:
            raise InfeasibleStageError(
                f"{where}: predicted error {resid:.3f} m at the deadline, more than the tolerance {tol:.3f} m: "
                f"the loop's frequency cap {w_max:.2f} rad/s cannot close {delta:.1f} m in {st.duration_s:g} s",
                path=mission.path, field=f"stages[{st.index}].duration_s", value=st.duration_s)
        if min_d < mission.safety_radius_m:
            t_at, i, j = min_d_at
            raise InfeasibleStageError(
                f"{where}: predicted paths bring uavs {i} and {j} {min_d:.2f} m apart {t_at:.1f} s into the stage, "
                f"inside safety_radius_m {mission.safety_radius_m}; change the slots or the assignment",
                path=mission.path, field=f"stages[{st.index}]", value=st.name)
        if min_c < mission.obstacles.safety_distance_m:
            t_at, i, _ = min_c_at
            raise InfeasibleStageError(
                f"{where}: predicted path of uav {i} comes {min_c:.2f} m from an obstacle {t_at:.1f} s into the "
                f"stage, inside safety_distance_m {mission.obstacles.safety_distance_m}; reshape earlier or move "
                "the route", path=mission.path, field=f"stages[{st.index}]", value=st.name)
        prev = new
