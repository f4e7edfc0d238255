"""A simulated LightWare LW20/C that speaks the real MMI and LWNX bytes on a pty.

WHY it reuses the companion's codecs (``companion.drivers.lw20.mmi``/``lwnx``): the
emulator is the other end of the same protocol description, so a driver that works here
talks the bytes research/protocols.md §1.6 lists. ``LW20Device`` is the pure state
machine (bytes + time in, bytes out; testable without a pty); ``LW20PtyEmulator`` serves
it on a pseudo-terminal from a thread, behind a symlink that ``unplug``/``replug``
delete and recreate, as a USB adapter's ``/dev/serial/by-id`` link does.

Behaviour (each traced to the manual or marked inferred in docs/lw20.md "Emulator"): BOOT
swallows the first command (line, packet or ``d``) and then prints the ``banner``, none by
default: the manual documents none, and ArduPilot's LightWare serial parser reads any
digits and dots in one as a range (``LW20 1.6.4 ready`` = 201.6 m); MMI answers
``?``/``?P``, ``?LDF``/``?LDL``/``?LD``, ``?LHF``/``?LHL``,
``?XX`` (a stored setting), ``#XX,v`` (stored, echoed), ``d`` (bare number), ``$n..``
streams at the ``#LM`` rate, ``$`` (clear), and the servo scan ``$ss:<deg>,<first>,
<last>`` sweeping SFL..SFH while ``#SC,1`` and ``#SS,1``; a CRC-valid packet switches to
LWNX (that first packet is ignored), which answers cmd 0/1/2/3/27/28/30/93/44 and streams
cmd 44 at the cmd 93 rate when cmd 30 = 5.

Run as a program for the multi-process SITL tier::

    python -m sitl.devices.lw20_emulator --link /tmp/lw20 --range 23.5
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import select
import signal
import threading
import time
import tty
from collections.abc import Callable, Mapping
from pathlib import Path

from companion.drivers.lw20 import lwnx, mmi
from companion.drivers.lw20.rates import LWNX_MODE_RATE_HZ, MMI_LM_RATE_HZ, rate_for_code

TrueRange = Callable[[float, float], "float | None"]

_MMI_DEFAULTS: dict[str, str] = {
    "LM": "1", "LC": "1", "LO": "0.00", "LF": "1", "LE": "0", "LB": "0", "SC": "0",
    "SS": "0", "ST": "0", "SR": "1", "SL": "0", "SFL": "-45", "SFH": "45", "SP": "0",
    "CB": "4", "CT": "0", "SU": "0",
}


class LW20Device:
    """The LW20/C protocol state machine. ``receive``/``tick`` return bytes to send."""

    def __init__(self, true_range: TrueRange, *, product: str = "LW20",
                 firmware: str = "1.6.4", hardware: int = 12, max_range_m: float = 100.0,
                 banner: bytes = b"", legacy_no_return_m: float = 130.0,
                 lwnx_no_return_cm: int = -100, strength_pct: int = 80,
                 scan_step_deg: float = 2.0, servo_sign: int = 1,
                 garbage: bytes = b"\x00\xfe\xff\x13\x80", garbage_every: int = 0,
                 mmi_rate_table: Mapping[int, float] = MMI_LM_RATE_HZ,
                 lwnx_rate_table: Mapping[int, float] = LWNX_MODE_RATE_HZ) -> None:
        self.true_range = true_range
        self.product, self.firmware, self.hardware = product, firmware, hardware
        self.max_range_m = max_range_m
        self.banner = banner
        self.legacy_no_return_m = legacy_no_return_m
        self.lwnx_no_return_cm = lwnx_no_return_cm
        self.strength_pct = strength_pct
        self.scan_step_deg = scan_step_deg
        self.servo_sign = servo_sign
        self.garbage = garbage
        self.garbage_every = garbage_every
        self.mmi_rate_table = mmi_rate_table
        self.lwnx_rate_table = lwnx_rate_table
        # (t, bearing_rad, true range or None) of every distance put on the wire, in order
        self.sent: list[tuple[float, float, float | None]] = []
        self.garbage_sent = 0
        self.reboot()

    def reboot(self) -> None:
        """Power cycle: back to interface selection, unsaved settings lost."""
        self.state = "boot"
        self._buf = bytearray()
        self.settings = dict(_MMI_DEFAULTS)
        self.streams: dict[int, mmi.MmiRequest] = {}
        self.regs: dict[int, bytes] = {
            lwnx.CMD_PRODUCT: lwnx.encode_product_name(self.product),
            lwnx.CMD_HARDWARE: lwnx.u32(self.hardware),
            lwnx.CMD_FIRMWARE: bytes([*reversed([int(x) for x in self.firmware.split(".")]), 0]),
            lwnx.CMD_SERIAL: lwnx.encode_product_name("SIM00001"),
            lwnx.CMD_DISTANCE_MASK: lwnx.u32(lwnx.mask_of(("first_median", "first_strength"))),
            lwnx.CMD_COMM_MODE: lwnx.u8(0),
            lwnx.CMD_STREAM: lwnx.u32(lwnx.STREAM_OFF),
            lwnx.CMD_MODE: lwnx.u8(1),
        }
        self._servo_deg = 0.0
        self._servo_dir = 1.0
        self._next_t: float | None = None
        self._frames = 0

    # ------------------------------------------------------------------ sampling

    def _sample(self, t: float, bearing_rad: float) -> float | None:
        r = self.true_range(t, bearing_rad)
        if r is not None and not (math.isfinite(r) and 0.0 < r <= self.max_range_m):
            r = None
        self.sent.append((t, bearing_rad, r))
        return r

    def _with_garbage(self, frame: bytes) -> bytes:
        self._frames += 1
        if self.garbage_every and self._frames % self.garbage_every == 0:
            self.garbage_sent += 1
            return frame + self.garbage
        return frame

    def _mmi_distance(self, t: float, tag: str, args: tuple[str, ...], streamed: bool) -> bytes:
        index = int(args[0]) if args and args[0].isdigit() else 0
        r = self._sample(t, 0.0)
        return mmi.format_distance(tag, -1.0 if r is None else r, index, streamed)

    def _lwnx_distance(self, t: float) -> bytes:
        r = self._sample(t, 0.0)
        cm = self.lwnx_no_return_cm if r is None else round(r * 100.0)
        mask = lwnx.unpack_uint(self.regs[lwnx.CMD_DISTANCE_MASK])
        values = {n: (self.strength_pct if n in lwnx.STRENGTH_FIELDS else cm)
                  for n in lwnx.fields_of(mask)}
        return lwnx.encode_distance_data(values, mask)

    # ------------------------------------------------------------------ input

    def receive(self, data: bytes, t: float) -> bytes:
        """Bytes from the host; returns the reply bytes."""
        self._buf += data
        out = bytearray()
        while self._buf:
            b = self._buf[0]
            if b == lwnx.START:
                try:
                    pkt, used = lwnx.decode_at_start(self._buf)
                except lwnx.LwnxError:
                    del self._buf[:1]
                    continue
                if pkt is None:
                    break
                del self._buf[:used]
                out += self._on_packet(pkt, t)
            elif b in (0x0D, 0x0A):
                del self._buf[:1]
            elif b in b"dD" and self.state != "lwnx":
                del self._buf[:1]
                out += self._on_legacy(t)
            else:
                ends = [i for i in (self._buf.find(b"\r"), self._buf.find(b"\n")) if i >= 0]
                if not ends:
                    if len(self._buf) > mmi.MAX_LINE:
                        self._buf.clear()
                    break
                line = bytes(self._buf[: min(ends)])
                del self._buf[: min(ends) + 1]
                out += self._on_line(line, t)
        return bytes(out)

    def _leave_boot(self) -> bytes:
        self.state = "mmi"
        return self.banner

    def _on_legacy(self, t: float) -> bytes:
        if self.state == "boot":
            return self._leave_boot()
        r = self._sample(t, 0.0)
        return mmi.format_legacy(self.legacy_no_return_m if r is None else r)

    def _on_line(self, line: bytes, t: float) -> bytes:
        if self.state == "boot":
            return self._leave_boot()
        if self.state != "mmi":
            return b""
        try:
            req = mmi.parse_request(line)
        except mmi.MmiError:
            return b""  # "www" and other noise: no reply
        return self._on_request(req, t)

    def _on_request(self, req: mmi.MmiRequest, t: float) -> bytes:
        mn, args = req.mnemonic, req.args
        if req.kind == "?":
            if mn in ("", "P"):
                return mmi.format_reply("p", (self.product, self.firmware, self.hardware))
            if mn == "PN":
                return mmi.format_reply("pn", (self.product,))
            if mn.lower() in mmi.DISTANCE_TAGS:
                return self._mmi_distance(t, mn.lower(), args, streamed=False)
            if mn in ("LHF", "LHL", "LH"):
                return mmi.format_reply(mn.lower(), (self.strength_pct,))
            if mn in self.settings:
                return mmi.format_reply(mn.lower(), (self.settings[mn],))
            return b""
        if req.kind == "#":
            if not args or not mn:
                return b""
            if not self._acceptable(mn, args[0]):  # refused: the current value is echoed
                return mmi.format_reply(mn.lower(), (self.settings[mn],))
            if mn == "SS" and args[0] == "1" and self.settings["SS"] != "1":  # scan restarts
                self._servo_deg, self._servo_dir = float(self.settings["SFL"]), 1.0
            self.settings[mn] = args[0]
            return mmi.format_reply(mn.lower(), (args[0],))
        if req.kind == "$":
            if req.slot is None:
                self.streams.clear()
                return b"$\r\n"
            self.streams[req.slot] = req
            return ("$" + str(req.slot) + mn.lower()
                    + "".join("," + a for a in args) + "\r\n").encode("ascii")
        return ("%" + mn.lower() + ":\r\n").encode("ascii")  # save: acknowledged

    def _acceptable(self, mnemonic: str, value: str) -> bool:
        if mnemonic not in _MMI_DEFAULTS:
            return True
        if mnemonic == "LM":
            return value.isdigit() and int(value) in self.mmi_rate_table
        try:
            return math.isfinite(float(value))
        except ValueError:
            return False

    def _on_packet(self, pkt: lwnx.Packet, t: float) -> bytes:
        if self.state != "lwnx":
            self.state = "lwnx"  # boot or MMI: this first packet selects LWNX, no reply
            return b""
        if pkt.cmd == lwnx.CMD_DISTANCE_DATA and not pkt.write:
            return lwnx.Packet(pkt.cmd, self._lwnx_distance(t)).encode()
        if pkt.write:
            if self._valid_write(pkt):
                self.regs[pkt.cmd] = pkt.data
                if pkt.cmd == lwnx.CMD_STREAM:
                    self._next_t = None
            return lwnx.Packet(pkt.cmd, self.regs.get(pkt.cmd, pkt.data)).encode()
        return lwnx.Packet(pkt.cmd, self.regs.get(pkt.cmd, b"")).encode()

    def _valid_write(self, pkt: lwnx.Packet) -> bool:
        try:
            if pkt.cmd == lwnx.CMD_MODE:
                return lwnx.unpack_uint(pkt.data) in self.lwnx_rate_table
            if pkt.cmd == lwnx.CMD_DISTANCE_MASK:
                return bool(lwnx.fields_of(lwnx.unpack_uint(pkt.data)))
            if pkt.cmd == lwnx.CMD_STREAM:
                return lwnx.unpack_uint(pkt.data) in (0, 1, 5, 10)
        except lwnx.LwnxError:
            return False
        return pkt.cmd not in (lwnx.CMD_PRODUCT, lwnx.CMD_HARDWARE, lwnx.CMD_FIRMWARE,
                               lwnx.CMD_SERIAL)

    # ------------------------------------------------------------------ streaming

    def _scanning(self) -> bool:
        return self.settings["SC"] == "1" and self.settings["SS"] == "1"

    def _period_s(self) -> float | None:
        if self.state == "mmi" and (self.streams or self._scanning()):
            return 1.0 / rate_for_code(self.mmi_rate_table, int(self.settings["LM"]))
        if (self.state == "lwnx"
                and lwnx.unpack_uint(self.regs[lwnx.CMD_STREAM]) == lwnx.STREAM_DISTANCE):
            code = lwnx.unpack_uint(self.regs[lwnx.CMD_MODE])
            return 1.0 / rate_for_code(self.lwnx_rate_table, code)
        return None

    def next_due(self) -> float | None:
        """When ``tick`` next has something to send (None: nothing is streaming)."""
        return self._next_t if self._period_s() is not None else None

    def tick(self, t: float) -> bytes:
        """Emit every streamed sample due by ``t`` (at most a few, after a stall)."""
        period = self._period_s()
        if period is None:
            self._next_t = None
            return b""
        if self._next_t is None or t - self._next_t > 10 * period:
            self._next_t = t
        out = bytearray()
        while self._next_t <= t:
            out += self._with_garbage(self._stream_sample(self._next_t))
            self._next_t += period
        return bytes(out)

    def _stream_sample(self, t: float) -> bytes:
        if self.state == "lwnx":
            return lwnx.Packet(lwnx.CMD_DISTANCE_DATA, self._lwnx_distance(t)).encode()
        out = bytearray()
        for req in self.streams.values():
            if req.mnemonic.lower() in mmi.DISTANCE_TAGS:
                out += self._mmi_distance(t, req.mnemonic.lower(), req.args, streamed=True)
            elif req.mnemonic in ("LHF", "LHL"):
                out += mmi.format_reply(req.mnemonic.lower(), (self.strength_pct,),
                                        streamed=True)
        if self._scanning():
            out += self._scan_sample(t)
        return bytes(out)

    def _scan_sample(self, t: float) -> bytes:
        deg = self._servo_deg
        r = self._sample(t, self.servo_sign * math.radians(deg))
        value = -1.0 if r is None else r
        lo, hi = float(self.settings["SFL"]), float(self.settings["SFH"])
        nxt = deg + self._servo_dir * self.scan_step_deg
        if nxt > hi or nxt < lo:
            if self.settings["ST"] == "1":  # unidirectional: fly back to the start
                nxt = lo
            else:
                self._servo_dir = -self._servo_dir
                nxt = deg + self._servo_dir * self.scan_step_deg
        self._servo_deg = min(max(nxt, lo), hi)
        return mmi.format_scan_sample(deg, value, value)


class LW20PtyEmulator:
    """Serves an ``LW20Device`` on a pty whose slave is reachable at ``link``."""

    def __init__(self, link: str | Path, device: LW20Device,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.link = Path(link)
        self.device = device
        self.clock = clock
        self.overflow_bytes = 0
        self._lock = threading.Lock()
        self._fds: tuple[int, int] | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> LW20PtyEmulator:
        self._plug()
        self._thread = threading.Thread(target=self._serve, name="lw20-emulator", daemon=True)
        self._thread.start()
        return self

    def _plug(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        with contextlib.suppress(FileNotFoundError):
            self.link.unlink()
        self.link.symlink_to(os.ttyname(slave))
        with self._lock:
            self._fds = (master, slave)

    def unplug(self) -> None:
        """The cable is pulled: the port disappears and the host's reads fail."""
        with self._lock:
            fds, self._fds = self._fds, None
        if fds is not None:
            for fd in fds:
                os.close(fd)
        with contextlib.suppress(FileNotFoundError):
            self.link.unlink()

    def replug(self) -> None:
        """Plugged back in: a fresh power-up on a new pty at the same link path."""
        self.device.reboot()
        self._plug()

    def power_cycle(self) -> None:
        """The unit reboots on the same port (brown-out): silence until re-selected."""
        with self._lock:
            self.device.reboot()

    def inject(self, data: bytes) -> None:
        """Put raw bytes on the wire now (garbage tests)."""
        with self._lock:
            if self._fds is not None:
                self._write(self._fds[0], data)

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self.unplug()

    def __enter__(self) -> LW20PtyEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _write(self, fd: int, data: bytes) -> None:
        if not data:
            return
        try:
            n = os.write(fd, data)
        except (BlockingIOError, OSError):
            n = 0
        self.overflow_bytes += len(data) - n

    def _serve(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                fds = self._fds
                if fds is not None:
                    due = self.device.next_due()
                    wait = 0.005 if due is None else min(max(due - self.clock(), 0.0), 0.005)
                    master = fds[0]
                    ready, _, _ = select.select([master], [], [], wait)
                    if ready:
                        try:
                            data = os.read(master, 4096)
                        except OSError:
                            data = b""  # host closed its end: nothing to read
                        self._write(master, self.device.receive(data, self.clock()))
                    self._write(master, self.device.tick(self.clock()))
            if fds is None:
                time.sleep(0.01)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Serve a simulated LW20/C on a pty.")
    parser.add_argument("--link", required=True, help="symlink path for the pty slave")
    parser.add_argument("--range", type=float, default=25.0, help="constant range, m")
    args = parser.parse_args(argv)
    emulator = LW20PtyEmulator(args.link, LW20Device(lambda _t, _a: args.range)).start()
    print(emulator.link, flush=True)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    with contextlib.suppress(KeyboardInterrupt):
        stop.wait()
    emulator.stop()  # removes the symlink
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
