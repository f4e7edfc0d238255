"""Tier 2: JSBSim, the emulated ArduPlane and the companion's objects in one process.

``Flight`` flies ``CompanionCore`` against the in-process MAVLink SITL (``sitl.mavsim``,
real MAVLink 2 bytes on an in-memory link) with every sensor of the layout served by its
device emulator and read by the companion's REAL driver over an in-memory transport
(docs/jsbsim_sitl.md "Tier 2"):

- laser / lidar: ``LW20Device`` (sitl/devices/lw20_emulator.py), its true ranges cast
  from the aircraft's true pose by ``LaserTruth`` (sitl/mavsim/lw20_truth.py, the tier-3
  truth), read by ``LW20Driver`` (asyncio) over ``MemorySerial``;
- radar: ``T79Emulator`` on CAN (sitl/devices/t79_emulator.py), its targets the fast-time
  radar model's (``RadarTruth``, sitl/mavsim/sensor_truth.py, the fast-time radar model
  ``sitl.fastsim.sensors.SimSensor`` with seeded noise), read by ``T79Driver``
  over ``MemoryBus``, a python-can ``BusABC`` whose ``recv`` never blocks.

One simulated clock: the SITL's. The asyncio driver runs on ``SimLoop``, an event loop
whose ``time()`` is the sim clock and which is stepped (never left running) at every
autopilot tick; the CAN driver's own receive step (``T79Driver.step``, what its worker
thread runs on the aircraft) is called with a zero timeout while its bus holds frames.
No thread, no wall clock, no sleeping: a flight is deterministic for a seed.

Every guidance period the core gets what arrived on its MAVLink link and what its drivers
measured (``on_message``, ``on_measurement``), and what ``step`` returns is encoded by
pymavlink onto the link. A tap keeps every byte the companion wrote, so a test inspects
what was really sent, not what the core meant to send.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import TracebackType
from typing import Any, Protocol

import can
import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.config import CanTransport, Config, SensorConfig, SerialTransport
from companion.core import CompanionCore
from companion.drivers.base import Measurement, lookup
from companion.drivers.can_frame import CanFrameError
from companion.drivers.can_link import from_message, to_message
from companion.drivers.lw20.driver import LW20Driver, LW20Settings
from companion.drivers.serial_link import LinkLostError
from companion.drivers.t79.driver import T79Driver
from companion.drivers.usharp.driver import PollWindow, UsharpDriver
from companion.errors import DriverConfigError
from companion.link.frames import LocalFrame
from sitl.devices.can_emulator import CanEmulator
from sitl.devices.lw20_emulator import LW20Device
from sitl.devices.t79_emulator import T79Emulator
from sitl.devices.usharp_emulator import UsharpHubEmulator
from sitl.fastsim.world import Circle, Obstacles
from sitl.mavsim.harness import DEFAULT_HOME, Sitl, SitlConfig
from sitl.mavsim.lw20_truth import LaserTruth
from sitl.mavsim.missions import MissionItem, deg_e7, home_item
from sitl.mavsim.sensor_truth import PoseSource, RadarTruth, pose_of, usharp_ranges
from sitl.mavsim.truth import clearance_m

HOME = (DEFAULT_HOME.lat_deg, DEFAULT_HOME.lon_deg)
SETTLE_ROUNDS = 8  # event-loop iterations per autopilot tick: a read -> decode -> sink chain
DEFAULT_PROTOCOL = {"laser": "mmi", "lidar": "mmi", "radar": "t79"}


class LayoutError(ValueError):
    """The layout has a sensor tier 2 cannot fly (no emulator for its device), or none."""


def north_mission(norths: Sequence[float], home: tuple[float, float] = HOME
                  ) -> tuple[MissionItem, ...]:
    """Home plus waypoints due north of it at 100 m (a straight AUTO mission)."""
    frame = LocalFrame(*home)
    items = [home_item(*home, 0.0)]
    for n in norths:
        lat, lon = frame.ne_to_latlon(n, 0.0)
        items.append(MissionItem(command=mav.MAV_CMD_NAV_WAYPOINT, x=deg_e7(lat),
                                 y=deg_e7(lon), z=100.0))
    return tuple(items)


# ---------------------------------------------------------------------------- clock, loop

class SimClock:
    """The SITL's time as a clock callable (what the drivers are handed for ``time.monotonic``)."""

    def __init__(self, sitl: Sitl) -> None:
        self._sitl = sitl

    def __call__(self) -> float:
        return self._sitl.t_s


