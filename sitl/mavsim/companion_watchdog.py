"""The emulated ArduPlane's companion watchdog: the rule of deploy/plane_companion_watchdog.lua.

WHY: ArduPlane's own GCS failsafe counts only the ground station's heartbeats, so a
companion that dies while the aircraft is in GUIDED (43002 holds the last course for ever)
is not noticed by the autopilot (docs/companion.md "ArduPlane parameters to check before
flight"). The shipped Lua applet, a Plane port of ArduPilot's
``libraries/AP_Scripting/applets/companion_watchdog.lua`` (Copter-only), closes that gap;
this module is the same rule inside the SITL so tier 2 and tier 3 fly with it.

The rule, as the applet runs it every ``UPDATE_S`` (100 ms):

- every HEARTBEAT received since the last update whose (sysid, compid) matches
  (CWD_SYSID, CWD_COMPID; 0 matches any) stamps "companion heard" with the update's time;
  the companion is *present* while that stamp is younger than max(CWD_TIMEOUT, 1) s;
- outside "armed and GUIDED" the watchdog is idle and forgets the GUIDED stint;
- in GUIDED it *monitors* once the companion has been present during this stint (so a
  GUIDED flown from a ground station alone, without a companion, is never changed);
- with CWD_ENABLE ≥ 1, a monitored stint whose companion is no longer present asks for
  CWD_MODE once; a refused mode change is asked again at the next update.

The parameters are the emulated vehicle's (``sitl.flight.params``: CWD_*), so
``SitlConfig(params={"CWD_ENABLE": 1, ...})``, ``sitl autopilot --param`` or a PARAM_SET
turns it on. CWD_ENABLE defaults to 0 here — an ArduPlane without the script has no
watchdog — while the applet itself defaults it to 1 once installed (docs/deploy.md).
Not emulated: the applet's 10-message receive queue (a flood of other HEARTBEATs could
overflow it on the aircraft).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mav

from sitl.mavsim.plane import ACCEPTED, GUIDED, PlaneVehicle

UPDATE_S = 0.1  # the applet's period (100 ms)


@dataclass
class CompanionWatchdog:
    """The applet's state for one vehicle; ``heard`` per HEARTBEAT, ``update`` every tick."""

    vehicle: PlaneVehicle
    triggers: int = 0  # mode changes asked for (a refused one counts each time)
    _heard: bool = False
    _last_heard_ms: int | None = None  # the applet's clock: millis(), integer ms
    _next_update_ms: int | None = None
    _present: bool = False
    _was_guided: bool = False
    _monitoring: bool = False
    _triggered: bool = False
    log: list[tuple[float, str]] = field(default_factory=list)

    def heard(self, sysid: int, compid: int) -> None:
        """A HEARTBEAT arrived from (sysid, compid): noted if it is the companion's."""
        p = self.vehicle.params
        want_sys, want_comp = int(p["CWD_SYSID"]), int(p["CWD_COMPID"])
        if (want_sys == 0 or sysid == want_sys) and (want_comp == 0 or compid == want_comp):
            self._heard = True

    def update(self, t: float) -> None:
        """Run the rule if an update is due at sim time ``t`` (every ``UPDATE_S``)."""
        now_ms = round(t * 1000.0)
        if self._next_update_ms is not None and now_ms < self._next_update_ms:
            return
        self._next_update_ms = now_ms + round(UPDATE_S * 1000.0)
        if self._heard:
            self._heard, self._last_heard_ms = False, now_ms
        p, v = self.vehicle.params, self.vehicle
        present = (self._last_heard_ms is not None
                   and now_ms - self._last_heard_ms < max(p["CWD_TIMEOUT"], 1.0) * 1000.0)
        if present and not self._present:
            self._say(t, mav.MAV_SEVERITY_INFO, "CWD: companion heartbeat detected")
        self._present = present
        if not (v.armed and v.mode == GUIDED):
            self._was_guided = self._monitoring = self._triggered = False
            return
        if not self._was_guided:
            self._was_guided, self._monitoring = True, present
        if p["CWD_ENABLE"] < 1:
            return
        if present:
            self._monitoring = True
            return
        if self._monitoring and not self._triggered:
            mode = math.floor(p["CWD_MODE"])
            self.triggers += 1
            self._triggered = v.set_mode(mode) == ACCEPTED
            verdict = "" if self._triggered else " refused"
            self._say(t, mav.MAV_SEVERITY_CRITICAL,
                      f"CWD: companion heartbeat lost, mode {mode}{verdict}")

    def _say(self, t: float, severity: int, text: str) -> None:
        self.log.append((t, text))
        self.vehicle.say(severity, text)
