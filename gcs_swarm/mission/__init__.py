"""Missions: the YAML format, its validation and the feasibility of its stages.

A mission file describes the fleet, the swarm leader's route, the obstacles and the stages
(formation changes with a prescribed time each). ``load_mission(path)`` parses it into typed
pydantic models (:mod:`gcs_swarm.mission.schema`), resolves the geometry (slots of every UAV for
every stage, the bijection transforms, the launch grid and slot assignment) and checks that every
stage can be flown within the vehicle limits (:mod:`gcs_swarm.mission.feasibility`). A bad file
raises :class:`~gcs_swarm.errors.MissionError` naming the file, the field path and the value; an
infeasible stage raises :class:`~gcs_swarm.errors.InfeasibleStageError` with the numbers. Nothing
flies from a file that does not load.

The YAML is read by :func:`gcs_swarm.mission.yamlload.read_mission_yaml` (YAML 1.2 core scalars,
unique keys, bounded file size, nesting and alias expansion); every schema error is listed at
once, an unknown field with "did you mean". The feasibility check is
:func:`gcs_swarm.mission.feasibility.predict_feasibility` (pure; takes the fleet's start
positions, default the launch grid) behind
:func:`~gcs_swarm.mission.feasibility.check_feasibility`; near misses land in
``Mission.warnings``. ``gcs-swarm check MISSION`` prints its per-stage figures
(:mod:`gcs_swarm.mission.report`).

Format (all lengths in metres, times in seconds, angles in degrees; see ``missions/README.md``)::

    name: quick_demo
    altitude_m: 20                 # flight altitude above the start; NED z = -altitude_m
    duration_s: 60                 # optional; default the last stage's deadline
    fleet:
      groups: 3                    # co-leaders (groups B_1..B_G)
      followers_per_group: 2
      spacing_m: 6                 # nearest neighbours inside a group (standard configuration)
      group_spacing_m: null        # nearest co-leader slots; default 2 r_group + spacing_m
      coleader_pattern: null       # [[forward, right], ...] per group; default Eq. 49 pattern
      follower_pattern: null       # [[forward, right], ...] per follower; default Eq. 49 pattern
      launch_spacing_m: null       # launch grid pitch behind the leader; default spacing_m
      safety_radius_m: 2           # no two UAVs closer
      sensing_radius_m: null       # pair repulsion range; default mid-way safety..closest slots
      limits: {max_accel_mps2: 4, max_speed_mps: 10, accel_lag_s: 0.15}
    route:                         # the swarm leader's path from the origin
      heading_deg: 0               # 0 north, 90 east
      speed_mps: 4
      accel_mps2: 0.5              # from rest to speed_mps
      segments:                    # then straight on after the last one
        - leg_m: 60
        - turn: {radius_m: 60, angle_deg: 90}     # positive: right turn
    obstacles:
      safety_distance_m: 3
      sensing_band_m: null         # repulsion within safety + band; default spacing_m
      items:
        - {type: sphere, center_ned_m: [100, 0, -20], radius_m: 5}
        - {type: cylinder, center_ne_m: [150, 30], radius_m: 8, height_m: 40}   # height omitted: unbounded
    stages:                        # in time order, each starting at or after the previous deadline
      - {name: form, kind: form, t_start_s: 0, duration_s: 20}      # the standard configuration
      - name: squeeze
        kind: reshape              # co-leaders to new slots (bijection), groups scaled
        t_start_s: 20
        duration_s: 15
        coleader_slots_m: [[10, 0], [-5, -6], [-5, 6]]   # or stretch: [forward, right]
        group_scale: 0.8
      - {name: turn, kind: turn, t_start_s: 35, duration_s: 15}     # standard config at the new heading
      - {name: restore, kind: restore, t_start_s: 50, duration_s: 10}
    control:                       # all optional
      rate_hz: 20
      nominal_omega_rad_s: 0.05    # the nominal (paper) law's natural frequency
      zeta: 1.0
      leader_omega_rad_s: 0.5
      mutual_weight: 0.5           # co-leader / follower mutual terms (1 = Eq. 48)
      omega_max_rad_s: null        # cap of the scaled frequency; default 0.5 / (lag + 1/rate + 0.15 s loop delay)
      repulsion_mps2: null         # barrier scale; default max_accel_mps2
      accel_margin: 0.8            # share of max_accel a stage may plan to use
      speed_margin: 0.9
      deadline_tolerance_frac: 0.05   # allowed error at a deadline, fraction of spacing_m

Slots are given in the formation frame (forward, right) and turned into NED by the formation
heading, which is the route's heading at the stage's deadline unless the stage sets
``heading_deg``: the formation is kept in the ground frame during a stage and reshaped stage by
stage (Sec. IV-A), not rotated as a rigid body.
"""

from .feasibility import with_loop_latency
from .formation import (
    FanBijection,
    assign_slots,
    launch_grid,
    standard_pattern,
    turn_angle_from_chord,
)
from .load import build_mission, load_mission, validate_spec
from .mission import Mission, Stage, resolve_mission
from .obstacles import ObstacleSet
from .route import Route, RouteSegment

__all__ = [
    "FanBijection",
    "Mission",
    "ObstacleSet",
    "Route",
    "RouteSegment",
    "Stage",
    "assign_slots",
    "build_mission",
    "launch_grid",
    "load_mission",
    "resolve_mission",
    "standard_pattern",
    "turn_angle_from_chord",
    "validate_spec",
    "with_loop_latency",
]