class SimLoop(asyncio.SelectorEventLoop):
    """An event loop on the simulated clock, stepped by ``settle`` and never left running.

    ``time()`` is the sim clock, so ``asyncio.sleep``/``asyncio.timeout`` in a driver
    count simulated seconds. ``settle`` runs a few iterations with a zero selector timeout
    (``stop()`` before ``run_forever()``: one pass over what is ready and due), so it never
    waits on the wall clock; a timer falls due when the sim clock passes it.
    """

    def __init__(self, clock: Callable[[], float]) -> None:
        super().__init__()
        self._sim_clock = clock

    def time(self) -> float:
        return self._sim_clock()

    def settle(self, rounds: int = SETTLE_ROUNDS) -> None:
        for _ in range(rounds):
            self.stop()
            self.run_forever()


# ---------------------------------------------------------------------------- transports

class MemorySerial:
    """The LW20 driver's ``SerialLink`` onto an ``LW20Device``: bytes in memory, no pty.

    A write reaches the device at once (its reply is readable at once); the device's
    stream is moved in by ``pump``. ``powered`` False drops writes, as a dead port would.
    """

    def __init__(self, device: LW20Device, clock: Callable[[], float]) -> None:
        self.device = device
        self.clock = clock
        self.powered = True
        self._rx = bytearray()
        self._ready = asyncio.Event()
        self.closed = False

    def _deliver(self, data: bytes) -> None:
        if data:
            self._rx += data
            self._ready.set()

    def pump(self, t: float) -> None:
        if self.powered:
            self._deliver(self.device.tick(t))

    def inject(self, data: bytes) -> None:
        """Bytes into the stream as if the device had sent them (a fault: line noise)."""
        if self.powered and not self.closed:
            self._deliver(data)

    async def read(self) -> bytes:
        while not self._rx:
            if self.closed:
                raise LinkLostError("memory serial closed")
            self._ready.clear()
            await self._ready.wait()
        data = bytes(self._rx)
        self._rx.clear()
        return data

    async def write(self, data: bytes) -> None:
        if self.closed:
            raise LinkLostError("memory serial closed")
        if self.powered:
            self._deliver(self.device.receive(data, self.clock()))

    async def close(self) -> None:
        self.closed = True
        self._ready.set()


class MemoryBus(can.BusABC):
    """One end of an in-memory CAN link (``pair()``): ``send`` queues at the peer, ``recv``
    returns what is queued and never blocks (python-can's ``BusABC`` does the filtering)."""

    def __init__(self, channel: str = "memory", **kwargs: Any) -> None:
        super().__init__(channel, **kwargs)
        self.channel_info = f"memory:{channel}"
        self._queue: deque[can.Message] = deque()
        self.peer: MemoryBus | None = None
        self.bus_off = False  # a fault: this end's controller is bus-off (sends, hears nothing)

    @staticmethod
    def pair(channel: str = "memory") -> tuple[MemoryBus, MemoryBus]:
        a, b = MemoryBus(channel), MemoryBus(channel)
        a.peer, b.peer = b, a
        return a, b

    @property
    def pending(self) -> int:
        return 0 if self.bus_off else len(self._queue)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        del timeout
        if self.bus_off:
            raise can.CanOperationError("bus-off")
        if self.peer is not None and not self.peer.bus_off:  # a bus-off node hears nothing
            self.peer._queue.append(msg)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        del timeout  # never waits: the sim clock does not move while anyone waits
        return super().recv(0.0)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        del timeout
        if self.bus_off:
            self._queue.clear()
            raise can.CanOperationError("bus-off")
        return (self._queue.popleft() if self._queue else None), False


