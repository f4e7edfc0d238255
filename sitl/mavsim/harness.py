"""The SITL vehicle: JSBSim flight + ArduPlane emulation + MAVLink, on either clock.

``Sitl`` wires ``FlightSim`` (physics at ``physics_hz``, autopilot at ``autopilot_hz``) to
``PlaneVehicle`` and ``MavlinkServer`` through the flight sim's tick hook, so at every
autopilot tick, in this order: MAVLink in (all channels drained) → mode logic → control
targets → MAVLink out (telemetry due) → truth log. Nothing reads a clock.

Two clocks over the same object:
- fast time (tier 2): ``advance`` / ``run_until`` run as fast as the CPU allows. Clients
  attach with ``connect()``, an in-memory link carrying real MAVLink 2 bytes (pymavlink on
  both ends), drained at every tick: deterministic, no sockets, no sleeping.
- real time (tier 3): ``run_realtime`` paces ticks against the wall clock (``speedup`` K
  times faster) with UDP channels (``add_udp``) so other processes can attach.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.link.signing import KEY_LEN
from sitl.fastsim.world import Circle
from sitl.flight.aircraft import Aircraft, AircraftState
from sitl.flight.autopilot import LowLevelAutopilot
from sitl.flight.params import ArduPlaneParams
from sitl.flight.sim import FlightSim
from sitl.mavsim.flavour import make_flavour
from sitl.mavsim.flying import FlightControl
from sitl.mavsim.gcs import MavlinkServer
from sitl.mavsim.links import Channel, MemoryTransport, UdpTransport
from sitl.mavsim.missions import MissionItem
from sitl.mavsim.plane import AUTO, EMULATED, LOITER, MODE_NAMES, Home, PlaneVehicle
from sitl.mavsim.truth import TruthLog, obstacles_of

DEFAULT_HOME = Home(38.7369, -9.1395, 0.0)
GCS_SYSID = 255
GCS_COMPID = mav.MAV_COMP_ID_MISSIONPLANNER


@dataclass(frozen=True)
class SitlConfig:
    """How the vehicle starts and what surrounds it.

    Home comes from the mission's item 0 when a mission is given. The aircraft starts
    airborne and trimmed ``start_alt_m`` above home, heading ``start_heading_deg``.

    ``boot_s`` 0 joins a flight in progress: ``initial_mode`` None is AUTO with a mission,
    LOITER without. ``boot_s`` > 0 powers on as ArduPlane does: INITIALISING (16) and no home
    for ``boot_s`` seconds, then ``initial_mode`` or, if None, the INITIAL_MODE parameter
    (MANUAL). ``params``: ArduPlane parameter values over this airframe's defaults
    (``sitl.flight.params``), e.g. ``{"GUIDED_P": 12000}``; one live set that the
    autopilot, the mode logic and the PARAM protocol share. ``signing_key``: 32 bytes, MAVLink 2
    signing on every channel from the start, as if stored by an earlier SETUP_SIGNING
    (``sitl.mavsim.signing``). ``flavour``: ``ardupilot`` or ``px4`` (the same vehicle on
    PX4's wire, sitl/mavsim/flavour.py) with ``px4_params`` (COM_OF_LOSS_T,
    COM_OBL_RC_ACT) over PX4's defaults.
    """

    home: Home = DEFAULT_HOME
    mission: tuple[MissionItem, ...] = ()
    initial_mode: int | None = None
    boot_s: float = 0.0
    start_alt_m: float = 100.0
    start_heading_deg: float = 0.0
    start_airspeed_mps: float = 15.0
    physics_hz: float = 120.0
    autopilot_hz: float = 50.0
    obstacles: tuple[Circle, ...] = ()
    wind_ne_mps: tuple[float, float] = (0.0, 0.0)
    turbulence_severity: int = 0
    truth_log: Path | None = None
    truth_rate_hz: float = 10.0
    params: Mapping[str, float] = field(default_factory=dict)
    signing_key: bytes | None = None
    flavour: str = "ardupilot"
    px4_params: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        make_flavour(self.flavour, self.px4_params)  # unknown names and values fail here
        if self.signing_key is not None and len(self.signing_key) != KEY_LEN:
            raise ValueError(f"signing_key must be {KEY_LEN} bytes, got {len(self.signing_key)}")
        if self.initial_mode is not None and self.initial_mode not in EMULATED:
            raise ValueError(f"initial_mode {self.initial_mode} not one of "
                             + ", ".join(f"{m} {MODE_NAMES[m]}" for m in EMULATED))
        if not (math.isfinite(self.boot_s) and self.boot_s >= 0.0):
            raise ValueError(f"boot_s must be >= 0 s, got {self.boot_s}")
        ArduPlaneParams(self.params)  # unknown names and non-numbers fail here, by name
        if not (math.isfinite(self.start_alt_m) and self.start_alt_m >= 10.0):
            raise ValueError(f"start_alt_m must be >= 10 m above home, got {self.start_alt_m}")


class Sitl:
    """One simulated ArduPlane. ``state`` is the flight model's live state (updated in place)."""

    def __init__(self, config: SitlConfig | None = None) -> None:
        cfg = config or SitlConfig()
        self.config = cfg
        home = cfg.home
        if cfg.mission:
            first = cfg.mission[0]
            home = Home(first.lat_deg, first.lon_deg, first.z)
        aircraft = Aircraft(dt=1.0 / cfg.physics_hz, origin_lat_deg=home.lat_deg,
                            origin_lon_deg=home.lon_deg, terrain_alt_m=home.alt_amsl_m)
        self.params = ArduPlaneParams(cfg.params)
        self.sim = FlightSim(aircraft, LowLevelAutopilot(self.params), physics_hz=cfg.physics_hz,
                             autopilot_hz=cfg.autopilot_hz)
        self.state: AircraftState = self.sim.reset(
            alt_m=home.alt_amsl_m + cfg.start_alt_m,
            heading_rad=math.radians(cfg.start_heading_deg),
            airspeed_mps=cfg.start_airspeed_mps, wind_ne_mps=cfg.wind_ne_mps)
        if cfg.turbulence_severity:
            self.sim.set_turbulence(cfg.turbulence_severity, math.hypot(*cfg.wind_ne_mps))
        mode = cfg.initial_mode
        if mode is None and cfg.boot_s > 0.0:
            mode = self.params.initial_mode
        elif mode is None:
            mode = AUTO if len(cfg.mission) > 1 else LOITER
        self.vehicle = PlaneVehicle(home=home, params=self.params, mode=mode,
                                    mission=list(cfg.mission), boot_s=cfg.boot_s)
        self.flavour = make_flavour(cfg.flavour, cfg.px4_params)
        self.server = MavlinkServer(self.vehicle, cfg.signing_key, self.flavour)
        self.control = FlightControl(self.sim.autopilot)
        self.obstacles = obstacles_of(cfg.obstacles)
        self.truth = (TruthLog(cfg.truth_log, self.obstacles, cfg.truth_rate_hz)
                      if cfg.truth_log is not None else None)
        self.sim.tick_hook = self._tick

    def _tick(self, state: AircraftState, dt: float) -> None:
        self.server.step(state)
        self.control.apply(self.vehicle.step(state), state)
        if self.truth is not None:
            self.truth.record(state, self.vehicle.mode, self.vehicle.armed)

    # ---- links ---------------------------------------------------------------------------

    def connect(self, name: str = "gcs", sysid: int = GCS_SYSID,
                compid: int = GCS_COMPID, secure: bool = False) -> MemoryClient:
        """Attach an in-memory MAVLink client (fast-time tier) speaking as (sysid, compid);
        ``secure``: as ArduPilot's USB channel 0, unsigned frames accepted with signing on."""
        ours, theirs = MemoryTransport.pair()
        self.server.add_channel(Channel(name, ours, secure=secure))
        return MemoryClient(theirs, sysid, compid)

    def add_udp(self, name: str, endpoint: str) -> Channel:
        """Attach a UDP channel (real-time tier); see ``sitl.mavsim.links`` for the syntax."""
        return self.server.add_channel(Channel(name, UdpTransport(endpoint)))

    # ---- fast time -------------------------------------------------------------------------

    @property
    def t_s(self) -> float:
        return self.sim.t_s

    def advance(self, seconds: float) -> AircraftState:
        return self.sim.advance(seconds)

    def run_until(self, done: Callable[[], bool], timeout_s: float,
                  check_every_s: float = 0.1) -> bool:
        """Advance until ``done()`` (checked every ``check_every_s``) or ``timeout_s``."""
        t_end = self.t_s + timeout_s
        while self.t_s < t_end:
            if done():
                return True
            self.advance(check_every_s)
            if self.sim.crashed:
                return done()
        return done()

    # ---- real time -------------------------------------------------------------------------

    def run_realtime(self, should_stop: Callable[[], bool], speedup: float = 1.0,
                     duration_s: float = math.inf) -> None:
        """Fly against the wall clock, ``speedup`` times faster, until ``should_stop()``."""
        if not (math.isfinite(speedup) and speedup > 0):
            raise ValueError(f"speedup must be > 0, got {speedup}")
        tick = self.sim.ap_period
        wall0, sim0 = time.monotonic(), self.t_s
        while not should_stop() and self.t_s - sim0 < duration_s and not self.sim.crashed:
            self.advance(tick)
            lag = (self.t_s - sim0) / speedup - (time.monotonic() - wall0)
            if lag > 0:
                time.sleep(lag)

    def close(self) -> None:
        self.server.close()
        if self.truth is not None:
            self.truth.close()


