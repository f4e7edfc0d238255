"""Polar (range, bearing) to Cartesian measurement with its covariance (docs/maths.md (b)).

The radar's CMKF feeds a *linear* Kalman update with a converted position and a covariance
that changes with every measurement. Which conversion is used is the study's experiment E2,
so all of them live behind one switch:

- ``unbiased``: Mo, Song, Zhou, Sun & Bar-Shalom 1998, Eq. 5 and the
  measurement-conditioned covariance Eq. 7a-c (the study's choice);
- ``standard``: the linearised conversion (BLK 2001 §10.4.3), also used for LIDAR points;
- ``debiased``: Lerro & Bar-Shalom 1993, additive debiasing, Eqs. 12-14;
- ``identity``: the standard position with R = I, the study's control case.

Every array of any leading shape is converted element-wise (NaN in, NaN out). R is
symmetrised and its eigenvalues clamped to >= 1e-9 so a Kalman update never sees a
singular or indefinite innovation covariance.
"""

from __future__ import annotations

import numpy as np

METHODS: tuple[str, ...] = ("unbiased", "standard", "debiased", "identity")
MIN_EIGENVALUE = 1e-9


def stack2x2(r11: np.ndarray, r12: np.ndarray, r21: np.ndarray,
             r22: np.ndarray) -> np.ndarray:
    """Assemble (..., 2, 2) from four equal-shape planes."""
    out = np.empty((*np.shape(r11), 2, 2))
    out[..., 0, 0] = r11
    out[..., 0, 1] = r12
    out[..., 1, 0] = r21
    out[..., 1, 1] = r22
    return out


