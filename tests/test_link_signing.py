"""MAVLink 2 signing on the companion's link (docs/companion.md "Signing").

A signed peer (a pymavlink connection set up with the same key, as MAVProxy and a GCS do
it) is heard and hears signed frames back; an unsigned peer, a peer with another key and
a replayed signed frame are rejected and counted.
"""

from __future__ import annotations

import asyncio
import hashlib
import os
import socket
import time
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.config import SigningConfig, dump_config, parse_config
from companion.errors import ConfigError
from companion.link.signing import key_from_bytes, load_key, signing_state, signing_timestamp
from companion.link.transport import MavlinkLink
from tests.test_link_transport import free_udp_port, wait_until

KEY = hashlib.sha256(b"companion test key").digest()


def _key_file(tmp_path: Path, content: bytes) -> str:
    p = tmp_path / "signing.key"
    p.write_bytes(content)
    p.chmod(0o600)
    return str(p)


def _heartbeat(autopilot: int = mav.MAV_AUTOPILOT_ARDUPILOTMEGA) -> mav.MAVLink_heartbeat_message:
    return mav.MAVLink_heartbeat_message(mav.MAV_TYPE_FIXED_WING, autopilot, 0, 10, 4, 3)


def _packer(key: bytes | None, sysid: int = 1, link_id: int = 0) -> mav.MAVLink:
    p = mav.MAVLink(None, srcSystem=sysid, srcComponent=1)
    if key is not None:
        p.signing.secret_key, p.signing.sign_outgoing = key, True
        p.signing.link_id, p.signing.timestamp = link_id, signing_timestamp(time.time())
    return p


def _run_link(tmp_path: Path, accept_unsigned: bool, scenario) -> tuple[MavlinkLink, list]:
    port = free_udp_port()
    state = signing_state(SigningConfig(_key_file(tmp_path, KEY.hex().encode() + b"\n"),
                                        link_id=7, accept_unsigned=accept_unsigned))

    async def main() -> tuple[MavlinkLink, list]:
        link = MavlinkLink(f"udpin:127.0.0.1:{port}", 1, 191, signing=state)
        got: list[mav.MAVLink_message] = []
        link.start(asyncio.get_running_loop(), lambda m, t: got.append(m))
        try:
            await wait_until(lambda: link.state == "open")
            await scenario(link, port, got)
            return link, got
        finally:
            link.close()

    return asyncio.run(main())


def test_a_signed_peer_is_heard_and_answered_signed_others_are_rejected(tmp_path: Path,
                                                                        monkeypatch):
    # MAVLink 2 from the start: a mavutil connection that begins in MAVLink 1 replaces its
    # MAVLink object on the first MAVLink 2 byte (``auto_mavlink_version``), signing and all
    monkeypatch.setenv("MAVLINK20", "1")
    replies: list[mav.MAVLink_message] = []

    async def scenario(link: MavlinkLink, port: int, got: list) -> None:
        peer = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1,
                                          source_component=1, dialect="ardupilotmega")
        peer.setup_signing(KEY, sign_outgoing=True, link_id=3,
                           allow_unsigned_callback=lambda _m, _id: False)
        try:
            peer.mav.send(_heartbeat())
            await wait_until(lambda: len(got) == 1)
            link.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_ONBOARD_CONTROLLER,
                                                    mav.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3))
            reply = await asyncio.to_thread(peer.recv_match, type="HEARTBEAT", blocking=True,
                                            timeout=2.0)
            replies.append(reply)
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.sendto(_heartbeat().pack(_packer(None)), ("127.0.0.1", port))  # unsigned
                s.sendto(_heartbeat().pack(_packer(os.urandom(32))), ("127.0.0.1", port))
                signed = _heartbeat().pack(_packer(KEY, link_id=4))
                s.sendto(signed, ("127.0.0.1", port))
                s.sendto(signed, ("127.0.0.1", port))  # a replay: its timestamp is not newer
            await wait_until(lambda: link.unsigned_rejected + link.bad_signature >= 3)
            await asyncio.sleep(0.05)
        finally:
            peer.close()

    link, got = _run_link(tmp_path, False, scenario)
    assert len(got) == 2 and all(m.get_signed() for m in got)  # the peer, then link 4
    assert link.unsigned_rejected == 1 and link.bad_signature == 2  # forged + replayed
    assert link.bad_frames == 0
    reply = replies[0]
    assert reply is not None and reply.get_signed()  # our frame passed the peer's check
    assert reply.get_srcComponent() == 191
    health = link.health()
    assert health["signing"] and health["unsigned_rejected"] == 1
    assert health["bad_signature"] == 2


def test_unsigned_frames_are_accepted_only_when_configured(tmp_path: Path):
    async def scenario(link: MavlinkLink, port: int, got: list) -> None:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.sendto(_heartbeat().pack(_packer(None)), ("127.0.0.1", port))
        await wait_until(lambda: len(got) == 1)

    link, got = _run_link(tmp_path, True, scenario)
    assert not got[0].get_signed() and link.unsigned_rejected == 0


def test_key_file_forms(tmp_path: Path):
    from MAVProxy.modules.mavproxy_signing import SigningModule

    assert key_from_bytes(KEY) == KEY
    assert key_from_bytes(b"  " + KEY.hex().upper().encode() + b"\n") == KEY
    # a passphrase is hashed exactly as MAVProxy's `signing setup PASSPHRASE`
    assert key_from_bytes(b"correct horse\n") == SigningModule.passphrase_to_key(
        None, "correct horse")
    with pytest.raises(ValueError):
        key_from_bytes(b" \n")
    with pytest.raises(ConfigError) as exc:
        load_key(str(tmp_path / "absent.key"))
    assert exc.value.key == "mavlink.signing.key_file"


def test_signing_config_keys():
    cfg = parse_config({"mavlink": {"signing": {"key_file": "/etc/companion/key",
                                                "link_id": 5}}})
    assert cfg.mavlink.signing == SigningConfig("/etc/companion/key", 5, False)
    assert parse_config(dump_config(cfg)).mavlink.signing == cfg.mavlink.signing
    assert parse_config({}).mavlink.signing is None
    for bad, key in (({"key_file": "k", "link_id": 256}, "mavlink.signing.link_id"),
                     ({"key_file": "k", "accept_unsigned": "yes"},
                      "mavlink.signing.accept_unsigned"),
                     ({"keyfile": "k"}, "mavlink.signing.keyfile"),
                     ({"link_id": 1}, "mavlink.signing.key_file")):
        with pytest.raises(ConfigError) as exc:
            parse_config({"mavlink": {"signing": bad}})
        assert exc.value.key == key


def test_a_missing_key_file_fails_building_the_link(tmp_path: Path):
    cfg = parse_config({"mavlink": {"signing": {"key_file": str(tmp_path / "none")}}})
    with pytest.raises(ConfigError) as exc:
        MavlinkLink.from_config(cfg.mavlink)
    assert exc.value.key == "mavlink.signing.key_file"
