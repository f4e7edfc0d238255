"""The companion's MAVLink transport on real sockets: the flood crash, peers, endpoints, counts.

The first test is the regression of issue 12 "the link, tried as an attacker" item 1:
3000 one-byte UDP datagrams, each from a new source port, while the link sends. On the
pymavlink ``udpin`` link it replaced, the reader thread grew the connection's set of
client addresses while ``send`` iterated it (``RuntimeError: Set changed size during
iteration``), and every junk sender stayed in the set, so one send cost one ``sendto``
per junk sender.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import socket
import statistics
import threading
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.config import parse_config
from companion.errors import ConfigError
from companion.link.transport import MavlinkLink, PeerTable, parse_endpoint

JUNK_SENDERS = 3000


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _heartbeat() -> mav.MAVLink_heartbeat_message:
    return mav.MAVLink_heartbeat_message(mav.MAV_TYPE_ONBOARD_CONTROLLER,
                                         mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)


def _autopilot_heartbeat(packer: mav.MAVLink) -> bytes:
    return mav.MAVLink_heartbeat_message(mav.MAV_TYPE_FIXED_WING, mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                         0, 10, mav.MAV_STATE_ACTIVE, 3).pack(packer)


def _flood(port: int, n: int) -> None:
    """n one-byte datagrams, each from a socket of its own (a new source port)."""
    for _ in range(n):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.sendto(b"\xfd", ("127.0.0.1", port))


async def wait_until(cond, timeout: float = 2.0) -> None:
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            raise AssertionError("condition not met in time")
        await asyncio.sleep(0.005)


def test_one_byte_datagrams_from_new_ports_neither_crash_nor_slow_the_link():
    port = free_udp_port()

    async def main() -> tuple[float, float, MavlinkLink, int]:
        loop = asyncio.get_running_loop()
        link = MavlinkLink(f"udpin:127.0.0.1:{port}", 1, 191)
        got: list[mav.MAVLink_message] = []
        link.start(loop, lambda m, t: got.append(m))
        autopilot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        autopilot.bind(("127.0.0.1", 0))
        autopilot.setblocking(False)
        packer = mav.MAVLink(None, srcSystem=1, srcComponent=1)
        try:
            await wait_until(lambda: link.state == "open")
            autopilot.sendto(_autopilot_heartbeat(packer), ("127.0.0.1", port))
            await wait_until(lambda: got)
            flooder = threading.Thread(target=_flood, args=(port, JUNK_SENDERS))
            flooder.start()
            during = []
            while flooder.is_alive():  # send as the guidance loop does, during the flood
                t0 = time.perf_counter()
                link.send(_heartbeat())
                during.append(time.perf_counter() - t0)
                await asyncio.sleep(0)
            flooder.join()
            await asyncio.sleep(0.2)  # let the last datagrams arrive
            after = []
            for _ in range(200):
                t0 = time.perf_counter()
                link.send(_heartbeat())
                after.append(time.perf_counter() - t0)
            await asyncio.sleep(0.1)
            received = 0
            while True:  # the autopilot still hears us
                try:
                    autopilot.recv(4096)
                except BlockingIOError:
                    break
                received += 1
            return statistics.median(during), statistics.median(after), link, received
        finally:
            autopilot.close()
            link.close()

    during, after, link, received = asyncio.run(main())
    # one pack + one sendto: tens of µs; 1 ms leaves a loaded 2-core machine a wide margin
    # (pymavlink's set of 1927 junk senders made one send 20.7 ms)
    assert during < 1e-3 and after < 1e-3
    # the junk is counted (the kernel drops part of a flood the loop cannot read as fast)
    assert link.bad_frames >= 100 and link.frames_received == 1
    assert link.peers.size() == 1  # junk never enters the table; the autopilot is pinned
    assert received >= 200


def test_peer_table_pins_the_autopilot_and_evicts_the_oldest_peer():
    table = PeerTable(cap=3)
    for p in range(5):
        table.heard(("10.0.0.1", p))
    assert table.size() == 3 and table.evicted == 2
    assert table.targets() == (("10.0.0.1", 2), ("10.0.0.1", 3), ("10.0.0.1", 4))
    table.heard(("10.0.0.1", 2))  # heard again: now the newest
    table.heard(("10.0.0.1", 9))
    assert ("10.0.0.1", 3) not in table.targets()
    table.pin(("10.0.0.2", 1))  # the autopilot: answered alone, never evicted
    for p in range(100, 110):
        table.heard(("10.0.0.1", p))
    assert table.targets() == (("10.0.0.2", 1),)
    assert table.size() <= 3 + 1
    table.pin(("10.0.0.2", 7))  # the autopilot's heartbeat from a new port: re-pinned
    assert table.targets() == (("10.0.0.2", 7),)


def test_the_link_answers_only_the_autopilot_once_it_is_known():
    port = free_udp_port()

    async def main() -> tuple[int, int]:
        loop = asyncio.get_running_loop()
        link = MavlinkLink(f"udpin:127.0.0.1:{port}", 1, 191,
                           is_autopilot=lambda m: m.get_srcComponent() == 1)
        link.start(loop, lambda m, t: None)
        socks = []
        for _ in range(2):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            s.setblocking(False)
            socks.append(s)
        autopilot, gcs = socks
        try:
            await wait_until(lambda: link.state == "open")
            gcs.sendto(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(
                mav.MAVLink(None, 255, 190)), ("127.0.0.1", port))
            await wait_until(lambda: link.frames_received == 1)
            link.send(_heartbeat())  # only the GCS known: it is answered
            autopilot.sendto(_autopilot_heartbeat(mav.MAVLink(None, 1, 1)), ("127.0.0.1", port))
            await wait_until(lambda: link.frames_received == 2)
            link.send(_heartbeat())  # the autopilot known: only it is answered
            await asyncio.sleep(0.1)
            counts = []
            for s in socks:
                n = 0
                with contextlib.suppress(BlockingIOError):
                    while s.recv(4096):
                        n += 1
                counts.append(n)
            return counts[0], counts[1]
        finally:
            for s in socks:
                s.close()
            link.close()

    to_autopilot, to_gcs = asyncio.run(main())
    assert (to_autopilot, to_gcs) == (1, 1)


def test_nonfinite_messages_are_blocked_and_counted():
    async def main() -> MavlinkLink:
        link = MavlinkLink(f"udpout:127.0.0.1:{free_udp_port()}", 1, 191)
        link.start(asyncio.get_running_loop(), lambda m, t: None)
        await wait_until(lambda: link.state == "open")
        link.send(mav.MAVLink_command_int_message(1, 1, 0, 43002, 0, 0, 0, float("nan"), 5.0,
                                                  0, 0, 0, 0))
        link.send(_heartbeat())
        link.close()
        return link

    link = asyncio.run(main())
    assert link.blocked == 1 and link.sent == 1
    health = link.health()
    assert health["blocked"] == 1 and health["sent"] == 1 and health["state"] == "closed"


@pytest.mark.parametrize("text, kind, where", [
    ("udpin:127.0.0.1:14560", "udpin", ("127.0.0.1", 14560)),
    ("udpout:10.0.0.2:14550", "udpout", ("10.0.0.2", 14550)),
    ("udp:0.0.0.0:14560", "udpin", ("0.0.0.0", 14560)),
    ("tcp:127.0.0.1:5760", "tcp", ("127.0.0.1", 5760)),
    ("/dev/ttyAMA0,921600", "serial", ("/dev/ttyAMA0", 921600)),
    ("/dev/serial0", "serial", ("/dev/serial0", 115200)),  # pymavlink's default baud
])
def test_endpoints_parse(text, kind, where):
    ep = parse_endpoint(text)
    assert ep.kind == kind
    assert (ep.address, ep.baud if kind == "serial" else ep.port) == where


@pytest.mark.parametrize("text", ["udpin:127.0.0.1", "tcp:host:port", "mqtt:broker:1883",
                                  "ttyUSB0", "/dev/ttyUSB0,fast", "udpin:127.0.0.1:70000"])
def test_unknown_or_malformed_endpoints_are_config_errors_naming_the_key(text):
    with pytest.raises(ConfigError) as exc:
        parse_endpoint(text)
    assert exc.value.key == "mavlink.endpoint"


def test_companion_run_refuses_an_unknown_scheme_in_one_line(tmp_path: Path, capsys):
    from companion.cli import main

    cfg = tmp_path / "c.yaml"
    cfg.write_text("mavlink: {endpoint: 'mqtt:broker:1883'}\n"
                   "sensors: [{id: lw20, kind: laser, transport: {kind: serial, "
                   "port: /dev/null}}]\n")
    assert main(["run", "--config", str(cfg)]) == 2
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "mavlink.endpoint" in lines[0] and "mqtt:" in lines[0]


def test_a_serial_port_that_appears_later_is_opened(tmp_path: Path):
    """The autopilot's port is absent at start: the link waits, retries and opens it."""
    master, slave = os.openpty()
    path = tmp_path / "ttyAP"

    async def main() -> tuple[MavlinkLink, list[str], list[mav.MAVLink_message]]:
        loop = asyncio.get_running_loop()
        link = MavlinkLink(f"{path},921600", 1, 191, retry_s=0.05)
        got: list[mav.MAVLink_message] = []
        states: list[str] = []
        link.start(loop, lambda m, t: got.append(m))
        try:
            await asyncio.sleep(0.3)
            states.append(link.state)
            failures = link.open_failures
            path.symlink_to(os.ttyname(slave))
            await wait_until(lambda: link.state == "open")
            states.append(link.state)
            os.write(master, _autopilot_heartbeat(mav.MAVLink(None, 1, 1)))
            await wait_until(lambda: got)
            link.send(_heartbeat())
            await asyncio.sleep(0.05)
            reply = mav.MAVLink(None)
            msgs = reply.parse_buffer(os.read(master, 4096)) or []
            assert [m.get_type() for m in msgs] == ["HEARTBEAT"]
            assert failures >= 2  # retried while waiting
            return link, states, got
        finally:
            link.close()

    try:
        link, states, got = asyncio.run(main())
    finally:
        os.close(master)
        os.close(slave)
    assert states == ["waiting", "open"]
    assert got[0].get_type() == "HEARTBEAT"
    assert link.health()["open_failures"] == link.open_failures


