"""Yaw-rate limit and coordinated-turn roll (docs/model.md §1, docs/maths.md (e) Kinematics)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.avoid.limits import coordinated_roll, limit_turn
from companion.geometry import G, wrap_angle

angle = st.floats(-20.0, 20.0, allow_nan=False)


@given(angle, angle, st.floats(1e-3, 1.0), st.floats(1e-3, 6.0))
def test_turn_rate_never_above_omega_max(heading, cmd, dt, omega):
    rate, new = limit_turn(np.array([heading]), np.array([cmd]), dt, omega)
    assert abs(rate[0]) <= omega
    assert -math.pi - 1e-9 <= new[0] <= math.pi + 1e-9
    # the new heading is the old one moved by rate*dt (mod 2π)
    assert wrap_angle(new - heading - rate * dt)[0] == pytest.approx(0.0, abs=1e-9)


@given(angle, st.floats(-math.pi + 1e-6, math.pi - 1e-6), st.floats(1e-3, 1.0),
       st.floats(1e-3, 6.0))
def test_short_way_round_and_reaches_when_within_reach(heading, err, dt, omega):
    rate, new = limit_turn(np.array([heading]), np.array([heading + err]), dt, omega)
    assert rate[0] == 0.0 or np.sign(rate[0]) == np.sign(err)
    if abs(err) <= omega * dt:
        assert wrap_angle(new - (heading + err))[0] == pytest.approx(0.0, abs=1e-9)
    else:
        assert abs(rate[0]) == pytest.approx(omega)


def test_limit_turn_examples_and_per_lane_omega():
    rate, new = limit_turn(np.array([0.0, 0.0, 3.0]), np.array([1.0, -1.0, -3.0]), 0.1,
                           np.array([2.0, 2.0, 2.0]))
    assert rate.tolist() == pytest.approx([2.0, -2.0, 2.0])  # 3 -> -3 is +0.28 rad the short way
    assert new.tolist() == pytest.approx([0.2, -0.2, 3.2 - 2 * math.pi])
    with pytest.raises(ValueError, match="dt"):
        limit_turn(np.zeros(1), np.zeros(1), 0.0, 1.0)
    with pytest.raises(ValueError, match="omega_max"):
        limit_turn(np.zeros(1), np.zeros(1), 0.1, 0.0)


@given(st.floats(-1e4, 1e4))
def test_wrap_angle_range_and_equivalence(a):
    w = wrap_angle(np.array([a]))[0]
    assert -math.pi - 1e-9 <= w <= math.pi + 1e-9
    assert math.cos(w) == pytest.approx(math.cos(a), abs=1e-9)
    assert math.sin(w) == pytest.approx(math.sin(a), abs=1e-9)


def test_coordinated_roll_formula():
    # 168 °/s at 15 m/s: tan φ = ωV/g
    omega = math.radians(168.0)
    phi = coordinated_roll(np.array([omega, -omega, 0.0]), np.array([15.0, 15.0, 15.0]))
    assert phi[0] == pytest.approx(math.atan(omega * 15.0 / G))
    assert math.degrees(phi[0]) == pytest.approx(77.5, abs=0.1)
    assert phi[1] == pytest.approx(-phi[0]) and phi[2] == 0.0
    assert G == 9.80665


@given(st.floats(-6.0, 6.0), st.floats(0.0, 40.0))
def test_roll_is_a_coordinated_turn(omega, speed):
    phi = coordinated_roll(np.array([omega]), np.array([speed]))[0]
    assert abs(phi) < math.pi / 2
    assert math.tan(phi) * G == pytest.approx(omega * speed, rel=1e-9, abs=1e-9)
