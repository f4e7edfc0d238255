"""The LW20/C emulator seeing the SITL's world: true ranges from the vehicle's true pose.

WHY it lives beside the SITL vehicle (tier 3, docs/architecture.md "Three tiers"): the bytes the
companion's LW20 driver reads on its pty must be what the real sensor would send from
where the aircraft really is. ``LaserTruth`` is the emulator's ``true_range(t, bearing)``
callback: a ray from the aircraft's true position along body yaw + the layout's mount yaw
(+ the servo bearing of a scanning LW20), cast into the SITL's obstacles with
``sitl.fastsim.world.cast_rays`` (the one ray caster every simulated device uses; the beam's
half-divergence as the fast-time simulator's laser has it).

Where the pose comes from is the ``PoseSource`` (``sitl.mavsim.sensor_truth``): in the SITL's
own process the SITL's tick hook (the flight thread) publishes each autopilot tick's pose
(``LatestPose``, the default: ``publish``); the emulator's serving thread reads it. The
pose is the latest tick's (≤ 20 ms old at 50 Hz, 0.3 m at 15 m/s): the emulator's own
clock ``t`` is not the sim clock, so the obstacles are placed at the pose's sim time.
``sitl sensors --follow`` passes a source extrapolated from another autopilot's telemetry
instead (``sitl.follow``); ``serve_laser`` is the one way both put the LW20 on a pty.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from companion.config import Config, SensorConfig
from sitl.devices.lw20_emulator import LW20Device, LW20PtyEmulator, TrueRange
from sitl.fastsim.world import Obstacles, cast_rays
from sitl.flight.aircraft import AircraftState
from sitl.mavsim.harness import Sitl
from sitl.mavsim.sensor_truth import LatestPose, PoseSource

LW20_KINDS = ("laser", "lidar")


class LayoutSensorError(ValueError):
    """The layout has no LW20 (laser/lidar) sensor, or not the one asked for."""


def lw20_sensor(cfg: Config, sensor_id: str | None = None) -> SensorConfig:
    """The layout's LW20: the one named ``sensor_id``, else the first laser/lidar."""
    found = [s for s in cfg.sensors if s.kind in LW20_KINDS
             and (sensor_id is None or s.id == sensor_id)]
    if not found:
        have = ", ".join(f"{s.id} ({s.kind})" for s in cfg.sensors) or "none"
        want = "laser or lidar sensor" + (f" {sensor_id!r}" if sensor_id else "")
        raise LayoutSensorError(f"the layout has no {want}; it has {have}")
    return found[0]


class LaserTruth:
    """``true_range(t, bearing_rad)`` for one LW20 of the layout, from a pose source.

    Without ``pose`` it holds the latest ``publish``ed flight-model state (``LatestPose``).
    """

    def __init__(self, sensor: SensorConfig, obstacles: Obstacles,
                 pose: PoseSource | None = None) -> None:
        self.sensor = sensor
        self.obstacles = obstacles
        # beam cone as the fast-time simulator's laser (a scanning LIDAR: its centre ray)
        self.half_divergence = 0.5 * sensor.fov_rad if sensor.kind == "laser" else 0.0
        self._latest = LatestPose()
        self.pose: PoseSource = self._latest if pose is None else pose

    def publish(self, state: AircraftState) -> None:
        """The flight thread's pose at an autopilot tick (the default source only)."""
        self._latest.publish(state)

    def __call__(self, t: float, bearing_rad: float) -> float | None:
        pose = self.pose(t)
        if pose is None:
            return None  # no pose known yet: nothing seen
        angle = np.array([[pose.yaw_rad + self.sensor.mount_yaw_rad + bearing_rad]])
        r = cast_rays(np.array([[pose.east_m, pose.north_m]]), angle, self.obstacles,
                      self.obstacles.at(pose.t_s), self.sensor.range_m,
                      self.half_divergence)[0, 0]
        return None if math.isnan(r) else float(r)


def serve_laser(true_range: TrueRange, max_range_m: float, link: str | Path
                ) -> LW20PtyEmulator:
    """An LW20/C reading ``true_range`` on a pty behind the symlink ``link``; started."""
    return LW20PtyEmulator(link, LW20Device(true_range, max_range_m=max_range_m)).start()


def attach_lw20(sitl: Sitl, sensor: SensorConfig, link: str | Path) -> LW20PtyEmulator:
    """Serve an LW20 that sees ``sitl``'s world on a pty behind ``link``; started.

    The SITL's tick hook is chained so every autopilot tick publishes the pose. Stop the
    returned emulator (removes the symlink) before closing the SITL.
    """
    truth = LaserTruth(sensor, sitl.obstacles)
    inner = sitl.sim.tick_hook

    def hook(state: AircraftState, dt: float) -> None:
        if inner is not None:
            inner(state, dt)
        truth.publish(state)

    sitl.sim.tick_hook = hook
    truth.publish(sitl.state)
    return serve_laser(truth, sensor.range_m, link)
