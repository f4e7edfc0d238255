"""Driver measurements -> one batch-1 ``SensorFrameBatch`` per configured sensor per step.

Drivers run at their own rates (an LW20 at 388 Hz, a radar at 20-90 Hz) and the guidance
at ``guidance_rate_hz``; the inbox keeps, per sensor, the latest look that arrived since
the last step and hands fusion exactly what the fast-time simulator's sensors hand it
(sitl/fastsim/sensors.py): the latest sample once per step, ``fresh`` False and all-NaN
ranges when nothing new came. A faster sensor is decimated, as the simulator does.

Shapes: a laser is one beam; a LIDAR sweep its beams; a radar frame is padded with NaN
to ``RADAR_WIDTH`` targets (the nearest are kept if there are more, counted in
``truncated``), so detection shapes do not change from step to step.

σ: a measurement's own σ (e.g. a µSharp sector's bearing σ from its width) wins over
the layout's, which is only the fallback when a driver reports none.

Time: each frame keeps its measurement's own ``t`` (the driver's ``time.monotonic()``
stamp, the same clock as the app loop's ``loop.time()``), so fusion predicts each look to
when it was measured, not to when it arrived (companion/fusion/pipeline.py). The age for
the stale-sensor failsafe is from that time too: a late look is as old as its data.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.batch import SensorFrameBatch
from companion.config import Config, SensorConfig
from companion.errors import DriverError
from companion.measurement import Return, Scan

RADAR_WIDTH = 16


class UnknownSensorError(DriverError, KeyError):
    """A measurement names a sensor id that is not in the layout."""


# ranges, bearings, σ_r, σ_a, t; one beam's range and bearing may be numbers (range None:
# no return), arrays are built when a step takes the look
_Look = tuple[np.ndarray | float | None, np.ndarray | float, float, float, float]


@dataclass
class _Slot:
    index: int
    cfg: SensorConfig
    latest: _Look | None = None  # the raw look; its frame is built when a step takes it
    received_t: float = -math.inf
    width: int = 1
    looks: int = 0  # measurements received so far (the flight log's replay bookkeeping)


def _sigma(value: float, fallback: float) -> float:
    return value if math.isfinite(value) and value > 0.0 else fallback


class SensorInbox:
    """Collects measurements by sensor id; ``frames(t)`` empties it once per step."""

    def __init__(self, cfg: Config) -> None:
        self._slots = {s.id: _Slot(i, s, width=RADAR_WIDTH if s.kind == "radar" else 1)
                       for i, s in enumerate(cfg.sensors)}
        self.truncated = 0
        self.received = 0

    @property
    def sensor_ids(self) -> tuple[str, ...]:
        return tuple(self._slots)

    def _slot(self, sensor_id: str) -> _Slot:
        try:
            return self._slots[sensor_id]
        except KeyError:
            raise UnknownSensorError(f"measurement from sensor {sensor_id!r}, which is not in "
                                     f"the layout ({', '.join(self._slots) or 'none'})") from None

    def put(self, m: Return | Scan, t: float) -> None:
        """A driver's measurement, arriving at ``t`` (the shell's monotonic clock).

        The look is kept at its own ``m.t``; a stamp later than its arrival (a driver on
        another clock) is clamped to ``t``, so no look is ever fresher than its arrival.
        """
        slot = self._slot(m.sensor_id)
        cfg = slot.cfg
        t_meas = min(m.t, t) if math.isfinite(m.t) else t
        if isinstance(m, Return) and cfg.kind != "radar":
            # one beam: kept as its two numbers, the arrays are built if a step takes it
            slot.width = 1
            self._store(slot, m.range_m, m.bearing_rad,
                        _sigma(m.sigma_range_m, cfg.sigma_range_m),
                        _sigma(m.sigma_bearing_rad, cfg.sigma_bearing_rad), t_meas)
            return
        if isinstance(m, Return):
            ranges = np.array([np.nan if m.range_m is None else m.range_m])
            bearings = np.array([m.bearing_rad])
        else:
            ranges, bearings = m.ranges_m, m.bearings_rad
        sig_r, sig_a = m.sigma_range_m, m.sigma_bearing_rad
        if cfg.kind == "radar":
            ranges, bearings = self._pad(ranges, bearings)
        elif cfg.kind == "laser" and ranges.size != 1:
            ranges, bearings = ranges[-1:], bearings[-1:]  # a laser look is one beam
        slot.width = ranges.size
        self._store(slot, ranges, bearings, _sigma(sig_r, cfg.sigma_range_m),
                    _sigma(sig_a, cfg.sigma_bearing_rad), t_meas)

    def _pad(self, ranges: np.ndarray, bearings: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r = np.asarray(ranges, dtype=float)
        b = np.asarray(bearings, dtype=float)
        real = np.isfinite(r) & np.isfinite(b)
        r, b = r[real], b[real]
        if r.size > RADAR_WIDTH:
            self.truncated += r.size - RADAR_WIDTH
            keep = np.argsort(r, kind="stable")[:RADAR_WIDTH]
            r, b = r[keep], b[keep]
        out_r = np.full(RADAR_WIDTH, np.nan)
        out_b = np.zeros(RADAR_WIDTH)
        out_r[:r.size], out_b[:b.size] = r, b
        return out_r, out_b

    def _store(self, slot: _Slot, ranges: np.ndarray | float | None,
               bearings: np.ndarray | float, sig_r: float, sig_a: float, stamp: float) -> None:
        """Keep the look; ``stamp`` is its measurement time.

        WHY raw: an LW20 streams ~39 looks per 10 Hz step and only the last is fused, so
        its frame is built once, in ``frames`` (the same arrays, the same values; a
        driver hands over fresh arrays per measurement and never touches them again). A
        single ``Return`` is kept as its range (None: no return) and bearing, not even as
        arrays: ~780 of them a second come from two LW20s.
        """
        slot.latest = (ranges, bearings, sig_r, sig_a, stamp)
        slot.received_t = stamp
        slot.looks += 1
        self.received += 1

    @staticmethod
    def _frame(slot: _Slot, look: _Look) -> SensorFrameBatch:
        ranges, bearings, sig_r, sig_a, stamp = look
        if not isinstance(ranges, np.ndarray):  # one beam, kept as numbers
            ranges = np.array([np.nan if ranges is None else ranges])
            bearings = np.array([bearings])
        r = np.where(np.isfinite(ranges) & (ranges >= 0.0), ranges, np.nan)
        b = np.where(np.isfinite(bearings), bearings, 0.0)
        return SensorFrameBatch(
            kind=slot.cfg.kind, sensor_index=slot.index, ranges=r[None, :].astype(float),
            bearings=b.astype(float), mount_yaw=np.array([slot.cfg.mount_yaw_rad]),
            sigma_r=sig_r, sigma_a=sig_a, fresh=np.ones(1, dtype=bool), t=stamp)

    def frames(self) -> list[SensorFrameBatch]:
        """One frame per sensor in layout order; each latest look is handed out once."""
        out = []
        for slot in self._slots.values():
            if slot.latest is not None:
                out.append(self._frame(slot, slot.latest))
                slot.latest = None
            else:
                out.append(SensorFrameBatch(
                    kind=slot.cfg.kind, sensor_index=slot.index,
                    ranges=np.full((1, slot.width), np.nan), bearings=np.zeros(slot.width),
                    mount_yaw=np.array([slot.cfg.mount_yaw_rad]),
                    sigma_r=slot.cfg.sigma_range_m, sigma_a=slot.cfg.sigma_bearing_rad,
                    fresh=np.zeros(1, dtype=bool)))
        return out

    def ages(self, t: float) -> dict[str, float]:
        """Seconds since each sensor's last look was measured (inf if never)."""
        return {sid: t - s.received_t for sid, s in self._slots.items()}

    def looks(self) -> dict[str, int]:
        """Measurements received so far per sensor id: which of a driver's measurements a
        step had seen (companion/logs: replay gives the core the same ones)."""
        return {sid: s.looks for sid, s in self._slots.items()}
