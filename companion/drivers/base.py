"""The one driver contract every sensor backend keeps, and the registry that finds them.

Modelled on python-can (one ``BusABC`` behind an interface registry keyed by a string)
and ArduPilot's AP_RangeFinder (a frontend that knows nothing of the wire, one backend
per device type, chosen by the ``RNGFNDx_TYPE`` parameter). Here the frontend is the
app (companion/app.py ``build_drivers``) and the key is the config's
``sensors[i].transport.protocol``.

A ``SensorDriver``:

- ``measurements()``: an async iterator of typed ``Return | Scan`` (companion/measurement.py),
  each stamped by the driver with ``time.monotonic()`` when its bytes arrived. It ends
  only when its source is exhausted (a replay); a live driver recovers on its own.
- ``health``: a mapping name -> ``DriverHealth``, the same counters for every driver
  (companion/drivers/health.py). The names are sensor ids, plus ``"link"`` for a driver
  whose bus carries several sensors (the T-79 bus's own counters).
- ``aclose()``: stop and release the device (port, bus, worker thread); idempotent.
- ``async with driver:`` closes it on exit.

One driver may serve several sensors of the layout: ``Backend.shared_by`` groups the
configured sensors (e.g. every T-79 on one CAN bus, since start/stop reach them all and an
adapter opens once) and ``build`` gets each group. Every measurement names its own
``sensor_id``, so the app routes them without knowing which driver made them.

Adding a device is one backend file (a class with ``from_sensors``) plus one
``register`` line in ``BACKENDS`` below; docs/drivers.md shows a worked example.
"""

from __future__ import annotations

import importlib
from collections.abc import AsyncIterator, Callable, Hashable, Mapping, Sequence
from dataclasses import dataclass
from types import TracebackType
from typing import Protocol, runtime_checkable

from companion.config import CanTransport, SensorConfig, SerialTransport
from companion.drivers.health import DriverHealth
from companion.errors import DriverConfigError
from companion.measurement import Return, Scan

Measurement = Return | Scan


@runtime_checkable
class SensorDriver(Protocol):
    """What the app needs from any device driver (see the module docstring)."""

    @property
    def health(self) -> Mapping[str, DriverHealth]: ...

    def measurements(self) -> AsyncIterator[Measurement]: ...

    async def aclose(self) -> None: ...

    async def __aenter__(self) -> SensorDriver: ...

    async def __aexit__(self, exc_type: type[BaseException] | None,
                        exc: BaseException | None, tb: TracebackType | None) -> None: ...


class AsyncClosing:
    """``async with`` for a driver: the shared ``__aenter__``/``__aexit__`` of the contract."""

    async def aclose(self) -> None:  # pragma: no cover - every driver overrides it
        raise NotImplementedError

    async def __aenter__(self):
        return self

    async def __aexit__(self, exc_type: type[BaseException] | None,
                        exc: BaseException | None, tb: TracebackType | None) -> None:
        await self.aclose()


def snapshot(driver: SensorDriver, now: float) -> dict[str, dict[str, float | int | None]]:
    """A driver's health as plain dicts for the health line: ``{name: counters}``."""
    return {name: h.snapshot(now) for name, h in driver.health.items()}


DriverFactory = Callable[[Sequence[SensorConfig]], SensorDriver]


@dataclass(frozen=True)
class Backend:
    """One registered device type.

    ``factory``: ``"module:Class"`` (imported on first use, as python-can's BACKENDS, so a
    laser-only aircraft never imports the CAN stack) or the class/callable itself; it is
    called with ``from_sensors`` if it has one, else directly, with one group of sensors.
    ``transport``: the transport type its sensors must have. ``kinds``: the sensor kinds
    it can serve. ``shared_by``: the key that puts several sensors into one driver
    (default: one driver per sensor).
    """

    factory: str | Callable[..., SensorDriver]
    transport: type[SerialTransport] | type[CanTransport]
    kinds: tuple[str, ...]
    shared_by: Callable[[SensorConfig], Hashable] | None = None

    def load(self) -> DriverFactory:
        target = self.factory
        if isinstance(target, str):
            module, _, attr = target.partition(":")
            target = getattr(importlib.import_module(module), attr)
        return getattr(target, "from_sensors", target)

    def group(self, sensor: SensorConfig) -> Hashable:
        return sensor.id if self.shared_by is None else self.shared_by(sensor)


def _can_bus(sensor: SensorConfig) -> Hashable:
    tr = sensor.transport
    assert isinstance(tr, CanTransport)
    return (tr.interface, tr.channel)


BACKENDS: dict[str, Backend] = {}


def register(protocol: str, backend: Backend) -> None:
    """Make ``protocol`` (the config's ``transport.protocol``) build drivers with ``backend``."""
    if not protocol or protocol in BACKENDS:
        raise DriverConfigError(f"driver protocol {protocol!r} is empty or already registered")
    BACKENDS[protocol] = backend


def unregister(protocol: str) -> None:
    """Remove a backend (tests that register a temporary one)."""
    BACKENDS.pop(protocol, None)


def lookup(protocol: str) -> Backend:
    """The backend for ``protocol``; ``DriverConfigError`` naming the known ones otherwise."""
    try:
        return BACKENDS[protocol]
    except KeyError:
        raise DriverConfigError(f"no driver for protocol {protocol!r}: known "
                                + ", ".join(sorted(BACKENDS))) from None


# the registry: one line per device type
register("mmi", Backend("companion.drivers.lw20.driver:LW20Driver", SerialTransport,
                        ("laser", "lidar")))
register("lwnx", Backend("companion.drivers.lw20.driver:LW20Driver", SerialTransport,
                         ("laser", "lidar")))
register("usharp", Backend("companion.drivers.usharp.driver:UsharpDriver", CanTransport,
                           ("radar",)))
register("t79", Backend("companion.drivers.t79.driver:T79Driver", CanTransport, ("radar",),
                        shared_by=_can_bus))
