"""The trajectory figures' geometry: the distance to the global path and the rejoin mark."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from sitl.fastsim.plots import REJOIN_M, path_distance, rejoin_index

DOGLEG = np.array([[0.0, 0.0], [100.0, 0.0], [200.0, 100.0]])


def test_the_distance_to_the_path_is_to_the_nearest_segment_not_its_line() -> None:
    pts = np.array([[50.0, 3.0], [-4.0, 3.0], [150.0, 50.0], [100.0, -5.0]])
    assert np.allclose(path_distance(pts, DOGLEG), [3.0, 5.0, 0.0, 5.0])


@given(st.floats(0.0, 1.0), st.floats(-20.0, 20.0))
def test_a_point_offset_across_the_first_leg_is_that_far_from_the_path(s: float,
                                                                      off: float) -> None:
    d = path_distance(np.array([[50.0 * s, off]]), DOGLEG)[0]
    assert np.isclose(d, abs(off), atol=1e-9)


def test_the_rejoin_is_the_first_sample_back_on_the_path_after_the_last_engagement() -> None:
    y = np.array([0.0, 0.0, 4.0, 8.0, 6.0, 3.0, 0.5 * REJOIN_M, 0.0, 5.0])
    traj = np.column_stack([np.arange(9) * 10.0, y])
    engaged = np.array([False, True, True, True, False, False, False, False, False])
    assert rejoin_index(traj, engaged, DOGLEG) == 6
    assert rejoin_index(traj, np.zeros(9, dtype=bool), DOGLEG) is None
    assert rejoin_index(traj[:6], engaged[:6], DOGLEG) is None  # not back by the end
