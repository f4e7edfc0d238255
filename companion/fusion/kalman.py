"""Linear constant-velocity Kalman filter in 2-D, state [x, vx, y, vy] (math.md §1).

One filter for both the LIDAR circle centres and the radar's converted measurements
(CMKF): the measurement is always a world-frame position with its own covariance R, passed
per update. Vectorised over any leading shape (lanes, track slots, ...).

Arrays are addressed element by element (``P[..., i, j]``) rather than by stacked matrix
products: for 4x4 and 2x2 blocks numpy's per-matrix overhead dominates, while each element
is one flat vector op over all lanes. Outputs are allocated "plane-major" (the batch axes
last in memory) and returned as views with the documented (..., 4) / (..., 4, 4) shapes,
so feeding them back in keeps every element plane contiguous. filterpy's ``KalmanFilter``
is the reference these functions are tested against.
"""

from __future__ import annotations

import numpy as np

#: State indices observed by H = [[1, 0, 0, 0], [0, 0, 1, 0]].
POS = (0, 2)
PROCESS_NOISE_MODELS: tuple[str, ...] = ("dwna", "cwna")


def cv_transition(dt: float) -> np.ndarray:
    """F = blkdiag([[1, dt], [0, 1]], [[1, dt], [0, 1]])."""
    F = np.eye(4)
    F[0, 1] = F[2, 3] = dt
    return F


def process_noise(dt: float, sigma_a: float, model: str = "dwna") -> np.ndarray:
    """Q for white-noise acceleration of std ``sigma_a`` (m/s²), per axis block.

    ``dwna``: σ_a²·[[dt⁴/4, dt³/2], [dt³/2, dt²]] (filterpy Q_discrete_white_noise).
    ``cwna``: q̃·[[dt³/3, dt²/2], [dt²/2, dt]] with q̃ = σ_a²·dt (math.md §1: same tuning).
    """
    var = sigma_a * sigma_a
    if model == "dwna":
        q = var * np.array([[dt**4 / 4.0, dt**3 / 2.0], [dt**3 / 2.0, dt**2]])
    elif model == "cwna":
        q = var * dt * np.array([[dt**3 / 3.0, dt**2 / 2.0], [dt**2 / 2.0, dt]])
    else:
        raise ValueError(f"unknown process noise model {model!r}; expected dwna or cwna")
    Q = np.zeros((4, 4))
    Q[:2, :2] = q
    Q[2:, 2:] = q
    return Q