def test_tcp_stream_frames_split_anywhere_are_parsed():
    async def main() -> list[str]:
        got: list[str] = []
        server_ready = asyncio.Event()
        writers: list[asyncio.StreamWriter] = []

        async def serve(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
            writers.append(writer)
            server_ready.set()

        server = await asyncio.start_server(serve, "127.0.0.1", 0)
        port = server.sockets[0].getsockname()[1]
        link = MavlinkLink(f"tcp:127.0.0.1:{port}", 1, 191)
        link.start(asyncio.get_running_loop(), lambda m, t: got.append(m.get_type()))
        try:
            await asyncio.wait_for(server_ready.wait(), 2.0)
            data = _autopilot_heartbeat(mav.MAVLink(None, 1, 1)) * 3
            for i in range(0, len(data), 5):  # a stream: frames cut at any byte
                writers[0].write(data[i:i + 5])
                await writers[0].drain()
            await wait_until(lambda: len(got) == 3)
            return got
        finally:
            link.close()
            server.close()

    assert asyncio.run(main()) == ["HEARTBEAT"] * 3


def test_link_is_built_from_the_config():
    cfg = parse_config({"mavlink": {"endpoint": "udpout:127.0.0.1:14550", "max_peers": 4}})
    link = MavlinkLink.from_config(cfg.mavlink)
    assert link.endpoint.kind == "udpout" and link.peers.cap == 4


def _from_autopilot(*msgs: mav.MAVLink_message) -> list[mav.MAVLink_message]:
    """Messages as the link delivers them: packed by the autopilot (1, 1), parsed back."""
    packer, parser = mav.MAVLink(None, srcSystem=1, srcComponent=1), mav.MAVLink(None)
    return [parser.parse_char(m.pack(packer)) for m in msgs]


@pytest.mark.parametrize("lat_e7, lon_e7", [(1_414_503_456, 0), (-900_000_000, 0),
                                            (384_000_000, 2_147_483_647)])
def test_fuzz_reproducer_home_position_out_of_range(lat_e7: int, lon_e7: int):
    from companion.core import CompanionCore

    core = CompanionCore(parse_config({"sensors": [{"id": "lw20", "kind": "laser"}]}))
    heartbeat, home = _from_autopilot(
        mav.MAVLink_heartbeat_message(mav.MAV_TYPE_FIXED_WING, mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                      1, 10, mav.MAV_STATE_ACTIVE, 3),
        mav.MAVLink_home_position_message(lat_e7, lon_e7, 0, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0))
    core.on_message(heartbeat, 0.0)
    core.on_message(home, 0.1)  # 141.45° / -90° / lon 214.7°: dropped (counted), not raised
    assert core.ego.frame is None and sum(core.ego.rejected.values()) == 1


def test_a_serial_port_that_goes_away_is_reopened(tmp_path: Path):
    """Unplugged (the pty's other end closed: EIO) -> waiting -> the port is back -> open."""
    path = tmp_path / "ttyAP"
    master, slave = os.openpty()
    path.symlink_to(os.ttyname(slave))

    async def main() -> tuple[list[str], MavlinkLink]:
        link = MavlinkLink(f"{path},57600", 1, 191, retry_s=0.05)
        link.start(asyncio.get_running_loop(), lambda m, t: None)
        states = []
        try:
            await wait_until(lambda: link.state == "open")
            states.append(link.state)
            os.close(master)  # the device vanishes
            os.close(slave)
            path.unlink()
            await wait_until(lambda: link.state == "waiting")
            states.append(link.state)
            master2, slave2 = os.openpty()
            path.symlink_to(os.ttyname(slave2))
            await wait_until(lambda: link.state == "open")
            states.append(link.state)
            os.write(master2, _autopilot_heartbeat(mav.MAVLink(None, 1, 1)))
            await wait_until(lambda: link.frames_received == 1)
            os.close(master2)
            os.close(slave2)
            return states, link
        finally:
            link.close()

    states, link = asyncio.run(main())
    assert states == ["open", "waiting", "open"]
    assert link.reconnects == 1


def test_the_app_health_line_carries_the_link_counters():
    from companion.app import CompanionApp

    cfg = parse_config({"sensors": [{"id": "lw20", "kind": "laser"}]})
    app = CompanionApp(cfg, drivers={})
    assert "link" not in app.health(0.0)  # no link before run()
    app.link = MavlinkLink.from_config(cfg.mavlink)
    link = app.health(0.0)["link"]
    assert {"state", "frames_received", "bad_frames", "sent", "blocked",
            "peers_evicted"} <= set(link)


def test_received_bytes_are_counted_by_what_they_are():
    link = MavlinkLink("udpin:127.0.0.1:14560", 1, 191)
    got: list[str] = []

    def deliver(msg: mav.MAVLink_message, t: float) -> None:
        got.append(msg.get_type())
        if msg.get_type() == "ATTITUDE":
            raise ZeroDivisionError("a handler bug")

    link.deliver = deliver
    packer = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    good = _autopilot_heartbeat(packer)
    peer = ("10.0.0.9", 5000)
    link.received(b"\x00\x01garbage", peer)  # no MAVLink marker
    corrupt = bytearray(good)
    corrupt[-1] ^= 0xFF
    link.received(bytes(corrupt), peer)  # CRC error
    unknown = bytearray(mav.MAVLink_heartbeat_message(1, 3, 0, 0, 0, 3).pack(packer))
    unknown[7] = 0xEE  # a message id outside the dialect
    link.received(bytes(unknown), peer)
    link.received(good[:-3], peer)  # truncated: the datagram ends inside the frame
    attitude = mav.MAVLink_attitude_message(0, 0, 0, 0, 0, 0, 0).pack(packer)
    link.received(good + attitude + _autopilot_heartbeat(packer), peer)  # three in one
    assert link.bad_frames == 3 and link.unknown_frames == 1
    assert got == ["HEARTBEAT", "ATTITUDE", "HEARTBEAT"]  # the handler's error did not stop it
    assert link.frames_received == 3 and link.handler_errors == 1
    assert link.peers.targets() == (peer,)  # the autopilot's heartbeat pinned its address
