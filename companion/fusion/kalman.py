"""Linear constant-velocity Kalman filter in 2-D, state [x, vx, y, vy] (docs/maths.md §1).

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

from typing import NamedTuple

import numpy as np

#: State indices observed by H = [[1, 0, 0, 0], [0, 0, 1, 0]].
POS = (0, 2)
#: The upper triangle (i <= j) of a 4x4 covariance; the lower one is its mirror.
UPPER = tuple((i, j) for i in range(4) for j in range(i, 4))


def cv_transition(dt: float) -> np.ndarray:
    """F = blkdiag([[1, dt], [0, 1]], [[1, dt], [0, 1]])."""
    F = np.eye(4)
    F[0, 1] = F[2, 3] = dt
    return F


def process_noise(dt: float, sigma_a: float, model: str = "dwna") -> np.ndarray:
    """Q for white-noise acceleration of std ``sigma_a`` (m/s²), per axis block.

    ``dwna``: σ_a²·[[dt⁴/4, dt³/2], [dt³/2, dt²]] (filterpy Q_discrete_white_noise).
    ``cwna``: q̃·[[dt³/3, dt²/2], [dt²/2, dt]] with q̃ = σ_a²·dt (docs/maths.md §1: same tuning).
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
    return from_planes(np.empty((4, *shape)), np.empty((4, 4, *shape)))


