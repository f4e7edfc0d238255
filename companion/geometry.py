"""The bottom floor of the companion: angle wrapping, g, and datasheet accuracy to σ.

Everything above (config, fusion, avoid, the MAVLink link, the simulators) imports these
from here, so there is one wrap, one value of g and one σ rule, and the MAVLink edge does
not lean on guidance code for angle maths. This module imports nothing of the project.
"""

from __future__ import annotations

import math
from typing import overload

import numpy as np

#: Standard gravity (m/s²), the value ArduPilot uses (``GRAVITY_MSS`` in
#: libraries/AP_Math/definitions.h), so the companion, the SITL and the autopilot agree.
G = 9.80665

_PI = math.pi
_TWO_PI = 2.0 * math.pi
_INV_TWO_PI = 1.0 / _TWO_PI


@overload
def wrap_angle(a: float) -> float: ...
@overload
def wrap_angle(a: np.ndarray) -> np.ndarray: ...


def wrap_angle(a: float | np.ndarray) -> float | np.ndarray:
    """Angle (rad) wrapped to [−π, π); an exact ±π becomes −π, so such a turn goes right.

    One rule for arrays and for Python floats, bit for bit: a − 2π⌊(a + π)/2π⌋ (five
    cheap ufuncs, several times faster than ``np.remainder`` on a few hundred lanes), then
    one exact 2π step for the results that rounding leaves just outside the interval
    (within a few ulp of odd multiples of π; one check of max |w| keeps the common case
    at two extra ufuncs). A float or int in gives a float out (no numpy scalar overhead on
    the MAVLink edge), a 0-d array a numpy float; anything else is taken as an array.
    Non-finite input gives NaN.
    """
    if isinstance(a, float | int) and not isinstance(a, bool):
        if not math.isfinite(a):
            return math.nan
        w = a - _TWO_PI * math.floor((a + _PI) * _INV_TWO_PI)
        if w < -_PI:
            return w + _TWO_PI
        return w - _TWO_PI if w >= _PI else w
    x = np.asarray(a, dtype=float)
    if x.ndim == 0:
        return np.float64(wrap_angle(float(x)))
    out: np.ndarray = x - _TWO_PI * np.floor((x + _PI) * _INV_TWO_PI)
    if out.size and np.abs(out).max() >= _PI:  # NaN compares False: left as it is
        np.add(out, _TWO_PI, out=out, where=out < -_PI)
        np.subtract(out, _TWO_PI, out=out, where=out >= _PI)
    return out


# ------------------------------------------------------------------ accuracy -> σ
# A datasheet "accuracy ±A" is read as 3σ (99.73 % of a Gaussian lies within ±3σ), and a
# lateral accuracy becomes a bearing σ at half the sensor's range, once per sensor, so the
# σ the filters use is a constant (docs/fusion.md). ``SensorConfig`` and the simulators
# call these; nothing else restates the rule.

#: Number of standard deviations a datasheet accuracy stands for.
ACCURACY_SIGMAS = 3.0


def sigma_range(accuracy_m: float) -> float:
    """σ_r = A/3: the radial σ of a sensor whose datasheet accuracy is ±A (m)."""
    return accuracy_m / ACCURACY_SIGMAS


def sigma_bearing(accuracy_m: float, range_m: float) -> float:
    """σ_α = atan(A/(R/2))/3: the cross-range error at half range equals A at 3σ (rad)."""
    if range_m <= 0.0:
        raise ValueError(f"sensor range must be > 0 m, got {range_m!r}")
    return math.atan(accuracy_m / (range_m / 2.0)) / ACCURACY_SIGMAS


def sigma_from_angular_accuracy(accuracy_rad: float) -> float:
    """σ_α = A_α/3 when the datasheet gives an angular accuracy directly (rad)."""
    return accuracy_rad / ACCURACY_SIGMAS
