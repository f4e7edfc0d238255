"""The adapter side of an slcan (LAWICEL ASCII) link on a pseudo-terminal.

WHY hand-written: python-can ships the *host* side only (``can.interfaces.slcan``), and
its encoder lives inside ``slcanBus.send`` bound to a serial port it opens by path, which
a pty master is not. So this module plays the USB-CAN adapter: the driver opens the pty
slave with python-can's real ``slcan`` interface, and a simulated device served on this
``BusABC`` sees the frames the driver sends and answers through it. The ASCII needed is
tiny: ``Tiiiiiiiildd..\\r`` / ``tiiildd..\\r`` frames in both directions, ``\\r`` to
acknowledge setup commands (O, C, S0-S8, ...), ``\\a`` for errors, and ``z``/``Z`` after a
transmitted frame. Frames are forwarded only while the channel is open (after ``O``), as
an adapter does.

Run as a program to serve an emulator in its own process (the multi-process SITL tier)::

    python -m sitl.devices.slcan_pty usharp --range 0:12.34 --range 0:20 --range 2:7.5
    python -m sitl.devices.slcan_pty t79 --radar-id 0 --target 15.2:-10:-3.5

It prints the pty slave path on the first stdout line and serves until stdin closes.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import select
import sys
import threading
import tty
from collections import deque
from typing import Any

import can

from sitl.devices.can_emulator import CanEmulator, serve
from sitl.devices.t79_emulator import T79Emulator, TargetsFn, TrueTarget
from sitl.devices.usharp_emulator import UsharpHubEmulator

_OK, _BELL = b"\r", b"\a"
_REPLIES = {b"V": b"V1013\r", b"N": b"NSIM0\r", b"F": b"F00\r"}


class SlcanPtyEndpoint(can.BusABC):
    """A pty whose slave is a python-can ``slcan`` channel; ``slave_path`` names it."""

    def __init__(self, channel: str = "slcan-pty", **kwargs: Any) -> None:
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo, no CR translation before the host configures it
        self.slave_path = os.ttyname(self._slave)
        self._buf = bytearray()
        self._rx: deque[can.Message] = deque()
        self.channel_open = False
        self.commands: list[bytes] = []  # setup commands seen, for tests
        super().__init__(channel=channel, **kwargs)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if not self.channel_open:
            return  # a closed adapter does not pass bus traffic to the host
        width = 8 if msg.is_extended_id else 3
        head = "T" if msg.is_extended_id else "t"
        line = f"{head}{msg.arbitration_id:0{width}X}{msg.dlc:d}{bytes(msg.data).hex().upper()}"
        os.write(self._master, line.encode() + _OK)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if not self._rx:
            ready, _, _ = select.select([self._master], [], [], timeout)
            if ready:
                self._buf += os.read(self._master, 4096)
                while (end := self._buf.find(_OK)) >= 0:
                    line, self._buf = bytes(self._buf[:end]), self._buf[end + 1:]
                    self._command(line)
        return (self._rx.popleft() if self._rx else None), False

    def _command(self, line: bytes) -> None:
        head = line[:1]
        if head in (b"T", b"t"):
            msg = _parse_frame(line)
            if msg is None or not self.channel_open:
                os.write(self._master, _BELL)
                return
            self._rx.append(msg)
            os.write(self._master, (b"Z" if msg.is_extended_id else b"z") + _OK)
            return
        self.commands.append(line)
        if head in (b"O", b"L"):
            self.channel_open = True
        elif head == b"C":
            self.channel_open = False
        os.write(self._master, _REPLIES.get(head, _OK))

    def shutdown(self) -> None:
        super().shutdown()
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)


def _parse_frame(line: bytes) -> can.Message | None:
    ext = line[:1] == b"T"
    n = 8 if ext else 3
    try:
        ident = int(line[1:1 + n], 16)
        dlc = int(line[1 + n:2 + n])
        data = bytes.fromhex(line[2 + n:].decode("ascii"))
    except ValueError:
        return None
    if len(line) < 2 + n or dlc > 8 or len(data) != dlc:
        return None
    return can.Message(arbitration_id=ident, is_extended_id=ext, data=data)


def _parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m sitl.devices.slcan_pty", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="kind", required=True)
    u = sub.add_parser("usharp", help="a µSharp Patch hub")
    u.add_argument("--range", action="append", default=[], metavar="SECTOR:METRES",
                   help="a true target range in a sector (repeat)")
    u.add_argument("--present", default="0", help="comma-separated sectors with a radar")
    t = sub.add_parser("t79", help="one or more T-79 radars")
    t.add_argument("--radar-id", type=int, action="append", help="CAN id offset (repeat)")
    t.add_argument("--target", action="append", default=[],
                   metavar="RADAR:RANGE_M:AZIMUTH_DEG:SPEED_MPS",
                   help="a true target (CCW azimuth); RADAR may be omitted for id 0")
    t.add_argument("--rate-hz", type=float, default=20.0)
    return p.parse_args(argv)


def _targets_of(targets: dict[int, list[TrueTarget]], radar: int) -> TargetsFn:
    """The truth one radar sees: its own targets from the command line, fixed in time."""
    return lambda t: targets.get(radar, [])


def main(argv: list[str] | None = None) -> int:
    """Serve the emulators on a fresh pty until stdin closes."""
    args = _parse_args(argv)
    endpoint = SlcanPtyEndpoint()
    emulators: list[CanEmulator] = []
    if args.kind == "usharp":
        truth: dict[int, list[float]] = {}
        for spec in args.range:
            sector, metres = spec.split(":")
            truth.setdefault(int(sector), []).append(float(metres))
        present = [int(s) for s in args.present.split(",")]
        emulators.append(UsharpHubEmulator(endpoint, lambda t: truth, present=present))
    else:
        targets: dict[int, list[TrueTarget]] = {}
        for spec in args.target:
            parts = [float(x) for x in spec.split(":")]
            radar = int(parts.pop(0)) if len(parts) == 4 else 0
            targets.setdefault(radar, []).append(
                TrueTarget(parts[0], math.radians(parts[1]), parts[2]))
        for radar in args.radar_id or [0]:
            emulators.append(T79Emulator(endpoint, _targets_of(targets, radar),
                                         radar_id=radar, rate_hz=args.rate_hz))
    print(endpoint.slave_path, flush=True)
    stop = threading.Event()

    def _stop_at_eof() -> None:
        sys.stdin.read()
        stop.set()

    threading.Thread(target=_stop_at_eof, daemon=True).start()
    serve(endpoint, emulators, stop)
    endpoint.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
