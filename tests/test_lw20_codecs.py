"""LW20 codecs: LWNX packets/CRC/stream parser/cmd 44, MMI lines and requests, rates,
no-return mapping and scan assembly. Pure, fast; known vectors from docs/protocols.md §1.4."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given
from hypothesis import strategies as st

from companion.drivers.lw20 import lwnx, mmi
from companion.drivers.lw20.distance import Verdict, classify
from companion.drivers.lw20.rates import (
    LWNX_MODE_RATE_HZ,
    MMI_LM_RATE_HZ,
    code_for_rate,
    rate_for_code,
)
from companion.drivers.lw20.scan import ScanAssembler

# ----------------------------------------------------------------------------- LWNX


def test_crc16_xmodem_check_value() -> None:
    assert lwnx.crc16(b"123456789") == 0x31C3


@pytest.mark.parametrize(("packet", "wire"), [
    (lwnx.Packet(0), "AA 40 00 00 70 9F"),
    (lwnx.Packet(30, lwnx.u32(5), write=True), "AA 41 01 1E 05 00 00 00 0F 40"),
    (lwnx.Packet(93, lwnx.u8(1), write=True), "AA 81 00 5D 01 84 AF"),
])
def test_known_packets_encode_and_decode(packet: lwnx.Packet, wire: str) -> None:
    raw = bytes.fromhex(wire)
    assert packet.encode() == raw
    assert lwnx.decode_packet(raw) == packet


def test_bad_crc_and_bad_length_are_typed_errors() -> None:
    raw = bytearray(lwnx.read_request(0))
    raw[-1] ^= 0x01
    with pytest.raises(lwnx.LwnxError, match="CRC"):
        lwnx.decode_packet(bytes(raw))
    with pytest.raises(lwnx.LwnxError, match="length"):
        lwnx.decode_packet(b"\xaa\x00\x00\x00\x00\x00")  # length field 0
    with pytest.raises(lwnx.LwnxError, match="exactly one"):
        lwnx.decode_packet(lwnx.read_request(0) + b"\x00")


packets = st.builds(lwnx.Packet, st.integers(0, 255), st.binary(max_size=40), st.booleans())


@given(packets)
def test_packet_round_trip(p: lwnx.Packet) -> None:
    assert lwnx.decode_packet(p.encode()) == p


# garbage that cannot hide a valid packet: no 0xAA, or a truncated packet header
garbage = st.one_of(
    st.binary(min_size=1, max_size=30).map(lambda b: b.replace(b"\xaa", b"\x55") or b"\x01"),
    packets.map(lambda p: p.encode()[: max(1, len(p.encode()) - 2)]),
)


# A truncated packet whose last 0xAA claims more bytes than follow it: the parser waited for
# them and never delivered the packet behind (the two falsifying examples found).
_HOLDS_BACK = [
    [(True, lwnx.Packet(0), bytes.fromhex("aa 00 01 00 aa 00 02"))],
    [(False, lwnx.Packet(0), b"\x00")] * 3
    + [(True, lwnx.Packet(0, bytes(3), True), bytes.fromhex("aa 40 00 aa"))],
]


@given(st.lists(st.tuples(st.booleans(), packets, garbage), min_size=1, max_size=8),
       st.integers(1, 7))
@example(_HOLDS_BACK[0], 1)
@example(_HOLDS_BACK[1], 1)
@example(_HOLDS_BACK[1], 7)
def test_stream_parser_resyncs_on_garbage_and_counts_it(
        items: list[tuple[bool, lwnx.Packet, bytes]], chunk: int) -> None:
    stream = b"".join((g if dirty else b"") + p.encode() for dirty, p, g in items)
    parser = lwnx.LwnxStreamParser(max_payload=64)
    out: list[lwnx.Packet] = []
    for i in range(0, len(stream), chunk):  # any chunking gives the same result
        out += parser.feed(stream[i:i + chunk])
    assert out == [p for _, p, _ in items]
    assert parser.malformed == sum(dirty for dirty, _, _ in items)
    assert parser.discarded_bytes == sum(len(g) for dirty, _, g in items if dirty)


def test_stream_parser_false_start_with_long_length_costs_one_byte() -> None:
    real = lwnx.Packet(44, b"\x10\x27\x50\x00").encode()
    parser = lwnx.LwnxStreamParser()
    # 0xAA then a plausible header claiming ~400 bytes; the real packet hides inside
    out = parser.feed(b"\xaa\x00\x67" + real + bytes(420))
    assert out == [lwnx.decode_packet(real)]
    assert parser.malformed == 2  # the false start, and the trailing zeros


def test_stream_parser_false_start_waiting_for_bytes_does_not_hold_back_a_packet() -> None:
    # The inner 0xAA of the garbage ("aa 00 02": 8 bytes of payload) claims 13 bytes; only
    # 9 follow. The real packet must come out as soon as its last byte has arrived.
    garbage = bytes.fromhex("aa 00 01 00 aa 00 02")
    real = lwnx.read_request(0)
    parser = lwnx.LwnxStreamParser(max_payload=64)
    stream = garbage + real
    for k, b in enumerate(stream[:-1]):
        assert parser.feed(bytes([b])) == [], k
    assert parser.feed(stream[-1:]) == [lwnx.decode_packet(real)]
    assert (parser.malformed, parser.discarded_bytes) == (1, len(garbage))
    # and the next packet is not counted as garbage
    assert parser.feed(real) == [lwnx.decode_packet(real)]
    assert (parser.malformed, parser.discarded_bytes) == (1, len(garbage))


@given(st.integers(1, 2**11 - 1), st.data())
def test_distance_data_round_trip(mask: int, data: st.DataObject) -> None:
    names = lwnx.fields_of(mask)
    values = {n: data.draw(st.integers(-32768, 32767)) for n in names}
    payload = lwnx.encode_distance_data(values, mask)
    assert len(payload) == 2 * len(names)
    assert lwnx.decode_distance_data(payload, mask) == values


def test_distance_data_layout_and_length_check() -> None:
    mask = lwnx.mask_of(("first_median", "first_strength"))
    assert mask == 0b10100
    assert lwnx.decode_distance_data(b"\xd2\x04\x50\x00", mask) == {
        "first_median": 1234, "first_strength": 80}
    with pytest.raises(lwnx.LwnxError, match="needs 4"):
        lwnx.decode_distance_data(b"\xd2\x04", mask)
    with pytest.raises(lwnx.LwnxError, match="unknown distance field"):
        lwnx.mask_of(("first_bogus",))


def test_product_name() -> None:
    assert lwnx.decode_product_name(lwnx.encode_product_name("LW20")) == "LW20"
    assert lwnx.encode_product_name("LW20") == b"LW20" + bytes(12)
    with pytest.raises(lwnx.LwnxError):
        lwnx.decode_product_name(b"LW20")


# ----------------------------------------------------------------------------- MMI


@pytest.mark.parametrize(("line", "item"), [
    (b"ldf,0:40.99\r\n", mmi.MmiDistance("ldf", 40.99, 0)),
    (b"ldl,1:-1.00", mmi.MmiDistance("ldl", -1.0, 1)),
    (b"ld,0:23.67", mmi.MmiDistance("ld", 23.67, 0)),
    (b"$ldl,1:5.20", mmi.MmiDistance("ldl", 5.2, 1, streamed=True)),
    (b"LDF,2:1.5", mmi.MmiDistance("ldf", 1.5, 2)),
    (b"78.32\r\n", mmi.MmiDistance("legacy", 78.32)),
    (b"$ss:-12.5,3.40,3.45", mmi.MmiScanSample(-12.5, 3.4, 3.45)),
    (b"ss:1", mmi.MmiReply("ss", ("1",))),  # the #SS,1 echo, not a sample
    (b"p:LW20,1.6.4,12", mmi.MmiReply("p", ("LW20", "1.6.4", "12"))),
    (b"lm:4", mmi.MmiReply("lm", ("4",))),
    (b"%c:", mmi.MmiReply("%c", ())),
    (b"LightWare LW20 ready", mmi.MmiText("LightWare LW20 ready")),
    (b"$1ldf,0", mmi.MmiText("$1ldf,0")),
    (b"\r\n", None),
])
def test_parse_line(line: bytes, item: object) -> None:
    assert mmi.parse_line(line) == item


@pytest.mark.parametrize("line", [b"ldf,0:4x.99", b"ldf,0:", b"$ss:1,2", b"ld\xff:1.00",
                                  b"ldf,0:1.00\x07"])
def test_malformed_lines_raise_typed_error(line: bytes) -> None:
    with pytest.raises(mmi.MmiError):
        mmi.parse_line(line)


@given(st.sampled_from(mmi.DISTANCE_TAGS), st.integers(-100, 32767), st.integers(0, 3),
       st.booleans())
def test_distance_round_trip(tag: str, cm: int, f: int, streamed: bool) -> None:
    item = mmi.parse_line(mmi.format_distance(tag, cm / 100.0, f, streamed))
    assert item == mmi.MmiDistance(tag, cm / 100.0, f, streamed)
    assert mmi.parse_line(mmi.format_legacy(cm / 100.0)) == mmi.MmiDistance("legacy", cm / 100)


@given(st.integers(-1800, 1800), st.integers(-100, 30000), st.integers(-100, 30000))
def test_scan_sample_round_trip(ddeg: int, first: int, last: int) -> None:
    item = mmi.parse_line(mmi.format_scan_sample(ddeg / 10, first / 100, last / 100))
    assert item == mmi.MmiScanSample(ddeg / 10, first / 100, last / 100)


requests = st.builds(
    mmi.MmiRequest, st.sampled_from("?#$%"),
    st.text("ABCDEFGHIJKLMNOPQRSTUVWXYZ", max_size=4),
    st.lists(st.from_regex(r"-?[0-9]{1,3}(\.[0-9]{2})?", fullmatch=True), max_size=2)
    .map(tuple),
    st.one_of(st.none(), st.integers(1, 5)))


@given(requests)
@pytest.mark.slow
def test_request_round_trip(req: mmi.MmiRequest) -> None:
    assert mmi.parse_request(req.encode()) == req


def test_request_helpers_and_case() -> None:
    assert mmi.read("ldf", 0) == b"?LDF,0\r\n"
    assert mmi.set_value("LM", 4) == b"#LM,4\r\n"
    assert mmi.stream(1, "ldl", 1) == b"$1LDL,1\r\n"
    assert mmi.parse_request(b"?ldf,1\r") == mmi.MmiRequest("?", "LDF", ("1",))
    assert mmi.parse_request(b"$") == mmi.MmiRequest("$")
    with pytest.raises(mmi.MmiError):
        mmi.parse_request(b"www")


def test_mmi_stream_parser_skips_and_counts_garbage() -> None:
    parser = mmi.MmiStreamParser()
    stream = (b"banner text\r\n\xff\xfe\x00ldf,0:1.00\r\nldf,0:2\x80\x81.00\r\n"
              b"ldf,0:4x\r\n" + b"x" * 100 + b"\r\nldf,0:3.00\r\n")
    items: list[mmi.MmiItem] = []
    for b in stream:
        items += parser.feed(bytes([b]))
    distances = [i.value_m for i in items if isinstance(i, mmi.MmiDistance)]
    assert distances == [1.0, 3.0]
    assert mmi.MmiText("banner text") in items
    # garbage run, interrupted line (+ its tail ".00" is text), bad number, over-long line
    assert parser.malformed == 4


# ------------------------------------------------------------------ rates / no return


def test_rate_tables_are_reversed_between_protocols() -> None:
    assert MMI_LM_RATE_HZ[1] == 388.0 and LWNX_MODE_RATE_HZ[1] == 48.0
    for code in range(1, 9):
        assert MMI_LM_RATE_HZ[code] == LWNX_MODE_RATE_HZ[9 - code]
    assert code_for_rate(MMI_LM_RATE_HZ, 100.0) == 4
    assert code_for_rate(LWNX_MODE_RATE_HZ, 100.0) == 5
    assert code_for_rate(MMI_LM_RATE_HZ, 1e6) == 1
    with pytest.raises(ValueError, match="not in"):
        rate_for_code(MMI_LM_RATE_HZ, 9)


@pytest.mark.parametrize(("value", "max_range", "verdict"), [
    (-1.0, 100.0, Verdict.NO_RETURN),
    (0.0, 100.0, Verdict.NO_RETURN),
    (130.0, 100.0, Verdict.NO_RETURN),
    (250.0, 100.0, Verdict.NO_RETURN),
    (130.0, 200.0, Verdict.OK),  # a flag value within range is a real distance
    (101.0, 100.0, Verdict.OK),
    (120.0, 100.0, Verdict.OUT_OF_RANGE),
    (math.nan, 100.0, Verdict.NO_RETURN),
    (0.25, 100.0, Verdict.OK),
])
def test_classify(value: float, max_range: float, verdict: Verdict) -> None:
    assert classify(value, max_range) is verdict


# ----------------------------------------------------------------------------- scans


def _sweep(asm: ScanAssembler, angles: list[float], dt: float = 0.01) -> list:
    scans = []
    for i, a in enumerate(angles):
        s = asm.add(i * dt, a, 10.0 + a)
        if s is not None:
            scans.append(s)
    return scans


def test_bidirectional_sweeps_become_scans_with_signed_bearings() -> None:
    asm = ScanAssembler("lidar", 0.07, 0.01, angle_sign=-1)
    angles = [-10, -5, 0, 5, 10, 5, 0, -5, -10, -5]
    scans = _sweep(asm, angles)
    assert len(scans) == 2
    assert np.allclose(scans[0].bearings_rad, -np.radians([-10, -5, 0, 5, 10]))
    assert np.allclose(scans[0].ranges_m, [0, 5, 10, 15, 20])
    assert np.allclose(scans[1].bearings_rad, -np.radians([5, 0, -5, -10]))
    assert scans[0].t == pytest.approx(0.04)


def test_unidirectional_sweep_and_gap_flush() -> None:
    asm = ScanAssembler("lidar", 0.07, 0.01)
    scans = _sweep(asm, [0, 10, 20, 0, 10, 20, 0, 10])
    assert [s.meta["end_deg"] for s in scans] == [20.0, 20.0]
    late = asm.add(10.0, 15.0, math.nan)  # a long gap closes the open sweep [0, 10]
    assert late is not None and np.allclose(late.bearings_rad, np.radians([0, 10]))
