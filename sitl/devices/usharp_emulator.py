"""A simulated µSharp Patch CAN hub (docs/protocols.md §2.7), built on the companion's codec.

It answers REQ_STATE with the state frame and each REQ_DATA with F1/F2 of every present
radar, encoding the true ranges the ``ranges`` callback supplies (sector -> metres, any
order). It never streams. INIT/CHECK_LED need no answer; after CHECK_LED the hub can be
made deaf for ``mute_after_led_s`` to check that the driver waits for the self-test.
State codes are [undocumented], hence configurable.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Mapping, Sequence

import can

from companion.drivers.can_frame import CanFrame, CanFrameError
from companion.drivers.usharp import codec
from sitl.devices.can_emulator import CanEmulator

RangesFn = Callable[[float], Mapping[int, Sequence[float]]]
STATE_PRESENT = 0x01  # [undocumented]: any code; the driver only records them
STATE_ABSENT = 0x00


class UsharpHubEmulator(CanEmulator):
    """``present``: sectors with a radar; ranges outside [min, max] are not reported."""

    def __init__(self, bus: can.BusABC, ranges: RangesFn, *,
                 present: Iterable[int] = range(codec.N_SECTORS), snr: int = 0xB8,
                 min_range_m: float = 0.5, max_range_m: float = 50.0,
                 mute_after_led_s: float = 0.0, state_present: int = STATE_PRESENT,
                 state_absent: int = STATE_ABSENT,
                 clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__(bus, clock)
        self.ranges = ranges
        self.present = frozenset(present)
        for s in self.present:
            codec.data_ids(s)  # validates the sector index
        self.snr = snr
        self.min_range_m, self.max_range_m = min_range_m, max_range_m
        self.mute_after_led_s = mute_after_led_s
        self.state_codes = [state_present if s in self.present else state_absent
                            for s in range(codec.N_SECTORS)]
        self._deaf_until = -float("inf")

    def handle(self, frame: CanFrame, now: float) -> list[CanFrame]:
        if now < self._deaf_until:
            return []
        try:
            cmd = codec.decode(frame)
        except CanFrameError:
            return []  # a real hub ignores frames it does not understand
        if cmd is codec.Command.CHECK_LED:
            self._deaf_until = now + self.mute_after_led_s
        elif cmd is codec.Command.REQ_STATE:
            return [codec.encode_state(self.state_codes)]
        elif cmd is codec.Command.REQ_DATA:
            return self.data_frames(now)
        return []

    def data_frames(self, now: float) -> list[CanFrame]:
        """F1, F2 of each present radar, nearest target first, 0 cm in empty slots."""
        truth = self.ranges(now)
        out: list[CanFrame] = []
        for sector in sorted(self.present):
            cms = sorted(round(r * 100.0) for r in truth.get(sector, ())
                         if self.min_range_m <= r <= self.max_range_m)
            cms = cms[:codec.TARGETS_PER_SECTOR]
            out.extend(codec.encode_sector(sector, cms, [self.snr] * len(cms)))
        return out
