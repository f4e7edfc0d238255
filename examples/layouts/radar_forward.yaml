# Baseline: a single RADAR (120 m, 0.22 m, 20° FOV as in the study's sets) pointing forward.
# avoidance.r_a_m: see set_a.yaml.
airframe: {speed_mps: 12, max_yaw_rate_dps: 168}
avoidance: {r_a_m: 20}
sensors:
  - {id: radar_f, kind: radar, mount_yaw_deg: 0, range_m: 120, fov_deg: 20, accuracy_m: 0.22}
