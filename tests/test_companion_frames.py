"""The one MAVLink <-> local-frame conversion module: round trips and sign conventions."""

from __future__ import annotations

import math

from hypothesis import given
from hypothesis import strategies as st

from companion.link.frames import (
    LocalFrame,
    cdeg_to_enu_rad,
    deg_e7_to_deg,
    deg_to_deg_e7,
    enu_rad_to_ned_deg,
    enu_roll_to_ned,
    ned_deg_to_enu_rad,
    ned_roll_to_enu,
    ned_velocity_cm_to_enu,
    ned_yaw_to_enu_rad,
)

angles = st.floats(-1e4, 1e4, allow_nan=False)
lats = st.floats(-80.0, 80.0)
lons = st.floats(-179.9, 179.9)
offsets = st.floats(-5000.0, 5000.0)


def _ang_err(a: float, b: float) -> float:
    return abs((a - b + math.pi) % (2 * math.pi) - math.pi)


@given(angles)
def test_heading_round_trip_and_range(deg):
    rad = ned_deg_to_enu_rad(deg)
    assert -math.pi <= rad <= math.pi
    back = enu_rad_to_ned_deg(rad)
    assert 0.0 <= back < 360.0
    assert abs((back - deg + 180.0) % 360.0 - 180.0) < 1e-9


@given(st.floats(-50.0, 50.0))
def test_course_to_ned_is_strictly_below_360(rad):
    assert 0.0 <= enu_rad_to_ned_deg(rad) < 360.0


def test_cardinal_directions():
    assert ned_deg_to_enu_rad(0.0) == math.pi / 2  # north
    assert abs(ned_deg_to_enu_rad(90.0)) < 1e-15  # east
    assert abs(enu_rad_to_ned_deg(math.pi) - 270.0) < 1e-9  # west
    assert abs(enu_rad_to_ned_deg(-math.pi / 2) - 180.0) < 1e-9  # south
    assert abs(cdeg_to_enu_rad(9000)) < 1e-15
    assert _ang_err(ned_yaw_to_enu_rad(math.radians(45.0)), math.radians(45.0)) < 1e-12
    assert ned_velocity_cm_to_enu(150, -300) == (-3.0, 1.5)  # vx north, vy east -> (e, n)


@given(st.floats(-1.5, 1.5))
def test_roll_sign_left_bank_is_negative_in_ned(roll):
    assert enu_roll_to_ned(roll) == -roll and ned_roll_to_enu(enu_roll_to_ned(roll)) == roll
    if roll > 0:  # ENU: CCW turn = left bank; aviation: left wing down = negative
        assert enu_roll_to_ned(roll) < 0


@given(lats, lons, offsets, offsets)
def test_local_round_trip(lat0, lon0, x, y):
    f = LocalFrame(lat0, lon0)
    lat, lon = f.to_latlon(x, y)
    bx, by = f.to_local(lat, lon)
    assert abs(bx - x) < 1e-6 and abs(by - y) < 1e-6


def test_local_frame_metres_and_antimeridian():
    f = LocalFrame(0.0, 179.9999)
    x, _ = f.to_local(0.0, -179.9999)  # 0.0002° east across the antimeridian
    assert 21.0 < x < 23.0
    g = LocalFrame(38.7, -9.1)
    _, y = g.to_local(38.7 + 1e-3, -9.1)
    assert 110.0 < y < 112.0  # ~111 m per millidegree of latitude


@given(st.integers(-900_000_000, 900_000_000))
def test_deg_e7_round_trip(v):
    assert deg_to_deg_e7(deg_e7_to_deg(v)) == v


def test_bad_origin_is_refused():
    import pytest

    with pytest.raises(ValueError, match="latitude"):
        LocalFrame(float("nan"), 0.0)
    with pytest.raises(ValueError, match="longitude"):
        LocalFrame(0.0, 200.0)


@given(st.floats(allow_nan=False, allow_infinity=False))
def test_any_finite_course_converts_to_a_sendable_heading(course):
    """Found by the guard's property test: 3.1e306 rad once became NaN on the wire."""
    deg = enu_rad_to_ned_deg(course)
    assert math.isfinite(deg) and 0.0 <= deg < 360.0
