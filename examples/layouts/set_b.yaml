# Study set (b): two RADARs symmetric at ±β (spec §9 E5: 120 m, 0.22 m, 20° FOV).
# avoidance.r_a_m: see set_a.yaml.
airframe: {speed_mps: 12, max_yaw_rate_dps: 168}
avoidance: {r_a_m: 20}
sensors:
  - {id: radar_l, kind: radar, mount_yaw_deg: 20, range_m: 120, fov_deg: 20, accuracy_m: 0.22}
  - {id: radar_r, kind: radar, mount_yaw_deg: -20, range_m: 120, fov_deg: 20, accuracy_m: 0.22}
