"""Sensor frames to world-frame detections: the front half of the fusion step.

Every sensor's look becomes position detections with their own covariance in the world
frame: laser and LIDAR returns become circles (``lidar.py``), radar targets become
converted measurements (CMKF, ``conversions.py``, ``cfg.fusion.radar_conversion``). The
sensor sits at the aircraft origin, boresight at ego heading + mount yaw.

The number of detection columns M is fixed per call (laser 1, LIDAR N beams, radar N
targets per frame), so shapes never depend on the data and lanes stay independent.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from companion.batch import EgoBatch, SensorFrameBatch
from companion.config import SENSOR_KINDS, Config
from companion.fusion.conversions import polar_to_cartesian
from companion.fusion.lidar import extract_circles


@dataclass(frozen=True)
class DetectionBatch:
    """World-frame position detections, M columns per lane.

    Invalid columns hold finite filler (z = 0, R = I) so downstream arithmetic never
    warns; only ``valid`` says what is real. ``looked`` (B,) marks lanes where at least
    one sensor produced a fresh look this step (the M-of-N counter only advances then);
    None means every lane looked.
    """

    z: np.ndarray  # (B, M, 2) m, world
    R: np.ndarray  # (B, M, 2, 2) m², world
    diameter: np.ndarray  # (B, M) m, NaN = unknown (radar)
    sensor_index: np.ndarray  # (B, M) int
    valid: np.ndarray  # (B, M) bool
    range: np.ndarray  # (B, M) m, sensor to detection
    looked: np.ndarray | None = None  # (B,) bool

    def __post_init__(self) -> None:
        B, M = self.valid.shape
        shapes = {"z": (B, M, 2), "R": (B, M, 2, 2), "diameter": (B, M),
                  "sensor_index": (B, M), "range": (B, M)}
        for name, shape in shapes.items():
            if np.shape(getattr(self, name)) != shape:
                raise ValueError(f"DetectionBatch.{name} must have shape {shape}, "
                                 f"got {np.shape(getattr(self, name))}")
        if self.looked is not None and np.shape(self.looked) != (B,):
            raise ValueError(f"DetectionBatch.looked must have shape ({B},)")


def _check_frame(frame: SensorFrameBatch, B: int, n_sensors: int) -> None:
    if frame.kind not in SENSOR_KINDS:
        raise ValueError(f"sensor frame kind {frame.kind!r} is not one of {SENSOR_KINDS}")
    if not 0 <= frame.sensor_index < n_sensors:
        raise ValueError(f"sensor frame index {frame.sensor_index} is outside the layout's "
                         f"{n_sensors} sensors")
    ranges = np.asarray(frame.ranges)
    if ranges.ndim != 2 or ranges.shape[0] != B:
        raise ValueError(f"{frame.kind} frame {frame.sensor_index}: ranges must be "
                         f"({B}, N), got {ranges.shape}")
    if np.shape(frame.bearings) not in ((ranges.shape[1],), ranges.shape):
        raise ValueError(f"{frame.kind} frame {frame.sensor_index}: bearings must be "
                         f"({ranges.shape[1]},) or {ranges.shape}, got {np.shape(frame.bearings)}")
    for name in ("mount_yaw", "fresh"):
        if np.shape(getattr(frame, name)) != (B,):
            raise ValueError(f"{frame.kind} frame {frame.sensor_index}: {name} must be "
                             f"({B},), got {np.shape(getattr(frame, name))}")


def _sensor_frame_detections(frame: SensorFrameBatch, cfg: Config):
    """(z, R, diameter, valid) in the sensor frame for one frame."""
    sensor = cfg.sensors[frame.sensor_index]
    ranges = np.asarray(frame.ranges, dtype=float)
    if frame.kind == "radar":
        with np.errstate(invalid="ignore"):
            valid = np.isfinite(ranges) & (ranges > 0.0)
        z, R = polar_to_cartesian(np.where(valid, ranges, 0.0), frame.bearings,
                                  frame.sigma_r, frame.sigma_a, cfg.fusion.radar_conversion)
        R = np.where(valid[..., None, None], R, np.eye(2))
        return z, R, np.full(valid.shape, np.nan), valid
    width = sensor.angular_step_rad if frame.kind == "lidar" else sensor.fov_rad
    c = extract_circles(ranges, frame.bearings, frame.sigma_r, frame.sigma_a, width,
                        cfg.fusion.min_diameter_m, cfg.fusion.lidar_breakpoint_rad)
    return c.centre, c.R, c.diameter, c.valid


def frames_to_detections(frames: Sequence[SensorFrameBatch], ego: EgoBatch,
                         cfg: Config) -> DetectionBatch:
    """All sensors' looks of one step as one world-frame ``DetectionBatch``."""
    B = ego.size
    zs, Rs, Ds, vs, idx = [], [], [], [], []
    looked = np.zeros(B, dtype=bool)
    for frame in frames:
        _check_frame(frame, B, len(cfg.sensors))
        z, R, D, valid = _sensor_frame_detections(frame, cfg)
        fresh = np.asarray(frame.fresh, dtype=bool)
        looked |= fresh
        zs.append(z)
        Rs.append(R)
        Ds.append(D)
        vs.append(valid & fresh[:, None])
        idx.append(np.full(valid.shape, frame.sensor_index, dtype=np.int64))
    if not frames:
        e = np.zeros((B, 0))
        return DetectionBatch(z=np.zeros((B, 0, 2)), R=np.zeros((B, 0, 2, 2)), diameter=e,
                              sensor_index=e.astype(np.int64), valid=e.astype(bool), range=e,
                              looked=looked)
    zs_, Rs_ = np.concatenate(zs, axis=1), np.concatenate(Rs, axis=1)
    valid = np.concatenate(vs, axis=1)
    yaw = np.concatenate([np.broadcast_to(np.asarray(f.mount_yaw, dtype=float)[:, None],
                                          v.shape) for f, v in zip(frames, vs, strict=True)],
                         axis=1) + ego.heading[:, None]
    c, s = np.cos(yaw), np.sin(yaw)
    x, y = zs_[..., 0], zs_[..., 1]
    z = np.empty_like(zs_)
    z[..., 0] = ego.pos[:, None, 0] + c * x - s * y
    z[..., 1] = ego.pos[:, None, 1] + s * x + c * y
    r00, r01, r11 = Rs_[..., 0, 0], Rs_[..., 0, 1], Rs_[..., 1, 1]
    cc, ss, cs = c * c, s * s, c * s
    R = np.empty_like(Rs_)
    R[..., 0, 0] = cc * r00 - 2.0 * cs * r01 + ss * r11
    R[..., 1, 1] = ss * r00 + 2.0 * cs * r01 + cc * r11
    R[..., 0, 1] = R[..., 1, 0] = cs * (r00 - r11) + (cc - ss) * r01
    rng = np.where(valid, np.hypot(x, y), np.nan)
    return DetectionBatch(z=np.where(valid[..., None], z, 0.0),
                          R=np.where(valid[..., None, None], R, np.eye(2)),
                          diameter=np.where(valid, np.concatenate(Ds, axis=1), np.nan),
                          sensor_index=np.concatenate(idx, axis=1), valid=valid, range=rng,
                          looked=looked)
