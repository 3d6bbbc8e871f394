# paper_obstacle: the paper's obstacle-avoidance scenario (Sec. V-B, Fig. 4-5).
#
# Fleet as in the paper: 43 UAVs = 1 swarm leader + 6 groups of (1 co-leader + 6 followers),
# each group's graph the Eq. 48 Laplacian, the Eq. 49 standard configuration at both levels.
# Four stages at 0, 105, 220 and 350 s lasting 105, 115, 130 and 80 s (the paper's timing):
# composition (form), transformation (squeeze to pass a gate), a second transformation (a
# longer, narrower column through the gate) and reconstruction (restore), ending at 430 s.
#
# Scale (the paper's figures are in abstract units): 8 m between neighbours in a group (the
# Eq. 49 unit is 8/sqrt(2) = 5.7 m), a 2 m safety radius, quadcopter limits of 4 m/s^2 and
# 15 m/s with a 0.15 s acceleration lag. The swarm spans about 110 m; the leader cruises at
# 5 m/s, so in 430 s it covers 2.1 km. Two 40 m-radius towers stand either side of the route at
# 1.35 km north, leaving a 60 m gate (the standard configuration is 55 m wide and would come within 3 m of them): the swarm is squeezed by 220 s, narrows further while
# approaching and passing the gate, and is restored once it is through.
name: paper_obstacle
altitude_m: 40
duration_s: 430
fleet:
  groups: 6
  followers_per_group: 6
  spacing_m: 8
  safety_radius_m: 2
  limits: {max_accel_mps2: 4, max_speed_mps: 15, accel_lag_s: 0.15}
route:
  heading_deg: 0
  speed_mps: 5
  accel_mps2: 0.5
obstacles:
  safety_distance_m: 5
  items:
    - {type: cylinder, center_ne_m: [1350, -70], radius_m: 40, height_m: 120}
    - {type: cylinder, center_ne_m: [1350, 70], radius_m: 40, height_m: 120}
stages:
  - {name: compose, kind: form, t_start_s: 0, duration_s: 105}
  - name: squeeze
    kind: reshape
    t_start_s: 105
    duration_s: 115
    stretch: [1.3, 0.6]
    group_scale: 0.85
  - name: column
    kind: reshape
    t_start_s: 220
    duration_s: 130
    stretch: [1.8, 0.45]
    group_scale: 1.0
  - {name: reconstruct, kind: restore, t_start_s: 350, duration_s: 80}
control:
  rate_hz: 20
  nominal_omega_rad_s: 0.03
