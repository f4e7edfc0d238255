"""Simulated sensors for the fast-time simulator: the world seen as ``SensorFrameBatch``es.

Each layout slot becomes a ``SimSensor`` that produces, per sim step, exactly the frame
fusion consumes (``companion/batch.py``): ranges in the sensor's polar frame, NaN for no
return, a ``fresh`` mask, and the per-lane mount yaw (lanes may carry different layouts).

Models (docs/model.md §2, docs/maths.md §0):
- fixed laser: one beam on the boresight, 0.3° divergence (``fov_rad``), first surface
  hit within range (``world.cast_rays``);
- scanning LIDAR: one beam (its centre ray) every ``angular_step_rad`` across ``fov_rad``
  (a FOV below one step is a single fixed beam), the whole sweep taken as instantaneous
  (as the study does);
- range-azimuth radar: one target per obstacle whose centre lies inside the FOV and
  whose surface lies within range; the range is to the nearest surface point along the
  line of sight, the azimuth that of the centre (no occlusion, no clutter, no misses).
Noise: Gaussian, σ_r = A/3 on every range; σ_α (config: cross-range A at half range, 3σ)
on every radar azimuth, and as beam-pointing jitter on laser/LIDAR rays.

Rates: a sensor faster than the sim step delivers its latest sample once per step (the
intermediate samples are dropped, as a driver that decimates to the guidance rate
would); a slower one is ``fresh`` only on steps where a new look falls due
(``floor(t * rate)`` advanced), and its frame is all-NaN otherwise.

Noise is drawn per lane from that lane's own generator (``LaneNoise``), so a lane run
alone sees bit-for-bit the same noise as in any batch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from companion.batch import EgoBatch, SensorFrameBatch
from companion.config import SensorConfig
from companion.geometry import wrap_angle
from sitl.fastsim.world import Obstacles, cast_rays


@dataclass(frozen=True)
class SimSensor:
    """One slot of the layout as the simulator drives it."""

    index: int
    cfg: SensorConfig

    @cached_property
    def bearings(self) -> np.ndarray:
        """(N,) beam bearings from the boresight for laser/LIDAR (radar: one per obstacle).

        Computed once and read-only: every frame of the run shares this array."""
        if self.cfg.kind == "laser" or self.cfg.fov_rad < self.cfg.angular_step_rad:
            out = np.zeros(1)
        else:
            n = math.floor(self.cfg.fov_rad / self.cfg.angular_step_rad + 1e-9) + 1
            half = 0.5 * (n - 1) * self.cfg.angular_step_rad
            out = np.linspace(-half, half, n)
        out.flags.writeable = False
        return out

    def noise_width(self, capacity: int) -> int:
        """Standard normals this sensor consumes per step and lane (range + angle)."""
        n = capacity if self.cfg.kind == "radar" else self.bearings.size
        return 2 * n

    def fresh(self, step: int, dt: float) -> bool:
        """Whether a new look falls due in (t - dt, t] (always, if faster than the step)."""
        if self.cfg.rate_hz * dt >= 1.0 or step == 0:
            return True
        rate = self.cfg.rate_hz
        return math.floor(step * dt * rate + 1e-9) > math.floor((step - 1) * dt * rate + 1e-9)

    def observe(self, obstacles: Obstacles, centres: np.ndarray, ego: EgoBatch,
                mount_yaw: np.ndarray, noise: np.ndarray, fresh: bool) -> SensorFrameBatch:
        """The frame now: ``centres`` = ``obstacles.at(t)``, ``noise`` (B, noise_width) normals."""
        cfg = self.cfg
        b = ego.size
        sig_r, sig_a = cfg.sigma_range_m, cfg.sigma_bearing_rad
        if cfg.kind == "radar":
            if fresh:
                ranges, bearings = self._radar(obstacles, centres, ego, mount_yaw, noise)
            else:
                ranges = np.full((b, obstacles.capacity), np.nan)
                bearings = np.zeros((b, obstacles.capacity))
        else:
            bearings = self.bearings
            n = bearings.size
            if fresh:
                angles = (ego.heading + mount_yaw)[:, None] + bearings[None, :] \
                    + sig_a * noise[:, n:2 * n]
                divergence = 0.5 * cfg.fov_rad if cfg.kind == "laser" else 0.0
                true = cast_rays(ego.pos, angles, obstacles, centres, np.inf, divergence)
                ranges = np.maximum(true + sig_r * noise[:, :n], 0.0)
                ranges = np.where(ranges <= cfg.range_m, ranges, np.nan)
            else:
                ranges = np.full((b, n), np.nan)
        return SensorFrameBatch(kind=cfg.kind, sensor_index=self.index, ranges=ranges,
                                bearings=bearings, mount_yaw=mount_yaw, sigma_r=sig_r,
                                sigma_a=sig_a, fresh=np.full(b, fresh))

    def _radar(self, obstacles: Obstacles, centres: np.ndarray, ego: EgoBatch,
               mount_yaw: np.ndarray, noise: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cfg = self.cfg
        o = obstacles.capacity
        rel = centres - ego.pos[:, None, :]
        dist = np.hypot(rel[..., 0], rel[..., 1])
        az = wrap_angle(np.arctan2(rel[..., 1], rel[..., 0]) - (ego.heading + mount_yaw)[:, None])
        surface = np.maximum(dist - obstacles.radius, 0.0)
        seen = obstacles.valid & (np.abs(az) <= 0.5 * cfg.fov_rad) & (surface <= cfg.range_m)
        r = np.maximum(surface + cfg.sigma_range_m * noise[:, :o], 0.0)
        a = az + cfg.sigma_bearing_rad * noise[:, o:2 * o]
        return np.where(seen, r, np.nan), np.where(seen, a, 0.0)


class LaneNoise:
    """Per-lane standard-normal streams, drawn in blocks of steps.

    Lane k's numbers depend only on its key, never on the batch it runs in: that is what
    makes "lane k of a batch == lane k alone" hold for a noisy simulation. A generator
    fills its stream in order whatever the block size, so ``block`` only trades memory
    for call overhead. Each lane's block is drawn straight into its row of the buffer
    (lane-major, ``out=``: no temporary, no strided copy).
    """

    def __init__(self, keys: list[np.random.SeedSequence], width: int, block: int = 64) -> None:
        self._gens = [np.random.default_rng(k) for k in keys]
        self._block = block
        self._start = -block
        self._buf = np.zeros((len(keys), block, width))

    def at(self, step: int) -> np.ndarray:
        """(B, width) normals of step ``step`` (steps must be visited in increasing order)."""
        if step >= self._start + self._block:
            self._start = step - step % self._block
            for g, row in zip(self._gens, self._buf, strict=True):
                g.standard_normal(out=row)
        return self._buf[:, step - self._start]

    def take(self, lanes: np.ndarray) -> LaneNoise:
        """The streams of ``lanes`` only, each carrying on exactly where it was."""
        out = LaneNoise([], self._buf.shape[2], self._block)
        out._gens = [self._gens[k] for k in lanes]
        out._start = self._start
        out._buf = self._buf[lanes]
        return out
