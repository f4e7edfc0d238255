"""µSharp Patch hub driver: python-can transport, init handshake, REQ_DATA polling.

The hub only answers requests (docs/protocols.md §2.5), so each cycle sends ``REQ_DATA`` and
listens for one poll period; frames of that window make one ``Scan``. Late or duplicate
frames simply land in the next window (a later duplicate wins), so nothing is lost or
double-counted by a slow hub.

Per configured sector, a cycle emits one ``Return`` per real target, or one no-return
``Return`` when the sector reported no target; a sector that sent no frame emits nothing
(that is missing data, not free space; ``health.age_s`` shows staleness). Bearing is the
sector centre (CCW from the hub's forward axis, which the sensor's ``mount_yaw`` turns);
σ_bearing = sector width / √12, the standard deviation of a bearing uniform across the
45° sector, since the radar gives no angle inside its sector.

The driver contract (companion/drivers/base.py): ``measurements()`` yields one ``Scan`` per
poll (the cycle's returns bundled, the look fusion takes); ``poll()`` still returns the
``UsharpCycle`` with the single returns for the probe and the tests. One driver per
configured sensor; a worker thread runs the blocking python-can loop (``ThreadedCanDriver``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import can

from companion.config import CanTransport, SensorConfig
from companion.drivers.can_frame import CanFrame, CanFrameError
from companion.drivers.can_link import CanLink, CaptureSink, ThreadedCanDriver, open_bus
from companion.drivers.health import DriverHealth
from companion.drivers.usharp import codec
from companion.errors import DriverConfigError
from companion.measurement import Return, Scan

MIN_RANGE_M = 0.5  # CAN header of the reference driver (the serial one says 0.31 m)


@dataclass(frozen=True)
class UsharpTiming:
    """Handshake delays (docs/protocols.md §2.5), configurable because they come from one fork.

    ``led_wait_s``: the hub's CHECK_LED self-test blinks for ~1.5 s and may not listen.
    """

    init_wait_s: float = 0.010
    led_wait_s: float = 1.5
    state_timeout_s: float = 0.100

    def __post_init__(self) -> None:
        for name in ("init_wait_s", "led_wait_s", "state_timeout_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise DriverConfigError(
                    f"UsharpTiming.{name} must be a finite number >= 0, got {v!r}")


def snr_byte_to_db(b: int) -> float:
    """The serial variant's 1-byte float (docs/protocols.md §2.6).

    Its use on CAN is [unverified]."""
    e = 32 - (b & 0x1F)
    m = 1.75 if b >= 224 else 1.5 if b >= 192 else 1.25 if b >= 160 else 1.0
    return 10.0 * math.log10(m * 2.0 ** e)


SNR_SCALES: dict[str, Callable[[int], float]] = {"raw": float, "serial_db": snr_byte_to_db}


@dataclass
class PollWindow:
    """One poll: REQ_DATA sent at ``start``, the frames so far, the last at ``last_t``."""

    start: float
    last_t: float
    parts: dict[int, list[codec.DataPart]] = field(default_factory=dict)


@dataclass(frozen=True)
class UsharpCycle:
    """What one poll produced."""

    returns: list[Return]
    scan: Scan


class UsharpDriver(ThreadedCanDriver):
    """Drives one hub; ``sectors`` default to the sensor's ``transport.radar_id`` alone."""

    def __init__(self, sensor: SensorConfig, *, bus: can.BusABC | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep,
                 timing: UsharpTiming | None = None, sectors: Sequence[int] | None = None,
                 min_range_m: float = MIN_RANGE_M,
                 sector_width_rad: float = codec.SECTOR_WIDTH_RAD,
                 snr_scale: str = "raw", capture: CaptureSink | None = None,
                 bus_kwargs: dict | None = None) -> None:
        if snr_scale not in SNR_SCALES:
            raise DriverConfigError(
                f"snr_scale must be one of {', '.join(SNR_SCALES)}, got {snr_scale!r}")
        if not sensor.rate_hz > 0:
            raise DriverConfigError(f"sensor {sensor.id}: rate_hz must be > 0")
        if not isinstance(sensor.transport, CanTransport):
            raise DriverConfigError(f"sensor {sensor.id}: a µSharp hub needs a CAN transport, "
                                    f"got {sensor.transport!r}")
        transport = sensor.transport
        self.sensor = sensor
        self.sectors = tuple(sectors if sectors is not None else (transport.radar_id,))
        for s in self.sectors:
            codec.sector_bearing_rad(s)  # validates 0..7
        self.timing = timing or UsharpTiming()
        self.min_range_m = min_range_m
        self.sigma_bearing_rad = sector_width_rad / math.sqrt(12.0)
        self._snr = SNR_SCALES[snr_scale]
        self.clock = clock
        self.sleep = sleep
        self.counters = DriverHealth()
        opener = (lambda: bus) if bus is not None else (
            lambda: open_bus(transport, **(bus_kwargs or {})))
        self.link = CanLink(opener, self.counters, clock, capture)
        self.state_codes: tuple[int, ...] | None = None
        self.unexpected_sectors: set[int] = set()

    @classmethod
    def from_sensors(cls, sensors: Sequence[SensorConfig]) -> UsharpDriver:
        """The registry's constructor: one hub per configured sensor."""
        (sensor,) = sensors
        return cls(sensor)

    @property
    def health(self) -> Mapping[str, DriverHealth]:
        return {self.sensor.id: self.counters}

    @property
    def period_s(self) -> float:
        return 1.0 / self.sensor.rate_hz

    def open(self) -> None:
        """Open the bus; raises ``CanTransportError`` naming the interface if it cannot."""
        self.link.open()

    def close(self) -> None:
        """Close the bus; a no-op once closed (``aclose`` calls it too)."""
        self.link.close()

    def initialise(self) -> bool:
        """INIT, CHECK_LED, REQ_STATE; True if the state frame came back in time.

        A missing state frame is not fatal (the reference driver polls data regardless).
        """
        self.link.send(codec.encode_command(codec.Command.INIT))
        self.sleep(self.timing.init_wait_s)
        self.link.send(codec.encode_command(codec.Command.CHECK_LED))
        self.sleep(self.timing.led_wait_s)
        self.state_codes = None
        self.link.send(codec.encode_command(codec.Command.REQ_STATE))
        deadline = self.clock() + self.timing.state_timeout_s
        parts: dict[int, list[codec.DataPart]] = {}
        while self.state_codes is None and (remaining := deadline - self.clock()) > 0:
            self._take(self.link.recv(remaining), parts)
        return self.state_codes is not None

    def poll(self) -> UsharpCycle:
        """Send REQ_DATA, listen one period, convert what came back."""
        window = self.request()
        while (remaining := window.start + self.period_s - self.clock()) > 0:
            self.listen(window, remaining)
        return self.finish(window)

    # ``poll`` in three steps, so a caller on a simulated clock (sitl/inprocess.py) runs
    # the same decode path without blocking: request, listen while the window is open
    # (``listen(window, 0.0)`` takes one buffered frame), finish.

    def request(self) -> PollWindow:
        """Send REQ_DATA and open this poll's listening window."""
        start = self.clock()
        self.link.send(codec.encode_command(codec.Command.REQ_DATA))
        return PollWindow(start, start)

    def listen(self, window: PollWindow, timeout: float) -> bool:
        """One frame (waiting up to ``timeout``) into ``window``; True if a hub frame."""
        got = self._take(self.link.recv(timeout), window.parts)
        if got:
            window.last_t = self.clock()
        return got

    def finish(self, window: PollWindow) -> UsharpCycle:
        """Convert what the window collected."""
        return self._convert(window.parts, window.last_t)

    def run(self, sink: Callable[[Scan], None], stop: Callable[[], bool],
            initialise: bool = True) -> None:
        """The worker loop: open, handshake, poll until ``stop()``; frame errors never escape."""
        self.open()
        try:
            if initialise:
                self.initialise()
            while not stop():
                sink(self.poll().scan)
        finally:
            self.close()

    def _take(self, frame: CanFrame | None, parts: dict[int, list[codec.DataPart]]) -> bool:
        """Decode one frame into ``parts``/state; True if it was a good hub frame."""
        if frame is None:
            return False
        try:
            msg = codec.decode(frame)
        except CanFrameError:
            self.counters.mark_malformed()
            return False
        if msg is None or isinstance(msg, codec.Command):
            return False  # foreign traffic, or another host's command
        self.counters.mark_frame(self.clock())
        if isinstance(msg, codec.StateReport):
            self.state_codes = msg.codes
        elif msg.sector in self.sectors:
            parts.setdefault(msg.sector, []).append(msg)
        else:
            self.unexpected_sectors.add(msg.sector)
            self.counters.mark_dropped()
        return True

    def _convert(self, parts: dict[int, list[codec.DataPart]], t: float) -> UsharpCycle:
        returns: list[Return] = []
        sid, sigma_r = self.sensor.id, self.sensor.sigma_range_m
        for sector in self.sectors:
            if sector not in parts:
                continue
            reading = codec.merge(sector, parts[sector])
            bearing = codec.sector_bearing_rad(sector)
            found = []
            for slot, cm, snr in reading.targets():
                r = cm / 100.0
                if not self.min_range_m <= r <= self.sensor.range_m:
                    self.counters.mark_out_of_range()
                    continue
                found.append(Return(sid, t, r, bearing, sigma_r, self.sigma_bearing_rad,
                                    None if snr is None else self._snr(snr), target_id=slot))
            if not found:
                self.counters.mark_no_return()
                found = [Return(sid, t, None, bearing, sigma_r, self.sigma_bearing_rad)]
            returns.extend(found)
        scan = Scan.from_returns(sid, t, returns, sigma_r, self.sigma_bearing_rad)
        scan.meta["sectors_missing"] = float(sum(s not in parts for s in self.sectors))
        return UsharpCycle(returns, scan)
