"""Polar-to-Cartesian conversions: docs/maths.md (b) test vectors, Monte Carlo, SPD property."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.fusion.conversions import clamp_spd, polar_to_cartesian
from companion.geometry import sigma_bearing, sigma_range

R_M, ALPHA, SR, SA = 50.0, math.radians(30.0), 0.5, math.radians(3.0)


@pytest.mark.parametrize("method, expected", [
    ("unbiased", (1.9171, -2.8398, 5.1962)),
    ("standard", (1.9010, -2.8596, 5.2029)),
    ("debiased", (1.9121, -2.8327, 5.1831)),
])
def test_math_md_test_vectors(method, expected):
    _, R = polar_to_cartesian(R_M, ALPHA, SR, SA, method)
    assert (round(R[0, 0], 4), round(R[0, 1], 4), round(R[1, 1], 4)) == expected
    assert R[0, 1] == R[1, 0]


def test_unbiased_position_matches_math_md():
    z, _ = polar_to_cartesian(R_M, ALPHA, SR, SA, "unbiased")
    np.testing.assert_allclose(z, [43.3607, 25.0343], atol=5e-5)


def test_unbiased_covariance_monte_carlo():
    """Noisy looks at a fixed true point: the sample covariance of z_u − z_true ≈ R_u (1 %)."""
    rng = np.random.default_rng(20260101)
    n = 2_000_000
    r_m = R_M + rng.normal(0.0, SR, n)
    a_m = ALPHA + rng.normal(0.0, SA, n)
    z_true = np.array([R_M * math.cos(ALPHA), R_M * math.sin(ALPHA)])
    z_u, _ = polar_to_cartesian(r_m, a_m, SR, SA, "unbiased")
    e = z_u - z_true
    _, R_u = polar_to_cartesian(R_M, ALPHA, SR, SA, "unbiased")
    np.testing.assert_allclose(np.cov(e.T), R_u, rtol=0.01)
    # Mo's conversion removes the bias of the raw one (docs/maths.md: −1e-3 m against −0.060 m).
    assert abs(e[:, 0].mean()) < 0.005
    z_raw, _ = polar_to_cartesian(r_m, a_m, SR, SA, "standard")
    assert (z_raw[:, 0] - z_true[0]).mean() == pytest.approx(-0.060, abs=0.005)


def test_identity_method():
    z, R = polar_to_cartesian(np.array([10.0, 20.0]), np.array([0.0, 0.5]), SR, SA, "identity")
    np.testing.assert_allclose(z[1], [20 * math.cos(0.5), 20 * math.sin(0.5)])
    np.testing.assert_array_equal(R, np.broadcast_to(np.eye(2), (2, 2, 2)))


def test_unknown_method_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown conversion"):
        polar_to_cartesian(1.0, 0.0, 0.1, 0.1, "magic")


def test_nan_range_gives_nan():
    z, R = polar_to_cartesian(np.array([np.nan, 5.0]), 0.0, SR, SA, "unbiased")
    assert np.isnan(z[0]).all() and np.isfinite(z[1]).all() and np.isfinite(R[1]).all()


def test_clamp_raises_small_eigenvalues_only():
    a, b, c = clamp_spd(np.array([1.0, 1.0, 2.0]), np.array([1.0, 0.0, 0.0]),
                        np.array([1.0, -3.0, 3.0]))
    for i, lo in enumerate((1e-9, 1e-9, 2.0)):
        ev = np.linalg.eigvalsh(np.array([[a[i], b[i]], [b[i], c[i]]]))
        assert ev.min() == pytest.approx(lo, rel=1e-6, abs=1e-12)
    assert (a[2], b[2], c[2]) == (2.0, 0.0, 3.0)  # already SPD: untouched


def test_noise_rule_of_thumb():
    assert sigma_range(0.2) == pytest.approx(0.0667, abs=1e-4)
    assert sigma_bearing(0.2, 100.0) == pytest.approx(math.atan(0.2 / 50.0) / 3.0)


@settings(max_examples=200, deadline=None)
@given(st.floats(0.0, 2000.0), st.floats(-math.pi, math.pi), st.floats(0.0, 5.0),
       st.floats(0.0, 0.5), st.sampled_from(["unbiased", "standard", "debiased"]))
def test_converted_covariance_is_spd(r, a, sr, sa, method):
    _, R = polar_to_cartesian(r, a, sr, sa, method)
    assert R[0, 1] == R[1, 0]
    assert np.linalg.eigvalsh(R).min() >= 1e-9 * (1 - 1e-6) - 1e-12 * np.abs(R).max()