# ---------------------------------------------------------------------------- truth

def live_pose(sitl: Sitl) -> PoseSource:
    """The flight model's state at the moment a device samples (one thread: the sim's)."""
    return lambda _t: pose_of(sitl.state)


# ---------------------------------------------------------------------------- devices

Sink = Callable[[Measurement], None]


class Device(Protocol):
    """One emulated device and its real driver, on the sim clock."""

    powered: bool
    on_loop: bool  # its driver runs on the SimLoop (asyncio)
    driver: Any  # the real driver; ``driver.health`` maps its sensor ids to DriverHealth

    def pump(self, t: float) -> None: ...

    def close(self) -> None: ...


class LW20Serial:
    """An ``LW20Device`` read by the real ``LW20Driver`` (asyncio, on ``SimLoop``)."""

    on_loop = True

    def __init__(self, sensor: SensorConfig, sitl: Sitl, loop: SimLoop, sink: Sink) -> None:
        clock = SimClock(sitl)
        self.sitl = sitl
        self.sensor = sensor
        self.truth = LaserTruth(sensor, sitl.obstacles)
        self.truth.publish(sitl.state)
        self.link = MemorySerial(LW20Device(self.truth, max_range_m=sensor.range_m), clock)
        self.plugged = True

        async def opener() -> MemorySerial:
            if not self.plugged:  # what opening an absent /dev/ttyUSB0 raises
                raise FileNotFoundError(f"no such port for sensor {sensor.id}")
            if self.link.closed:  # re-plugged: a fresh port on the same device
                self.link = MemorySerial(self.link.device, clock)
            return self.link

        # the sensor's protocol (mmi/lwnx) and mode (lidar: the servo scan), as on the aircraft
        self.driver = LW20Driver(LW20Settings.from_sensor(sensor), clock=clock, opener=opener)
        self.loop = loop

        async def feed() -> None:
            async for m in self.driver.measurements():
                sink(m)

        self.task = loop.create_task(feed())

    @property
    def powered(self) -> bool:
        return self.link.powered

    @powered.setter
    def powered(self, on: bool) -> None:
        self.link.powered = on

    def pump(self, t: float) -> None:
        self.truth.publish(self.sitl.state)
        if self.plugged:
            self.link.pump(t)

    def unplug(self) -> None:
        """The cable pulled: reads fail (``LinkLostError``), opening fails until ``replug``."""
        self.plugged = False
        self.loop.run_until_complete(self.link.close())

    def replug(self) -> None:
        self.plugged = True

    def close(self) -> None:
        self.loop.run_until_complete(self.driver.aclose())
        self.task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            self.loop.run_until_complete(self.task)


class CanDevices:
    """Emulated CAN devices on one ``MemoryBus`` pair; ``serve`` is one pass of their loop.

    One pass of ``sitl.devices.can_emulator.serve`` without blocking: every emulator
    ``respond``s to each frame the host sent, then gives its periodic output. Powered off,
    the devices hear nothing and say nothing.
    """

    on_loop = False

    def __init__(self, channel: str) -> None:
        self.powered = True
        self.host, self.device = MemoryBus.pair(channel)
        self.emulators: list[CanEmulator] = []

    def serve(self, t: float) -> None:
        while (msg := self.device.recv(0.0)) is not None:
            if not self.powered:
                continue
            try:
                frame = from_message(msg)
            except CanFrameError:
                continue
            for e in self.emulators:
                for f in e.respond(frame, t):
                    self.device.send(to_message(f))
        if self.powered:
            for e in self.emulators:
                for f in e.respond(None, t):
                    self.device.send(to_message(f))

    def close(self) -> None:
        self.device.shutdown()


