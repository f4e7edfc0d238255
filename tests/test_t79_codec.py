"""T-79 codec and scan assembler: layout, round trips, missing EOF, several radars."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.drivers.can_frame import CanFrame
from companion.drivers.health import DriverHealth
from companion.drivers.t79 import codec

int16 = st.integers(-32768, 32767)
targets = st.builds(codec.Target, radar=st.integers(0, 9), tracked=st.booleans(),
                    target_id=st.integers(0, 255), snr=st.integers(0, 255),
                    range_cm=int16, speed_cms=int16, azimuth_cdeg=int16)


def test_wire_layout_of_a_target() -> None:
    t = codec.Target(radar=3, tracked=False, target_id=7, snr=42, range_cm=1520,
                     speed_cms=-350, azimuth_cdeg=-1000)
    frame = codec.encode_target(t)
    assert frame.arbitration_id == 0x4A3 and not frame.is_extended_id
    assert frame.data == bytes.fromhex("072a05f0fea2fc18")
    tracked = codec.Target(3, True, 7, 42, 1520, -350, -1000)
    assert codec.encode_target(tracked).arbitration_id == 0x493


def test_commands_and_ids() -> None:
    assert codec.encode_start(codec.StreamMask.RAW).data == bytes.fromhex("01ff02ffffffffff")
    assert codec.encode_start(codec.StreamMask(3)).data == bytes.fromhex("01ff03ffffffffff")
    assert codec.encode_stop().data == bytes.fromhex("02ffffffffffffff")
    assert codec.encode_start().arbitration_id == 0x100
    assert codec.encode_sof(9).arbitration_id == 0x429
    assert codec.encode_eof(0).arbitration_id == 0x480
    assert codec.decode(CanFrame(0x101, bytes.fromhex("01ffffffffffffff"))) == codec.Ack(
        codec.CommandCode.START)
    assert codec.decode(codec.encode_start()) == codec.Command(
        codec.CommandCode.START, codec.encode_start().data)


@given(targets)
def test_target_round_trip(t: codec.Target) -> None:
    assert codec.decode(codec.encode_target(t)) == t


@given(st.floats(0.5, 300), st.floats(-math.radians(60), math.radians(60)),
       st.floats(-55.0, 55.0), st.sampled_from([-1, 1]))
def test_quantise_is_within_resolution(r: float, az: float, v: float, sign: int) -> None:
    t = codec.decode(codec.encode_target(codec.quantise_target(0, False, 1, 9, r, az, v, sign)))
    assert isinstance(t, codec.Target)
    assert abs(t.range_m - r) <= 0.005 + 1e-9
    assert abs(t.radial_speed_mps - v) <= 0.005 + 1e-9
    assert abs(t.bearing_rad(sign) - az) <= math.radians(0.005) + 1e-12


def test_negative_azimuth_and_speed_and_sign_convention() -> None:
    frame = CanFrame(0x4A0, bytes.fromhex("0110") + (-1234).to_bytes(2, "big", signed=True)
                     + (-250).to_bytes(2, "big", signed=True)
                     + (-3000).to_bytes(2, "big", signed=True))
    t = codec.decode(frame)
    assert isinstance(t, codec.Target)
    assert t.range_cm == -1234 and t.radial_speed_mps == -2.5
    # wire -30° (ROS driver negates it) -> +30° CCW with the default sign -1
    assert math.degrees(t.bearing_rad(-1)) == pytest.approx(30.0)
    assert math.degrees(t.bearing_rad(1)) == pytest.approx(-30.0)


@pytest.mark.parametrize("frame", [
    CanFrame(0x4A0, b"\x00" * 7), CanFrame(0x491, b""), CanFrame(0x100, b"\x07" + b"\xff" * 7),
    CanFrame(0x100, b"\x01\xff"), CanFrame(0x101, b""),
])
def test_malformed_t79_frames_raise_typed_error(frame: CanFrame) -> None:
    with pytest.raises(codec.T79FrameError):
        codec.decode(frame)


@pytest.mark.parametrize("frame", [CanFrame(0x42A, b""), CanFrame(0x4AF, b"\x00" * 8),
                                   CanFrame(0x4A0, b"\x00" * 8, True), CanFrame(0x200, b"")])
def test_foreign_frames_are_none(frame: CanFrame) -> None:
    assert codec.decode(frame) is None


def _tgt(radar: int, i: int, tracked: bool = False) -> codec.Target:
    return codec.Target(radar, tracked, i, 10, 100 * (i + 1), 0, 0)


def _feed(asm: codec.ScanAssembler, msgs: list) -> list[codec.AssembledScan]:
    return [s for m in msgs if (s := asm.feed(m)) is not None]


def test_scan_between_sof_and_eof() -> None:
    asm = codec.ScanAssembler(0, DriverHealth())
    scans = _feed(asm, [codec.StartOfFrame(0), _tgt(0, 0), _tgt(0, 1), _tgt(0, 0, True),
                        codec.EndOfFrame(0)])
    assert scans == [codec.AssembledScan(0, (_tgt(0, 0), _tgt(0, 1)), (_tgt(0, 0, True),))]


def test_missing_eof_discards_the_open_scan_on_next_sof() -> None:
    health = DriverHealth()
    asm = codec.ScanAssembler(0, health)
    scans = _feed(asm, [codec.StartOfFrame(0), _tgt(0, 0), _tgt(0, 1),  # EOF lost
                        codec.StartOfFrame(0), _tgt(0, 2), codec.EndOfFrame(0)])
    assert scans == [codec.AssembledScan(0, (_tgt(0, 2),), ())]
    assert health.dropped == 2


def test_orphan_targets_and_stray_eof_are_dropped() -> None:
    health = DriverHealth()
    asm = codec.ScanAssembler(0, health)
    assert _feed(asm, [_tgt(0, 0), codec.EndOfFrame(0), _tgt(0, 1)]) == []
    assert health.dropped == 2


def test_overflowing_scan_is_dropped() -> None:
    health = DriverHealth()
    asm = codec.ScanAssembler(0, health, max_targets=3)
    msgs = [codec.StartOfFrame(0), *[_tgt(0, i) for i in range(4)], codec.EndOfFrame(0)]
    assert _feed(asm, msgs) == []
    assert health.dropped == 4


def test_two_radars_interleaved_and_ack_ignored() -> None:
    h0, h1 = DriverHealth(), DriverHealth()
    a0, a1 = codec.ScanAssembler(0, h0), codec.ScanAssembler(1, h1)
    msgs = [codec.StartOfFrame(0), codec.StartOfFrame(1), _tgt(1, 5), _tgt(0, 3),
            codec.Ack(codec.CommandCode.START), _tgt(1, 6), codec.EndOfFrame(0), None,
            codec.EndOfFrame(1)]
    assert _feed(a0, msgs) == [codec.AssembledScan(0, (_tgt(0, 3),), ())]
    assert _feed(a1, msgs) == [codec.AssembledScan(1, (_tgt(1, 5), _tgt(1, 6)), ())]
    assert h0.dropped == h1.dropped == 0
