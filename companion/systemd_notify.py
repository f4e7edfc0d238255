"""systemd's readiness and watchdog protocol for ``companion run`` (deploy/companion.service).

WHY: on the aircraft the companion runs as a ``Type=notify`` service with ``WatchdogSec``
(docs/deploy.md). systemd then knows it is up only once the guidance loop runs with its
MAVLink transport open (``READY=1``), and restarts it when the loop stops ticking: the
keep-alive (``WATCHDOG=1``) is sent from the guidance loop itself, never from a timer of
its own, so a loop stalled by a blocking call or a busy driver stops the pings and systemd
kills and restarts the process (``Restart=on-failure``). Its heartbeat to the autopilot is sent from
the same loop, so the autopilot's companion watchdog (deploy/plane_companion_watchdog.lua)
sees the same stall and leaves GUIDED.

The datagrams are sent by ``sdnotify`` (pure Python, the sd_notify(3) protocol: one
AF_UNIX datagram to ``$NOTIFY_SOCKET``, an abstract socket when it starts with ``@``).
Everything here is a no-op when ``NOTIFY_SOCKET`` is unset (run by hand, in tests, in
the SITL). The keep-alive goes out every half of ``$WATCHDOG_USEC`` (what
sd_watchdog_enabled(3) recommends), and only if ``$WATCHDOG_PID`` is unset or ours.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping

from sdnotify import SystemdNotifier


def watchdog_interval_s(environ: Mapping[str, str], pid: int) -> float | None:
    """The service's WatchdogSec in seconds, or None if no watchdog is asked of ``pid``."""
    usec, owner = environ.get("WATCHDOG_USEC", ""), environ.get("WATCHDOG_PID", "")
    if owner and (not owner.isdigit() or int(owner) != pid):
        return None
    return int(usec) / 1e6 if usec.isdigit() and int(usec) > 0 else None


class Notifier:
    """READY / WATCHDOG / STATUS / STOPPING from the guidance loop; a no-op outside systemd."""

    def __init__(self) -> None:
        self.enabled = bool(os.environ.get("NOTIFY_SOCKET"))
        self._sd = SystemdNotifier() if self.enabled else None
        interval = watchdog_interval_s(os.environ, os.getpid()) if self.enabled else None
        self.ping_every_s = None if interval is None else interval / 2.0
        self.ready = False
        self.pings = 0
        self._next_ping = -math.inf

    def _send(self, state: str) -> None:
        if self._sd is not None:
            self._sd.notify(state)

    def tick(self, now: float, link_up: bool = True) -> None:
        """One guidance tick at loop time ``now``: READY=1 the first time the MAVLink
        transport is up (``link_up``), and the keep-alive whenever half the watchdog
        interval has passed since the last one (systemd counts it only after READY)."""
        if self._sd is None:
            return
        if link_up and not self.ready:
            self.ready = True
            self._send("READY=1")
        if self.ping_every_s is not None and now >= self._next_ping:
            self._next_ping = now + self.ping_every_s
            self.pings += 1
            self._send("WATCHDOG=1")

    def status(self, text: str) -> None:
        """One line for ``systemctl status`` (newlines would start new assignments)."""
        self._send("STATUS=" + " ".join(text.split()))

    def stopping(self) -> None:
        self._send("STOPPING=1")
