"""What an emulated sensor sees from a pose: the one truth both SITL paths serve.

WHY one module: a sensor emulator's truth callback needs "where is the aircraft now" and
"what is in the world", nothing else. In the SITL's own process the pose is the flight
model's (``pose_of(state)``, published at each autopilot tick: ``LatestPose``); under
``sitl sensors --follow`` it is extrapolated from another autopilot's telemetry
(``sitl.follow.pose.PoseTrack``). Both hand the truth the same ``Pose`` through a
``PoseSource``, so the laser (``sitl.mavsim.lw20_truth.LaserTruth``) and the radars
(``RadarTruth`` here) cast the same world the same way on either path.

``PoseSource(t)``: the pose for a sensor sample taken at ``t`` on the emulator's own clock
(a source that only knows its latest tick ignores ``t``); None while nothing is known
(the sensor then sees nothing). ``Pose.t_s`` is the world's clock: moving obstacles are
placed at ``obstacles.at(pose.t_s)``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import NamedTuple

import numpy as np

from companion.batch import EgoBatch
from companion.config import SensorConfig
from companion.drivers.usharp import codec as usharp_codec
from companion.link.frames import ned_yaw_to_enu_rad
from sitl.devices.t79_emulator import TrueTarget
from sitl.fastsim.sensors import SimSensor
from sitl.fastsim.world import Obstacles
from sitl.flight.aircraft import AircraftState


class Pose(NamedTuple):
    """The aircraft in the world frame: x east, y north (m), yaw ENU (rad, CCW from east)."""

    t_s: float  # the world's clock (the SITL's sim time; the followed vehicle's boot time)
    east_m: float
    north_m: float
    yaw_rad: float
    ve_mps: float = 0.0
    vn_mps: float = 0.0


PoseSource = Callable[[float], "Pose | None"]


def pose_of(state: AircraftState) -> Pose:
    """The flight model's state as a ``Pose`` (its yaw is NED)."""
    return Pose(state.t_s, state.east_m, state.north_m, ned_yaw_to_enu_rad(state.yaw_rad),
                state.ve_mps, state.vn_mps)


class LatestPose:
    """A ``PoseSource`` holding the latest published pose (the SITL's flight thread).

    A tuple is replaced atomically, so a reader on another thread never sees two ticks
    mixed; the pose is the latest tick's (≤ 20 ms old at 50 Hz).
    """

    def __init__(self) -> None:
        self.pose: Pose | None = None

    def publish(self, state: AircraftState) -> None:
        self.pose = pose_of(state)

    def __call__(self, _t: float) -> Pose | None:
        return self.pose


class RadarTruth:
    """A radar's ``targets(t)`` from the pose: the fast-time radar model.

    ``SimSensor`` (sitl/fastsim/sensors.py) decides what the radar sees (centre inside the
    FOV, surface within range: range to the nearest surface, azimuth of the centre, σ_r
    and σ_α noise from ``rng``); the radial speed is the obstacle's velocity relative to
    the aircraft's along the line of sight (+ away). The T-79 emulator quantises it.
    """

    def __init__(self, index: int, sensor: SensorConfig, obstacles: Obstacles,
                 pose: PoseSource, rng: np.random.Generator) -> None:
        self.model = SimSensor(index, sensor)
        self.sensor = sensor
        self.obstacles = obstacles
        self.pose = pose
        self.rng = rng

    def __call__(self, t: float) -> list[TrueTarget]:
        p, obs = self.pose(t), self.obstacles
        if p is None:
            return []
        ego = EgoBatch(pos=np.array([[p.east_m, p.north_m]]), heading=np.array([p.yaw_rad]),
                       speed=np.array([float(np.hypot(p.ve_mps, p.vn_mps))]))
        centres = obs.at(p.t_s)
        noise = self.rng.standard_normal((1, self.model.noise_width(obs.capacity)))
        frame = self.model.observe(obs, centres, ego, np.array([self.sensor.mount_yaw_rad]),
                                   noise, True)
        out = []
        for i in np.flatnonzero(np.isfinite(frame.ranges[0])):
            rel = centres[0, i] - ego.pos[0]
            los = rel / max(float(np.hypot(*rel)), 1e-9)
            v_rel = obs.vel[0, i] - np.array([p.ve_mps, p.vn_mps])
            out.append(TrueTarget(float(frame.ranges[0, i]), float(frame.bearings[0, i]),
                                  float(v_rel @ los)))
        return out


def usharp_ranges(index: int, sensor: SensorConfig, sectors: tuple[int, ...],
                  obstacles: Obstacles, pose: PoseSource, rng: np.random.Generator
                  ) -> Callable[[float], dict[int, list[float]]]:
    """A µSharp hub's ``ranges(t)``: each sector is the radar model over its own 45°.

    Ranges only: the hub reports no angle (docs/protocols.md §2.7).
    """
    truths = {k: RadarTruth(index, replace(
        sensor, fov_rad=usharp_codec.SECTOR_WIDTH_RAD,
        mount_yaw_rad=sensor.mount_yaw_rad + usharp_codec.sector_bearing_rad(k)),
        obstacles, pose, rng) for k in sectors}

    def ranges(t: float) -> dict[int, list[float]]:
        return {k: [x.range_m for x in truth(t)] for k, truth in truths.items()}

    return ranges
