"""The mission: a validated file resolved into geometry, frozen (:func:`resolve_mission`).

:func:`gcs_swarm.mission.load_mission` / :func:`~gcs_swarm.mission.build_mission`
(:mod:`.load`) give a checked :class:`Mission`; its :meth:`Mission.control_plan` is what the
controller flies. Nothing here changes a mission once built: the feasibility check's clocks,
figures and detours come in through :meth:`Mission.checked`, which returns a new one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from ..control.detour import DetourSet
from ..control.plan import ControlGains, ControlPlan, StagePlan
from ..control.timescale import LOOP_LATENCY_S, default_omega_max
from ..dynamics import VehicleLimits
from ..errors import MissionError
from ..swarm import Role, SwarmLayout
from .formation import (
    FanBijection,
    launch_grid,
    rotation_2d,
    standard_pattern,
    swarm_slots,
    turn_angle_from_chord,
)
from .geo import obstacle_centres_ned_m
from .obstacles import ObstacleSet
from .prediction import Feasibility
from .route import Route, RouteSegment
from .schema import MissionSpec, StageSpec

__all__ = ["Mission", "Stage", "resolve_mission"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Stage:
    """One stage of the mission: a formation to reach by a prescribed deadline.

    Attributes
    ----------
    index : int
    name : str
    kind : str
        ``form``, ``reshape``, ``turn`` or ``restore``.
    t_start_s, duration_s, t_deadline_s : float
        Start, prescribed time ``T`` and deadline ``t_start + T`` [s, mission time].
    heading_rad : float
        Formation heading of the stage's configuration [rad from north].
    group_scale : float
        Scale of each group about its co-leader.
    slots_virtual_ned_m : ndarray, shape (N, 3)
        Slot of each *virtual* uav relative to the leader [m; NED]; uav ``i`` takes row ``perm[i]``.
    bijection : FanBijection or None
        The triangle maps of a reshape (Eq. 43-44), from the standard configuration.
    turn_angle_rad, turn_rate_rad_s : float
        The leader's turning angle during the stage from the chord (Eq. 40-41) and the angular
        velocity ``theta / T_pre`` (Eq. 42); 0 off arcs.
    scaling : PrescribedTimeScaling or None
        The stage's clock (chosen by the feasibility check, :meth:`Mission.checked`).
    needed_accel_mps2, needed_speed_mps, predicted_residual_m : float
        The feasibility check's predictions (see :mod:`gcs_swarm.mission.feasibility`).
    """

    index: int
    name: str
    kind: str
    t_start_s: float
    duration_s: float
    heading_rad: float
    group_scale: float
    slots_virtual_ned_m: FloatArray
    bijection: FanBijection | None = None
    turn_angle_rad: float = 0.0
    turn_rate_rad_s: float = 0.0
    scaling: Any = None
    needed_accel_mps2: float = float("nan")
    needed_speed_mps: float = float("nan")
    predicted_residual_m: float = float("nan")
    predicted_min_distance_m: float = float("nan")
    predicted_min_clearance_m: float = float("nan")

    @property
    def t_deadline_s(self) -> float:
        """Deadline [s, mission time]."""
        return self.t_start_s + self.duration_s


@dataclass(frozen=True)
class Mission:
    """A loaded, validated and feasibility-checked mission (see :func:`load_mission`), frozen."""

    name: str
    path: str
    layout: SwarmLayout
    limits: VehicleLimits
    spacing_m: float
    group_spacing_m: float
    safety_radius_m: float
    sensing_radius_m: float
    control_rate_hz: float
    duration_s: float
    altitude_m: float
    obstacles: ObstacleSet
    obstacle_band_m: float
    stages: tuple[Stage, ...]
    route: Route
    spec: MissionSpec
    launch_ned_m: FloatArray
    perm: NDArray[np.int64]
    standard_slots_m: FloatArray = field(repr=False)
    #: near misses the feasibility check found (within 20 % of a margin); the mission flies
    warnings: tuple[str, ...] = ()
    #: the feasibility check's per-stage predictions (None: not checked)
    feasibility: Feasibility | None = None
    #: the loop delay [s] the default time-scaling cap allows for beyond the airframe's lag and
    #: the control period (:func:`gcs_swarm.control.timescale.default_omega_max`); the live
    #: ground station raises it for an autopilot that answers later (:func:`gcs_swarm.mission.feasibility.with_loop_latency`)
    loop_latency_s: float = LOOP_LATENCY_S
    #: the obstacle passages the planner timed (:mod:`gcs_swarm.mission.detours`), with the clocks
    detours: DetourSet = field(default_factory=DetourSet)

    @property
    def start_ned_m(self) -> FloatArray:
        """(N, 3) where the fleet hovers when the mission clock starts [m; mission NED]: the
        launch grid, or its image under a detour open from the start (the swarm reaches an
        obstacle too soon to open it in flight; the form-up flies the fleet there instead)."""
        det = self.detours.active(0.0)
        if det is None:
            return self.launch_ned_m
        real, _ = self.detours.to_real(0.0, self.perm, self.launch_ned_m)
        return real

    @property
    def deadline_tolerance_m(self) -> float:
        """Largest error allowed at a deadline [m]: ``deadline_tolerance_frac * spacing_m``."""
        return self.spec.control.deadline_tolerance_frac * self.spacing_m

    def stage_slots_ned_m(self, index: int, perm: NDArray[np.int64] | None = None) -> FloatArray:
        """(N, 3) slots of stage ``index`` relative to the leader for each uav [m; NED]."""
        p = self.perm if perm is None else perm
        return self.stages[index].slots_virtual_ned_m[p]

    def checked(self, result: Feasibility) -> Mission:
        """A copy with the feasibility check's clocks and figures (``result`` of
        :func:`~.feasibility.predict_feasibility`) on its stages, its warnings and ``feasibility``."""
        stages = tuple(
            replace(st, scaling=sc, needed_accel_mps2=p.accel_mps2, needed_speed_mps=p.speed_mps,
                    predicted_residual_m=p.residual_m, predicted_min_distance_m=p.min_separation_m,
                    predicted_min_clearance_m=min(p.clearance_m, default=math.inf))
            for st, p, sc in zip(self.stages, result.stages, result.scalings, strict=True))
        return replace(self, stages=stages, warnings=tuple(w.message for w in result.warnings),
                       feasibility=result, detours=result.detours)

    def control_plan(self, scalings: Any = None) -> ControlPlan:
        """The frozen plan the controller flies (:class:`gcs_swarm.control.ControlPlan`).

        ``scalings``: one stage clock per stage, instead of the stages' own (the feasibility
        check's closed-loop prediction flies the clocks it is choosing).
        """
        c = self.spec.control
        clocks = [s.scaling for s in self.stages] if scalings is None else list(scalings)
        gains = ControlGains(
            nominal_omega_rad_s=c.nominal_omega_rad_s, zeta=c.zeta, leader_omega_rad_s=c.leader_omega_rad_s,
            vertical_omega_rad_s=c.vertical_omega_rad_s,
            mutual_weight=c.mutual_weight,
            omega_max_rad_s=c.omega_max_rad_s or default_omega_max(self.limits.accel_lag_s, 1.0 / c.rate_hz,
                                                                   self.loop_latency_s),
            repulsion_mps2=c.repulsion_mps2 if c.repulsion_mps2 is not None else self.limits.max_accel_mps2)
        stages = tuple(
            StagePlan(name=s.name, kind=s.kind, t_start_s=s.t_start_s, duration_s=s.duration_s,
                      slots_virtual_ned_m=s.slots_virtual_ned_m, scaling=sc, heading_rad=s.heading_rad,
                      group_scale=s.group_scale, turn_angle_rad=s.turn_angle_rad,
                      turn_rate_rad_s=s.turn_rate_rad_s, needed_accel_mps2=s.needed_accel_mps2,
                      needed_speed_mps=s.needed_speed_mps)
            for s, sc in zip(self.stages, clocks, strict=True))
        return ControlPlan(
            name=self.name, layout=self.layout, limits=self.limits, gains=gains, spacing_m=self.spacing_m,
            safety_radius_m=self.safety_radius_m, sensing_radius_m=self.sensing_radius_m,
            obstacles=self.obstacles, obstacle_band_m=self.obstacle_band_m,
            control_rate_hz=self.control_rate_hz, duration_s=self.duration_s,
            deadline_tolerance_m=self.deadline_tolerance_m, route=self.route, stages=stages,
            launch_ned_m=self.start_ned_m, perm=self.perm, detours=self.detours)


def resolve_mission(spec: MissionSpec, path: str = "<memory>") -> Mission:
    """The geometry of a validated mission (layout, slots of every stage, bijections, route,
    obstacles, launch grid): an unchecked :class:`Mission`, with no stage clocks yet.

    Raises
    ------
    MissionError
        A field that cannot be resolved (naming it: slots too close, a start inside an obstacle...).
    """
    fl = spec.fleet
    layout = SwarmLayout.hierarchical(fl.groups, fl.followers_per_group)
    limits = VehicleLimits(fl.limits.max_accel_mps2, fl.limits.max_speed_mps, fl.limits.accel_lag_s)

    def err(msg: str, fld: str, value: Any) -> MissionError:
        return MissionError(msg, path=path, field=fld, value=value)

    # --- standard configuration ----------------------------------------------------------------
    n_f = fl.followers_per_group
    if fl.follower_pattern is not None:
        if len(fl.follower_pattern) != n_f:
            raise err(f"needs {n_f} follower slots (followers_per_group), got {len(fl.follower_pattern)}",
                      "fleet.follower_pattern", fl.follower_pattern)
        fpat = np.array(fl.follower_pattern, dtype=np.float64).reshape(-1, 2)
    else:
        fpat = standard_pattern(n_f) * fl.spacing_m
    r_group = float(np.linalg.norm(fpat, axis=1).max()) if n_f else 0.0
    gsp = fl.group_spacing_m if fl.group_spacing_m is not None else 2.0 * r_group + fl.spacing_m
    if fl.coleader_pattern is not None:
        if len(fl.coleader_pattern) != fl.groups:
            raise err(f"needs {fl.groups} co-leader slots (groups), got {len(fl.coleader_pattern)}",
                      "fleet.coleader_pattern", fl.coleader_pattern)
        cpat = np.array(fl.coleader_pattern, dtype=np.float64).reshape(-1, 2)
    else:
        cpat = standard_pattern(fl.groups) * gsp
    standard = swarm_slots(layout, cpat, fpat)  # (N, 2) forward/right, virtual order

    # --- route -----------------------------------------------------------------------------------
    segs = []
    for s in spec.route.segments:
        if s.leg_m is not None:
            segs.append(RouteSegment(length_m=s.leg_m))
        else:
            assert s.turn is not None
            segs.append(RouteSegment(length_m=math.radians(abs(s.turn.angle_deg)) * s.turn.radius_m,
                                     radius_m=s.turn.radius_m, direction=1 if s.turn.angle_deg > 0 else -1))
    route = Route(spec.route.heading_deg, spec.route.speed_mps, spec.route.accel_mps2, segs, spec.altitude_m)
    v_room = limits.max_speed_mps * spec.control.speed_margin
    if spec.route.speed_mps >= v_room:
        raise err(f"the leader's speed must leave room for the formation: {spec.route.speed_mps:g} >= "
                  f"{v_room:g} = max_speed_mps {limits.max_speed_mps:g} x speed_margin {spec.control.speed_margin:g}",
                  "route.speed_mps", spec.route.speed_mps)
    for i, s in enumerate(spec.route.segments):
        if s.turn is not None:
            a_c = spec.route.speed_mps**2 / s.turn.radius_m
            if a_c > 0.5 * limits.max_accel_mps2:
                raise err(f"the turn needs {a_c:.2f} m/s^2 centripetal ({spec.route.speed_mps:g} m/s)^2 / "
                          f"{s.turn.radius_m:g} m > {0.5 * limits.max_accel_mps2:g} = 0.5 x max_accel_mps2 "
                          f"{limits.max_accel_mps2:g}", f"route.segments[{i}].turn.radius_m", s.turn.radius_m)

    # --- stages ----------------------------------------------------------------------------------
    stages: list[Stage] = []
    prev_deadline = -math.inf
    for k, st in enumerate(spec.stages):
        if st.t_start_s < prev_deadline - 1e-9:
            raise err(f"starts before the previous stage's deadline {prev_deadline:g} s", f"stages[{k}].t_start_s",
                      st.t_start_s)
        prev_deadline = st.t_start_s + st.duration_s
        stages.append(_stage(k, st, spec, layout, standard, cpat, route, err))
    last = max(s.t_deadline_s for s in stages)
    duration = spec.duration_s if spec.duration_s is not None else last
    if duration < last - 1e-9:
        raise err(f"ends before the last stage's deadline {last:g} s", "duration_s", spec.duration_s)

    # --- separations -----------------------------------------------------------------------------
    min_sep = math.inf
    min_where = (0, 0, 0)
    for stage in stages:
        pairs_d, idx = cKDTree(stage.slots_virtual_ned_m).query(stage.slots_virtual_ned_m, k=2)
        j = int(np.argmin(pairs_d[:, 1]))
        if pairs_d[j, 1] < min_sep:
            min_sep = float(pairs_d[j, 1])
            min_where = (stage.index, j, int(idx[j, 1]))
    if layout.size > 1 and min_sep <= fl.safety_radius_m:
        k, i, j = min_where
        raise err(f"slots of uavs {i} and {j} are {min_sep:.2f} m apart, not more than safety_radius_m "
                  f"{fl.safety_radius_m}; {_slot_fix(spec, layout, k, i, j)}", f"stages[{k}]", spec.stages[k].name)
    sensing = fl.sensing_radius_m if fl.sensing_radius_m is not None else 0.5 * (fl.safety_radius_m + min(min_sep, 3 * fl.safety_radius_m))
    if sensing <= fl.safety_radius_m:
        raise err(f"must exceed safety_radius_m {fl.safety_radius_m}", "fleet.sensing_radius_m", sensing)
    if layout.size > 1 and sensing > min_sep:
        k, i, j = min_where
        raise err(f"slots of uavs {i} and {j} are {min_sep:.2f} m apart, inside the sensing radius {sensing:.2f} m: "
                  f"the repulsion would distort the formation; {_slot_fix(spec, layout, k, i, j)}"
                  + ("" if fl.sensing_radius_m is None else f", or lower fleet.sensing_radius_m ({sensing:g})"),
                  f"stages[{k}]", spec.stages[k].name)

    # --- obstacles -------------------------------------------------------------------------------
    ob = spec.obstacles
    sph = [o for o in ob.items if o.type == "sphere"]
    cyl = [o for o in ob.items if o.type == "cylinder"]
    sph_ned, cyl_ne = obstacle_centres_ned_m(spec, err)  # those in lat / lon about the origin
    obstacles = ObstacleSet(
        sphere_center_ned_m=sph_ned,
        sphere_radius_m=np.array([o.radius_m for o in sph], dtype=np.float64),
        cylinder_center_ne_m=cyl_ne,
        cylinder_radius_m=np.array([o.radius_m for o in cyl], dtype=np.float64),
        cylinder_top_down_m=np.array([-o.height_m if o.height_m is not None else -np.inf for o in cyl],
                                     dtype=np.float64),
        safety_distance_m=ob.safety_distance_m,
    )
    # the obstacle repulsion's reach beyond the safety distance: room to brake a uav that strays
    # toward it (the detours keep the planned paths out of it, so it acts only on deviations)
    band = ob.sensing_band_m if ob.sensing_band_m is not None else max(2.0, 0.5 * fl.spacing_m)

    # --- launch and assignment -------------------------------------------------------------------
    pitch = fl.launch_spacing_m if fl.launch_spacing_m is not None else fl.spacing_m
    first = stages[0].slots_virtual_ned_m[:, :2]
    launch2 = launch_grid(first, pitch)
    launch = np.column_stack((launch2, np.full(layout.size, -spec.altitude_m)))
    start_clear = obstacles.clearance_m(launch)
    if np.any(start_clear < ob.safety_distance_m + band):
        i = int(np.argmin(start_clear))
        k = int(np.argmin(obstacles.clearances_m(launch[i:i + 1])[0]))
        c = obstacles.sphere_center_ned_m[k] if k < len(sph) else obstacles.cylinder_center_ne_m[k - len(sph)]
        what = f"obstacle {k} ({'sphere' if k < len(sph) else 'cylinder'} at [{', '.join(f'{x:g}' for x in c)}])"
        dist = f"{-start_clear[i]:.2f} m inside" if start_clear[i] < 0 else f"{start_clear[i]:.2f} m from"
        raise err(f"uav {i} would start {dist} {what}, < {ob.safety_distance_m + band:g} = safety_distance_m "
                  f"{ob.safety_distance_m:g} + sensing_band_m {band:g} (launch grid around the leader's start); "
                  "move the obstacle or the route", f"obstacles.items[{k}]", None)
    perm = np.arange(layout.size)  # the launch grid is laid out for the identity assignment
    return Mission(
        name=spec.name, path=path, layout=layout, limits=limits, spacing_m=fl.spacing_m, group_spacing_m=gsp,
        safety_radius_m=fl.safety_radius_m, sensing_radius_m=float(sensing), control_rate_hz=spec.control.rate_hz,
        duration_s=float(duration), altitude_m=spec.altitude_m, obstacles=obstacles, obstacle_band_m=float(band),
        stages=tuple(stages), route=route, spec=spec, launch_ned_m=launch, perm=perm, standard_slots_m=standard,
    )


def _stage(k: int, st: StageSpec, spec: MissionSpec, layout: SwarmLayout, standard: FloatArray,
           cpat: FloatArray, route: Route, err: Any) -> Stage:
    t_end = st.t_start_s + st.duration_s
    heading = math.radians(st.heading_deg) if st.heading_deg is not None else route.heading_at(t_end)
    coleaders = layout.coleader[1:]
    followers = layout.role == Role.FOLLOWER
    bij = None
    if st.kind == "reshape":
        if (st.coleader_slots_m is None) == (st.stretch is None):
            raise err("a reshape stage needs exactly one of coleader_slots_m or stretch", f"stages[{k}]", st.name)
        if st.coleader_slots_m is not None:
            if len(st.coleader_slots_m) != layout.groups:
                raise err(f"needs {layout.groups} co-leader slots (one per group), got {len(st.coleader_slots_m)}",
                          f"stages[{k}].coleader_slots_m", st.coleader_slots_m)
            real_c = np.array(st.coleader_slots_m, dtype=np.float64)
            fld = f"stages[{k}].coleader_slots_m"
        else:
            assert st.stretch is not None
            real_c = cpat * np.array(st.stretch)
            fld = f"stages[{k}].stretch"
        try:
            bij = FanBijection(cpat, real_c)
        except ValueError as exc:
            raise err(str(exc).removeprefix("FanBijection: "), fld, st.coleader_slots_m or st.stretch) from None
        out = np.zeros_like(standard)
        out[coleaders] = real_c
        mapped = bij.to_real_points(standard)
        par = layout.coleader[layout.group]
        out[followers] = out[par[followers]] + st.group_scale * (mapped[followers] - mapped[par[followers]])
    else:
        if st.kind == "restore" and st.group_scale != 1.0:
            raise err("a restore stage returns to the standard configuration: group_scale must be 1",
                      f"stages[{k}].group_scale", st.group_scale)
        out = standard.copy()
        par = layout.coleader[layout.group]
        out[followers] = out[par[followers]] + st.group_scale * (standard[followers] - standard[par[followers]])
    ned2 = out @ rotation_2d(heading).T
    slots = np.column_stack((ned2, np.zeros(layout.size)))
    angle = rate = 0.0
    seg = route.segment_at(st.t_start_s + 0.5 * st.duration_s)
    if seg.direction != 0:
        p0 = np.array(route.state(st.t_start_s)[0])
        p1 = np.array(route.state(t_end)[0])
        angle = turn_angle_from_chord(float(np.linalg.norm(p1 - p0)), seg.radius_m)  # Eq. 40-41
        rate = angle / st.duration_s  # Eq. 42
    return Stage(index=k, name=st.name, kind=st.kind, t_start_s=st.t_start_s, duration_s=st.duration_s,
                 heading_rad=heading, group_scale=st.group_scale, slots_virtual_ned_m=slots, bijection=bij,
                 turn_angle_rad=angle, turn_rate_rad_s=rate)


def _slot_fix(spec: MissionSpec, layout: SwarmLayout, k: int, i: int, j: int) -> str:
    """The fields that move the slots of uavs ``i`` and ``j`` apart in stage ``k``: within one
    group the followers' (spacing, pattern, the stage's group_scale), else the co-leaders' (the
    groups' spacing, their pattern, the stage's stretch or slots): a 2-group fleet's default
    co-leader pattern is a line across the route, which a squeeze narrows."""
    fl, st = spec.fleet, spec.stages[k]
    leader = Role.LEADER
    same_group = (layout.role[i] != leader and layout.role[j] != leader
                  and layout.group[i] == layout.group[j] and fl.followers_per_group > 0)
    if same_group:
        fields = ["fleet.spacing_m", "fleet.follower_pattern"]
        if st.kind != "form" and st.group_scale != 1.0:
            fields.insert(0, f"stages[{k}].group_scale ({st.group_scale:g})")
        return "spread the followers of their group: raise " + " or ".join(fields)
    fields = ["fleet.group_spacing_m", "fleet.coleader_pattern ([[forward, right], ...] per group; default "
              "the paper's Eq. 49 pattern)"]
    if st.kind != "form":
        if st.stretch is not None:
            fields.insert(0, f"stages[{k}].stretch ({', '.join(f'{x:g}' for x in st.stretch)}: less squeeze)")
        elif st.coleader_slots_m is not None:
            fields.insert(0, f"stages[{k}].coleader_slots_m")
        if st.group_scale != 1.0:
            fields.insert(0, f"stages[{k}].group_scale ({st.group_scale:g})")
    return "move the groups apart: change " + " or ".join(fields)

