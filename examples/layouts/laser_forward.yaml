# Baseline: a single laser (LW20/C, 100 m, 0.3° beam, 388 Hz) pointing forward.
# avoidance.r_a_m: see set_a.yaml.
airframe: {speed_mps: 12, max_yaw_rate_dps: 168}
avoidance: {r_a_m: 20}
sensors:
  - {id: laser_f, kind: laser, mount_yaw_deg: 0, range_m: 100}
