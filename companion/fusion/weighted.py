"""The "weighted filter" of Gageik, Benz & Montenegro 2015 (docs/model.md §5), as we read it.

Gageik et al.'s formulas are not public (only the abstract and the study's summary are,
docs/maths.md (c)). This module is OUR CONCRETE READING, docs/maths.md (c) [PROP], documented in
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

from companion.fusion.detections import DetectionPlanes

#: Keeps 1/(w̄ + ε) finite for a perfectly consistent sensor.
WEIGHT_EPS = 1e-6


def differential_weight_planes(dz0, dz1, v0, v1, dt, var_now, var_prev,
                               sigma_ref_v: float) -> np.ndarray:
    """σ-normalised differential norm of a sensor against the reference data.

    (dz0, dz1) the change of the sensor's relative measurement over dt; (v0, v1) the
    reference relative velocity v̂_obs − v_uav; var_now/var_prev the two measurements'
    per-axis variances; sigma_ref_v the reference velocity's σ (m/s). All element planes
    of broadcasting shapes.
    """
    e0 = dz0 - v0 * dt
    e1 = dz1 - v1 * dt
    ref = sigma_ref_v * dt
    # sqrt of the sum of squares, not np.hypot: hypot is ~10x slower per element and these
    # differences are metres, far from overflow.
    return np.sqrt((e0 * e0 + e1 * e1) / (var_now + var_prev + ref * ref))


def smooth_weight(prev: np.ndarray, w: np.ndarray, beta: float) -> np.ndarray:
    """w̄_k = (1 − β) w̄_k−1 + β w_k; the first weight (prev NaN) is taken as is."""
    return np.where(np.isnan(prev), w, (1.0 - beta) * prev + beta * w)


def sensor_coefficients(wbar: np.ndarray, present: np.ndarray, tau: float) -> np.ndarray:
    """(S, ...) convex coefficients over the sensors (axis 0): fuse or select.

    wbar, present (S, ...); all-zero where no sensor is present. The tracker keeps its
    per-sensor arrays sensor-major, so every step here is a flat vector op (or a reduction
    over the leading axis, which numpy does as vector ops) instead of a reduction over a
    short last axis. Ties in the selection go to the lowest sensor index.
    """
    judged = present & np.isfinite(wbar)
    any_judged = judged.any(axis=0)
    w = np.where(any_judged, np.where(judged, wbar, np.inf), np.where(present, 0.0, np.inf))
    finite = np.isfinite(w)
    wmin = w.min(axis=0)
    wmax = np.where(finite, w, -np.inf).max(axis=0)
    with np.errstate(invalid="ignore"):
        blend = (wmax - wmin) <= tau
    inverse = np.where(finite, 1.0 / (np.where(finite, w, 0.0) + WEIGHT_EPS), 0.0)
    # The first sensor holding the minimum (argmin's rule) is the selected one.
    select = np.zeros(w.shape)
    unseen = np.ones(wmin.shape, bool)
    for s in range(w.shape[0]):
        hit = unseen & (w[s] == wmin) & finite[s]
        select[s] = hit
        unseen &= ~hit
    a = np.where(blend, inverse, select)
    total = a.sum(axis=0)
    return np.where(total > 0.0, a / np.where(total > 0.0, total, 1.0), 0.0)


def fuse_planes(m: DetectionPlanes, a: np.ndarray) -> DetectionPlanes:
    """Combine per-sensor measurements ``m`` (sensor-major planes (S, ...)) with the
    coefficients ``a`` (S, ...) from ``sensor_coefficients``: one fused measurement (...).

    Errors of different sensors are independent, so R_f = Σ a_i² R_i. The diameter is the
    a-weighted mean of the sensors that measured one (NaN if none did). Sums run over the
    sensors in index order, as numpy's reductions do.
    """
    a2 = a * a
    known = np.isfinite(m.diameter) & (a > 0.0)
    ad = np.where(known, a, 0.0)
    total = ad.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        diameter = np.where(total > 0.0, (ad * np.where(known, m.diameter, 0.0)).sum(axis=0)
                            / total, np.nan)
    return DetectionPlanes((a * m.z0).sum(axis=0), (a * m.z1).sum(axis=0),
                           (a2 * m.r00).sum(axis=0), (a2 * m.r01).sum(axis=0),
                           (a2 * m.r10).sum(axis=0), (a2 * m.r11).sum(axis=0), diameter)
