"""The asyncio LW20/C driver: start-up, polling/streaming, health, recovery, capture.

WHY decoding never depends on the handshake state: every byte that arrives goes through
the codec and every distance it holds becomes a measurement, whatever the control task is
doing. The control task (select serial, read product and rate, set rate, start the
stream or poll) only *writes* and waits for replies. That keeps the driver robust (a
device that was already streaming is used at once) and makes replay exact: the same rx
bytes with the same recorded times give the same measurements.

Recovery: no good frame for ``silence_s`` (1 s, as ArduPilot does) -> re-initialise
(the unit may have rebooted and wait for interface selection again); the port vanishing
(unplug) -> close, retry opening every ``reopen_interval_s``, re-initialise. Both count
in ``health.reconnects``. A malformed line/packet is counted and skipped.

The driver contract (companion/drivers/base.py): ``measurements()`` yields every
``Return`` (or, in scan mode, ``Scan``) stamped with the injected clock when its bytes
arrived; ``health`` is ``{sensor_id: counters}``; ``aclose()`` cancels the reader and
closes the port. Pure asyncio (pyserial-asyncio), no thread.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import AsyncIterator, Awaitable, Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

from companion.config import SensorConfig, SerialTransport
from companion.drivers.base import AsyncClosing, Measurement
from companion.drivers.capture import CaptureWriter
from companion.drivers.health import DriverHealth
from companion.drivers.lw20 import lwnx, mmi
from companion.drivers.lw20.distance import Verdict, classify
from companion.drivers.lw20.rates import LWNX_MODE_RATE_HZ, MMI_LM_RATE_HZ, code_for_rate
from companion.drivers.lw20.scan import ScanAssembler
from companion.drivers.serial_link import (
    READ_GRID_S,
    LinkExhaustedError,
    LinkLostError,
    SerialLink,
    open_serial_link,
)
from companion.errors import DriverConfigError
from companion.measurement import Return

log = logging.getLogger(__name__)

Protocol = Literal["mmi", "lwnx"]
MmiMode = Literal["legacy", "poll", "stream", "scan"]
Sink = Callable[[Measurement], None]
Opener = Callable[[], Awaitable[SerialLink]]


@dataclass(frozen=True)
class LW20Settings:
    """Everything the driver needs; ``from_sensor`` fills it from the YAML sensor.

    MMI modes: ``legacy`` polls the single byte ``d`` (what ArduPilot/PX4 do), ``poll``
    polls ``?LDF,<filter>``/``?LDL``, ``stream`` asks for ``$1LDF,<filter>`` at the
    ``#LM`` rate, ``scan`` connects the servo and sweeps ``scan_low_deg..scan_high_deg``.
    """

    sensor_id: str
    sigma_range_m: float
    sigma_bearing_rad: float
    max_range_m: float = 100.0
    port: str = ""
    baud: int = 115200
    protocol: Protocol = "mmi"
    mmi_mode: MmiMode = "legacy"
    mmi_distance: Literal["ldf", "ldl"] = "ldf"
    mmi_filter: int = 0  # 0 median, 1 raw, 2 closest, 3 furthest
    rate_hz: float = 388.0
    poll_hz: float = 20.0
    select_repeats: int = 3  # "www\r\n" sends: the first command is swallowed
    select_interval_s: float = 0.05
    reply_timeout_s: float = 0.3
    reply_retries: int = 6
    silence_s: float = 1.0
    reopen_interval_s: float = 0.2
    mmi_rate_table: Mapping[int, float] = field(default_factory=lambda: dict(MMI_LM_RATE_HZ))
    lwnx_rate_table: Mapping[int, float] = field(
        default_factory=lambda: dict(LWNX_MODE_RATE_HZ))
    lwnx_fields: tuple[str, ...] = ("first_median", "first_strength")
    lwnx_range_field: str = "first_median"
    lwnx_max_payload: int = 64
    scan_low_deg: float = -45.0
    scan_high_deg: float = 45.0
    scan_angle_sign: int = 1  # [undocumented] servo direction, see docs/lw20.md
    scan_offset_rad: float = 0.0
    scan_use_last_return: bool = False
    queue_limit: int = 4096
    # at most one read of the port per interval, on a grid the app's tick follows
    # (PyserialLink): ~4 packets at 388 Hz per wake-up of the loop instead of one; a packet
    # is stamped up to this much late
    min_read_interval_s: float = READ_GRID_S

    def __post_init__(self) -> None:
        checks: list[tuple[str, bool, str]] = [
            ("protocol", self.protocol in ("mmi", "lwnx"), "mmi or lwnx"),
            ("mmi_mode", self.mmi_mode in ("legacy", "poll", "stream", "scan"),
             "legacy, poll, stream or scan"),
            ("mmi_distance", self.mmi_distance in ("ldf", "ldl"), "ldf or ldl"),
            ("mmi_filter", self.mmi_filter in (0, 1, 2, 3), "0..3"),
            ("poll_hz", 0 < self.poll_hz <= 1000, "(0, 1000]"),
            ("silence_s", self.silence_s > 0, "> 0"),
            ("lwnx_range_field", self.lwnx_range_field in self.lwnx_fields,
             f"one of lwnx_fields {self.lwnx_fields}"),
            ("scan_angle_sign", self.scan_angle_sign in (-1, 1), "-1 or 1"),
            ("scan_low_deg", -180 <= self.scan_low_deg < self.scan_high_deg <= 180,
             "-180 <= scan_low_deg < scan_high_deg <= 180"),
        ]
        for name, ok, allowed in checks:
            if not ok:
                raise DriverConfigError(
                    f"LW20 setting {name}={getattr(self, name)!r}: allowed {allowed}")
        lwnx.mask_of(self.lwnx_fields)  # raises LwnxError naming an unknown field

    @classmethod
    def from_sensor(cls, sensor: SensorConfig, **overrides: Any) -> LW20Settings:
        """Settings for one configured sensor: id, σ, range, rate, port, protocol.

        A ``lidar`` kind is the LW20 on its servo (``scan`` mode over its FOV). Without a
        transport the port must come as an override (the SITL's pty).
        """
        base: dict[str, Any] = {
            "sensor_id": sensor.id, "sigma_range_m": sensor.sigma_range_m,
            "sigma_bearing_rad": sensor.sigma_bearing_rad, "max_range_m": sensor.range_m,
            "rate_hz": sensor.rate_hz,
        }
        tr = sensor.transport
        if isinstance(tr, SerialTransport):
            base.update(port=tr.port, baud=tr.baud, protocol=tr.protocol)
        elif tr is not None:
            raise DriverConfigError(f"sensor {sensor.id}: the LW20/C needs a serial transport, "
                                    f"got {tr!r}")
        if sensor.kind == "lidar":
            half = math.degrees(sensor.fov_rad) / 2.0
            base.update(mmi_mode="scan", scan_low_deg=-half, scan_high_deg=half)
        return cls(**{**base, **overrides})

    @property
    def lwnx_mask(self) -> int:
        return lwnx.mask_of(self.lwnx_fields)


class LW20Driver(AsyncClosing):
    """One LW20/C on one serial port: ``measurements()`` until closed (or a replay ends)."""

    def __init__(self, settings: LW20Settings, *, clock: Callable[[], float],
                 opener: Opener | None = None, capture: CaptureWriter | None = None) -> None:
        self.settings = settings
        self.clock = clock
        self.counters = DriverHealth()
        self.capture = capture
        self.product: str | None = None
        self.rate_code: int | None = None
        self._opener = opener or (lambda: open_serial_link(
            settings.port, settings.baud, settings.min_read_interval_s))
        self._replies: dict[str | int, bytes | tuple[str, ...]] = {}
        self._waiting: dict[str | int, asyncio.Event] = {}
        self._mmi = mmi.MmiStreamParser()
        self._lwnx = lwnx.LwnxStreamParser(settings.lwnx_max_payload)
        self._lwnx_mask = settings.lwnx_mask  # settings are frozen: computed once
        self._scan = ScanAssembler(
            settings.sensor_id, settings.sigma_range_m, settings.sigma_bearing_rad,
            angle_sign=settings.scan_angle_sign, angle_offset_rad=settings.scan_offset_rad)
        self._last_good_loop_t = 0.0
        self._task: asyncio.Task[None] | None = None
        self._control_task: asyncio.Task[None] | None = None

    # ------------------------------------------------------------------ public API

    @classmethod
    def from_sensors(cls, sensors: Sequence[SensorConfig]) -> LW20Driver:
        """The registry's constructor: one laser per configured sensor, monotonic clock."""
        (sensor,) = sensors
        return cls(LW20Settings.from_sensor(sensor), clock=time.monotonic)

    @property
    def health(self) -> Mapping[str, DriverHealth]:
        return {self.settings.sensor_id: self.counters}

    async def aclose(self) -> None:
        """Stop reading and close the port (the reader's ``finally`` closes the link)."""
        task, self._task = self._task, None
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task

    async def _run(self, sink: Sink) -> None:
        """Open, initialise, decode, recover; returns only when the source is exhausted."""
        connected_before = False
        while True:
            try:
                link = await self._opener()
            except LinkExhaustedError:
                return
            except OSError as exc:
                log.debug("LW20 %s: cannot open %s: %s", self.settings.sensor_id,
                          self.settings.port, exc)
                await asyncio.sleep(self.settings.reopen_interval_s)
                continue
            if connected_before:
                self.counters.mark_reconnect()
            connected_before = True
            try:
                await self._session(link, sink)
            except LinkExhaustedError:
                return
            except LinkLostError as exc:
                log.warning("LW20 %s: link lost (%s), re-opening", self.settings.sensor_id, exc)
            finally:
                with contextlib.suppress(OSError, LinkLostError):
                    await link.close()
            await asyncio.sleep(self.settings.reopen_interval_s)

    async def measurements(self) -> AsyncIterator[Measurement]:
        """The measurements as an async iterator (a bounded queue; overflow counts 'dropped')."""
        queue: asyncio.Queue[Measurement | None] = asyncio.Queue()

        def put(m: Measurement) -> None:
            if queue.qsize() >= self.settings.queue_limit:
                self.counters.mark_dropped()
            else:
                queue.put_nowait(m)

        task = self._task = asyncio.create_task(self._run(put))
        task.add_done_callback(lambda _t: queue.put_nowait(None))
        try:
            while (item := await queue.get()) is not None:
                yield item
            if not task.cancelled():
                task.result()  # re-raise a programming error from the reader
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task

    # ------------------------------------------------------------------ session

    async def _session(self, link: SerialLink, sink: Sink) -> None:
        """Read and decode until the link is lost; a watchdog re-initialises on silence.

        WHY a watchdog task rather than a timeout around each read: at 388 Hz a timeout
        per read is a timer armed and cancelled ~400 times a second per laser, for a
        deadline that moves only when a good frame comes. The watchdog sleeps until
        ``silence_s`` after the last good frame and re-checks, so the re-initialisation
        happens at the same moment, and a read costs only itself.
        """
        loop = asyncio.get_running_loop()
        self._last_good_loop_t = loop.time()
        self._control_task = asyncio.create_task(self._control(link))
        watchdog = asyncio.create_task(self._watch_silence(link))
        try:
            while True:
                data = await link.read()
                t = self.clock()
                if self.capture is not None:
                    self.capture.serial(t, "rx", data)
                if self._decode(t, data, sink):
                    self._last_good_loop_t = loop.time()
        finally:
            watchdog.cancel()
            control, self._control_task = self._control_task, None
            if control is not None:
                control.cancel()
            for task in (watchdog, control):
                if task is not None:
                    with contextlib.suppress(asyncio.CancelledError):
                        await task

    async def _watch_silence(self, link: SerialLink) -> None:
        """No good frame for ``silence_s``: restart the control task (re-initialise)."""
        loop = asyncio.get_running_loop()
        while True:
            wait = self._last_good_loop_t + self.settings.silence_s - loop.time()
            if wait > 0.0:
                await asyncio.sleep(wait)
                continue
            log.info("LW20 %s: %.1f s without a reading, re-initialising",
                     self.settings.sensor_id, self.settings.silence_s)
            self.counters.mark_reconnect()
            if self._control_task is not None:
                self._control_task.cancel()
            self._control_task = asyncio.create_task(self._control(link))
            self._last_good_loop_t = loop.time()

    def _decode(self, t: float, data: bytes, sink: Sink) -> bool:
        """Decode one rx chunk; True if it held at least one good measurement frame."""
        good = False
        if self.settings.protocol == "mmi":
            before = self._mmi.malformed
            for item in self._mmi.feed(data):
                good |= self._on_mmi(t, item, sink)
            self.counters.mark_malformed(self._mmi.malformed - before)
        else:
            before = self._lwnx.malformed
            for pkt in self._lwnx.feed(data):
                good |= self._on_lwnx(t, pkt, sink)
            self.counters.mark_malformed(self._lwnx.malformed - before)
        return good

    def _range(self, value_m: float) -> float | None:
        verdict = classify(value_m, self.settings.max_range_m)
        if verdict is Verdict.NO_RETURN:
            self.counters.mark_no_return()
        elif verdict is Verdict.OUT_OF_RANGE:
            self.counters.mark_out_of_range()
        return value_m if verdict is Verdict.OK else None

    def _emit_return(self, t: float, value_m: float, sink: Sink) -> None:
        self.counters.mark_frame(t)
        sink(Return(self.settings.sensor_id, t, self._range(value_m),
                    sigma_range_m=self.settings.sigma_range_m,
                    sigma_bearing_rad=self.settings.sigma_bearing_rad))

    def _on_mmi(self, t: float, item: mmi.MmiItem, sink: Sink) -> bool:
        if isinstance(item, mmi.MmiDistance):
            self._emit_return(t, item.value_m, sink)
            return True
        if isinstance(item, mmi.MmiScanSample):
            self.counters.mark_frame(t)
            value = item.last_m if self.settings.scan_use_last_return else item.first_m
            r = self._range(value)
            scan = self._scan.add(t, item.angle_deg, math.nan if r is None else r)
            if scan is not None:
                sink(scan)
            return True
        if isinstance(item, mmi.MmiReply):
            self._reply(item.tag, item.values)
        return False  # MmiText: the banner or HMI text, tolerated

    def _on_lwnx(self, t: float, pkt: lwnx.Packet, sink: Sink) -> bool:
        if pkt.cmd == lwnx.CMD_DISTANCE_DATA and not pkt.write:
            try:
                values = lwnx.decode_distance_data(pkt.data, self._lwnx_mask)
            except lwnx.LwnxError:
                self.counters.mark_malformed()
                return False
            self._emit_return(t, values[self.settings.lwnx_range_field] / 100.0, sink)
            return True
        self._reply(pkt.cmd, pkt.data)
        return False

    # ------------------------------------------------------------------ control

    def _reply(self, key: str | int, value: bytes | tuple[str, ...]) -> None:
        self._replies[key] = value
        ev = self._waiting.get(key)
        if ev is not None:
            ev.set()

    async def _send(self, link: SerialLink, data: bytes) -> None:
        if self.capture is not None:
            self.capture.serial(self.clock(), "tx", data)
        await link.write(data)

    async def _ask(self, link: SerialLink, request: bytes, key: str | int,
                   retries: int | None = None) -> Any:
        """Send ``request`` until a reply with ``key`` arrives; None after the retries."""
        for _ in range(retries or self.settings.reply_retries):
            ev = self._waiting[key] = asyncio.Event()
            self._replies.pop(key, None)
            await self._send(link, request)
            try:
                async with asyncio.timeout(self.settings.reply_timeout_s):
                    await ev.wait()
            except TimeoutError:
                continue
            finally:
                self._waiting.pop(key, None)
            return self._replies.get(key)
        log.warning("LW20 %s: no reply to %r", self.settings.sensor_id, request)
        return None

    async def _control(self, link: SerialLink) -> None:
        try:
            if self.settings.protocol == "mmi":
                await self._start_mmi(link)
            else:
                await self._start_lwnx(link)
        except LinkLostError:
            return  # the reader sees the loss too and re-opens

    async def _start_mmi(self, link: SerialLink) -> None:
        s = self.settings
        for _ in range(s.select_repeats):
            await self._send(link, mmi.SELECT_SERIAL)
            await asyncio.sleep(s.select_interval_s)
        await self._send(link, mmi.STREAM_CLEAR)
        product = await self._ask(link, mmi.read("P"), "p")
        if product:
            self.product = ",".join(product)
        await self._ask(link, mmi.read("LM"), "lm")
        code = code_for_rate(s.mmi_rate_table, s.rate_hz)
        echo = await self._ask(link, mmi.set_value("LM", code), "lm")
        self.rate_code = int(echo[0]) if echo and echo[0].isdigit() else None
        if self.rate_code != code:
            log.warning("LW20 %s: rate code read back %r, wanted %d", s.sensor_id, echo, code)
        if s.mmi_mode == "stream":
            await self._send(link, mmi.stream(1, s.mmi_distance, s.mmi_filter))
        elif s.mmi_mode == "scan":
            await self._ask(link, mmi.set_value("SC", 1), "sc")
            await self._ask(link, mmi.set_value("SFL", f"{s.scan_low_deg:g}"), "sfl")
            await self._ask(link, mmi.set_value("SFH", f"{s.scan_high_deg:g}"), "sfh")
            await self._ask(link, mmi.set_value("SS", 1), "ss")
        else:
            request = (mmi.LEGACY_DISTANCE_REQUEST if s.mmi_mode == "legacy"
                       else mmi.read(s.mmi_distance, s.mmi_filter))
            while True:
                await self._send(link, request)
                await asyncio.sleep(1.0 / s.poll_hz)

    async def _start_lwnx(self, link: SerialLink) -> None:
        s = self.settings
        product = await self._ask(link, lwnx.read_request(lwnx.CMD_PRODUCT), lwnx.CMD_PRODUCT,
                                  retries=max(s.reply_retries, 8))
        if product is not None:
            with contextlib.suppress(lwnx.LwnxError):
                self.product = lwnx.decode_product_name(product)
        await self._ask(link, lwnx.write_request(lwnx.CMD_DISTANCE_MASK, lwnx.u32(s.lwnx_mask)),
                        lwnx.CMD_DISTANCE_MASK)
        code = code_for_rate(s.lwnx_rate_table, s.rate_hz)
        echo = await self._ask(link, lwnx.write_request(lwnx.CMD_MODE, lwnx.u8(code)),
                               lwnx.CMD_MODE)
        try:
            self.rate_code = lwnx.unpack_uint(echo) if echo is not None else None
        except lwnx.LwnxError:
            self.rate_code = None
        if self.rate_code != code:
            log.warning("LW20 %s: mode read back %r, wanted %d", s.sensor_id, echo, code)
        await self._ask(link, lwnx.write_request(lwnx.CMD_STREAM, lwnx.u32(lwnx.STREAM_DISTANCE)),
                        lwnx.CMD_STREAM)

