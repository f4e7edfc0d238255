"""µSharp Patch hub codec: identifiers, byte layout, round trips, typed rejection."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.drivers.can_frame import CanFrame, CanFrameError, frame_from_bytes, frame_to_bytes
from companion.drivers.usharp import codec

sectors = st.integers(0, codec.N_SECTORS - 1)
slots = st.lists(st.tuples(st.integers(0, codec.MAX_CM), st.integers(0, 255)), max_size=5)


def test_identifiers_follow_the_reference_driver() -> None:
    assert [codec.data_ids(s) for s in range(8)] == [
        (0x155AA500, 0x155AA501), (0x155AA580, 0x155AA581), (0x155AA5C0, 0x155AA5C1),
        (0x155AA5E0, 0x155AA5E1), (0x155AA5F0, 0x155AA5F1), (0x155AA5F8, 0x155AA5F9),
        (0x155AA5FC, 0x155AA5FD), (0x155AA5FE, 0x155AA5FF)]
    frame = codec.encode_command(codec.Command.REQ_DATA)
    assert (frame.arbitration_id, frame.data, frame.is_extended_id) == (0x0155BB01, b"", True)
    assert codec.encode_command(codec.Command.INIT).arbitration_id == 0x0155AAAA
    assert codec.encode_command(codec.Command.CHECK_LED).arbitration_id == 0x0155AACC
    assert codec.encode_command(codec.Command.REQ_STATE).arbitration_id == 0x0155AADD


def test_byte_layout_matches_protocols_table() -> None:
    f1, f2 = codec.encode_sector(0, [0x0102, 0x0304, 0x0506, 0x0708, 0x090A],
                                 [0x11, 0x22, 0x33, 0x44, 0x55])
    assert f1.data == bytes([0x01, 0x02, 0x11, 0x03, 0x04, 0x22, 0x05, 0x06])
    assert f2.data == bytes([0x33, 0x07, 0x08, 0x44, 0x09, 0x0A, 0x55, 0x00])


def test_sector_azimuth_is_clockwise_on_the_wire_ccw_inside() -> None:
    deg = [math.degrees(codec.sector_bearing_rad(s)) for s in range(8)]
    assert deg == pytest.approx([0, -45, -90, -135, 180, 135, 90, 45])


@given(sectors, slots)
def test_sector_round_trip(sector: int, targets: list[tuple[int, int]]) -> None:
    dist = [d for d, _ in targets]
    snr = [s for _, s in targets]
    parts = [codec.decode(f) for f in codec.encode_sector(sector, dist, snr)]
    assert all(isinstance(p, codec.DataPart) and p.sector == sector for p in parts)
    reading = codec.merge(sector, parts)  # type: ignore[arg-type]
    pad = 5 - len(dist)
    assert reading.distances_cm == tuple(dist + [0] * pad)
    assert reading.snrs == tuple(snr + [0] * pad)
    assert [d for _, d, _ in reading.targets()] == [d for d in dist if d not in (0, 0xFFFF)]


@given(st.lists(st.integers(0, 255), min_size=8, max_size=8))
def test_state_round_trip(codes: list[int]) -> None:
    assert codec.decode(codec.encode_state(codes)) == codec.StateReport(tuple(codes))


def test_only_f1_received_keeps_first_three_slots() -> None:
    f1, _ = codec.encode_sector(3, [500, 600, 700, 800], [1, 2, 3, 4])
    reading = codec.merge(3, [codec.decode(f1)])  # type: ignore[list-item]
    assert reading.distances_cm == (500, 600, 700, None, None)
    assert reading.snrs == (1, 2, None, None, None)
    assert reading.targets() == [(0, 500, 1), (1, 600, 2), (2, 700, None)]


def test_no_target_encodings_are_not_targets() -> None:
    f1, f2 = codec.encode_sector(0, [0xFFFF, 0, 1234])
    reading = codec.merge(0, [codec.decode(f1), codec.decode(f2)])  # type: ignore[list-item]
    assert reading.targets() == [(2, 1234, 0)]


@pytest.mark.parametrize("frame", [
    CanFrame(0x155AA500, b"\x00" * 7, True),  # data frame with DLC 7
    CanFrame(0x155AA555, b"", True),  # state without payload
    CanFrame(0x155AA5A0, b"\x00" * 8, True),  # in the hub's reply space, no such sector
    CanFrame(0x0155BB01, b"\x01", True),  # a command must have DLC 0
])
def test_malformed_hub_frames_raise_typed_error(frame: CanFrame) -> None:
    with pytest.raises(codec.UsharpFrameError):
        codec.decode(frame)


@pytest.mark.parametrize("frame", [
    CanFrame(0x500, b"\x00" * 8, False),  # standard id: not the hub
    CanFrame(0x18FFB24C, b"\x00" * 8, True),  # an O-79 on the same bus
    CanFrame(0x155AA400, b"\x00" * 8, True),
])
def test_foreign_frames_decode_to_none(frame: CanFrame) -> None:
    assert codec.decode(frame) is None


@pytest.mark.parametrize("args", [(8, [1]), (0, [1] * 6), (0, [0x10000]), (0, [5], [256])])
def test_encoding_rejects_impossible_values(args: tuple) -> None:
    with pytest.raises(codec.UsharpFrameError):
        codec.encode_sector(*args)


@given(st.binary(max_size=20))
def test_frame_bytes_round_trip_or_typed_error(raw: bytes) -> None:
    try:
        frame = frame_from_bytes(raw)
    except CanFrameError:
        return
    assert frame_to_bytes(frame) == bytes([raw[0] & 1]) + raw[1:]