class T79Bus(CanDevices):
    """Every T-79 of one CAN bus: ``T79Emulator``s and the real ``T79Driver`` on a ``MemoryBus``.

    ``pump`` serves the emulators, then runs the driver's own receive step
    (``T79Driver.step``, which its worker thread runs on the aircraft) until the bus is
    empty, at least once (it re-sends the start command to a radar silent for 1 s); every
    completed scan goes to the sink.
    """

    def __init__(self, sensors: Sequence[tuple[int, SensorConfig]], sitl: Sitl,
                 rng: np.random.Generator, sink: Sink) -> None:
        super().__init__("t79")
        clock = SimClock(sitl)
        for index, s in sensors:
            tr = s.transport
            assert isinstance(tr, CanTransport)
            self.emulators.append(T79Emulator(
                self.device, RadarTruth(index, s, sitl.obstacles, live_pose(sitl), rng),
                radar_id=tr.radar_id,
                rate_hz=s.rate_hz, azimuth_sign=tr.azimuth_sign, clock=clock))
        self.driver = T79Driver([s for _, s in sensors], bus=self.host, clock=clock)
        self.sink = sink
        self.driver.open()  # sends the start command

    def pump(self, t: float) -> None:
        self.serve(t)
        scans = self.driver.step(0.0)
        while self.host.pending and self.driver.link.bus is not None:  # lost: re-opens later
            scans += self.driver.step(0.0)
        for scan in scans:
            self.sink(scan)

    def close(self) -> None:
        self.driver.close()
        super().close()


class UsharpHub(CanDevices):
    """A µSharp Patch hub (``UsharpHubEmulator``) and the real ``UsharpDriver``.

    The driver's poll is stepped (``request``, ``listen`` each buffered frame, ``finish``
    once its period is over: the same calls ``UsharpDriver.poll`` makes); each cycle's
    ``Scan`` goes to the sink. Each sector's truth is the fast-time radar model over that
    sector's 45° (``RadarTruth``), ranges only: the hub reports no angle. The INIT /
    CHECK_LED / REQ_STATE handshake (``initialise``, a 1.5 s LED self-test wait) is not
    flown: the driver polls data regardless, as the reference driver does.
    """

    def __init__(self, index: int, sensor: SensorConfig, sitl: Sitl, rng: np.random.Generator,
                 sink: Sink) -> None:
        super().__init__("usharp")
        clock = SimClock(sitl)
        self.driver = UsharpDriver(sensor, bus=self.host, clock=clock)
        ranges = usharp_ranges(index, sensor, self.driver.sectors, sitl.obstacles,
                               live_pose(sitl), rng)
        self.emulators.append(UsharpHubEmulator(self.device, ranges, present=self.driver.sectors,
                                                max_range_m=sensor.range_m, clock=clock))
        self.sink = sink
        self.driver.open()
        self.window: PollWindow | None = None

    def pump(self, t: float) -> None:
        self.serve(t)
        if self.window is None:
            self.window = self.driver.request()
        while self.host.pending:
            self.driver.listen(self.window, 0.0)
        if t >= self.window.start + self.driver.period_s:
            self.sink(self.driver.finish(self.window).scan)
            self.window = self.driver.request()

    def close(self) -> None:
        self.driver.close()
        super().close()


def _with_transport(sensors: Sequence[SensorConfig]) -> list[SensorConfig]:
    """The layout's sensors, each with a device: a sensor without a transport gets the
    default device of its kind (an LW20/C on MMI, a T-79 on CAN, radar ids in order)."""
    out, radar_id = [], 0
    for s in sensors:
        tr = s.transport
        if tr is None:
            protocol = DEFAULT_PROTOCOL[s.kind]
            tr = (SerialTransport(port="memory", protocol=protocol) if s.kind != "radar"
                  else CanTransport(protocol=protocol, interface="memory", channel="tier2",
                                    radar_id=radar_id))
            radar_id += s.kind == "radar"
        out.append(replace(s, transport=tr))
    return out


