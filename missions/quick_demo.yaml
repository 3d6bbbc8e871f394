# quick_demo: 10 multirotors (1 leader + 3 groups x (1 co-leader + 2 followers)) in under a minute.
#
# Sized for real multirotors: 6 m between neighbours, a 2 m safety radius, 3.5 m/s^2 and 8 m/s
# (ArduCopter's default 30 deg tilt gives ~5.7 m/s^2; we plan for 80 % of 3.5). The leader cruises
# at 3 m/s north, then turns right on a 60 m radius (0.15 m/s^2 centripetal).
#
# Stages: form the standard configuration from the launch grid (20 s), squeeze into a narrower,
# longer shape past the mast (the bijection transform, 12 s), restore the standard
# configuration (10 s), then re-form at the heading the leader reaches in its turn (14 s).
name: quick_demo
altitude_m: 20
duration_s: 58
fleet:
  groups: 3
  followers_per_group: 2
  spacing_m: 6
  safety_radius_m: 2
  limits: {max_accel_mps2: 3.5, max_speed_mps: 8, accel_lag_s: 0.15}
route:
  heading_deg: 0
  speed_mps: 3
  accel_mps2: 0.5
  segments:
    - leg_m: 120
    - turn: {radius_m: 60, angle_deg: 40}
obstacles:
  safety_distance_m: 3
  items:
    # a mast beside the corridor, passed while the swarm is squeezed
    - {type: cylinder, center_ne_m: [75, 30], radius_m: 4, height_m: 40}
stages:
  - {name: form, kind: form, t_start_s: 0, duration_s: 20}
  - name: squeeze
    kind: reshape
    t_start_s: 20
    duration_s: 12
    stretch: [1.3, 0.75]
    group_scale: 1.0
  - {name: restore, kind: restore, t_start_s: 32, duration_s: 10}
  - {name: turn, kind: turn, t_start_s: 42, duration_s: 14}
control:
  rate_hz: 20
  nominal_omega_rad_s: 0.08