class MemoryClient:
    """A pymavlink client on an in-memory link (a GCS or a companion in the fast tier).

    ``mav`` encodes and sends (``client.mav.command_int_send(...)``); ``poll()`` parses
    what arrived into ``received`` and ``latest`` (by message type).
    """

    def __init__(self, transport: MemoryTransport, sysid: int = GCS_SYSID,
                 compid: int = GCS_COMPID) -> None:
        self.transport = transport
        self.mav = mav.MAVLink(transport, srcSystem=sysid, srcComponent=compid)
        self.received: list[mav.MAVLink_message] = []
        self.latest: dict[str, mav.MAVLink_message] = {}

    def poll(self) -> list[mav.MAVLink_message]:
        data = self.transport.read()
        msgs = self.mav.parse_buffer(data) if data else None
        for m in msgs or []:
            self.received.append(m)
            self.latest[m.get_type()] = m
        return msgs or []

    def wait(self, sitl: Sitl, kind: str, timeout_s: float = 2.0,
             cond: Callable[[mav.MAVLink_message], bool] | None = None
             ) -> mav.MAVLink_message | None:
        """Fly until a ``kind`` message (matching ``cond``) arrives; None on timeout."""
        found: list[mav.MAVLink_message] = []

        def arrived() -> bool:
            found.extend(m for m in self.poll()
                         if m.get_type() == kind and (cond is None or cond(m)))
            return bool(found)

        sitl.run_until(arrived, timeout_s, check_every_s=sitl.sim.ap_period)
        return found[0] if found else None