SUPPORTED = ("mmi", "lwnx", "t79", "usharp")


def check_layout(cfg: Config) -> list[SensorConfig]:
    """The sensors with their devices; ``LayoutError`` naming one tier 2 cannot fly."""
    if not cfg.sensors:
        raise LayoutError("the layout has no sensor")
    sensors = _with_transport(cfg.sensors)
    for s in sensors:
        assert s.transport is not None
        protocol = s.transport.protocol
        try:
            backend = lookup(protocol)
        except DriverConfigError as exc:
            raise LayoutError(f"sensor {s.id}: {exc}") from None
        if protocol not in SUPPORTED:
            raise LayoutError(f"sensor {s.id}: tier 2 has no emulator for protocol {protocol!r} "
                              f"(it flies {', '.join(SUPPORTED)})")
        if s.kind not in backend.kinds or not isinstance(s.transport, backend.transport):
            raise LayoutError(f"sensor {s.id}: a {s.kind} on a "
                              f"{type(s.transport).__name__} cannot use protocol {protocol!r}")
    return sensors


def build_devices(cfg: Config, sitl: Sitl, loop: SimLoop, rng: np.random.Generator,
                  sink: Sink) -> list[Device]:
    """One emulated device + real driver per device of the layout (T-79s share their bus)."""
    devices: list[Device] = []
    buses: dict[tuple[str, str], list[tuple[int, SensorConfig]]] = {}
    for i, s in enumerate(check_layout(cfg)):
        tr = s.transport
        if isinstance(tr, CanTransport) and tr.protocol == "usharp":
            devices.append(UsharpHub(i, s, sitl, rng, sink))
        elif isinstance(tr, CanTransport):
            buses.setdefault((tr.interface, tr.channel), []).append((i, s))
        else:
            devices.append(LW20Serial(s, sitl, loop, sink))
    devices += [T79Bus(group, sitl, rng, sink) for group in buses.values()]
    return devices


# ---------------------------------------------------------------------------- the flight

