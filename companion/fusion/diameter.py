"""Obstacle diameter time filter (docs/model.md §3, Eq. 1 and Eq. 2; docs/maths.md (a) step 4).

Far objects show fewer, sparser LIDAR points, so a single scan under-measures the diameter;
a first-order filter lets the estimate grow towards the true size as the obstacle nears.
"""

from __future__ import annotations

import numpy as np


def diameter_gain(p: float, n: int) -> float:
    """G = 1 − (1 − p)^(1/n) (Eq. 2): n updates remove a fraction p of the initial error.

    G(0.99, 20) = 0.2057.
    """
    if not 0.0 < p < 1.0:
        raise ValueError(f"diameter fraction p must be in (0, 1), got {p!r}")
    if n < 1:
        raise ValueError(f"diameter cycles n must be >= 1, got {n!r}")
    return 1.0 - (1.0 - p) ** (1.0 / n)


def filter_diameter(d_prev: np.ndarray, known: np.ndarray, d_meas: np.ndarray,
                    gain: float) -> tuple[np.ndarray, np.ndarray]:
    """One step of Eq. 1, D_k = D_{k−1} + G (D_meas − D_{k−1}), element-wise.

    ``known`` marks entries that already hold an estimate; the first finite measurement
    initialises D_0 = D_meas. NaN measurements (no measurement, or a radar that cannot
    see size) leave the estimate unchanged. Returns ``(d, known)``.
    """
    has = np.isfinite(d_meas)
    with np.errstate(invalid="ignore"):
        stepped = np.where(known, d_prev + gain * (d_meas - d_prev), d_meas)
    return np.where(has, stepped, d_prev), known | has
