"""Fast-time flight loop: JSBSim physics at ``physics_hz`` and the autopilot at ``autopilot_hz``.

No sleeping and no wall clock: ``advance(seconds)`` runs as fast as the CPU allows, which is
what lets the in-process SITL run hundreds of times faster than real time. When the rates do
not divide (120 Hz physics, 50 Hz autopilot) the autopilot runs on the first physics step at
or after each of its due times and is handed the true elapsed time since its previous tick.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from sitl.flight.aircraft import Aircraft, AircraftState
from sitl.flight.autopilot import LowLevelAutopilot

# Called at every autopilot tick, before the autopilot, with the fresh state and the tick's dt:
# the place for navigation (L1, missions) and for a MAVLink emulator to read telemetry.
TickHook = Callable[[AircraftState, float], None]


class FlightSim:
    """Aircraft + low-level autopilot stepped together on a simulated clock."""

    def __init__(
        self,
        aircraft: Aircraft | None = None,
        autopilot: LowLevelAutopilot | None = None,
        physics_hz: float = 120.0,
        autopilot_hz: float = 50.0,
    ) -> None:
        if not 0.0 < autopilot_hz <= physics_hz:
            raise ValueError(f"need 0 < autopilot_hz <= physics_hz, got {autopilot_hz}, "
                             f"{physics_hz}")
        self.aircraft = aircraft or Aircraft(dt=1.0 / physics_hz)
        if abs(self.aircraft.dt * physics_hz - 1.0) > 1e-9:
            raise ValueError(f"aircraft dt {self.aircraft.dt} does not match {physics_hz} Hz")
        self.autopilot = autopilot or LowLevelAutopilot()
        self.ap_period = 1.0 / autopilot_hz
        self.tick_hook: TickHook | None = None
        # refreshed in place at every autopilot tick and at the end of ``advance``
        self.state = AircraftState()
        self._t_next_ap = 0.0
        self._t_last_ap = 0.0
        self.ticks = 0

    def reset(
        self,
        north_m: float = 0.0,
        east_m: float = 0.0,
        alt_m: float = 100.0,
        heading_rad: float = 0.0,
        airspeed_mps: float = 12.0,
        wind_ne_mps: tuple[float, float] = (0.0, 0.0),
    ) -> AircraftState:
        """Trimmed start (see ``Aircraft.reset``); the autopilot holds that altitude, speed,
        course. Returns ``self.state``."""
        ac = self.aircraft
        ac.reset(north_m, east_m, alt_m, heading_rad, airspeed_mps, wind_ne_mps)
        ac.read_state(self.state)
        self.autopilot.reset(self.state, ac.trim)
        self._t_last_ap = self.state.t_s
        self._t_next_ap = self.state.t_s  # first physics step runs the autopilot
        self.ticks = 0
        return self.state

    def set_wind(self, north_mps: float, east_mps: float, down_mps: float = 0.0) -> None:
        self.aircraft.set_wind(north_mps, east_mps, down_mps)

    def set_turbulence(self, severity: int, w20_mps: float) -> None:
        self.aircraft.set_turbulence(severity, w20_mps)

    @property
    def t_s(self) -> float:
        return self.aircraft.t_s

    @property
    def crashed(self) -> bool:
        return self.aircraft.crashed

    def advance(self, duration_s: float) -> AircraftState:
        """Fly ``duration_s`` of simulated time (stops early on a crash); returns ``state``."""
        if not (math.isfinite(duration_s) and duration_s >= 0.0):
            raise ValueError(f"duration must be finite and >= 0 s, got {duration_s!r}")
        ac = self.aircraft
        ap = self.autopilot
        state = self.state
        run_step = ac.run_step
        dt = ac.dt
        t = ac.t_s
        t_end = t + duration_s - 0.5 * dt
        period = self.ap_period
        hook = self.tick_hook
        while t < t_end:
            if t >= self._t_next_ap - 1e-9:
                ac.read_state(state)
                tick_dt = t - self._t_last_ap if self.ticks else period
                if hook is not None:
                    hook(state, tick_dt)
                ac.apply(ap.update(state, tick_dt))
                self._t_last_ap = t
                self._t_next_ap += period
                self.ticks += 1
            run_step()
            if ac.crashed:
                break
            t += dt
        ac.read_state(state)
        return state
