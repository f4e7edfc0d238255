# `sitl sensors --follow URL --layout examples/tier3/companion_lw20.yaml --world THIS_FILE`
# (docs/follow.md): the tier-3 obstacle, 300 m north of the vehicle's home on the second
# leg of examples/tier3/north.waypoints. Metres east/north of home, radius; optional
# velocity ve, vn in m/s (placed at the vehicle's time since boot).
obstacles:
  - {e: 0, n: 300, r: 10}
