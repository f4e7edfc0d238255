"""The LW20/C emulator seeing the SITL's world: true ranges from the vehicle's true pose.

WHY it lives beside the SITL vehicle (tier 3, docs/architecture.md "Three tiers"): the bytes the
companion's LW20 driver reads on its pty must be what the real sensor would send from
where the aircraft really is. ``LaserTruth`` is the emulator's ``true_range(t, bearing)``
callback: a ray from the aircraft's true position along body yaw + the layout's mount yaw
(+ the servo bearing of a scanning LW20), cast into the SITL's obstacles with
``sitl.fastsim.world.cast_rays`` (the one ray caster every simulated device uses; the beam's
half-divergence as the fast-time simulator's laser has it).

Threads: the SITL's tick hook (the flight thread) publishes each autopilot tick's pose
as one tuple; the emulator's serving thread reads that tuple. A tuple is replaced
atomically, so a sample never mixes two ticks. The pose is the latest tick's (≤ 20 ms
old at 50 Hz, 0.3 m at 15 m/s): the emulator's own clock ``t`` is not the sim clock, so
the obstacles are placed at the pose's sim time.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from companion.config import Config, SensorConfig
from companion.link.frames import ned_yaw_to_enu_rad
from sitl.devices.lw20_emulator import LW20Device, LW20PtyEmulator
from sitl.fastsim.world import Obstacles, cast_rays
from sitl.flight.aircraft import AircraftState
from sitl.mavsim.harness import Sitl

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
    """``true_range(t, bearing_rad)`` for one LW20 of the layout, from published poses."""

    def __init__(self, sensor: SensorConfig, obstacles: Obstacles) -> None:
        self.sensor = sensor
        self.obstacles = obstacles
        # beam cone as the fast-time simulator's laser (a scanning LIDAR: its centre ray)
        self.half_divergence = 0.5 * sensor.fov_rad if sensor.kind == "laser" else 0.0
        self._pose: tuple[float, float, float, float] | None = None  # t, east, north, yaw

    def publish(self, state: AircraftState) -> None:
        """The flight thread's pose at an autopilot tick (yaw ENU, CCW from east)."""
        self._pose = (state.t_s, state.east_m, state.north_m, ned_yaw_to_enu_rad(state.yaw_rad))

    def __call__(self, _t: float, bearing_rad: float) -> float | None:
        pose = self._pose
        if pose is None:
            return None  # no tick flown yet: nothing known, nothing seen
        t_s, east, north, yaw = pose
        angle = np.array([[yaw + self.sensor.mount_yaw_rad + bearing_rad]])
        r = cast_rays(np.array([[east, north]]), angle, self.obstacles,
                      self.obstacles.at(t_s), self.sensor.range_m, self.half_divergence)[0, 0]
        return None if math.isnan(r) else float(r)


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
    device = LW20Device(truth, max_range_m=sensor.range_m)
    return LW20PtyEmulator(link, device).start()
