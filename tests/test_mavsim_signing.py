"""MAVLink 2 signing of the emulated ArduPlane (docs/mavlink_sitl.md "Signing").

Lean tier: a signed ``Sitl`` and pymavlink clients on in-memory links, with pymavlink's
own signing on the client side (``companion.link.signing.SigningState``, the fields
mavutil's ``setup_signing`` sets). Slow tier: the companion's real ``MavlinkLink`` over
UDP against ``sitl autopilot --signing-key FILE`` as its own process.
"""

from __future__ import annotations

import asyncio
import hashlib
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.link.signing import SigningState, signed_frame, signing_timestamp
from companion.link.transport import MavlinkLink
from sitl.cli import main as sitl_main
from sitl.mavsim.harness import MemoryClient, Sitl, SitlConfig
from sitl.mavsim.plane import FORCE_DISARM_MAGIC, GUIDED, LOITER, RTL
from sitl.mavsim.signing import ARMED_REFUSAL, ONE_MINUTE
from tests.mavsim_helpers import COMPID, SYSID, command_long, set_mode
from tests.test_link_transport import free_udp_port, wait_until

KEY = hashlib.sha256(b"mavsim signing test").digest()
OTHER_KEY = hashlib.sha256(b"not the vehicle's key").digest()
REPO = Path(__file__).resolve().parent.parent


def _sign(client: MemoryClient, key: bytes, link_id: int = 0) -> MemoryClient:
    SigningState(key, link_id, accept_unsigned=False).install(client.mav)
    client.mav.robust_parsing = True  # frames signed with another key: BAD_DATA, not raised
    return client


def _signed_sitl(**cfg) -> Sitl:
    sitl = Sitl(SitlConfig(signing_key=KEY, **cfg))
    sitl.advance(0.5)
    return sitl


def _timestamp(msg: mav.MAVLink_message) -> int:
    low, high = struct.unpack("<IH", bytes(msg.get_msgbuf()[-12:-6]))
    return low + (high << 32)


def test_a_client_with_the_key_exchanges_signed_heartbeats_and_is_obeyed():
    sitl = _signed_sitl()
    client = _sign(sitl.connect(), KEY, link_id=3)
    client.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    hb = client.wait(sitl, "HEARTBEAT", 1.5)
    assert hb is not None and hb.get_signed()
    assert hb.get_msgbuf()[-13] == 0  # link id = the vehicle's channel number
    assert set_mode(sitl, client, RTL) == mav.MAV_RESULT_ACCEPTED
    assert sitl.vehicle.mode == RTL
    assert all(m.get_signed() for m in client.received)  # every frame the vehicle sends
    ch = sitl.server.channels["gcs"]
    assert (ch.unsigned_rejected, ch.bad_signature, ch.bad_frames) == (0, 0, 0)
    assert sitl.server.router.routes == [(255, 190, "gcs")]  # its heartbeat was heard


def test_without_the_key_a_command_gets_no_ack_and_is_not_obeyed():
    sitl = _signed_sitl()
    unsigned, forged = sitl.connect("gcs"), _sign(sitl.connect("companion", 1, 191), OTHER_KEY)
    assert unsigned.wait(sitl, "HEARTBEAT", 1.5) is not None  # signing hides nothing
    for client in (unsigned, forged):
        assert set_mode(sitl, client, GUIDED) is None  # no COMMAND_ACK within 1 s
        client.mav.set_mode_send(SYSID, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED)
    sitl.advance(0.5)
    assert sitl.vehicle.mode == LOITER
    assert not any(m.get_type() == "COMMAND_ACK" for c in (unsigned, forged) for m in c.received)
    assert sitl.server.channels["gcs"].unsigned_rejected == 2
    assert sitl.server.channels["companion"].bad_signature == 2
    assert sitl.server.router.routes == []  # a rejected frame teaches no route either


def test_a_replayed_signed_command_is_dropped():
    sitl = _signed_sitl()
    client = _sign(sitl.connect(), KEY)
    rtl = mav.MAVLink_command_long_message(SYSID, COMPID, mav.MAV_CMD_DO_SET_MODE, 0,
                                           mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, RTL,
                                           0, 0, 0, 0, 0).pack(client.mav)
    client.transport.write(rtl)
    assert client.wait(sitl, "COMMAND_ACK", 1.0) is not None and sitl.vehicle.mode == RTL
    assert set_mode(sitl, client, LOITER) == mav.MAV_RESULT_ACCEPTED
    client.transport.write(rtl)  # the RTL command again, signature and timestamp intact
    sitl.advance(0.5)
    assert sitl.vehicle.mode == LOITER
    assert sitl.server.channels["gcs"].bad_signature == 1


def test_radio_status_and_the_secure_channel_pass_unsigned():
    sitl = _signed_sitl()
    radio = sitl.connect("radio", 51, mav.MAV_COMP_ID_TELEMETRY_RADIO)
    radio.mav.radio_status_send(200, 190, 255, 10, 20, 0, 0)  # the SiK radio never signs
    usb = sitl.connect("usb", secure=True)  # ArduPilot's channel 0 (USB)
    assert set_mode(sitl, usb, RTL) == mav.MAV_RESULT_ACCEPTED
    assert sitl.vehicle.mode == RTL
    assert sitl.server.unhandled.get("RADIO_STATUS") == 1  # parsed, not rejected
    assert sitl.server.channels["radio"].unsigned_rejected == 0
    radio.mav.command_long_send(SYSID, COMPID, mav.MAV_CMD_NAV_LOITER_UNLIM, 0, 0, 0, 0, 0, 0,
                                0, 0)  # but nothing else from an insecure channel
    sitl.advance(0.5)
    assert sitl.vehicle.mode == RTL and sitl.server.channels["radio"].unsigned_rejected == 1


