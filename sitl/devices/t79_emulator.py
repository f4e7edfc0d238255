"""A simulated Ainstein T-79 (ZOI firmware) on CAN, built on the companion's codec.

After a start command on 0x100 it acks on 0x101 and streams, every 1/``rate_hz`` s,
SOF, the targets the ``targets`` callback supplies (raw and/or tracked per the start
mask) and EOF; a stop command acks and stops. Targets take CCW bearings (our frame); the
wire azimuth is ``azimuth_sign`` x bearing, the same sign the driver applies back.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import NamedTuple

import can

from companion.drivers.can_frame import CanFrame, CanFrameError
from companion.drivers.t79 import codec
from sitl.devices.can_emulator import CanEmulator


class TrueTarget(NamedTuple):
    range_m: float
    azimuth_rad: float  # CCW from boresight
    radial_speed_mps: float  # + away
    snr: int = 60


TargetsFn = Callable[[float], Sequence[TrueTarget]]


class T79Emulator(CanEmulator):
    """One radar with CAN id offset ``radar_id``; several can share a bus."""

    def __init__(self, bus: can.BusABC, targets: TargetsFn, *, radar_id: int = 0,
                 rate_hz: float = 20.0, azimuth_sign: int = -1,
                 clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__(bus, clock)
        self.targets = targets
        self.radar_id = radar_id
        self.period_s = 1.0 / rate_hz
        self.azimuth_sign = azimuth_sign
        self.mask: codec.StreamMask | None = None  # None: stopped
        self._next_scan = 0.0

    def handle(self, frame: CanFrame, now: float) -> list[CanFrame]:
        try:
            msg = codec.decode(frame)
        except CanFrameError:
            return []
        if not isinstance(msg, codec.Command):
            return []
        if msg.code is codec.CommandCode.START:
            mask = msg.data[2]
            self.mask = codec.StreamMask(mask) if 1 <= mask <= 3 else codec.StreamMask(3)
            self._next_scan = now
        elif msg.code is codec.CommandCode.STOP:
            self.mask = None
        return [codec.encode_ack(msg.code)]

    def idle_s(self, now: float) -> float:
        return 0.05 if self.mask is None else max(0.0, min(0.05, self._next_scan - now))

    def tick(self, now: float) -> list[CanFrame]:
        if self.mask is None or now < self._next_scan:
            return []
        self._next_scan = max(self._next_scan + self.period_s, now)
        return self.scan_frames(now)

    def scan_frames(self, now: float) -> list[CanFrame]:
        """SOF, the targets of each requested stream, EOF."""
        truth = list(self.targets(now))[:codec.MAX_TARGETS_PER_SCAN]
        mask = self.mask or codec.StreamMask(3)
        out = [codec.encode_sof(self.radar_id)]
        for tracked, bit in ((False, codec.StreamMask.RAW), (True, codec.StreamMask.TRACKED)):
            if mask & bit:
                out += [codec.encode_target(codec.quantise_target(
                    self.radar_id, tracked, i, t.snr, t.range_m, t.azimuth_rad,
                    t.radial_speed_mps, self.azimuth_sign)) for i, t in enumerate(truth)]
        out.append(codec.encode_eof(self.radar_id))
        return out
