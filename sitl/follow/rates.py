"""Counting arrivals: the achieved rate of a message stream or of a device's samples."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass
class Arrivals:
    """How many, and when the first and the last came (any one clock)."""

    count: int = 0
    first: float = math.nan
    last: float = math.nan

    def add(self, t: float) -> None:
        if not self.count:
            self.first = t
        self.count += 1
        self.last = t

    @property
    def rate_hz(self) -> float:
        """Mean rate between the first and the last (0 with fewer than two)."""
        span = self.last - self.first
        return (self.count - 1) / span if self.count > 1 and span > 0 else 0.0
