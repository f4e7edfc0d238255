"""``sitl sensors --follow``: emulated sensors riding on any MAVLink vehicle (docs/follow.md).

``pose`` (the vehicle's pose from its telemetry, at any sample time), ``follower`` (the
MAVLink side: lock on, ask for the streams, take the origin), ``world`` (the obstacle
file), ``devices`` (the layout's sensors on ptys and slcan ptys), ``cli``.
"""
