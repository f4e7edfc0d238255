"""The MAVLink side of the companion: frames and units, ego state, mission, commands."""