class Tap:
    """A transport that keeps a copy of every byte written through it."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.written = bytearray()
        self.cut = False  # a fault: the link is down, what is written is lost
        self.lost = 0  # bytes lost while cut

    def write(self, data: bytes) -> None:
        self.written += data
        if self.cut:
            self.lost += len(data)
        else:
            self.inner.write(data)


Hide = Callable[[mav.MAVLink_message, float], bool]


@dataclass
class TrackPoint:
    t: float
    east_m: float
    north_m: float
    mode: int
    phase: str


@dataclass
class Flight:
    """One tier-2 flight; ``tick()`` flies one guidance period. Close it (or ``with``).

    ``hide(msg, t)`` True keeps a MAVLink message from the core (a lost stream);
    ``devices_on(t)`` False powers every emulated device off (it neither streams nor
    answers; the drivers see silence). Fault hooks (``sitl.faults`` uses them; each
    acts on a real path, never on the core): ``hides`` more such filters; ``hooks``
    callables of the sim time run at every autopilot tick before the MAVLink and the
    devices move; ``tap.cut`` loses what the companion writes. ``truth_log``: the SITL's
    JSON-lines truth log.
    ``sitl_options``: further ``SitlConfig`` fields (e.g. the start heading and airspeed);
    the emulated autopilot's ``flavour`` is the config's ``mavlink.flavour`` unless given.
    """

    cfg: Config
    mission: tuple[MissionItem, ...]
    obstacles: tuple[Circle, ...]
    seed: int = 1
    hide: Hide | None = None
    devices_on: Callable[[float], bool] | None = None
    truth_log: Path | None = None
    sitl_options: dict[str, Any] = field(default_factory=dict)
    modes: list[tuple[float, int]] = field(default_factory=list)  # (t, mode) on change
    min_clearance_m: float = math.inf
    steps: list[tuple[float, bool | None, str]] = field(default_factory=list)  # t, threat, phase
    outbox: list[tuple[float, mav.MAVLink_message]] = field(default_factory=list)
    track: list[TrackPoint] = field(default_factory=list)
    hides: list[Hide] = field(default_factory=list)
    hooks: list[Callable[[float], None]] = field(default_factory=list)

    def __post_init__(self) -> None:
        options = {"flavour": self.cfg.mavlink.flavour, **self.sitl_options}  # PX4 too
        self.sitl = Sitl(SitlConfig(mission=self.mission, obstacles=self.obstacles,
                                    truth_log=self.truth_log, **options))
        self.client = self.sitl.connect("companion")
        self.tap = Tap(self.client.transport)
        mc = self.cfg.mavlink
        self.link = mav.MAVLink(self.tap, srcSystem=mc.source_system,
                                srcComponent=mc.source_component)
        self.core = CompanionCore(self.cfg)
        self.clock = SimClock(self.sitl)
        self.loop = SimLoop(self.clock)
        self.rng = np.random.default_rng(self.seed)

        def sink(m: Measurement) -> None:
            self.core.on_measurement(m, self.clock())

        try:
            self.devices = build_devices(self.cfg, self.sitl, self.loop, self.rng, sink)
        except Exception:
            self.loop.close()
            self.sitl.close()
            raise
        self.period = 1.0 / mc.guidance_rate_hz
        self._settle = any(d.on_loop for d in self.devices)
        self._closed = False

    @property
    def world(self) -> Obstacles:
        return self.sitl.obstacles

    def _autopilot_tick(self) -> None:
        """One autopilot tick: fly, hand the core its MAVLink, move the devices' bytes."""
        sitl = self.sitl
        sitl.advance(sitl.sim.ap_period)
        t = sitl.t_s
        for hook in list(self.hooks):  # a hook may remove itself
            hook(t)
        for msg in self.client.poll():
            if not ((self.hide is not None and self.hide(msg, t))
                    or any(h(msg, t) for h in self.hides)):
                for reply in self.core.on_message(msg, t):
                    self._send(t, reply)
        if self.devices_on is not None:
            on = self.devices_on(t)
            for d in self.devices:
                d.powered = on
        for d in self.devices:
            d.pump(t)
        if self._settle:
            self.loop.settle()

    def _send(self, t: float, msg: mav.MAVLink_message) -> None:
        self.outbox.append((t, msg))
        self.link.send(msg)

    def tick(self) -> None:
        """One guidance period of flight, then one ``core.step`` whose messages are sent."""
        t_end = self.sitl.t_s + self.period - 1e-9
        while self.sitl.t_s < t_end:
            self._autopilot_tick()
        t, s = self.sitl.t_s, self.sitl.state
        for m in self.core.step(t):
            self._send(t, m)
        g = self.core.guidance
        self.steps.append((t, None if g is None else bool(g.engaged[0]),
                           self.core.phase.value))
        mode = self.sitl.vehicle.mode
        if not self.modes or self.modes[-1][1] != mode:
            self.modes.append((t, mode))
        self.track.append(TrackPoint(t, s.east_m, s.north_m, mode, self.core.phase.value))
        self.min_clearance_m = min(self.min_clearance_m,
                                   clearance_m(s, self.world, self.world.at(t)))

    def fly(self, seconds: float) -> Flight:
        for _ in range(round(seconds / self.period)):
            self.tick()
            if self.sitl.sim.crashed:
                break
        return self

    def sent(self) -> list[mav.MAVLink_message]:
        """Everything the companion put on the wire, parsed back from the bytes."""
        parser = mav.MAVLink(None)
        return list(parser.parse_buffer(bytes(self.tap.written)) or [])

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for d in self.devices:
            d.close()
        self.loop.run_until_complete(self.loop.shutdown_asyncgens())
        self.loop.close()
        self.sitl.close()

    def __enter__(self) -> Flight:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
