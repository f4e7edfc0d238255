"""Vehicle limits of the 2-D kinematic model: yaw-rate limit and coordinated-turn roll.

ψ̇ = clamp(wrap(ψ_cmd − ψ)/dt, ±ω_max) and tan φ = ωV/g (docs/avoidance.md "Limits and
the Guidance record"). These are the only places the limits are applied, so the aircraft,
the SITL and the fast-time simulator cannot disagree on them. The wrap and g come from
``companion.geometry``.
"""

from __future__ import annotations

import numpy as np

from companion.geometry import G, wrap_angle


def limit_turn(heading: np.ndarray, course_cmd: np.ndarray, dt: float,
               omega_max: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(turn_rate, new_heading) after one step of ``dt`` towards ``course_cmd``.

    The turn goes the short way round; |turn_rate| ≤ ω_max always (the clamp is the last
    operation on it), and the new heading is wrapped to [−π, π).
    """
    if not dt > 0.0:
        raise ValueError(f"dt must be > 0 s, got {dt!r}")
    if not (omega_max > 0.0 if isinstance(omega_max, float) else np.all(omega_max > 0.0)):
        raise ValueError(f"omega_max must be > 0 rad/s, got {omega_max!r}")
    err = wrap_angle(np.asarray(course_cmd) - heading)
    rate = np.minimum(np.maximum(err * (1.0 / dt), -omega_max), omega_max)
    return rate, wrap_angle(heading + rate * dt)


def coordinated_roll(turn_rate: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """Bank angle φ = atan(ωV/g) of a coordinated level turn.

    φ has the sign of ω in the ENU frame: positive = CCW = a LEFT bank. The MAVLink edge
    converts to the aviation convention (right wing down positive). Not clipped to the
    airframe's roll limit: the study reports this roll (E1), and the MAVLink link clamps
    setpoints to the envelope before they leave the companion.
    """
    return np.arctan(np.asarray(turn_rate) * speed / G)