def clamp_spd(r11: np.ndarray, r12: np.ndarray,
              r22: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Clamp the eigenvalues of the symmetric 2x2 [[r11, r12], [r12, r22]] to >= 1e-9.

    Closed form (no np.linalg): R = l1 P1 + l2 P2 with spectral projectors
    P1 = (l2 I - R)/(l2 - l1), P2 = (R - l1 I)/(l2 - l1). Entries that are already SPD
    are returned bit-for-bit unchanged.
    """
    with np.errstate(invalid="ignore", divide="ignore"):
        m = 0.5 * (r11 + r22)
        d = 0.5 * (r11 - r22)
        h = np.sqrt(d * d + r12 * r12)  # hypot is ~5x slower and overflow is no concern here
        l1 = m - h
        bad = l1 < MIN_EIGENVALUE
        if not np.any(bad):
            return r11, r12, r22
        l2 = m + h
        c1 = np.maximum(l1, MIN_EIGENVALUE)
        c2 = np.maximum(l2, MIN_EIGENVALUE)
        gap = l2 - l1
        distinct = gap > 0
        safe = np.where(distinct, gap, 1.0)
        # c1 P1 + c2 P2 written out; equal eigenvalues (R = m I) give c1 I.
        a11 = np.where(distinct, (c1 * (l2 - r11) + c2 * (r11 - l1)) / safe, c1)
        a22 = np.where(distinct, (c1 * (l2 - r22) + c2 * (r22 - l1)) / safe, c1)
        a12 = np.where(distinct, (c2 - c1) * r12 / safe, 0.0)
    return (np.where(bad, a11, r11), np.where(bad, a12, r12), np.where(bad, a22, r22))


def _standard(r, c, s, var_r, var_a):
    r2 = r * r
    return (var_r * c * c + r2 * var_a * s * s, (var_r - r2 * var_a) * s * c,
            var_r * s * s + r2 * var_a * c * c)


def _unbiased(r, c, s, var_r, var_a):
    """Mo et al. 1998 Eq. 7a-c (2-D: lambda' = lambda**4 = exp(-2 var_a)).

    R11 = k c² + h (1 + λ' cos 2α), R12 = k c s + h λ' sin 2α, R22 = k s² + h (1 − λ' cos 2α)
    with k = (λ⁻² − 2) r² and h = (r² + σ_r²)/2, written with shared terms (fewer passes).
    """
    lam2_inv = np.exp(var_a)  # lambda**-2
    lam_p = np.exp(-2.0 * var_a)
    r2 = r * r
    cc, ss, cs = c * c, s * s, c * s
    half = 0.5 * (r2 + var_r)
    k = (lam2_inv - 2.0) * r2
    hl = half * lam_p
    d = hl * (cc - ss)
    return (k * cc + half + d, (k + 2.0 * hl) * cs, k * ss + half - d)


def _debiased(r, c, s, var_r, var_a):
    """Lerro & Bar-Shalom 1993 Eqs. 13a-c."""
    e2 = np.exp(-2.0 * var_a)
    ch2, ch1 = np.cosh(2.0 * var_a), np.cosh(var_a)
    sh2, sh1 = np.sinh(2.0 * var_a), np.sinh(var_a)
    r2 = r * r
    cc, ss = c * c, s * s
    r11 = (r2 * e2 * (cc * (ch2 - ch1) + ss * (sh2 - sh1))
           + var_r * e2 * (cc * (2.0 * ch2 - ch1) + ss * (2.0 * sh2 - sh1)))
    r22 = (r2 * e2 * (ss * (ch2 - ch1) + cc * (sh2 - sh1))
           + var_r * e2 * (ss * (2.0 * ch2 - ch1) + cc * (2.0 * sh2 - sh1)))
    r12 = s * c * np.exp(-4.0 * var_a) * (var_r + (r2 + var_r) * (1.0 - np.exp(var_a)))
    return r11, r12, r22


def polar_to_cartesian(r: np.ndarray, a: np.ndarray, sigma_r: float, sigma_a: float,
                       method: str = "unbiased") -> tuple[np.ndarray, np.ndarray]:
    """Convert range ``r`` (m) and bearing ``a`` (rad, CCW) to ``(z (..., 2), R (..., 2, 2))``.

    ``r`` and ``a`` broadcast against each other; NaN ranges give NaN outputs.
    """
    x, y, r11, r12, r22 = polar_planes(r, a, sigma_r, sigma_a, method)
    z = np.empty((*x.shape, 2))
    z[..., 0] = x
    z[..., 1] = y
    return z, stack2x2(r11, r12, r12, r22)


def polar_planes(r: np.ndarray, a: np.ndarray, sigma_r: float, sigma_a: float,
                 method: str = "unbiased") -> tuple[np.ndarray, ...]:
    """``polar_to_cartesian`` as separate planes ``(x, y, R11, R12, R22)`` (R symmetric).

    The fusion hot path works on planes (one flat vector op per element) and writes them
    straight into its own plane-major detection arrays, so it calls this directly.
    """
    if method not in METHODS:
        raise ValueError(f"unknown conversion {method!r}; expected one of {', '.join(METHODS)}")
    if not (sigma_r >= 0.0 and sigma_a >= 0.0):
        raise ValueError(f"sigmas must be >= 0, got sigma_r={sigma_r!r}, sigma_a={sigma_a!r}")
    r, a = np.broadcast_arrays(np.asarray(r, dtype=float), np.asarray(a, dtype=float))
    c, s = np.cos(a), np.sin(a)
    var_r, var_a = float(sigma_r) ** 2, float(sigma_a) ** 2
    if method == "unbiased":
        k = np.exp(0.5 * var_a)
    elif method == "debiased":
        k = 1.0 - (np.exp(-var_a) - np.exp(-0.5 * var_a))  # x_d = r c - mu_x
    else:
        k = None
    rc, rs = (r * c, r * s) if k is None else (k * r * c, k * r * s)
    if method == "identity":
        return rc, rs, np.ones(r.shape), np.zeros(r.shape), np.ones(r.shape)
    r11, r12, r22 = {"unbiased": _unbiased, "standard": _standard,
                     "debiased": _debiased}[method](r, c, s, var_r, var_a)
    return (rc, rs, *clamp_spd(r11, r12, r22))
