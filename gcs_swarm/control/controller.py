"""The swarm controller: one pure, vectorised step from the fleet's state to acceleration commands.

``SwarmController(plan).step(t_s, pos_ned_m, vel_ned_mps, alive)`` computes, for N UAVs:

1. the leader's route tracking ``u_L = a_ref + k_L (r - q_L) + b_L (v_ref - v_L)``;
2. the formation law of the stage in force (:mod:`gcs_swarm.control.laws`, Eq. 7 / Eq. 21 in
   vector-offset form) with the stage's prescribed-time gains
   (:mod:`gcs_swarm.control.timescale`, Eq. 30-36 for the double integrator), cascaded down the
   hierarchy with the parent's acceleration fed forward;
3. the safety terms (:mod:`gcs_swarm.control.repulsion`): pair repulsion between every pair
   within the sensing radius (a k-d tree) and obstacle repulsion;
4. saturation to ``max_accel_mps2`` with the safety terms served first, then the speed
   governor (:mod:`gcs_swarm.control.speed`: no command carries a vehicle past ``max_speed_mps``).

It flies a frozen :class:`~.plan.ControlPlan` (``mission.control_plan()``; a loaded mission
may be passed as is and its plan is taken) and never imports ``gcs_swarm.mission``. No I/O and
no clock: the caller passes the mission time. The object's state is only what a stage change
needs (the stage in force and the slot assignment) and the last known position of each UAV (for
lost ones). Lost UAVs (``alive[i] == False``) get a zero command; their last known
position is a static obstacle for the others; a lost co-leader's followers keep their slots
relative to where it should be, and a lost leader is replaced by its route reference.

Choices where the paper is vague (tested in ``tests/test_control_*.py``)
----------------------------------------------------------------------
* targets (``ControlOutput.target_ned_m``) are the slots relative to the leader's *actual*
  position (its route reference for the leader itself); ``err_m`` is the distance to them;
* the formation's slots change at the start of a stage and the error is brought to zero by its
  deadline (the paper's Fig. 5 / 7 error curves);
* the fleet starts on a launch grid laid out for the planned slot assignment
  (``gcs_swarm.mission.formation.launch_grid``); if, when the first stage starts, it is
  elsewhere (a live start), slots are assigned from where it actually is
  (:func:`.assignment.assign_slots`);
* ``time_scaling=False`` flies the same stages with the nominal gains only (``a' = 1``).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import ControllerError
from ..swarm import ControlOutput
from .assignment import assign_slots
from .laws import FormationGraph, formation_accel
from .plan import ControlPlan, PlanSource
from .repulsion import obstacle_repulsion, pair_repulsion, saturate_with_priority
from .speed import govern_speed, speed_band_mps
from .timescale import PrescribedTimeScaling

__all__ = ["SwarmController"]

FloatArray = NDArray[np.float64]


class SwarmController:
    """The paper's parallel (time- and space-transformed) swarm controller.

    Parameters
    ----------
    plan : ControlPlan
        What to fly (:meth:`gcs_swarm.mission.Mission.control_plan`). A loaded mission
        (anything with a ``control_plan()`` method) is taken as its plan.
    time_scaling : bool
        ``True``: prescribed-time gains per stage; ``False``: nominal gains only.
    """

    def __init__(self, plan: ControlPlan | PlanSource, time_scaling: bool = True) -> None:
        if not isinstance(plan, ControlPlan):
            plan = plan.control_plan()
        self.control_plan: ControlPlan = plan
        self.time_scaling = bool(time_scaling)
        g = plan.gains
        self.graph = FormationGraph.build(plan.layout, g.mutual_weight)
        self._k0 = g.nominal_omega_rad_s**2
        self._b0 = 2.0 * g.zeta * g.nominal_omega_rad_s
        wl = min(g.leader_omega_rad_s, g.omega_max_rad_s)
        self._kl = wl * wl
        self._bl = 2.0 * g.zeta * wl
        wz = min(g.vertical_omega_rad_s, g.omega_max_rad_s)
        self._kz = wz * wz
        self._bz = 2.0 * g.zeta * wz
        self._amax = plan.limits.max_accel_mps2
        self._vmax = plan.limits.max_speed_mps
        self._vband = speed_band_mps(self._amax, plan.limits.accel_lag_s, 1.0 / plan.control_rate_hz)
        self._rep = g.repulsion_mps2
        self._n = plan.layout.size
        self._starts = [s.t_start_s for s in plan.stages]
        self._perm = plan.perm.copy()
        self._assigned = False
        self._stage = -1
        self._slots = np.zeros((self._n, 3))
        self._scaling: PrescribedTimeScaling | None = None
        self._last_pos = plan.launch_ned_m.copy()
        #: a lower cap on the formation's natural frequency [rad/s] than the plan's, or None: the
        #: flight's governor de-rates the gains of vehicles that cannot follow them
        #: (:mod:`gcs_swarm.flight.governor`)
        self.bandwidth_limit_rad_s: float | None = None

    # ------------------------------------------------------------------------------------------
    @property
    def assignment(self) -> NDArray[np.int64] | None:
        """The slot assignment flown (uav ``i`` takes the stages' slot ``perm[i]``), once made at
        the first stage (None before: it may still be made afresh from the positions)."""
        return self._perm.copy() if self._assigned else None

    def adopt_assignment(self, perm: ArrayLike) -> None:
        """Fly the slot assignment ``perm`` (a permutation of the uavs; another ground station's,
        taken over mid-mission) instead of making one at the first stage."""
        p = np.asarray(perm, dtype=np.int64)
        if p.shape != (self._n,) or sorted(p.tolist()) != list(range(self._n)):
            raise ControllerError(f"adopt_assignment: perm must be a permutation of 0..{self._n - 1}, "
                                  f"got {p.tolist()[:20]}")
        self._perm = p.copy()
        self._assigned = True
        if self._stage >= 0:
            self._enter_stage(self._stage, self._last_pos, None)

    # ------------------------------------------------------------------------------------------
    @property
    def size(self) -> int:
        """Number of UAVs ``N``."""
        return self._n

    def initial_state(self) -> tuple[FloatArray, FloatArray]:
        """Where the fleet starts: ``(pos_ned_m (N, 3), vel_ned_mps (N, 3))``, at rest.

        The launch grid around the leader at the mission altitude, in the common NED frame whose
        origin is the leader's start point on the ground.
        """
        return self.control_plan.launch_ned_m.copy(), np.zeros((self._n, 3))

    def guard(self, pos_ned_m: ArrayLike, vel_ned_mps: ArrayLike, accel_ned_mps2: ArrayLike, *,
              alive: ArrayLike | None = None, closing_speed_mps: float | None = None,
              pos_uncertainty_m: ArrayLike | None = None) -> FloatArray:
        """The mission's collision avoidance around any acceleration command [m/s^2; NED].

        For the flight outside the mission clock (form-up from wherever the vehicles are,
        holding while paused): the same pair repulsion (the barrier of :mod:`.repulsion`, the mission's
        ``safety_radius_m`` / ``sensing_radius_m``) and obstacle repulsion as :meth:`step`, served
        before the nominal command within the mission's acceleration limit. Rows with a
        non-finite state are left as they are and are no obstacle (nothing
        is known of them); vehicles not ``alive`` are static obstacles and get zero.

        The mission's repulsion band (``safety_radius_m`` .. ``sensing_radius_m``, often ~1 m wide)
        is sized for formation flight, where neighbours barely move relative to each other. With
        ``closing_speed_mps`` (the fastest two vehicles may approach each other, e.g. twice the
        form-up speed) a braking-only field is added over a band wide enough to stop that closing
        speed before the safety radius: ``v^2 / (2 * 2 a) + 2 v tau``, times 1.5 (each vehicle of
        a pair brakes at up to ``a``; ``tau`` is the acceleration lag). It acts only while a pair
        is closing, so vehicles at rest at their start points, however close, are not pushed.
        Potential fields can jam vehicles whose paths all meet in one point: they stop short of
        each other rather than collide, and the form-up's timeout reports who did not arrive.

        Parameters
        ----------
        pos_ned_m, vel_ned_mps, accel_ned_mps2 : array_like, shape (N, 3)
            State [m, m/s; the common NED frame] and the nominal command.
        alive : array_like of bool, shape (N,), optional
            Which vehicles are flying (default: all with a finite state).
        pos_uncertainty_m : array_like, shape (N,), optional
            How far each position may be from the truth [m] (see :meth:`step`).
        """
        pos = np.asarray(pos_ned_m, dtype=np.float64)
        vel = np.asarray(vel_ned_mps, dtype=np.float64)
        acc = np.array(accel_ned_mps2, dtype=np.float64)
        n = self._n
        for label, arr in (("pos_ned_m", pos), ("vel_ned_mps", vel), ("accel_ned_mps2", acc)):
            if arr.shape != (n, 3):
                raise ControllerError(f"guard: {label} must have shape ({n}, 3), got {arr.shape}")
        known = np.asarray(np.isfinite(pos).all(axis=1), dtype=bool)
        live = known & np.asarray(np.isfinite(vel).all(axis=1), dtype=bool)
        if alive is not None:
            live &= np.asarray(alive, dtype=bool)
        idx = np.flatnonzero(known)
        if idx.size < 2:
            return acc
        lv = live[idx]
        v_all = np.where(lv[:, None], vel[idx], 0.0)
        nominal = np.where(lv[:, None] & np.isfinite(acc[idx]), acc[idx], 0.0)
        brake_band = None
        if closing_speed_mps is not None and closing_speed_mps > 0:
            v = float(closing_speed_mps)
            brake_band = 1.5 * (v * v / (4.0 * self._amax) + 2.0 * v * self.control_plan.limits.accel_lag_s)
        unc = None if pos_uncertainty_m is None else self._uncertainty(pos_uncertainty_m)[idx]
        out, _ = self._safety_then_limit(pos[idx], v_all, lv, nominal, brake_band_m=brake_band,
                                         uncertainty_m=unc)
        out = govern_speed(v_all, out, self._vmax, band_mps=self._vband, max_accel_mps2=self._amax)
        out[~lv] = acc[idx][~lv]  # not flying: theirs unchanged (they get no setpoint anyway)
        acc[idx] = out
        return acc

    def _safety_then_limit(self, p_all: FloatArray, v_all: FloatArray, live: NDArray[np.bool_] | None,
                           u_nominal: FloatArray, *, brake_band_m: float | None = None,
                           uncertainty_m: FloatArray | None = None) -> tuple[FloatArray, NDArray[np.bool_]]:
        """Pair and obstacle repulsion, then ``u_nominal`` within the acceleration limit, safety first
        (``brake_band_m``: a braking-only pair field that wide beyond the safety radius;
        ``uncertainty_m`` (N,): how far each position may be off, widening its pairs' margins)."""
        m = self.control_plan
        u_safe, d_min = pair_repulsion(p_all, v_all, safety_radius_m=m.safety_radius_m,
                                       sensing_radius_m=m.sensing_radius_m, scale_mps2=self._rep, alive=live,
                                       uncertainty_m=uncertainty_m)
        have_safety = d_min < m.sensing_radius_m
        if brake_band_m is not None and m.safety_radius_m + brake_band_m > m.sensing_radius_m:
            reach = m.safety_radius_m + brake_band_m
            u_brk, d_brk = pair_repulsion(p_all, v_all, safety_radius_m=m.safety_radius_m,
                                          sensing_radius_m=reach, scale_mps2=0.0, alive=live,
                                          uncertainty_m=uncertainty_m)
            u_safe += u_brk
            have_safety = have_safety or d_brk < reach
        if m.obstacles.count:
            reach = m.obstacles.safety_distance_m + m.obstacle_band_m
            near = m.obstacles.near_rows(p_all, reach)
            if near.any():
                clear, normal = m.obstacles.surfaces(p_all[near])
                u_safe[near] += obstacle_repulsion(clear, normal, v_all[near],
                                                   safety_distance_m=m.obstacles.safety_distance_m,
                                                   band_m=m.obstacle_band_m, scale_mps2=self._rep)
                have_safety = True
        # 4. limits, safety first
        if have_safety:
            acc, sat = saturate_with_priority(u_safe, u_nominal, self._amax)
        else:  # plain direction-preserving saturation (the common case, kept cheap)
            norm = np.sqrt(np.einsum("ij,ij->i", u_nominal, u_nominal))
            sat = norm > self._amax
            acc = u_nominal * np.minimum(1.0, self._amax / np.maximum(norm, 1e-300))[:, None]
        return acc, sat

    def stage_name(self, index: int) -> str:
        """The name of stage ``index`` (``""`` for -1, before the first stage)."""
        if index < 0:
            return ""
        return self.control_plan.stages[index].name

    def plan(self) -> dict:
        """The plan (``plan.json``): limits, obstacles, layout and each stage's targets.

        A stage's ``targets`` are the slots of every uav relative to the swarm leader at the
        deadline [n, e, d; m], under the current slot assignment.
        """
        m = self.control_plan
        lay = m.layout
        stages = []
        for k, s in enumerate(m.stages):
            stages.append({
                "name": s.name,
                "kind": s.kind,
                "t_start": s.t_start_s,
                "t_deadline": s.t_deadline_s,
                "duration_s": s.duration_s,
                "heading_deg": math.degrees(s.heading_rad),
                "group_scale": s.group_scale,
                "turn_angle_deg": math.degrees(s.turn_angle_rad),
                "turn_rate_deg_s": math.degrees(s.turn_rate_rad_s),
                "a0": None if s.scaling is None else s.scaling.a0,
                "needed_accel_mps2": s.needed_accel_mps2,
                "needed_speed_mps": s.needed_speed_mps,
                "targets": self.deadline_targets(k).round(4).tolist(),
            })
        return {
            "mission": m.name,
            "safety_radius_m": m.safety_radius_m,
            "sensing_radius_m": m.sensing_radius_m,
            "max_accel_mps2": m.limits.max_accel_mps2,
            "max_speed_mps": m.limits.max_speed_mps,
            "spacing_m": m.spacing_m,
            "control_rate_hz": m.control_rate_hz,
            "duration_s": m.duration_s,
            "deadline_tolerance_m": m.deadline_tolerance_m,
            "time_scaling": self.time_scaling,
            "obstacles": m.obstacles.to_json(),
            "detours": m.detours.to_json(),
            "layout": {"role": [lay.role_name(i) for i in range(lay.size)], "group": lay.group.tolist()},
            "stages": stages,
        }

    def deadline_targets(self, index: int) -> FloatArray:
        """(N, 3) where each uav should be relative to the swarm leader at stage ``index``'s
        deadline [m; NED], under the current slot assignment: its slot, carried by a detour
        open at that time (the real space's image of the virtual formation)."""
        m = self.control_plan
        st = m.stages[index]
        slots = st.slots_virtual_ned_m[self._perm]
        t = st.t_deadline_s
        if m.detours.active(t) is None:
            return slots.copy()
        lead = np.array(m.route.state(t)[0])
        real, _ = m.detours.to_real(t, self._perm, lead + slots)
        return real - real[0]

    # ------------------------------------------------------------------------------------------
    def _enter_stage(self, k: int, pos: FloatArray, alive: NDArray[np.bool_] | None) -> None:
        m = self.control_plan
        if not self._assigned and k >= 0:
            # the launch grid is laid out for the planned assignment; a fleet found elsewhere
            # (a live start) is assigned afresh from where it actually is
            ok = np.isfinite(pos).all(axis=1) if alive is None else alive & np.isfinite(pos).all(axis=1)
            rel = pos[:, :2] - pos[0, :2]
            planned = m.launch_ned_m[:, :2] - m.launch_ned_m[0, :2]
            off = np.sqrt(((rel - planned) ** 2).sum(axis=1))
            if ok.all() and np.any(off > 0.25 * m.spacing_m):
                self._perm = assign_slots(m.layout, rel, m.stages[k].slots_virtual_ned_m[:, :2])
            self._assigned = True
        self._stage = k
        if k >= 0:
            self._slots = m.stages[k].slots_virtual_ned_m[self._perm]
            self._scaling = m.stages[k].scaling if self.time_scaling else None
        else:
            self._slots = np.zeros((self._n, 3))
            self._scaling = None

    def _check(self, pos_ned_m: ArrayLike, vel_ned_mps: ArrayLike,
               alive: ArrayLike | None) -> tuple[FloatArray, FloatArray, NDArray[np.bool_] | None]:
        pos = np.asarray(pos_ned_m, dtype=np.float64)
        vel = np.asarray(vel_ned_mps, dtype=np.float64)
        n = self._n
        if pos.shape != (n, 3) or vel.shape != (n, 3):
            raise ControllerError(
                f"SwarmController.step: pos_ned_m and vel_ned_mps must have shape ({n}, 3), got {pos.shape} and {vel.shape}")
        if alive is None:
            if not (np.isfinite(pos).all() and np.isfinite(vel).all()):
                bad = np.flatnonzero(~(np.isfinite(pos).all(axis=1) & np.isfinite(vel).all(axis=1)))
                raise ControllerError(
                    f"SwarmController.step: non-finite state for uav {bad[:10].tolist()}; mark lost uavs with alive=False")
            return pos, vel, None
        live = np.asarray(alive, dtype=bool)
        if live.shape != (n,):
            raise ControllerError(f"SwarmController.step: alive must have shape ({n},), got {live.shape}")
        fin = np.asarray(np.isfinite(pos).all(axis=1) & np.isfinite(vel).all(axis=1), dtype=bool)
        if not fin[live].all():
            bad = np.flatnonzero(live & ~fin)
            raise ControllerError(
                f"SwarmController.step: non-finite state for live uav {bad[:10].tolist()}; mark them alive=False")
        if live.all():
            return pos, vel, None
        return pos, vel, live

    def _uncertainty(self, pos_uncertainty_m: ArrayLike) -> FloatArray:
        u = np.asarray(pos_uncertainty_m, dtype=np.float64)
        if u.shape != (self._n,):
            raise ControllerError(f"pos_uncertainty_m must have shape ({self._n},), got {u.shape}")
        if np.any(u < 0):
            raise ControllerError(f"pos_uncertainty_m must be >= 0, got {u[u < 0][:5].tolist()}")
        return u

    def step(self, t_s: float, pos_ned_m: ArrayLike, vel_ned_mps: ArrayLike,
             alive: ArrayLike | None = None, *, time_rate: float = 1.0,
             time_rate_dot: float = 0.0, pos_uncertainty_m: ArrayLike | None = None) -> ControlOutput:
        """One control step.

        Parameters
        ----------
        t_s : float
            Mission time [s].
        pos_ned_m, vel_ned_mps : array_like, shape (N, 3)
            Positions [m] and velocities [m/s] in the common NED frame. Rows of lost UAVs may be NaN.
        alive : array_like of bool, shape (N,), optional
            ``False`` for lost UAVs (default: all alive).
        time_rate, time_rate_dot : float
            ``r = d(mission time)/d(physical time)`` and ``dr/dt`` [1/s], for a mission clock
            that does not run at the vehicles' rate (the live loop ramps it up after a pause).
            The leader's route reference is then followed as it moves in physical time:
            velocity ``r v(t)`` and acceleration ``r^2 a(t) + r' v(t)`` (chain rule). Default
            1 and 0: mission time is physical time.
        pos_uncertainty_m : array_like, shape (N,), optional
            How far each position may be from the truth [m]: telemetry that is old or late
            (the live loop extrapolates it, but not what the vehicle did meanwhile). The pair
            repulsion treats each pair ``u_i + u_j`` closer than it looks, so a stale or late
            sample widens the margin. Default: exact positions.

        Returns
        -------
        ControlOutput
        """
        pos, vel, live = self._check(pos_ned_m, vel_ned_mps, alive)
        t = float(t_s)
        k = -1
        for i, s0 in enumerate(self._starts):
            if t >= s0:
                k = i
        if k != self._stage:
            self._enter_stage(k, pos, live)
        m = self.control_plan
        r, vr, ar, _ = m.route.state(t)
        ref_p = np.array(r)
        ref_v = np.array(vr)
        ref_a = np.array(ar)
        if time_rate != 1.0 or time_rate_dot != 0.0:
            if not (math.isfinite(time_rate) and time_rate >= 0 and math.isfinite(time_rate_dot)):
                raise ControllerError(f"step: time_rate must be finite and >= 0, got {time_rate!r}, "
                                      f"time_rate_dot {time_rate_dot!r}")
            ref_a = time_rate**2 * ref_a + time_rate_dot * ref_v
            ref_v = time_rate * ref_v
        # the formation flies in the virtual space of an open detour (:mod:`.detour`): its laws
        # see the virtual swarm, whose image the real one is (the identity without a detour)
        det = m.detours.active(t) if m.detours.detours else None
        if live is None:
            self._last_pos = pos
            p_all = pos
            v_all = vel
        else:
            self._last_pos = np.where(live[:, None], pos, self._last_pos)
            p_all = self._last_pos
            v_all = np.where(live[:, None], vel, 0.0)
        if det is not None:
            slots = self._perm
            p_virt, v_virt = m.detours.to_virtual(t, slots, p_all, v_all, time_rate=time_rate,
                                                  time_rate_dot=time_rate_dot)
        else:
            p_virt, v_virt = p_all, v_all
        x = p_virt - self._slots
        if live is None:
            v = v_virt
        else:
            v = v_virt.copy()
            dead = ~live
            if dead[0]:  # a lost leader is replaced by its reference
                x[0] = ref_p
                v[0] = ref_v
            x[dead] = x[0]
            v[dead] = v[0]
        # 1. the leader
        u_lead = ref_a + self._kl * (ref_p - x[0]) + self._bl * (ref_v - v[0])
        # 2. formation, with the stage's prescribed-time gains
        if self._scaling is not None:
            ks, bs, cs = self._scaling.gains(t - m.stages[self._stage].t_start_s)
        else:
            ks, bs, cs = 1.0, 1.0, 0.0
        k_f, b_f = ks * self._k0, bs * self._b0
        w_lim = self.bandwidth_limit_rad_s
        if w_lim is not None and k_f > w_lim * w_lim:
            # de-rated (the vehicles cannot follow the stage's full gains): the clock runs on
            # linearly past the limit, as it does past the cap (see timescale)
            k_f, b_f, cs = w_lim * w_lim, b_f * w_lim / math.sqrt(k_f), 0.0
        dead_rows = None if live is None else ~live
        u_form = formation_accel(x, v, self.graph, k_f, b_f, cs, dead_rows)
        # the altitude is held, not converged in prescribed time (see ControlGains)
        u_form[:, 2:] = formation_accel(x[:, 2:], v[:, 2:], self.graph, self._kz, self._bz, 0.0, dead_rows)
        u_form += u_lead
        target = x[0] + self._slots
        target[0] = ref_p
        if det is not None:
            # back to the real space: the map's own motion fed forward (Eq. 46 for a moving map)
            u_form = m.detours.accel_to_real(t, slots, p_virt, v_virt, u_form, time_rate=time_rate,
                                             time_rate_dot=time_rate_dot)
            target, _ = m.detours.to_real(t, slots, target)
        # 3. safety, 4. limits (safety first), then no command carries a vehicle past the speed
        # limit (:mod:`.speed`; on the limited command, so that its fade is what the vehicle does)
        unc = None if pos_uncertainty_m is None else self._uncertainty(pos_uncertainty_m)
        acc, sat = self._safety_then_limit(p_all, v_all, live, u_form, uncertainty_m=unc)
        acc = govern_speed(v_all, acc, self._vmax, band_mps=self._vband, max_accel_mps2=self._amax)
        d = p_all - target
        err = np.sqrt(np.einsum("ij,ij->i", d, d))
        if live is not None:
            acc[~live] = 0.0
            sat = sat & live
        return ControlOutput(accel_ned_mps2=acc, target_ned_m=target, err_m=err, stage=k, saturated=sat)
