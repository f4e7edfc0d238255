"""T-79 driver: start the radars, assemble SOF..EOF scans per radar id, emit ``Scan``s.

One driver owns one bus and every T-79 on it (ids 0..9), because start/stop on ``0x100``
carry no radar id and reach them all, and an slcan adapter can be opened only once.
How that maps onto the driver contract (companion/drivers/base.py): the registry groups
every ``t79`` sensor of one ``(interface, channel)`` into one driver, whose
``measurements()`` yields each radar's ``Scan`` under that radar's ``sensor_id``, and whose
``health`` holds one entry per sensor id plus ``"link"`` for the bus itself (frames that do
not convert, re-opens). The ``radar_id`` of each sensor's ``CanTransport`` picks its
frames. A worker thread runs the blocking python-can loop (``ThreadedCanDriver``).

The ``0x101`` ack is counted in ``acks`` and otherwise ignored: it cannot tell radars
apart and carries no measurement.

If a radar stays silent for ``restart_after_s`` the start command is sent again (a radar
powered after the companion, or one that was reset), counted as a reconnect.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence

import can
import numpy as np

from companion.config import CanTransport, SensorConfig
from companion.drivers.can_frame import CanFrame, CanFrameError
from companion.drivers.can_link import CanLink, CaptureSink, ThreadedCanDriver, open_bus
from companion.drivers.health import DriverHealth
from companion.drivers.t79 import codec
from companion.errors import DriverConfigError
from companion.measurement import Scan

MIN_RANGE_M = 0.5  # T-79 spec (docs/protocols.md §4.1)
STREAMS = {"raw": codec.StreamMask.RAW, "tracked": codec.StreamMask.TRACKED}


class T79Driver(ThreadedCanDriver):
    """``stream`` picks the raw detections (our own tracker runs on them) or the radar's tracks."""

    def __init__(self, sensors: Sequence[SensorConfig], *, bus: can.BusABC | None = None,
                 clock: Callable[[], float] = time.monotonic, stream: str = "raw",
                 min_range_m: float = MIN_RANGE_M, restart_after_s: float = 1.0,
                 capture: CaptureSink | None = None, bus_kwargs: dict | None = None) -> None:
        if not sensors:
            raise DriverConfigError("T79Driver needs at least one sensor")
        if stream not in STREAMS:
            raise DriverConfigError(f"stream must be one of {', '.join(STREAMS)}, got {stream!r}")
        transports = [_can(s) for s in sensors]
        ids = [t.radar_id for t in transports]
        if len(set(ids)) != len(ids):
            raise DriverConfigError(f"two sensors share a T-79 radar id: {ids}")
        buses = {(t.interface, t.channel) for t in transports}
        if len(buses) != 1:
            raise DriverConfigError(
                f"T-79 sensors of one driver must share one bus, got {sorted(buses)}")
        self.sensors = {t.radar_id: s for t, s in zip(transports, sensors, strict=True)}
        self.radar_health = {n: DriverHealth() for n in self.sensors}
        self.assemblers = {n: codec.ScanAssembler(n, h) for n, h in self.radar_health.items()}
        self.stream = stream
        self.min_range_m = min_range_m
        self.restart_after_s = restart_after_s
        self.clock = clock
        self.link_health = DriverHealth()
        self.acks = 0
        first = transports[0]
        opener = (lambda: bus) if bus is not None else (
            lambda: open_bus(first, **(bus_kwargs or {})))
        self.link = CanLink(opener, self.link_health, clock, capture)
        self._last_start = -float("inf")

    @classmethod
    def from_sensors(cls, sensors: Sequence[SensorConfig]) -> T79Driver:
        """The registry's constructor: every T-79 of one bus, from the config."""
        return cls(sensors)

    @property
    def health(self) -> Mapping[str, DriverHealth]:
        """The bus's counters as ``"link"``, then each radar's under its sensor id."""
        return {"link": self.link_health,
                **{self.sensors[n].id: h for n, h in self.radar_health.items()}}

    def open(self) -> None:
        """Open the bus and start the radars; raises ``CanTransportError`` if it cannot open."""
        self.link.open()
        self.start()

    def start(self) -> None:
        self.link.send(codec.encode_start(STREAMS[self.stream]))
        self._last_start = self.clock()

    def stop_radars(self) -> None:
        self.link.send(codec.encode_stop())

    def close(self) -> None:
        """Stop the radars and close the bus; a no-op once closed (``aclose`` calls it too)."""
        if self.link.bus is not None:
            self.stop_radars()
        self.link.close()

    def step(self, timeout: float) -> list[Scan]:
        """Handle at most one frame (waiting up to ``timeout``); the scans it completed."""
        self._restart_if_silent()
        frame = self.link.recv(timeout)
        return [] if frame is None else self.handle(frame)

    def handle(self, frame: CanFrame) -> list[Scan]:
        """Route one frame to its radar's assembler; malformed frames are counted, not raised."""
        try:
            msg = codec.decode(frame)
        except CanFrameError:
            self._health_for(frame).mark_malformed()
            return []
        if isinstance(msg, codec.Ack):
            self.acks += 1
            return []
        radar = getattr(msg, "radar", None)
        if radar not in self.assemblers:
            return []  # foreign traffic, commands, or radars not configured
        self.radar_health[radar].mark_frame(self.clock())
        done = self.assemblers[radar].feed(msg)
        return [] if done is None else [self._to_scan(done)]

    def run(self, sink: Callable[[Scan], None], stop: Callable[[], bool],
            poll_s: float = 0.05) -> None:
        """The worker loop: open, start, deliver scans until ``stop()``; stops the radars."""
        self.open()
        try:
            while not stop():
                for scan in self.step(poll_s):
                    sink(scan)
        finally:
            self.close()

    def _restart_if_silent(self) -> None:
        now = self.clock()
        if now - self._last_start < self.restart_after_s:
            return
        ages = [h.age_s(now) for h in self.radar_health.values()]
        if any(a is None or a >= self.restart_after_s for a in ages):
            for h, a in zip(self.radar_health.values(), ages, strict=True):
                if a is not None and a >= self.restart_after_s:
                    h.mark_reconnect()
            self.start()

    def _health_for(self, frame: CanFrame) -> DriverHealth:
        """A malformed radar frame counts on that radar; anything else on the link."""
        ours = frame.arbitration_id & ~0xF in codec.RADAR_BASES
        return self.radar_health.get(frame.arbitration_id & 0xF, self.link_health) if ours \
            else self.link_health

    def _to_scan(self, done: codec.AssembledScan) -> Scan:
        sensor, health = self.sensors[done.radar], self.radar_health[done.radar]
        sign = _can(sensor).azimuth_sign
        kept = []
        for t in done.tracked if self.stream == "tracked" else done.raw:
            if t.range_cm < 0:
                health.mark_malformed()
            elif not self.min_range_m <= t.range_m <= sensor.range_m:
                health.mark_out_of_range()
            else:
                kept.append(t)
        if not kept:
            health.mark_no_return()
        return Scan(
            sensor_id=sensor.id, t=self.clock(),
            bearings_rad=np.array([t.bearing_rad(sign) for t in kept], dtype=float),
            ranges_m=np.array([t.range_m for t in kept], dtype=float),
            sigma_range_m=sensor.sigma_range_m, sigma_bearing_rad=sensor.sigma_bearing_rad,
            snr=np.array([t.snr for t in kept], dtype=float),
            radial_speed_mps=np.array([t.radial_speed_mps for t in kept], dtype=float),
            target_ids=np.array([t.target_id for t in kept], dtype=int),
            meta={"radar_id": float(done.radar), "targets_on_wire": float(
                len(done.tracked if self.stream == "tracked" else done.raw))},
        )


def _can(sensor: SensorConfig) -> CanTransport:
    if not isinstance(sensor.transport, CanTransport):
        raise DriverConfigError(f"sensor {sensor.id}: a T-79 needs a CAN transport, "
                                f"got {sensor.transport!r}")
    return sensor.transport