def empty_state(shape: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Uninitialised x (shape + (4,)) and P (shape + (4, 4)), plane-major in memory."""
    n = len(shape)
    x = np.moveaxis(np.empty((4, *shape)), 0, n)
    P = np.moveaxis(np.empty((4, 4, *shape)), (0, 1), (n, n + 1))
    return x, P


def _left_multiply(F: np.ndarray, rows: list[np.ndarray]) -> list[np.ndarray]:
    """[Σ_l F[i, l] rows[l] for i]; zero entries skipped, unit entries not multiplied."""
    out = []
    for i in range(F.shape[0]):
        acc = None
        for l_, f in enumerate(F[i]):
            if f == 0.0:
                continue
            term = rows[l_] if f == 1.0 else f * rows[l_]
            acc = term if acc is None else acc + term
        out.append(np.zeros_like(rows[0]) if acc is None else acc)
    return out


def predict(x: np.ndarray, P: np.ndarray, F: np.ndarray,
            Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """x⁻ = F x, P⁻ = F P Fᵀ + Q for x (..., 4), P (..., 4, 4); F, Q (4, 4)."""
    shape = x.shape[:-1]
    xo, Po = empty_state(shape)
    for i, xi in enumerate(_left_multiply(F, [x[..., j] for j in range(4)])):
        xo[..., i] = xi
    # F P: rows of P are (..., 4) slabs; then (F P) Fᵀ acts on the columns.
    fp = _left_multiply(F, [P[..., j, :] for j in range(4)])
    cols = _left_multiply(F, [np.stack([fp[i][..., j] for i in range(4)], 0)
                              for j in range(4)])
    for j in range(4):
        for i in range(4):
            Po[..., i, j] = cols[j][i] + Q[i, j] if Q[i, j] != 0.0 else cols[j][i]
    return xo, Po


def innovation(x: np.ndarray, P: np.ndarray, z: np.ndarray,
               R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """y = z − H x (..., 2) and S = H P Hᵀ + R (..., 2, 2); inputs broadcast."""
    y0 = z[..., 0] - x[..., 0]
    y1 = z[..., 1] - x[..., 2]
    s00 = P[..., 0, 0] + R[..., 0, 0]
    s01 = P[..., 0, 2] + R[..., 0, 1]
    s10 = P[..., 2, 0] + R[..., 1, 0]
    s11 = P[..., 2, 2] + R[..., 1, 1]
    shape = np.broadcast_shapes(y0.shape, s00.shape)
    n = len(shape)
    y = np.moveaxis(np.empty((2, *shape)), 0, n)
    S = np.moveaxis(np.empty((2, 2, *shape)), (0, 1), (n, n + 1))
    y[..., 0], y[..., 1] = y0, y1
    S[..., 0, 0], S[..., 0, 1], S[..., 1, 0], S[..., 1, 1] = s00, s01, s10, s11
    return y, S


def mahalanobis2(y: np.ndarray, S: np.ndarray) -> np.ndarray:
    """yᵀ S⁻¹ y with the closed-form 2x2 inverse."""
    y0, y1 = y[..., 0], y[..., 1]
    s00, s01, s10, s11 = S[..., 0, 0], S[..., 0, 1], S[..., 1, 0], S[..., 1, 1]
    det = s00 * s11 - s01 * s10
    return (s11 * y0 * y0 - (s01 + s10) * y0 * y1 + s00 * y1 * y1) / det


def _joseph(x, P, z, R):
    """Joseph-form update on flat batches: x (..., 4), P (..., 4, 4), z (..., 2), R."""
    shape = x.shape[:-1]
    y0 = z[..., 0] - x[..., 0]
    y1 = z[..., 1] - x[..., 2]
    r00, r01, r10, r11 = R[..., 0, 0], R[..., 0, 1], R[..., 1, 0], R[..., 1, 1]
    s00 = P[..., 0, 0] + r00
    s01 = P[..., 0, 2] + r01
    s10 = P[..., 2, 0] + r10
    s11 = P[..., 2, 2] + r11
    det = s00 * s11 - s01 * s10
    i00, i01, i10, i11 = s11 / det, -s01 / det, -s10 / det, s00 / det
    # K = P Hᵀ S⁻¹: two gain columns, each (..., 4) as a list of planes.
    ph0 = [P[..., i, 0] for i in range(4)]
    ph1 = [P[..., i, 2] for i in range(4)]
    k0 = [ph0[i] * i00 + ph1[i] * i10 for i in range(4)]
    k1 = [ph0[i] * i01 + ph1[i] * i11 for i in range(4)]
    xo, Po = empty_state(shape)
    for i in range(4):
        xo[..., i] = x[..., i] + k0[i] * y0 + k1[i] * y1
    # Joseph: P = A P Aᵀ + K R Kᵀ with A = I − K H.
    # G = A P: G[i, j] = P[i, j] − K0[i] P[0, j] − K1[i] P[2, j].
    g = [[P[..., i, j] - k0[i] * P[..., 0, j] - k1[i] * P[..., 2, j] for j in range(4)]
         for i in range(4)]
    # (A P Aᵀ)[i, j] = G[i, j] − G[i, 0] K0[j] − G[i, 2] K1[j];
    # (K R Kᵀ)[i, j] = KR0[i] K0[j] + KR1[i] K1[j].
    for i in range(4):
        a0 = (k0[i] * r00 + k1[i] * r10) - g[i][0]
        a1 = (k0[i] * r01 + k1[i] * r11) - g[i][2]
        for j in range(4):
            Po[..., i, j] = g[i][j] + a0 * k0[j] + a1 * k1[j]
    return xo, Po


def update(x: np.ndarray, P: np.ndarray, z: np.ndarray, R: np.ndarray,
           mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Joseph-form measurement update with H = [[1,0,0,0],[0,0,1,0]].

    x (..., 4), P (..., 4, 4), z (..., 2), R (..., 2, 2). Where ``mask`` (...) is False the
    state is returned unchanged (and z, R there are not used, so they may be NaN). Only the
    masked entries are computed.
    """
    shape = x.shape[:-1]
    if mask is None:
        z = np.broadcast_to(z, (*shape, 2))
        R = np.broadcast_to(R, (*shape, 2, 2))
        return _joseph(x, P, z, R)
    mask = np.broadcast_to(np.asarray(mask, dtype=bool), shape)
    idx = np.nonzero(mask)
    xo, Po = empty_state(shape)
    xo[...] = x
    Po[...] = P
    if idx[0].size:
        z = np.broadcast_to(z, (*shape, 2))
        R = np.broadcast_to(R, (*shape, 2, 2))
        xs, Ps = _joseph(x[idx], P[idx], z[idx], R[idx])
        xo[idx] = xs
        Po[idx] = Ps
    return xo, Po
