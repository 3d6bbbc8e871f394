# paper_turn: the paper's turning scenario (Sec. V-C, Fig. 6-7).
#
# Fleet as in the paper: 43 UAVs = 1 swarm leader + 6 groups of (1 co-leader + 6 followers),
# Eq. 48 graphs, Eq. 49 standard configuration. Six stages at 0, 115, 160, 215, 240 and 255 s
# lasting 115, 45, 55, 25, 15 and 50 s (the paper's timing): the swarm composes its standard
# configuration on a straight leg, then, while the leader flies an arc, it is reshaped stage by
# stage to the standard configuration at the heading the leader reaches at each deadline. The
# formation is kept in the ground frame during a stage (Sec. IV-A): the UAVs move on nearly
# straight relative paths to their new slots instead of swinging round as a rigid body, so the
# outer UAVs need no extra speed. Each turning stage's angle comes from the chord of the
# leader's arc (Eq. 40-41) and its angular velocity is angle / T_pre (Eq. 42); see plan.json.
#
# Scale: 8 m between neighbours in a group, a 2 m safety radius, quadcopter limits of 4 m/s^2
# and 15 m/s, 0.15 s lag; the leader cruises at 10 m/s. The paper's 20 km turning radius is
# scaled to 1.21 km (1:16.5): at 10 m/s a 20 km arc would turn the swarm by only 5.4 degrees
# over the five turning stages (190 s), while 1.21 km gives a 90-degree turn (0.47 deg/s,
# 0.08 m/s^2 centripetal), which is what the paper's Fig. 6 shows. The straight leg (1050 m)
# ends at 115 s, when the first turning stage starts.
name: paper_turn
altitude_m: 40
duration_s: 305
fleet:
  groups: 6
  followers_per_group: 6
  spacing_m: 8
  safety_radius_m: 2
  limits: {max_accel_mps2: 4, max_speed_mps: 15, accel_lag_s: 0.15}
route:
  heading_deg: 0
  speed_mps: 10
  accel_mps2: 0.5
  segments:
    - leg_m: 1050
    - turn: {radius_m: 1210, angle_deg: 90}
stages:
  - {name: compose, kind: form, t_start_s: 0, duration_s: 115}
  - {name: turn-1, kind: turn, t_start_s: 115, duration_s: 45}
  - {name: turn-2, kind: turn, t_start_s: 160, duration_s: 55}
  - {name: turn-3, kind: turn, t_start_s: 215, duration_s: 25}
  - {name: turn-4, kind: turn, t_start_s: 240, duration_s: 15}
  - {name: turn-5, kind: turn, t_start_s: 255, duration_s: 50}
control:
  rate_hz: 20
  nominal_omega_rad_s: 0.03