def as_planes(x: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Views X (4, ...) and P (4, 4, ...) of x (..., 4), P (..., 4, 4): X[i] is element i.

    For plane-major storage (what every function here returns) the planes are contiguous.
    """
    n = x.ndim - 1  # transpose with the axes moveaxis would pick: the same views, cheaper
    return x.transpose(n, *range(n)), P.transpose(n, n + 1, *range(n))


def from_planes(X: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The documented (..., 4) / (..., 4, 4) views of plane stacks X (4, ...), P (4, 4, ...)."""
    n = X.ndim - 1
    return X.transpose(*range(1, n + 1), 0), P.transpose(*range(2, n + 2), 0, 1)


def _combine(coeffs: list[float], planes) -> np.ndarray:
    """Σ_l coeffs[l] planes(l); zero coefficients skipped, unit ones not multiplied.

    ``planes`` is a callable l -> plane, so planes whose coefficient is zero are never built.
    """
    acc = None
    for l_, f in enumerate(coeffs):
        if f == 0.0:
            continue
        term = planes(l_) if f == 1.0 else f * planes(l_)
        acc = term if acc is None else acc + term
    return np.zeros_like(planes(0)) if acc is None else acc


def _upper_views(P: np.ndarray) -> list[list[np.ndarray]]:
    """[i][j] -> the plane P[min(i, j), max(i, j)]: a covariance read from its upper triangle,
    the 16 views made once instead of at every use."""
    return [[P[min(i, j), max(i, j)] for j in range(4)] for i in range(4)]


def predict_planes(X: np.ndarray, P: np.ndarray, F: np.ndarray,
                   Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """x⁻ = F x, P⁻ = F P Fᵀ + Q on plane stacks X (4, ...), P (4, 4, ...); F, Q (4, 4).

    Returns new plane stacks. Element by element, so the zero and unit entries of F (CV:
    12 of 16) cost nothing. P and Q are covariances: the upper triangle of F P Fᵀ + Q is
    computed (from P's upper triangle) and mirrored, and (F P)[i, l] is only formed where
    that triangle needs it.
    """
    Xo = np.empty(X.shape)
    Po = np.empty(P.shape)
    f, q = F.tolist(), Q.tolist()  # Python floats: same products, no numpy scalar overhead
    for i in range(4):
        Xo[i] = _combine(f[i], lambda l_: X[l_])
    fp: dict[tuple[int, int], np.ndarray] = {}
    Pu = _upper_views(P)

    def fp_at(i, n):  # (F P)[i, n]
        if (i, n) not in fp:
            fp[i, n] = _combine(f[i], lambda l_: Pu[l_][n])
        return fp[i, n]

    for i, j in UPPER:
        v = _combine(f[j], lambda n, i=i: fp_at(i, n))
        if q[i][j] != 0.0:
            np.add(v, q[i][j], out=Po[i, j])
        else:
            Po[i, j] = v
        if j != i:
            Po[j, i] = Po[i, j]
    return Xo, Po


def mahalanobis2_planes(y0, y1, s00, s01, s10, s11) -> np.ndarray:
    """yᵀ S⁻¹ y for an innovation y = (y0, y1), S = [[s00, s01], [s10, s11]] given as element
    planes (any broadcasting shapes), with the closed-form 2x2 inverse."""
    det = s00 * s11 - s01 * s10
    return (s11 * y0 * y0 - (s01 + s10) * y0 * y1 + s00 * y1 * y1) / det


class Measurement(NamedTuple):
    """A world-frame position measurement z with its covariance R, as element planes.

    Any broadcasting shapes (one plane per element instead of (..., 2) / (..., 2, 2)
    stacks, so every use is a flat vector op). R need not be read as symmetric: r01 and
    r10 are kept apart as given.
    """

    z0: np.ndarray
    z1: np.ndarray
    r00: np.ndarray
    r01: np.ndarray
    r10: np.ndarray
    r11: np.ndarray


def joseph_planes(X: np.ndarray, P: np.ndarray, m: Measurement,
                  mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Joseph-form update on plane stacks X (4, ...), P (4, 4, ...) with the measurement ``m``.

    Returns new plane stacks. Every element is one flat vector op over all lanes and slots.
    P is a covariance, so only its upper triangle is read and the result's upper triangle
    is computed and mirrored (10 of 16 elements). Where ``mask`` is False the gain is set to
    zero, which returns X and P there exactly (x + 0 = x) at the cost of 4 selects instead
    of selecting all 20 output planes; z and R there only need to be finite.
    """
    p = _upper_views(P)
    y0 = m.z0 - X[0]
    y1 = m.z1 - X[2]
    s00 = P[0, 0] + m.r00
    s01 = P[0, 2] + m.r01
    s10 = P[0, 2] + m.r10
    s11 = P[2, 2] + m.r11
    det = s00 * s11 - s01 * s10
    i00, i01, i10, i11 = s11 / det, -s01 / det, -s10 / det, s00 / det
    if mask is not None:
        i00, i01, i10, i11 = (np.where(mask, v, 0.0) for v in (i00, i01, i10, i11))
    # K = P Hᵀ S⁻¹: two gain columns, each a list of 4 planes.
    k0 = [p[i][0] * i00 + p[i][2] * i10 for i in range(4)]
    k1 = [p[i][0] * i01 + p[i][2] * i11 for i in range(4)]
    Xo = np.empty(np.broadcast_shapes(X.shape, (4, *np.shape(y0))))
    Po = np.empty((4, *Xo.shape))
    for i in range(4):
        Xo[i] = X[i] + k0[i] * y0 + k1[i] * y1
    # Joseph: P = A P Aᵀ + K R Kᵀ with A = I − K H, expanded with C = P Hᵀ:
    # P = P − K Cᵀ − C Kᵀ + K S Kᵀ = P − K Cᵀ + a Kᵀ with a = K S − C (4x2). a vanishes
    # for the optimal gain in exact arithmetic; keeping it is what makes this Joseph.
    a0 = [k0[i] * s00 + k1[i] * s10 - p[i][0] for i in range(4)]
    a1 = [k0[i] * s01 + k1[i] * s11 - p[i][2] for i in range(4)]
    for i, j in UPPER:
        Po[i, j] = (p[i][j] - k0[i] * p[0][j] - k1[i] * p[2][j]
                    + a0[i] * k0[j] + a1[i] * k1[j])
        if j != i:
            Po[j, i] = Po[i, j]
    return Xo, Po


def update_planes(X: np.ndarray, P: np.ndarray, m: Measurement,
                  mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The measurement update (Joseph form, H = [[1,0,0,0],[0,0,1,0]]) on plane stacks.

    Where ``mask`` is False X, P are kept exactly. The planes of ``m`` have the mask's
    shape and only need to be finite where it is False. When most entries are updated
    (the tracker's usual case) every entry is computed with a zero gain where the mask is
    False; when few are, only those are gathered and computed.
    """
    idx = np.flatnonzero(mask)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        if 2 * idx.size > mask.size:
            return joseph_planes(X, P, m, mask)
        Xo, Po = np.array(X), np.array(P)
        if idx.size:
            def sub(a):
                return np.ravel(a).take(idx)

            Xj, Pj = joseph_planes(
                np.stack([sub(X[i]) for i in range(4)]),
                np.stack([np.stack([sub(P[i, j]) for j in range(4)]) for i in range(4)]),
                Measurement(*[sub(v) for v in m]))
            Xo.reshape(4, -1)[:, idx] = Xj
            Po.reshape(16, -1)[:, idx] = Pj.reshape(16, -1)
    return Xo, Po
