"""Datasheet accuracy to Gaussian sigma (math.md §0, model.md §2).

A datasheet "accuracy ±A" is read as 3σ (99.73 % of a Gaussian lies within ±3σ), and a
lateral accuracy is turned into a bearing σ at half the sensor's range, once per sensor,
so that the σ used by the filters is a constant. This module is the single place that
rule lives: ``companion.config.SensorConfig`` and the simulators call it.
"""

from __future__ import annotations

import math

#: Number of standard deviations a datasheet accuracy stands for.
ACCURACY_SIGMAS = 3.0


def sigma_range(accuracy_m: float) -> float:
    """σ_r = A/3: the radial σ of a sensor whose datasheet accuracy is ±A (m)."""
    return accuracy_m / ACCURACY_SIGMAS


def sigma_bearing(accuracy_m: float, range_m: float) -> float:
    """σ_α = atan(A/(R/2))/3: the cross-range error at half range equals A at 3σ (rad)."""
    if range_m <= 0.0:
        raise ValueError(f"sensor range must be > 0 m, got {range_m!r}")
    return math.atan(accuracy_m / (range_m / 2.0)) / ACCURACY_SIGMAS


def sigma_from_angular_accuracy(accuracy_rad: float) -> float:
    """σ_α = A_α/3 when the datasheet gives an angular accuracy directly (rad)."""
    return accuracy_rad / ACCURACY_SIGMAS
