"""Per-driver health counters, shared by every device driver (serial and CAN).

WHY a separate, clock-free object: the asyncio shell decides whether a sensor is fit to
trust (fresh, at its expected rate, not spewing garbage) and the SITL/tests must be able to
check those decisions deterministically. So every method takes the time as an argument and
nothing here reads a clock; the driver stamps events with its injected clock.

Counter meanings (all monotonically increasing):

- ``frames``: well-formed frames/lines decoded (a "no return" frame is still a good frame).
- ``malformed``: bytes/lines/packets that failed to decode (bad CRC, garbage, bad number).
- ``dropped``: well-formed frames discarded on purpose (queue full, unexpected reply).
- ``out_of_range``: decoded distances outside the sensor's valid span, emitted as no return.
- ``no_return``: frames whose encoding means "no target" (lost signal, beyond max range).
- ``reconnects``: transport re-opens or device re-initialisations after a loss.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from companion.errors import DriverConfigError


@dataclass
class DriverHealth:
    """Counters plus a sliding-window frame rate; ``window_s`` is the rate window length."""

    window_s: float = 1.0
    frames: int = 0
    malformed: int = 0
    dropped: int = 0
    out_of_range: int = 0
    no_return: int = 0
    reconnects: int = 0
    last_frame_t: float | None = None
    _times: deque[float] = field(default_factory=deque, repr=False)

    def __post_init__(self) -> None:
        if not self.window_s > 0:
            raise DriverConfigError(f"window_s must be > 0, got {self.window_s!r}")

    def _prune(self, now: float) -> None:
        cutoff = now - self.window_s
        while self._times and self._times[0] <= cutoff:
            self._times.popleft()

    def mark_frame(self, t: float) -> None:
        """A well-formed frame arrived at time ``t`` (seconds, the driver's clock)."""
        self.frames += 1
        self.last_frame_t = t if self.last_frame_t is None else max(self.last_frame_t, t)
        self._times.append(t)
        self._prune(t)

    def mark_malformed(self, n: int = 1) -> None:
        self.malformed += n

    def mark_dropped(self, n: int = 1) -> None:
        self.dropped += n

    def mark_out_of_range(self, n: int = 1) -> None:
        self.out_of_range += n

    def mark_no_return(self, n: int = 1) -> None:
        self.no_return += n

    def mark_reconnect(self, n: int = 1) -> None:
        self.reconnects += n

    def frame_rate_hz(self, now: float) -> float:
        """Good frames per second over the last ``window_s`` seconds ending at ``now``."""
        self._prune(now)
        return sum(1 for t in self._times if t <= now) / self.window_s

    def age_s(self, now: float) -> float | None:
        """Seconds since the last good frame; None if there has never been one."""
        if self.last_frame_t is None:
            return None
        return max(0.0, now - self.last_frame_t)

    def snapshot(self, now: float) -> dict[str, float | int | None]:
        """A plain dict for logs, the CLI probe and the app's health report."""
        return {
            "frames": self.frames,
            "malformed": self.malformed,
            "dropped": self.dropped,
            "out_of_range": self.out_of_range,
            "no_return": self.no_return,
            "reconnects": self.reconnects,
            "rate_hz": self.frame_rate_hz(now),
            "age_s": self.age_s(now),
        }
