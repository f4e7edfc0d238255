"""LIDAR circle model (Fayad & Cherfaoui) and the diameter filter (Eq. 1, Eq. 2)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.fusion.diameter import diameter_gain, filter_diameter
from companion.fusion.lidar import extract_circles

STEP = math.radians(0.5)
BEARINGS = np.arange(-70, 71) * STEP  # 70° FOV, one range every 0.5°
SR, SA = 0.2 / 3, 1e-4


def scan(circles, bearings=BEARINGS):
    """Exact ranges of a beam fan to a set of circles (cx, cy, radius); NaN = no hit."""
    d = np.stack([np.cos(bearings), np.sin(bearings)], -1)
    out = np.full(bearings.shape, np.inf)
    for cx, cy, a in circles:
        b = d @ np.array([cx, cy])
        disc = b * b - (cx * cx + cy * cy - a * a)
        hit = np.where(disc >= 0, b - np.sqrt(np.abs(disc)), np.inf)
        out = np.minimum(out, np.where(hit > 0, hit, np.inf))
    return np.where(np.isfinite(out), out, np.nan)


def circles_of(ranges, bearings=BEARINGS, width=STEP):
    return extract_circles(np.atleast_2d(ranges), bearings, SR, SA, width, 0.1)


def test_one_circle_centre_and_diameter_follow_the_model():
    r = scan([(30.0, 1.0, 2.0)])
    c = circles_of(r)
    assert c.valid[0].sum() == 1
    hit = np.flatnonzero(np.isfinite(r))
    pf = r[hit[0]] * np.array([math.cos(BEARINGS[hit[0]]), math.sin(BEARINGS[hit[0]])])
    pl = r[hit[-1]] * np.array([math.cos(BEARINGS[hit[-1]]), math.sin(BEARINGS[hit[-1]])])
    np.testing.assert_allclose(c.centre[0, 0], 0.5 * (pf + pl), atol=1e-12)
    assert c.diameter[0, 0] == pytest.approx(np.linalg.norm(pl - pf), abs=1e-12)
    # The visible chord under-measures D = 4 m, and the centre sits in front of the truth.
    assert 3.0 < c.diameter[0, 0] <= 4.0
    assert c.centre[0, 0, 0] < 30.0 and abs(c.centre[0, 0, 1] - 1.0) < 0.3


def test_two_separated_circles_give_two_clusters():
    c = circles_of(scan([(30.0, -4.0, 1.0), (50.0, 6.0, 1.5)]))
    assert c.valid[0].tolist()[:3] == [True, True, False]
    assert c.centre[0, 0, 1] < 0 < c.centre[0, 1, 1]  # ordered by bearing
    assert c.diameter[0, 1] == pytest.approx(3.0, abs=0.5)


def test_gaps_split_clusters():
    r = scan([(20.0, 0.0, 2.0)])
    hit = np.flatnonzero(np.isfinite(r))
    r[hit[len(hit) // 2]] = np.nan  # one missing return inside the circle
    assert circles_of(r).valid[0].sum() == 2


def test_depth_jump_splits_clusters():
    r = np.full(BEARINGS.shape, np.nan)
    r[60:65] = 20.0
    r[65:70] = 26.0  # contiguous beams, but 6 m further away
    assert circles_of(r).valid[0].sum() == 2


def test_no_returns_no_detections():
    c = circles_of(np.full(BEARINGS.shape, np.nan))
    assert not c.valid.any()
    assert np.isfinite(c.centre).all() and np.isfinite(c.R).all()


def test_single_point_cluster_and_fixed_laser():
    c = extract_circles(np.array([[40.0], [np.nan]]), np.zeros(1), SR, SA,
                        math.radians(0.3), 0.1)
    assert c.valid[:, 0].tolist() == [True, False]
    assert c.diameter[0, 0] == pytest.approx(max(40.0 * math.radians(0.3), 0.1))
    np.testing.assert_allclose(c.centre[0, 0], [40.0, 0.0])
    # One point: its own linearised covariance, not halved.
    assert c.R[0, 0, 0, 0] == pytest.approx(SR**2)
    far = extract_circles(np.array([[1.0]]), np.zeros(1), SR, SA, math.radians(0.3), 0.1)
    assert far.diameter[0, 0] == 0.1  # D_min


def test_centre_covariance_is_quarter_sum_of_end_points():
    r = np.full(BEARINGS.shape, np.nan)
    r[70:75] = 10.0
    c = circles_of(r)
    rl = (SR**2, (10.0 * SA) ** 2)  # radial / cross-range variances at each end point
    tr = np.trace(c.R[0, 0])
    assert tr == pytest.approx(2 * sum(rl) / 4)


def test_lanes_are_independent():
    r1 = scan([(30.0, 1.0, 2.0)])
    r2 = scan([(15.0, -3.0, 1.0), (40.0, 5.0, 2.0)])
    both = circles_of(np.stack([r1, r2]))
    for k, r in enumerate((r1, r2)):
        one = circles_of(r)
        np.testing.assert_array_equal(both.centre[k], one.centre[0])
        np.testing.assert_array_equal(both.valid[k], one.valid[0])


def test_diameter_gain_eq2():
    assert round(diameter_gain(0.99, 20), 4) == 0.2057
    with pytest.raises(ValueError):
        diameter_gain(1.0, 20)


@settings(max_examples=100, deadline=None)
@given(st.floats(0.01, 0.999), st.integers(1, 200))
def test_gain_removes_fraction_p_in_n_steps(p, n):
    g = diameter_gain(p, n)
    assert 0 < g < 1
    assert 1 - (1 - g) ** n == pytest.approx(p, rel=1e-9)


def test_diameter_filter_eq1():
    g = diameter_gain(0.99, 20)
    d, known = filter_diameter(np.array([0.1]), np.array([False]), np.array([1.0]), g)
    assert d[0] == 1.0 and known[0]  # D_0 = first measurement
    for _ in range(20):
        d, known = filter_diameter(d, known, np.array([4.0]), g)
    assert d[0] == pytest.approx(4.0 - 0.01 * 3.0, rel=1e-9)  # 99 % of the step in n = 20
    d2, _ = filter_diameter(d, known, np.array([np.nan]), g)
    assert d2[0] == d[0]  # no measurement: unchanged
