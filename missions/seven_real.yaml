# seven_real: 7 multirotors (1 leader + 3 groups x (1 co-leader + 1 follower)), sized for real
# ArduCopter / PX4 SITL instances, in under 80 s.
#
# The mission the real-autopilot tier flies (tests/test_real_autopilots.py,
# benchmarks/real_autopilot.py): 8 m between neighbours, a 2.5 m safety radius, 3 m/s^2 and
# 8 m/s (ArduCopter's default 30 deg lean gives ~5.7 m/s^2), the leader at 3 m/s north, a right
# turn on a 70 m radius. Stages: form the standard configuration (20 s), squeeze past a mast
# (the bijection transform, 14 s), restore (12 s), re-form at the heading reached in the turn
# (16 s). Launch the vehicles anywhere: the ground station lays the launch grid over the fleet,
# assigns each vehicle its nearest launch point and forms up there before the first stage.
name: seven_real
altitude_m: 15
duration_s: 66
fleet:
  groups: 3
  followers_per_group: 1
  spacing_m: 8
  safety_radius_m: 2.5
  limits: {max_accel_mps2: 3.0, max_speed_mps: 8, accel_lag_s: 0.15}
route:
  heading_deg: 0
  speed_mps: 3
  accel_mps2: 0.5
  segments:
    - leg_m: 130
    - turn: {radius_m: 70, angle_deg: 35}
obstacles:
  safety_distance_m: 3
  items:
    - {type: cylinder, center_ne_m: [80, 32], radius_m: 4, height_m: 40}
stages:
  - {name: form, kind: form, t_start_s: 0, duration_s: 20}
  - {name: squeeze, kind: reshape, t_start_s: 20, duration_s: 14, stretch: [1.3, 0.7], group_scale: 1.0}
  - {name: restore, kind: restore, t_start_s: 34, duration_s: 12}
  - {name: turn, kind: turn, t_start_s: 46, duration_s: 16}
control:
  rate_hz: 20
  nominal_omega_rad_s: 0.08
