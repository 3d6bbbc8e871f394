# thirteen_mast: 13 multirotors (1 leader + 4 groups x (1 co-leader + 2 followers)) past a mast,
# the mission that collided on real ArduCopter before the detours (issue 20).
#
# 9 m between neighbours, a 2.5 m safety radius, 3 m/s^2 and 8 m/s with a 0.2 s acceleration lag.
# The leader cruises at 3 m/s north, then turns right by 70 degrees on an 80 m radius. A 4 m mast
# stands 24 m east of the route where the swarm reshapes (24 s, stretched 1.3 along and 0.6 across,
# groups at 0.85): the laws' own paths pass it inside its keep-out, so the planner opens the
# formation around it (gcs-swarm check prints the detour). Then restore and re-form in the turn.
# The real-autopilot tier flies it on 13 ArduCopter SITL instances in a line 15 m apart, in a
# 5 m/s wind with turbulence 2 (SIM_WIND_SPD 5, SIM_WIND_TURB 2).
name: thirteen_mast
altitude_m: 30
duration_s: 88
fleet:
  groups: 4
  followers_per_group: 2
  spacing_m: 9
  safety_radius_m: 2.5
  limits: {max_accel_mps2: 3.0, max_speed_mps: 8, accel_lag_s: 0.2}
route:
  heading_deg: 0
  speed_mps: 3
  accel_mps2: 0.5
  segments:
    - leg_m: 150
    - turn: {radius_m: 80, angle_deg: 70}
obstacles:
  safety_distance_m: 3
  items:
    - {type: cylinder, center_ne_m: [95, 24], radius_m: 4, height_m: 50}
stages:
  - {name: form, kind: form, t_start_s: 0, duration_s: 22}
  - {name: reshape, kind: reshape, t_start_s: 22, duration_s: 24, stretch: [1.3, 0.6], group_scale: 0.85}
  - {name: restore, kind: restore, t_start_s: 46, duration_s: 18}
  - {name: turn, kind: turn, t_start_s: 64, duration_s: 22}
control:
  rate_hz: 20
  nominal_omega_rad_s: 0.08
