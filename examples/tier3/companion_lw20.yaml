# Tier 3 (docs/companion.md "Tier 3"): the companion as deployed against `sitl autopilot`.
# The JSBSim SITL aircraft (~15 m/s, ROLL_LIMIT 45°) with one forward LW20/C on a pty
# that `sitl autopilot --lw20-pty /tmp/ttyLW20 --layout THIS_FILE` serves.
# A fixed beam loses the obstacle as soon as the aircraft turns away, so the track is
# kept 10 s without a look (fusion.delete_after_s) and the repulsive field reaches 80 m.
airframe: {speed_mps: 15, max_yaw_rate_dps: 20, max_roll_deg: 45}
sensors:
  - id: lw20
    kind: laser
    mount_yaw_deg: 0
    range_m: 100
    transport: {kind: serial, port: /tmp/ttyLW20, baud: 115200, protocol: mmi}
fusion: {delete_after_s: 10}
avoidance: {r_c_m: 8, r_s_m: 15, r_a_m: 80, look_ahead_s: 10}
mavlink: {endpoint: "udpin:127.0.0.1:14560", guidance_rate_hz: 10, hand_back_s: 3}
