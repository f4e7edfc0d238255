"""MAVLink 2 signing of the companion's link (``mavlink.signing``, docs/companion.md "Signing").

The key file holds the 32-byte secret the autopilot was given with SETUP_SIGNING, in one
of three forms, tried in this order:

1. exactly 32 bytes: the raw key;
2. 64 hexadecimal digits (surrounding whitespace allowed): the key in hex;
3. anything else: a passphrase (the file's text, stripped of surrounding whitespace),
   hashed as MAVProxy's ``signing setup PASSPHRASE`` does (``SigningModule.
   passphrase_to_key``: SHA-256 of the ASCII passphrase), so the file can hold the very
   passphrase typed into MAVProxy. A 32-character passphrase without a trailing newline
   is read as form 1: end the file with a newline (as ``echo`` does).

Timestamps are MAVLink's (10 µs units since 2015-01-01, the same rule as MAVProxy's
``get_signing_timestamp``), started from the wall clock; pymavlink's ``check_signature``
then moves ours forward to any newer valid timestamp received, as ArduPilot does
(``GCS_MAVLINK::update_signing_timestamp`` raises its own), so two clocks that disagree
converge once one side accepts the other.
"""

from __future__ import annotations

import hashlib
import logging
import re
import stat
import time
from dataclasses import dataclass
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.config import SigningConfig
from companion.errors import ConfigError

log = logging.getLogger("companion.link")

KEY_LEN = 32
SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01T00:00:00Z, the MAVLink signing epoch
_HEX_KEY = re.compile(rb"\s*([0-9a-fA-F]{64})\s*")


def key_from_bytes(raw: bytes) -> bytes:
    """The 32-byte key of a key file's content (rules in the module docstring)."""
    if len(raw) == KEY_LEN:
        return raw
    m = _HEX_KEY.fullmatch(raw)
    if m:
        return bytes.fromhex(m.group(1).decode("ascii"))
    passphrase = raw.strip()
    if not passphrase:
        raise ValueError("empty key file")
    try:
        passphrase.decode("ascii")
    except UnicodeDecodeError as exc:
        raise ValueError("neither 32 raw bytes, 64 hex digits nor an ASCII passphrase") from exc
    return hashlib.sha256(passphrase).digest()


def load_key(path: str, key: str = "mavlink.signing.key_file") -> bytes:
    """Read a key file; a missing, unreadable or empty one is a ``ConfigError`` on ``key``."""
    p = Path(path)
    try:
        raw = p.read_bytes()
        key_bytes = key_from_bytes(raw)
    except (OSError, ValueError) as exc:
        raise ConfigError(key, path, f"a readable key file (32 raw bytes, 64 hex digits or a "
                          f"passphrase; docs/companion.md 'Signing'): {exc}") from exc
    if p.stat().st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        log.warning("signing key file %s is readable by others (chmod 600 it)", path)
    return key_bytes


def signed_frame(data: bytes) -> bool:
    """Whether a frame pymavlink refused as "Invalid signature" carried a signature at all
    (False: it was unsigned), so the two are counted apart."""
    return len(data) > 2 and data[0] == mav.PROTOCOL_MARKER_V2 and bool(
        data[2] & mav.MAVLINK_IFLAG_SIGNED)


def signing_timestamp(unix_s: float) -> int:
    """MAVLink's signing timestamp of a wall-clock time (10 µs since 2015-01-01)."""
    return int((max(unix_s, SIGNING_EPOCH_UNIX_S) - SIGNING_EPOCH_UNIX_S) * 100_000)


@dataclass(frozen=True)
class SigningState:
    """What ``MavlinkLink`` puts into its ``MAVLink`` object's ``signing``."""

    secret_key: bytes
    link_id: int
    accept_unsigned: bool

    def install(self, parser: mav.MAVLink) -> None:
        """Sign every outgoing frame; accept unsigned ones only if configured to.

        pymavlink's ``decode`` calls ``allow_unsigned_callback`` for an unsigned frame and
        for one whose signature fails (then raises "Invalid signature"), so the callback is
        the one place that rule lives.
        """
        s = parser.signing
        s.secret_key = self.secret_key
        s.link_id = self.link_id
        s.sign_outgoing = True
        s.timestamp = signing_timestamp(time.time())
        accept = self.accept_unsigned
        s.allow_unsigned_callback = lambda _mav, _msgid: accept


def signing_state(cfg: SigningConfig | None) -> SigningState | None:
    """The signing of ``mavlink.signing`` (None: signing off); the key file is read here."""
    if cfg is None:
        return None
    return SigningState(load_key(cfg.key_file), cfg.link_id, cfg.accept_unsigned)
