"""The simulated world: obstacle motion, padding, ray casting, distances."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sitl.fastsim.world import Circle, Lane, build_world, cast_rays, centre_distance


def _one(c: Circle):
    return build_world([Lane((c,), ((100.0, 0.0),), 10.0)])


def test_obstacles_move_at_constant_velocity_and_padding_is_invalid():
    w = build_world([Lane((Circle(10, 0, 1, vx=-2, vy=1),), ((50, 0),), 9.0),
                     Lane((), ((20, 0), (30, 5)), 12.0)], capacity=3)
    c = w.obstacles.at(2.0)
    assert c[0, 0].tolist() == [6.0, 2.0]
    assert w.obstacles.valid.tolist() == [[True, False, False], [False, False, False]]
    assert w.n_waypoints.tolist() == [1, 2]
    assert w.waypoints[0, 1].tolist() == [50.0, 0.0]  # padded with the last waypoint
    d = centre_distance(np.zeros((2, 2)), c, w.obstacles.valid)
    assert d[0, 0] == pytest.approx(math.hypot(6, 2)) and np.isinf(d[1]).all()


def test_bad_worlds_are_rejected():
    with pytest.raises(ValueError, match="radius"):
        build_world([Lane((Circle(1, 1, 0.0),), ((1, 0),), 8.0)])
    with pytest.raises(ValueError, match="waypoints"):
        build_world([Lane((), (), 8.0)])
    with pytest.raises(ValueError, match="capacity"):
        build_world([Lane((Circle(1, 1, 1), Circle(2, 2, 1)), ((1, 0),), 8.0)], capacity=1)


@given(d=st.floats(5.0, 90.0), r=st.floats(0.3, 3.0), bearing=st.floats(-math.pi, math.pi))
@settings(max_examples=50, deadline=None)
def test_a_ray_through_the_centre_reads_the_distance_to_the_surface(d, r, bearing):
    w = _one(Circle(d * math.cos(bearing), d * math.sin(bearing), r))
    rng = cast_rays(np.zeros((1, 2)), np.array([[bearing]]), w.obstacles, w.obstacles.at(0.0),
                    100.0)
    assert rng[0, 0] == pytest.approx(d - r, abs=1e-9)


@given(offset=st.floats(-5.0, 5.0), r=st.floats(0.3, 3.0))
@settings(max_examples=50, deadline=None)
def test_a_ray_hits_only_when_it_passes_within_the_radius(offset, r):
    w = _one(Circle(40.0, offset, r))
    rng = cast_rays(np.zeros((1, 2)), np.zeros((1, 1)), w.obstacles, w.obstacles.at(0.0), 100.0)
    if abs(offset) < r - 1e-9:
        assert rng[0, 0] == pytest.approx(40.0 - math.sqrt(r * r - offset * offset))
    elif abs(offset) > r + 1e-9:
        assert np.isnan(rng[0, 0])


def test_ray_ignores_what_is_behind_or_beyond_range_and_takes_the_nearest():
    w = build_world([Lane((Circle(-20, 0, 2), Circle(50, 0, 1), Circle(30, 0, 1)), ((1, 0),), 8)])
    centres = w.obstacles.at(0.0)
    rng = cast_rays(np.zeros((1, 2)), np.array([[0.0, math.pi]]), w.obstacles, centres, 35.0)
    assert rng[0, 0] == pytest.approx(29.0)
    assert rng[0, 1] == pytest.approx(18.0)
    assert np.isnan(cast_rays(np.zeros((1, 2)), np.array([[0.0, math.pi]]), w.obstacles, centres,
                              15.0)).all()


def test_beam_divergence_widens_the_hit_zone_with_distance():
    w = _one(Circle(80.0, 1.1, 1.0))  # the centre ray misses by 0.1 m
    c = w.obstacles.at(0.0)
    ray = np.zeros((1, 1))
    assert np.isnan(cast_rays(np.zeros((1, 2)), ray, w.obstacles, c, 100.0))
    half = math.radians(0.15)  # 0.3° beam: half-width at 80 m is 0.21 m
    grazed = cast_rays(np.zeros((1, 2)), ray, w.obstacles, c, 100.0, half)
    assert grazed[0, 0] == pytest.approx(80.0)  # the along-ray distance of the lit edge
    assert np.isnan(cast_rays(np.zeros((1, 2)), ray, w.obstacles, c, 100.0, half / 3))
