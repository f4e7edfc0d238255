# Baseline: a scanning LIDAR (LW20/C on an actuator: 70° FOV, one range every 0.5°, 50 Hz).
# avoidance.r_a_m: see set_a.yaml.
airframe: {speed_mps: 12, max_yaw_rate_dps: 168}
avoidance: {r_a_m: 20}
sensors:
  - {id: lidar_f, kind: lidar, mount_yaw_deg: 0, range_m: 100, fov_deg: 70, angular_step_deg: 0.5, rate_hz: 50}
