"""The "weighted filter" of Gageik, Benz & Montenegro 2015 (model.md §5), as we read it.

Gageik et al.'s formulas are not public (only the abstract and the study's summary are,
math.md (c)). This module is OUR CONCRETE READING, math.md (c) [PROP], documented in
docs/fusion.md:

- every main sensor i that sees an associated obstacle gets a *differential norm*
  weight: how far its own change of the relative position, Δz_i = z_i,k − z_i,k−1,
  departs from the change the reference data predicts, (v̂_obs − v_uav)·Δt (ego velocity
  from the autopilot, obstacle velocity from its track), normalised by the noise of that
  difference: w = ‖Δz_i − (v̂_obs − v_uav)Δt‖ / √(σ²_i,k + σ²_i,k−1 + (σ_v Δt)²), with σ²
  the mean per-axis variance tr(R)/2 of each measurement;
- weights are smoothed, w̄_k = (1 − β) w̄_k−1 + β w_k;
- if the smoothed weights of the sensors present differ by at most τ, their positions are
  fused with inverse-weight coefficients; otherwise the sensor with the lowest weight (the
  most consistent with the reference) is selected and the rest rejected.

A sensor with no return this step has w = ∞ (it takes no part). A sensor that has no
weight yet (its first look at this track) only takes part when no sensor present has one.
"""

from __future__ import annotations

import numpy as np

#: Keeps 1/(w̄ + ε) finite for a perfectly consistent sensor.
WEIGHT_EPS = 1e-6


def differential_weight(dz: np.ndarray, v_rel: np.ndarray, dt: np.ndarray,
                        var_now: np.ndarray, var_prev: np.ndarray,
                        sigma_ref_v: float) -> np.ndarray:
    """σ-normalised differential norm of a sensor against the reference data.

    dz (..., 2) change of the sensor's relative measurement over dt (...); v_rel (..., 2)
    reference relative velocity v̂_obs − v_uav; var_now/var_prev (...) the two
    measurements' per-axis variances; sigma_ref_v the reference velocity's σ (m/s).
    """
    e0 = dz[..., 0] - v_rel[..., 0] * dt
    e1 = dz[..., 1] - v_rel[..., 1] * dt
    ref = sigma_ref_v * dt
    return np.hypot(e0, e1) / np.sqrt(var_now + var_prev + ref * ref)


def smooth_weight(prev: np.ndarray, w: np.ndarray, beta: float) -> np.ndarray:
    """w̄_k = (1 − β) w̄_k−1 + β w_k; the first weight (prev NaN) is taken as is."""
    return np.where(np.isnan(prev), w, (1.0 - beta) * prev + beta * w)


def fusion_coefficients(wbar: np.ndarray, present: np.ndarray, tau: float) -> np.ndarray:
    """(..., S) convex coefficients over the sensors (last axis): fuse or select.

    All-zero where no sensor is present.
    """
    judged = present & np.isfinite(wbar)
    any_judged = judged.any(axis=-1, keepdims=True)
    w = np.where(any_judged, np.where(judged, wbar, np.inf), np.where(present, 0.0, np.inf))
    finite = np.isfinite(w)
    wmin = w.min(axis=-1)
    wmax = np.where(finite, w, -np.inf).max(axis=-1)
    with np.errstate(invalid="ignore"):
        blend = (wmax - wmin) <= tau
    inverse = np.where(finite, 1.0 / (np.where(finite, w, 0.0) + WEIGHT_EPS), 0.0)
    best = np.argmin(w, axis=-1)
    select = np.arange(w.shape[-1]) == best[..., None]
    a = np.where(blend[..., None], inverse, np.where(finite, select, False).astype(float))
    total = a.sum(axis=-1, keepdims=True)
    return np.where(total > 0.0, a / np.where(total > 0.0, total, 1.0), 0.0)


def fuse(z: np.ndarray, R: np.ndarray, diameter: np.ndarray,
         a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Combine per-sensor measurements with coefficients ``a`` (..., S) from above.

    z (..., S, 2), R (..., S, 2, 2), diameter (..., S) NaN = unknown. Errors of different
    sensors are independent, so R_f = Σ a_i² R_i. The diameter is the a-weighted mean of
    the sensors that measured one (NaN if none did).
    """
    zf = (a[..., None] * z).sum(axis=-2)
    Rf = ((a * a)[..., None, None] * R).sum(axis=-3)
    known = np.isfinite(diameter) & (a > 0.0)
    ad = np.where(known, a, 0.0)
    total = ad.sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        Df = np.where(total > 0.0, (ad * np.where(known, diameter, 0.0)).sum(axis=-1) / total,
                      np.nan)
    return zf, Rf, Df
