"""The bottom floor: one angle wrap for arrays and floats, g, and the σ-from-accuracy rules."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.geometry import (
    G,
    sigma_bearing,
    sigma_from_angular_accuracy,
    sigma_range,
    wrap_angle,
)

finite = st.floats(-1e6, 1e6, allow_nan=False)
# values a few ulp either side of odd multiples of π: where a − 2π⌊(a+π)/2π⌋ alone rounds
# outside [−π, π) (found by brute force: about 3 % of such values at k ≤ 1000)
near_edge = st.builds(lambda k, ulps: k * math.pi + ulps * math.ulp(k * math.pi),
                      st.integers(-10**6, 10**6).map(lambda n: 2 * n + 1), st.integers(-16, 16))


def _check(a: float) -> None:
    w = wrap_angle(a)
    assert type(w) is float
    assert -math.pi <= w < math.pi
    arr = wrap_angle(np.array([a, a]))
    assert arr[0] == w and arr[1] == w  # array and scalar agree bit for bit
    assert wrap_angle(w) == w  # idempotent
    # equals the input mod 2π (to the rounding of a at its magnitude)
    k = (a - w) / (2.0 * math.pi)
    assert k == pytest.approx(round(k), abs=1e-9 * max(1.0, abs(a)))


@given(finite)
def test_wrap_is_one_rule_for_arrays_and_floats(a: float) -> None:
    _check(a)


@given(near_edge)
def test_wrap_stays_in_range_next_to_odd_multiples_of_pi(a: float) -> None:
    _check(float(a))


def test_wrap_examples() -> None:
    assert wrap_angle(math.pi) == -math.pi and wrap_angle(-math.pi) == -math.pi  # turns right
    assert wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert wrap_angle(0) == 0.0 and type(wrap_angle(0)) is float
    assert math.isnan(wrap_angle(math.inf)) and math.isnan(wrap_angle(math.nan))
    with np.errstate(invalid="ignore"):  # inf − inf: numpy's warning, the value is NaN
        assert np.isnan(wrap_angle(np.array([math.inf, -math.inf, math.nan]))).all()
    grid = wrap_angle(np.linspace(-50.0, 50.0, 1001).reshape(7, 143))
    assert grid.shape == (7, 143) and (grid >= -math.pi).all() and (grid < math.pi).all()
    assert wrap_angle(np.float64(7.0)) == pytest.approx(7.0 - 2 * math.pi)
    zero_d = wrap_angle(np.asarray(7.0))
    assert zero_d == wrap_angle(7.0) and isinstance(zero_d, np.floating)
    assert wrap_angle(np.zeros(0)).shape == (0,)
    below_pi = math.nextafter(math.pi, 0.0)  # a + π rounds up to 2π here: the fix-up's case
    assert wrap_angle(below_pi) == below_pi and wrap_angle(np.array([below_pi]))[0] == below_pi


def test_g_is_standard_gravity() -> None:
    assert G == 9.80665  # ArduPilot's GRAVITY_MSS; one value across companion and SITL


def test_sigma_rules() -> None:
    assert sigma_range(0.3) == pytest.approx(0.1)
    assert sigma_bearing(0.2, 100.0) == pytest.approx(math.atan(0.2 / 50.0) / 3.0)
    assert sigma_from_angular_accuracy(math.radians(3.0)) == pytest.approx(math.radians(1.0))
    with pytest.raises(ValueError, match="range"):
        sigma_bearing(0.2, 0.0)
