"""The CV Kalman filter against filterpy's KalmanFilter (the reference, docs/architecture.md)."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.common import Q_continuous_white_noise, Q_discrete_white_noise
from filterpy.kalman import KalmanFilter
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.fusion import kalman
from companion.fusion.conversions import polar_to_cartesian

H = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0]])


def _reference_q(dt: float, sigma_a: float, model: str) -> np.ndarray:
    if model == "dwna":
        return Q_discrete_white_noise(dim=2, dt=dt, var=sigma_a**2, block_size=2,
                                      order_by_dim=True)
    return Q_continuous_white_noise(dim=2, dt=dt, spectral_density=sigma_a**2 * dt,
                                    block_size=2, order_by_dim=True)


@pytest.mark.parametrize("model", ["dwna", "cwna"])
def test_process_noise_matches_filterpy(model):
    for dt in (0.01, 0.1, 0.7):
        np.testing.assert_allclose(kalman.process_noise(dt, 1.7, model),
                                   _reference_q(dt, 1.7, model), rtol=0, atol=1e-15)


def _predict(x, P, dt, model):
    """The production predictor's arithmetic on (..., 4) / (..., 4, 4) arrays."""
    X, Pp = kalman.predict_planes(*kalman.as_planes(x, P), kalman.cv_transition(dt),
                                  kalman.process_noise(dt, 2.0, model))
    return kalman.from_planes(X, Pp)


def _update(x, P, z, R, mask=None):
    """The production update (``update_planes``) on (..., 4) / (..., 4, 4) arrays."""
    m = kalman.Measurement(z[..., 0], z[..., 1], R[..., 0, 0], R[..., 0, 1], R[..., 1, 0],
                           R[..., 1, 1])
    mask = np.ones(x.shape[:-1], bool) if mask is None else mask
    return kalman.from_planes(*kalman.update_planes(*kalman.as_planes(x, P), m, mask))


def _run_pair(rng, model: str, cmkf: bool, steps: int = 60):
    kf = KalmanFilter(dim_x=4, dim_z=2)
    kf.H = H
    kf.x = rng.normal(0, 10, 4)
    A = rng.normal(size=(4, 4))
    kf.P = A @ A.T + 4 * np.eye(4)
    x, P = kf.x.copy()[None], kf.P.copy()[None]
    R_fixed = np.array([[0.3, 0.05], [0.05, 0.2]])
    for _ in range(steps):
        if rng.random() < 0.5:
            dt = float(rng.uniform(0.005, 0.5))
            kf.F = kalman.cv_transition(dt)
            kf.Q = _reference_q(dt, 2.0, model)
            kf.predict()
            x, P = _predict(x, P, dt, model)
        else:
            if cmkf:
                zc, R = polar_to_cartesian(rng.uniform(5, 120), rng.uniform(-0.5, 0.5), 0.07,
                                           0.01, "unbiased")
                z = zc + kf.x[[0, 2]]
            else:
                z, R = kf.x[[0, 2]] + rng.normal(0, 1, 2), R_fixed
            kf.update(z, R=R)
            x, P = _update(x, P, z[None], R[None])
        np.testing.assert_allclose(x[0], kf.x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(P[0], kf.P, rtol=0, atol=1e-9)


@pytest.mark.parametrize("model", ["dwna", "cwna"])
def test_cv_filter_matches_filterpy(model):
    _run_pair(np.random.default_rng(11), model, cmkf=False)


def test_cmkf_per_update_r_matches_filterpy():
    _run_pair(np.random.default_rng(12), "dwna", cmkf=True)


def test_masked_update_leaves_unmasked_slots_unchanged():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(5, 3, 4))
    P = np.broadcast_to(np.eye(4) * 2.0, (5, 3, 4, 4)).copy()
    z = rng.normal(size=(5, 3, 2))
    z[0, 0] = 1e6  # masked-out entries may hold any finite garbage
    R = np.broadcast_to(np.eye(2) * 0.5, (5, 3, 2, 2))
    mask = rng.random((5, 3)) < 0.5
    mask[0, 0] = False
    xu, Pu = _update(x, P, z, R, mask)
    full_x, full_P = _update(x, P, z, R)
    np.testing.assert_array_equal(xu[~mask], x[~mask])
    np.testing.assert_array_equal(Pu[~mask], P[~mask])
    np.testing.assert_allclose(xu[mask], full_x[mask], atol=1e-12)
    np.testing.assert_allclose(Pu[mask], full_P[mask], atol=1e-12)
    assert np.all(Pu[mask][:, 0, 0] < 2.0)  # the update did shrink P where it applied


def test_mahalanobis_distance():
    # y = z − H x = (2, −2), S = H P Hᵀ + R = diag(2, 4): d² = 4/2 + 4/4
    assert kalman.mahalanobis2_planes(2.0, -2.0, 2.0, 0.0, 0.0, 4.0) == pytest.approx(3.0)
    # a correlated S: d² = yᵀ S⁻¹ y against numpy's inverse
    y, S = np.array([1.5, -0.5]), np.array([[2.0, 0.7], [0.7, 1.0]])
    assert kalman.mahalanobis2_planes(*y, *S.ravel()) == pytest.approx(y @ np.linalg.inv(S) @ y)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.booleans(), st.floats(0.001, 2.0), st.floats(-200, 200),
                          st.floats(-200, 200), st.floats(1e-4, 50.0), st.floats(-0.99, 0.99),
                          st.floats(1e-4, 50.0)), min_size=1, max_size=30),
       st.sampled_from(["dwna", "cwna"]))
def test_covariance_stays_symmetric_positive_definite(ops, model):
    x = np.zeros((1, 4))
    P = np.eye(4)[None] * 100.0
    for is_predict, dt, zx, zy, r1, rho, r2 in ops:
        if is_predict:
            x, P = _predict(x, P, dt, model)
        else:
            off = rho * np.sqrt(r1 * r2)
            R = np.array([[[r1, off], [off, r2]]])
            x, P = _update(x, P, np.array([[zx, zy]]), R)
        Pm = P[0]
        np.testing.assert_allclose(Pm, Pm.T, rtol=1e-9, atol=1e-9 * np.abs(Pm).max())
        assert np.linalg.eigvalsh(0.5 * (Pm + Pm.T)).min() > 0.0
