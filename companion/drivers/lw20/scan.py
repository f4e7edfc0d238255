"""Servo-scan samples -> ``Scan`` (one sweep of the LW20 on its servo = one LIDAR look).

WHY a sweep ends where the angle turns back: the LW20 streams one ``ss:<deg>,<first>,
<last>`` sample per servo step, sweeping SFL..SFH (bidirectional) or SFL->SFH and jumping
back (unidirectional, ``#ST,1``); either way a change of the angle's direction closes a
sweep, which fusion then treats as one instantaneous scan (the study's assumption).

The sign of the servo angle relative to the aircraft is [undocumented]: ``angle_sign``
(+1: a positive servo angle is counter-clockwise from boresight, the project's
convention) and ``angle_offset_rad`` come from settings, see docs/lw20.md.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from companion.errors import DriverConfigError
from companion.measurement import Scan


@dataclass
class ScanAssembler:
    """Collects samples and returns a ``Scan`` each time a sweep completes."""

    sensor_id: str
    sigma_range_m: float
    sigma_bearing_rad: float
    angle_sign: int = 1
    angle_offset_rad: float = 0.0
    max_gap_s: float = 0.5
    max_samples: int = 4096
    _angles: list[float] = field(default_factory=list, repr=False)
    _ranges: list[float] = field(default_factory=list, repr=False)
    _t_last: float | None = None
    _direction: int = 0

    def __post_init__(self) -> None:
        if self.angle_sign not in (-1, 1):
            raise DriverConfigError(f"angle_sign must be -1 or 1, got {self.angle_sign!r}")

    def _flush(self) -> Scan | None:
        if len(self._angles) < 2 or self._t_last is None:
            self._angles, self._ranges = [], []
            return None
        deg = np.asarray(self._angles)
        scan = Scan(
            sensor_id=self.sensor_id, t=self._t_last,
            bearings_rad=self.angle_sign * np.radians(deg) + self.angle_offset_rad,
            ranges_m=np.asarray(self._ranges), sigma_range_m=self.sigma_range_m,
            sigma_bearing_rad=self.sigma_bearing_rad,
            meta={"start_deg": float(deg[0]), "end_deg": float(deg[-1])},
        )
        self._angles, self._ranges = [], []
        return scan

    def add(self, t: float, angle_deg: float, range_m: float) -> Scan | None:
        """Add one sample (servo degrees, metres or NaN = no return) taken at ``t``.

        Returns the sweep this sample completed, if any.
        """
        done: Scan | None = None
        if self._t_last is not None and t - self._t_last > self.max_gap_s:
            done = self._flush()
            self._direction = 0
        if self._angles:
            step = angle_deg - self._angles[-1]
            direction = (step > 0) - (step < 0)
            if direction and not self._direction:
                self._direction = direction
            elif direction and direction != self._direction:
                done = self._flush()  # the sweep turned back: this sample opens the next
                self._direction = 0
        if len(self._angles) >= self.max_samples:
            done = self._flush()
        self._angles.append(angle_deg)
        self._ranges.append(range_m)
        self._t_last = t
        return done
