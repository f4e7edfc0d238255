# Tier 2 (docs/jsbsim_sitl.md "Tier 2"): the JSBSim SITL aircraft (~15 m/s, ROLL_LIMIT 45°)
# with one forward range-azimuth radar, an Ainstein T-79 on CAN (120 m, 50°, 20 Hz).
# `sitl fly --layout THIS_FILE --obstacle 0,600,10` serves it with the T-79 emulator and
# reads it with the companion's T79Driver over an in-memory bus; on the aircraft the same
# layout drives a real T-79 on can0. Margins in proportion to the ~25 m turn radius.
airframe: {speed_mps: 15, max_yaw_rate_dps: 20, max_roll_deg: 45}
sensors:
  - id: radar0
    kind: radar
    range_m: 120
    fov_deg: 50
    accuracy_m: 0.22
    rate_hz: 20
    transport: {kind: can, protocol: t79, interface: socketcan, channel: can0, radar_id: 0}
avoidance: {r_c_m: 8, r_s_m: 15, r_a_m: 60, look_ahead_s: 10}
mavlink: {guidance_rate_hz: 10, hand_back_s: 3}
