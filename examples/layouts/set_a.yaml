# Study set (a): two lasers symmetric at ±β (spec §9 E5); β = 20° here, the optimiser moves it.
# avoidance.r_a_m: action margin from the obstacle surface. The paper's figure value (6 m)
# leaves no time to turn at 8-15 m/s; math.md's scaling R_a >= R_s + V·t_react (t_react ≈ 1 s
# at 15 m/s) gives ~20 m. R_c and R_s margins keep their defaults (2 m, 3 m): docs/simulation.md.
airframe: {speed_mps: 12, max_yaw_rate_dps: 168}
avoidance: {r_a_m: 20}
sensors:
  - {id: laser_l, kind: laser, mount_yaw_deg: 20, range_m: 100}
  - {id: laser_r, kind: laser, mount_yaw_deg: -20, range_m: 100}
