"""CAN replay: a python-can bus that plays a capture back into the unchanged driver.

WHY a ``BusABC`` and not a side door into the decoder: the point of a replay is to run
the *same* driver code (polling, windowing, assembly, health) on recorded traffic. The
bus keeps the recording's request/response order: a recorded ``tx`` frame is a gate
that opens only when the driver sends something, so a polled device (the µSharp hub)
answers each poll with the frames that answered it in flight, while a streaming device
(the T-79) plays straight through. ``clock`` returns recorded time; a wait at a closed
gate or at the end passes simulated time instead of sleeping, so replay runs as fast as
the driver can decode.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import can

from companion.drivers.capture import CaptureRecord


class ReplayBus(can.BusABC):
    """Plays the CAN records of a capture; what the driver sends is kept in ``sent``."""

    def __init__(self, records: Iterable[CaptureRecord], channel: str = "replay",
                 **kwargs: Any) -> None:
        self._records = [r for r in records if r.kind == "can"]
        self._i = 0
        self._t = self._records[0].t if self._records else 0.0
        self._gate_credits = 0
        self.sent: list[can.Message] = []
        super().__init__(channel=channel, **kwargs)

    def clock(self) -> float:
        return self._t

    @property
    def exhausted(self) -> bool:
        """True once every recorded frame has been delivered or passed."""
        return self._i >= len(self._records)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent.append(msg)
        self._gate_credits += 1

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """The next recorded rx frame; at a closed gate or the end, None after "waiting".

        Overrides ``BusABC.recv``, whose real-time retry loop would spin on a replay.
        """
        while self._i < len(self._records):
            rec = self._records[self._i]
            if rec.dir == "tx":
                if not self._gate_credits:
                    break
                self._gate_credits -= 1
            self._i += 1
            self._t = max(self._t, rec.t)
            if rec.dir == "rx":
                return rec.can_message()
        self._t += timeout or 0.0
        return None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.recv(timeout), False