def test_setup_signing_is_refused_armed_then_signs_every_channel_from_its_timestamp():
    sitl = Sitl(SitlConfig())
    gcs, companion = sitl.connect("gcs"), sitl.connect("companion", 1, 191)
    sitl.advance(0.5)
    t0 = signing_timestamp(time.time()) - 10 * ONE_MINUTE
    gcs.mav.setup_signing_send(SYSID, COMPID, KEY, t0)
    text = gcs.wait(sitl, "STATUSTEXT", 1.0)
    assert text is not None and text.text == ARMED_REFUSAL
    assert not sitl.server.signing.on
    assert command_long(sitl, gcs, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                        FORCE_DISARM_MAGIC) == mav.MAV_RESULT_ACCEPTED
    gcs.mav.setup_signing_send(SYSID, COMPID, KEY, t0)  # unsigned: no key was set yet
    sitl.advance(0.2)
    assert sitl.server.signing.on
    companion.poll()
    hb = companion.wait(sitl, "HEARTBEAT", 1.5)
    assert hb is not None and signed_frame(hb.get_msgbuf()) and hb.get_msgbuf()[-13] == 1
    assert t0 + ONE_MINUTE < _timestamp(hb) < t0 + ONE_MINUTE + 100 * 1000  # +1 min, ~1 s
    assert set_mode(sitl, gcs, RTL) is None  # unsigned, now refused
    _sign(gcs, KEY)
    gcs.mav.setup_signing_send(SYSID, COMPID, bytes(32), 0)  # signed all-zero: signing off
    sitl.advance(0.2)
    assert not sitl.server.signing.on
    assert set_mode(sitl, sitl.connect("late"), RTL) == mav.MAV_RESULT_ACCEPTED


def test_a_key_that_is_not_32_bytes_is_a_config_error():
    with pytest.raises(ValueError, match="32 bytes"):
        SitlConfig(signing_key=b"short")


@pytest.mark.parametrize("content", [None, b"", b"\xff" * 40])
def test_the_cli_refuses_a_bad_key_file_in_one_line(tmp_path: Path, capsys, content):
    path = tmp_path / "vehicle.key"
    if content is not None:
        path.write_bytes(content)
    assert sitl_main(["autopilot", "--signing-key", str(path), "--duration", "0.01",
                      "--truth-log", str(tmp_path / "truth.jsonl")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("sitl autopilot: --signing-key")


# ---- slow tier: the companion's link against the autopilot process ---------------------------


def _companion_against_autopilot(tmp_path: Path, key: bytes
                                 ) -> tuple[MavlinkLink, list, str, list]:
    """Run the companion's link against the signed autopilot; also returns what a GCS with
    the vehicle's key heard on the GCS port (the vehicle relays what it accepted)."""
    key_file = tmp_path / "vehicle.key"
    key_file.write_text(KEY.hex() + "\n")
    key_file.chmod(0o600)
    port = free_udp_port()
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs_port = gcs.getsockname()[1]
    proc = subprocess.Popen(
        [sys.executable, "-m", "sitl.cli", "autopilot", "--gcs", f"udp:127.0.0.1:{gcs_port}",
         "--companion", f"udp:127.0.0.1:{port}", "--truth-log", str(tmp_path / "truth.jsonl"),
         "--signing-key", str(key_file)],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)

    async def main() -> tuple[MavlinkLink, list]:
        link = MavlinkLink(f"udpin:127.0.0.1:{port}", 1, 191,
                           signing=SigningState(key, 2, accept_unsigned=False))
        got: list[mav.MAVLink_message] = []
        link.start(asyncio.get_running_loop(), lambda m, t: got.append(m))
        try:
            await wait_until(lambda: link.frames_received + link.bad_signature >= 20, 15.0)
            if link.frames_received:  # answer: the vehicle must take our signed heartbeat
                link.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_ONBOARD_CONTROLLER,
                                                        mav.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3))
            await asyncio.sleep(0.5)
            return link, got
        finally:
            link.close()

    try:
        link, got = asyncio.run(main())
        heard = mav.MAVLink(None, 255, 190)
        SigningState(KEY, 9, accept_unsigned=False).install(heard)
        heard.robust_parsing = True
        gcs.setblocking(False)
        relayed: list[mav.MAVLink_message] = []
        while True:
            try:
                relayed += heard.parse_buffer(gcs.recv(65536)) or []
            except BlockingIOError:
                break
    finally:
        gcs.close()
        proc.terminate()
        out, _ = proc.communicate(timeout=10)
    assert proc.returncode == 0, out
    return link, got, out, relayed


@pytest.mark.slow
def test_the_companion_link_locks_onto_the_signed_autopilot_with_the_same_key(tmp_path: Path):
    link, got, out, relayed = _companion_against_autopilot(tmp_path, KEY)
    assert link.peers.autopilot is not None  # locked: the vehicle's heartbeat pinned it
    kinds = {m.get_type() for m in got}
    assert {"HEARTBEAT", "ATTITUDE", "GLOBAL_POSITION_INT"} <= kinds
    assert all(m.get_signed() for m in got) and link.frames_received == len(got)
    assert link.bad_signature == link.unsigned_rejected == 0
    assert "signed" in out and "rejected 0 unsigned and 0 badly signed" in out
    ours = [m for m in relayed if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 191]
    assert ours and ours[0].get_signed()  # the vehicle took our signed heartbeat and relayed it


@pytest.mark.slow
def test_with_a_wrong_key_the_companion_rejects_everything_and_never_locks(tmp_path: Path):
    link, got, out, _ = _companion_against_autopilot(tmp_path, OTHER_KEY)
    assert got == [] and link.frames_received == 0 and ", signed" in out
    assert link.bad_signature >= 20 and link.peers.autopilot is None
