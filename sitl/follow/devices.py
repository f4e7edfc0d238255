"""The layout's sensors served on their real transports, seeing the world from a pose source.

One emulator per device, as the aircraft has them, each behind a path another process
opens exactly as it opens the hardware:

- laser / lidar (MMI or LWNX): an ``LW20PtyEmulator`` on a pseudo-terminal, symlinked at
  ``DIR/<sensor id>`` (``sitl.mavsim.lw20_truth.serve_laser``, the same call
  ``sitl autopilot --lw20-pty`` makes); its ranges are ``LaserTruth``'s;
- radars (T-79, µSharp hub): the emulators of one CAN bus of the layout (sensors sharing
  ``interface`` + ``channel``) behind one slcan adapter on a pty (``SlcanPtyEndpoint``,
  symlinked at ``DIR/can-<first sensor id>``), served by one thread
  (``sitl.devices.can_emulator.serve``); the truth is ``RadarTruth`` /
  ``usharp_ranges``. WHY slcan whatever the layout says: python-can's ``virtual`` bus
  does not cross processes and socketcan ``vcan`` needs a kernel module containers lack,
  so the companion is told ``interface: slcan, channel: <the pty>`` (``companion_doc``).

Every truth call is counted (``Counted``): the achieved sample rate of each device.
"""

from __future__ import annotations

import contextlib
import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from companion.config import CanTransport, Config, SensorConfig
from sitl.devices.can_emulator import CanEmulator, serve
from sitl.devices.lw20_emulator import LW20PtyEmulator
from sitl.devices.slcan_pty import SlcanPtyEndpoint
from sitl.devices.t79_emulator import T79Emulator
from sitl.devices.usharp_emulator import UsharpHubEmulator
from sitl.fastsim.world import Obstacles
from sitl.follow.rates import Arrivals
from sitl.inprocess import check_layout
from sitl.mavsim.lw20_truth import LaserTruth, serve_laser
from sitl.mavsim.sensor_truth import PoseSource, RadarTruth, usharp_ranges


class Counted:
    """A truth callback that counts its calls (one per sample the device puts out)."""

    def __init__(self, fn: Callable[..., Any]) -> None:
        self.fn = fn
        self.arrivals = Arrivals()  # on time.monotonic

    def __call__(self, *args: Any) -> Any:
        self.arrivals.add(time.monotonic())
        return self.fn(*args)

    @property
    def calls(self) -> int:
        return self.arrivals.count


@dataclass
class Served:
    """One sensor as served: where the companion must open it."""

    sensor: SensorConfig
    path: Path  # the symlink the companion opens
    truth: Counted
    interface: str = "serial"  # serial, or slcan (CAN)


@dataclass
class CanBus:
    endpoint: SlcanPtyEndpoint
    link: Path
    emulators: list[CanEmulator] = field(default_factory=list)
    stop: threading.Event = field(default_factory=threading.Event)
    thread: threading.Thread | None = None


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]", "_", name)


def _link(path: Path, target: str) -> None:
    with contextlib.suppress(FileNotFoundError):
        path.unlink()
    path.symlink_to(target)


class ServedLayout:
    """Every sensor of ``cfg`` served under ``device_dir``; ``close()`` stops and unlinks.

    ``LayoutError`` (``sitl.inprocess.check_layout``) if the layout has no sensor or one
    with no emulator.
    """

    def __init__(self, cfg: Config, obstacles: Obstacles, pose: PoseSource, device_dir: Path,
                 rng: np.random.Generator) -> None:
        sensors = check_layout(cfg)
        device_dir.mkdir(parents=True, exist_ok=True)
        self.served: list[Served] = []
        self.lasers: list[LW20PtyEmulator] = []
        self.buses: dict[tuple[str, str], CanBus] = {}
        try:
            for index, s in enumerate(sensors):
                tr = s.transport
                if isinstance(tr, CanTransport):
                    self._add_radar(index, s, tr, obstacles, pose, device_dir, rng)
                else:
                    truth = Counted(LaserTruth(s, obstacles, pose))
                    link = device_dir / _safe(s.id)
                    self.lasers.append(serve_laser(truth, s.range_m, link))
                    self.served.append(Served(s, link, truth))
            for bus in self.buses.values():
                bus.thread = threading.Thread(target=serve, name=f"slcan {bus.link.name}",
                                              args=(bus.endpoint, bus.emulators, bus.stop),
                                              daemon=True)
                bus.thread.start()
        except BaseException:
            self.close()
            raise

    def _add_radar(self, index: int, s: SensorConfig, tr: CanTransport, obstacles: Obstacles,
                   pose: PoseSource, device_dir: Path, rng: np.random.Generator) -> None:
        bus = self.buses.get((tr.interface, tr.channel))
        if bus is None:
            endpoint = SlcanPtyEndpoint(f"follow-{s.id}")
            bus = CanBus(endpoint, device_dir / f"can-{_safe(s.id)}")
            _link(bus.link, endpoint.slave_path)
            self.buses[(tr.interface, tr.channel)] = bus
        if tr.protocol == "usharp":
            sectors = (tr.radar_id,)  # the driver's default: the sensor's own sector
            truth = Counted(usharp_ranges(index, s, sectors, obstacles, pose, rng))
            bus.emulators.append(UsharpHubEmulator(bus.endpoint, truth, present=sectors,
                                                   max_range_m=s.range_m))
        else:
            truth = Counted(RadarTruth(index, s, obstacles, pose, rng))
            bus.emulators.append(T79Emulator(bus.endpoint, truth, radar_id=tr.radar_id,
                                             rate_hz=s.rate_hz, azimuth_sign=tr.azimuth_sign))
        self.served.append(Served(s, bus.link, truth, "slcan"))

    def trim(self) -> None:
        """Drop the LW20 emulators' per-sample records (tests read them; a long run must not
        keep them): the counts are the ``Counted`` truths'."""
        for e in self.lasers:
            e.device.sent.clear()

    def companion_doc(self, doc: dict[str, Any]) -> dict[str, Any]:
        """The layout's YAML document with every sensor's transport pointing at what is
        served (the companion's config for this run)."""
        out = dict(doc)
        sensors = [dict(s) for s in doc.get("sensors", [])]
        for entry, served in zip(sensors, self.served, strict=True):
            tr = dict(entry.get("transport") or {})
            s = served.sensor
            assert s.transport is not None
            tr["protocol"] = s.transport.protocol
            if served.interface == "slcan":
                tr.update(kind="can", interface="slcan", channel=str(served.path))
                tr.setdefault("radar_id", getattr(s.transport, "radar_id", 0))
            else:
                tr.update(kind="serial", port=str(served.path))
            entry["transport"] = tr
        out["sensors"] = sensors
        return out

    def close(self) -> None:
        for e in self.lasers:
            e.stop()  # removes its symlink
        for bus in self.buses.values():
            bus.stop.set()
            if bus.thread is not None:
                bus.thread.join(2.0)
            bus.endpoint.shutdown()
            with contextlib.suppress(FileNotFoundError):
                bus.link.unlink()
