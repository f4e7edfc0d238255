"""How an LW20 distance value becomes a range or "no return" (never a fake distance).

WHY in one place: MMI text, the legacy ``d`` reply, servo-scan samples and LWNX cmd 44 all
carry metres (or cm) with in-band "no target" encodings, and each must be mapped the same
way:

- ``<= 0`` (MMI ``-1.00`` "beyond max range" [AP-I]; LWNX ``<= 0``, whose LW20 encoding is
  [undocumented]) -> no return.
- the LightWare family lost-signal flags (130, 160, 230, 250 m), only when they exceed the
  sensor's max range + 1 m [AP-S ``is_lost_signal_distance``] -> no return.
- any other value beyond max range + 1 m -> out of range (counted apart, also no return).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Collection

LOST_SIGNAL_FLAGS_M: tuple[float, ...] = (130.0, 160.0, 230.0, 250.0)
MAX_RANGE_MARGIN_M = 1.0


class Verdict(enum.Enum):
    OK = "ok"
    NO_RETURN = "no_return"
    OUT_OF_RANGE = "out_of_range"


def classify(value_m: float, max_range_m: float,
             lost_signal_flags_m: Collection[float] = LOST_SIGNAL_FLAGS_M) -> Verdict:
    """The verdict on one decoded distance value (metres)."""
    if not math.isfinite(value_m) or value_m <= 0.0:
        return Verdict.NO_RETURN
    if value_m > max_range_m + MAX_RANGE_MARGIN_M:
        if any(abs(value_m - f) < 0.005 for f in lost_signal_flags_m):
            return Verdict.NO_RETURN
        return Verdict.OUT_OF_RANGE
    return Verdict.OK
