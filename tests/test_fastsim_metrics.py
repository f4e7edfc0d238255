"""Zones per obstacle and the study's metric (Eq. 9)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.config import AvoidanceConfig
from sitl.fastsim.metrics import close_calls, collisions, lane_metric, summarise, zones


def test_zones_add_the_configured_surface_margins_to_each_radius():
    z = zones(np.array([[0.5, 2.0]]), AvoidanceConfig(r_c_m=1.0, r_s_m=3.0, r_a_m=10.0))
    assert z.r_c.tolist() == [[1.5, 3.0]]
    assert z.r_s.tolist() == [[3.5, 5.0]]
    assert z.r_a.tolist() == [[10.5, 12.0]]


def test_eq9_by_hand_and_the_set_summary():
    av = AvoidanceConfig()  # R_c = r + 2, R_s = r + 3
    radius = np.array([[1.0, 1.0], [1.0, 1.0]])
    valid = np.array([[True, True], [True, False]])
    d_min = np.array([[10.0, 3.5], [2.0, 0.0]])
    z = zones(radius, av)
    # lane 0: -10 (clear) + (-3.5 + 10*0.5^2) (close call); lane 1: -2 + 10*2^2 + 50*1^2
    f = lane_metric(d_min, z, valid)
    assert f.tolist() == pytest.approx([-10.0 - 3.5 + 2.5, -2.0 + 40.0 + 50.0])
    assert collisions(d_min, z, valid).tolist() == [False, True]
    assert close_calls(d_min, z, valid).tolist() == [True, True]
    s = summarise(d_min, z, valid).as_dict()
    assert s == {"metric": pytest.approx(77.0), "failures": 1, "close_calls": 2, "n": 2,
                 "success_rate": 0.5}


@given(d=st.floats(0.0, 50.0), e=st.floats(0.0, 50.0))
def test_eq9_never_rewards_coming_closer(d, e):
    z = zones(np.array([[1.0], [1.0]]), AvoidanceConfig())
    f = lane_metric(np.array([[min(d, e)], [max(d, e)]]), z, np.ones((2, 1), dtype=bool))
    assert f[0] >= f[1] - 1e-9
