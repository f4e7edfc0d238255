"""Row-wise reductions over the small track-slot axis K of (B, K) arrays.

numpy's reductions over a short last axis pay a per-row overhead (an ``any`` or ``min``
over (1500, 4) costs ~30 µs, a loop over the K columns ~5 µs). The fusion and guidance
hot paths run ~400 times per optimiser generation, so they use these instead. The module
sits beside both packages so that fusion never imports avoid (the flow is one way). Each
lane is reduced in slot order whatever B is, which keeps lane k of a batch equal to lane
k alone.
"""

from __future__ import annotations

import numpy as np


def any_k(m: np.ndarray) -> np.ndarray:
    """(B,) logical or over the last axis of a (B, K) bool array."""
    out = m[:, 0].copy()
    for k in range(1, m.shape[1]):
        out |= m[:, k]
    return out


def min_k(v: np.ndarray) -> np.ndarray:
    """(B,) minimum over the last axis of a (B, K) array."""
    out = v[:, 0].copy()
    for k in range(1, v.shape[1]):
        np.minimum(out, v[:, k], out=out)
    return out


def first_k(m: np.ndarray) -> np.ndarray:
    """(B,) index of the first True along the last axis of a (B, K) bool array (0 if none)."""
    out = np.zeros(m.shape[0], dtype=np.int64)
    for k in range(m.shape[1] - 1, 0, -1):
        out = np.where(m[:, k], k, out)
    return np.where(m[:, 0], 0, out)


def pick(a: np.ndarray, slot: np.ndarray) -> np.ndarray:
    """(B,) a[lane, slot[lane]] via a flat ``take`` (much cheaper than 2-D fancy indexing)."""
    b, k = a.shape
    return np.ascontiguousarray(a).ravel().take(np.arange(b) * k + slot)
