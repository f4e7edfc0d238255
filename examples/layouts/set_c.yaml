# Study set (c): two symmetric lasers at ±β plus one RADAR fixed forward (spec §9 E5).
# avoidance.r_a_m: see set_a.yaml.
airframe: {speed_mps: 12, max_yaw_rate_dps: 168}
avoidance: {r_a_m: 20}
sensors:
  - {id: laser_l, kind: laser, mount_yaw_deg: 20, range_m: 100}
  - {id: laser_r, kind: laser, mount_yaw_deg: -20, range_m: 100}
  - {id: radar_f, kind: radar, mount_yaw_deg: 0, range_m: 120, fov_deg: 20, accuracy_m: 0.22}
