# quick_demo_geo: quick_demo anchored to the Earth, its mast placed from a map.
#
# The same 10 multirotors, route and stages as quick_demo.yaml (58 s), but the local frame's
# origin (the leader's start point on the ground) is fixed in WGS-84 (PX4 SITL's default field
# near Zurich), and the mast is given in latitude / longitude (75 m north and 30 m east of the
# origin, as quick_demo's). `gcs-swarm check` prints every deadline's leader position and the
# mast in latitude / longitude; `gcs-swarm demo` starts the simulated fleet on its launch slots
# around the origin; `gcs-swarm fly` refuses a fleet whose vehicles stand away from their slots.
name: quick_demo_geo
origin: {lat_deg: 47.397742, lon_deg: 8.545594, alt_amsl_m: 488}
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
    # the mast beside the corridor [lat, lon; deg WGS-84], passed while the swarm is squeezed
    - {type: cylinder, center_latlon_deg: [47.3984165, 8.5459914], radius_m: 4, height_m: 40}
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
