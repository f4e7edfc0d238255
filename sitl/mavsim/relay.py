"""A UDP relay vehicle <-> companion that parses both directions (nothing altered).

It sits where ``sitl autopilot --companion udp:...`` sends, forwards to the companion's
``udpin`` port, and sends the companion's replies back to the vehicle's socket, so a test
or a benchmark sees every MAVLink message on the wire, stamped (``time.monotonic``) when
it reached the relay. Subclasses say what they keep in ``on_message``: tier 3
(tests/test_companion_tier3.py) the companion's messages, the onboard benchmark
(benchmarks/onboard.py) the time of each mode command.
"""

from __future__ import annotations

import contextlib
import select
import socket
import threading
import time

from pymavlink.dialects.v20 import ardupilotmega as mav


class MavlinkRelay:
    """Forwards both ways on a thread; ``on_message`` gets each parsed message."""

    def __init__(self, listen_port: int, companion_port: int) -> None:
        self._vehicle_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._vehicle_side.bind(("127.0.0.1", listen_port))
        self._companion_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._companion_side.bind(("127.0.0.1", 0))
        self._companion = ("127.0.0.1", companion_port)
        self._vehicle: tuple[str, int] | None = None
        self._up = mav.MAVLink(None)  # companion -> vehicle
        self._down = mav.MAVLink(None)  # vehicle -> companion
        self._up.robust_parsing = self._down.robust_parsing = True
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="mavlink-relay", daemon=True)
        self._thread.start()

    def on_message(self, downlink: bool, msg: mav.MAVLink_message, t: float) -> None:
        """One message (``BAD_DATA`` included) from the vehicle (``downlink``) or the
        companion, received at ``t``; runs on the relay's thread."""

    def _run(self) -> None:
        socks = [self._vehicle_side, self._companion_side]
        while not self._stop.is_set():
            ready, _, _ = select.select(socks, [], [], 0.1)
            for s in ready:
                data, addr = s.recvfrom(65536)
                t = time.monotonic()
                with contextlib.suppress(OSError):  # the other end not up (yet)
                    if s is self._vehicle_side:
                        self._vehicle = addr
                        self._companion_side.sendto(data, self._companion)
                    elif self._vehicle is not None:
                        self._vehicle_side.sendto(data, self._vehicle)
                downlink = s is self._vehicle_side
                for m in (self._down if downlink else self._up).parse_buffer(data) or []:
                    self.on_message(downlink, m, t)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self._vehicle_side.close()
        self._companion_side.close()
