"""Fly ``CompanionCore`` against the in-process MAVLink SITL (fast time, real MAVLink bytes).

The companion's side of the harness: every guidance period the core gets what arrived on
its MAVLink link and a look of the simulated radar (sitl/sensors_sim.py, batch 1, taken
from the aircraft's true pose), and what it returns is encoded by pymavlink and written
onto the link. A tap keeps every byte the companion wrote, so the test inspects what was
really sent, not what the core meant to send.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.batch import EgoBatch
from companion.config import Config, parse_config
from companion.core import CompanionCore
from companion.link.frames import LocalFrame, ned_yaw_to_enu_rad
from sitl.fastsim.sensors import SimSensor
from sitl.fastsim.world import Circle
from sitl.mavsim.harness import Sitl, SitlConfig
from sitl.mavsim.links import MemoryTransport
from sitl.mavsim.missions import MissionItem, deg_e7, home_item
from sitl.mavsim.truth import clearance_m

HOME = (38.7369, -9.1395)

# The SITL aircraft (JSBSim, ~15 m/s, ROLL_LIMIT 45°) as the guidance sees it: a turn
# rate it can really fly and avoidance margins in proportion to its ~25 m turn radius.
CONFIG_DOC = {
    "airframe": {"speed_mps": 15.0, "max_yaw_rate_dps": 20.0, "max_roll_deg": 45.0},
    "sensors": [{"id": "radar0", "kind": "radar", "range_m": 120.0, "fov_deg": 50.0,
                 "accuracy_m": 0.22, "rate_hz": 20.0}],
    "avoidance": {"r_c_m": 8.0, "r_s_m": 15.0, "r_a_m": 60.0, "look_ahead_s": 10.0},
    "mavlink": {"guidance_rate_hz": 10.0, "hand_back_s": 3.0},
}


def config(**mavlink: object) -> Config:
    doc = {k: dict(v) if isinstance(v, dict) else v for k, v in CONFIG_DOC.items()}
    doc["mavlink"] = {**CONFIG_DOC["mavlink"], **mavlink}
    return parse_config(doc)


def north_mission(norths: tuple[float, ...]) -> tuple[MissionItem, ...]:
    """Home plus waypoints due north of it at 100 m (a straight AUTO mission)."""
    frame = LocalFrame(*HOME)
    items = [home_item(*HOME, 0.0)]
    for n in norths:
        lat, lon = frame.ne_to_latlon(n, 0.0)
        items.append(MissionItem(command=mav.MAV_CMD_NAV_WAYPOINT, x=deg_e7(lat),
                                 y=deg_e7(lon), z=100.0))
    return tuple(items)


class Tap:
    """A transport that keeps a copy of every byte written through it."""

    def __init__(self, inner: MemoryTransport) -> None:
        self.inner = inner
        self.written = bytearray()

    def write(self, data: bytes) -> None:
        self.written += data
        self.inner.write(data)

    def read(self) -> bytes:
        return self.inner.read()


@dataclass
class Flight:
    sitl: Sitl
    core: CompanionCore
    tap: Tap
    modes: list[tuple[float, int]] = field(default_factory=list)  # (t, mode) on change
    min_clearance_m: float = math.inf
    steps: list[tuple[float, bool | None, str]] = field(default_factory=list)  # t, threat, phase
    outbox: list[tuple[float, mav.MAVLink_message]] = field(default_factory=list)

    def sent(self) -> list[mav.MAVLink_message]:
        """Everything the companion put on the wire, parsed back from the bytes."""
        parser = mav.MAVLink(None)
        return [m for m in parser.parse_buffer(bytes(self.tap.written)) or []]


def start(cfg: Config, mission: tuple[MissionItem, ...], obstacles: tuple[Circle, ...],
          seed: int = 1, hide: Callable[[mav.MAVLink_message, float], bool] | None = None,
          radar_on: Callable[[float], bool] | None = None) -> tuple[Flight, Callable[[], None]]:
    """The flight and its ``tick`` (one guidance period). ``hide(msg, t)`` True keeps a
    message from the core (a lost stream); ``radar_on(t)`` False silences the radar."""
    sitl = Sitl(SitlConfig(mission=mission, obstacles=obstacles))
    client = sitl.connect("companion")
    tap = Tap(client.transport)
    link = mav.MAVLink(tap, srcSystem=cfg.mavlink.source_system,
                       srcComponent=cfg.mavlink.source_component)
    core = CompanionCore(cfg)
    radar = SimSensor(0, cfg.sensors[0])
    rng = np.random.default_rng(seed)
    flight = Flight(sitl, core, tap)
    period = 1.0 / cfg.mavlink.guidance_rate_hz

    def receive() -> list[mav.MAVLink_message]:
        """Drain the link at every autopilot tick, as the app's reader thread would."""
        out = []
        t_end = sitl.t_s + period - 1e-9
        while sitl.t_s < t_end:
            sitl.advance(sitl.sim.ap_period)
            for msg in client.poll():
                if hide is None or not hide(msg, sitl.t_s):
                    out += core.on_message(msg, sitl.t_s)
        return out

    def tick() -> None:
        out = receive()
        t = sitl.t_s
        s = sitl.state
        truth = EgoBatch(pos=np.array([[s.east_m, s.north_m]]),
                         heading=np.array([ned_yaw_to_enu_rad(s.yaw_rad)]),
                         speed=np.array([s.groundspeed_mps]))
        centres = sitl.obstacles.at(t)
        noise = rng.standard_normal((1, radar.noise_width(sitl.obstacles.capacity)))
        if radar_on is None or radar_on(t):
            core.on_frame(radar.observe(sitl.obstacles, centres, truth,
                                        np.array([cfg.sensors[0].mount_yaw_rad]), noise, True), t)
        out += core.step(t)
        g = core.guidance
        flight.steps.append((t, None if g is None else bool(g.engaged[0]), core.phase.value))
        for m in out:
            flight.outbox.append((t, m))
            link.send(m)
        mode = sitl.vehicle.mode
        if not flight.modes or flight.modes[-1][1] != mode:
            flight.modes.append((t, mode))
        flight.min_clearance_m = min(flight.min_clearance_m,
                                     clearance_m(s, sitl.obstacles, centres))

    return flight, tick
