"""LW20 fuzz targets for ``benchmarks/fuzz_codecs.py``.

``TARGETS``: ``(name, callable(bytes), typed_error, seeds)``. A callable may reject an
input only with the codec's own error (``MmiError``/``LwnxError``); the stream parsers
must not raise at all (a driver loop feeds them whatever the wire carries).
"""

from __future__ import annotations

import contextlib
import struct
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from companion.drivers.lw20 import lwnx, mmi

_MASK = lwnx.mask_of(("first_median", "first_strength", "last_median", "noise"))


def mmi_line(raw: bytes) -> None:
    mmi.parse_line(raw)


def mmi_request(raw: bytes) -> None:
    mmi.parse_request(raw)


def mmi_stream(raw: bytes) -> None:
    mmi.MmiStreamParser().feed(raw)


def lwnx_packet(raw: bytes) -> None:
    lwnx.decode_packet(raw)


def lwnx_stream(raw: bytes) -> None:
    """The driver's LWNX path: resyncing parser, then cmd 44 decoding of what it yields."""
    for pkt in lwnx.LwnxStreamParser(max_payload=64).feed(raw):
        if pkt.cmd == lwnx.CMD_DISTANCE_DATA:
            with contextlib.suppress(lwnx.LwnxError):  # the driver counts it as malformed
                lwnx.decode_distance_data(pkt.data, _MASK)


def lwnx_cmd44(raw: bytes) -> None:
    """First two bytes: a cmd 27 mask (any 16-bit value); the rest: the cmd 44 payload."""
    mask = struct.unpack("<H", raw[:2])[0] if len(raw) >= 2 else 0
    lwnx.decode_distance_data(raw[2:], mask)


_MMI_SEEDS = [mmi.format_distance("ldf", 12.34, 0), mmi.format_distance("ldl", -1.0, 1, True),
              mmi.format_legacy(130.0), mmi.format_scan_sample(-12.5, 3.4, 3.45),
              mmi.format_reply("p", ("LW20", "1.6.4", "12")), b"LW20 banner\r\n"]
_REQUEST_SEEDS = [mmi.read("LDF", 0), mmi.set_value("LM", 4), mmi.stream(1, "LDL", 1),
                  mmi.STREAM_CLEAR]
_PACKETS = [lwnx.read_request(0), lwnx.write_request(30, lwnx.u32(5)),
            lwnx.write_request(93, lwnx.u8(1)),
            lwnx.Packet(44, lwnx.encode_distance_data(
                {"first_median": 1234, "first_strength": 80, "last_median": 1250, "noise": 3},
                _MASK)).encode()]

TARGETS = [
    ("lw20.mmi.parse_line", mmi_line, mmi.MmiError, _MMI_SEEDS),
    ("lw20.mmi.parse_request", mmi_request, mmi.MmiError, _REQUEST_SEEDS),
    ("lw20.mmi.stream_parser", mmi_stream, (), [b"".join(_MMI_SEEDS)]),
    ("lw20.lwnx.decode_packet", lwnx_packet, lwnx.LwnxError, _PACKETS),
    ("lw20.lwnx.stream_parser", lwnx_stream, (), [b"".join(_PACKETS)]),
    ("lw20.lwnx.cmd44", lwnx_cmd44, lwnx.LwnxError,
     [struct.pack("<H", _MASK) + lwnx.decode_packet(_PACKETS[3]).data]),
]
