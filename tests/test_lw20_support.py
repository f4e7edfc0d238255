"""Driver plumbing without a pty: DriverHealth, capture files, the emulator state machine,
and the driver decoding a synthetic recording through the replay transport."""

from __future__ import annotations

import asyncio
import json
import math
from pathlib import Path

import can
import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.config import SensorConfig, SerialTransport
from companion.drivers.capture import (
    CaptureError,
    CaptureRecord,
    CaptureWriter,
    ReplaySerialLink,
    read_capture,
)
from companion.drivers.health import DriverHealth
from companion.drivers.lw20 import lwnx, mmi
from companion.drivers.lw20.driver import LW20Driver, LW20Settings
from companion.measurement import Return
from sitl.devices.lw20_emulator import LW20Device

# ----------------------------------------------------------------------------- health


def test_health_rate_age_and_snapshot() -> None:
    h = DriverHealth(window_s=1.0)
    assert h.age_s(5.0) is None and h.frame_rate_hz(5.0) == 0.0
    for i in range(50):
        h.mark_frame(10.0 + i * 0.02)  # 50 Hz for 1 s
    assert h.frame_rate_hz(10.98) == pytest.approx(50.0)
    assert h.frame_rate_hz(11.49) == pytest.approx(25.0)  # half the window is empty
    assert h.age_s(11.5) == pytest.approx(0.52)
    h.mark_malformed()
    h.mark_malformed(2)
    h.mark_no_return()
    h.mark_out_of_range()
    h.mark_dropped()
    h.mark_reconnect()
    snap = h.snapshot(12.0)
    assert snap == {"frames": 50, "malformed": 3, "dropped": 1, "out_of_range": 1,
                    "no_return": 1, "reconnects": 1, "rate_hz": 0.0,
                    "age_s": pytest.approx(1.02)}
    with pytest.raises(ValueError, match="window_s"):
        DriverHealth(window_s=0.0)


@given(st.lists(st.floats(0, 100, allow_nan=False), min_size=1, max_size=200),
       st.floats(0.1, 10))
def test_health_rate_counts_only_the_window(times: list[float], window: float) -> None:
    h = DriverHealth(window_s=window)
    for t in sorted(times):
        h.mark_frame(t)
    now = max(times)
    expected = sum(1 for t in times if now - window < t <= now) / window
    assert h.frame_rate_hz(now) == pytest.approx(expected)
    assert h.frames == len(times)


# ----------------------------------------------------------------------------- capture


def test_capture_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "sub" / "cap.jsonl"
    msg = can.Message(arbitration_id=0x18FF1234, is_extended_id=True, data=b"\x01\x02")
    with CaptureWriter(path) as w:
        w.serial(1.5, "tx", b"www\r\n")
        w.serial(1.75, "rx", b"\xaa\x00ldf")
        w.can(2.0, "rx", msg)
    first = json.loads(path.read_text().splitlines()[0])
    assert first == {"t": 1.5, "dir": "tx", "kind": "serial", "data": "7777770d0a"}
    recs = read_capture(path)
    assert recs[:2] == [CaptureRecord(1.5, "tx", "serial", b"www\r\n"),
                        CaptureRecord(1.75, "rx", "serial", b"\xaa\x00ldf")]
    back = recs[2].can_message()
    assert (back.arbitration_id, back.is_extended_id, bytes(back.data), back.timestamp) == \
        (0x18FF1234, True, b"\x01\x02", 2.0)
    with pytest.raises(CaptureError):
        recs[0].can_message()


@pytest.mark.parametrize("bad", ['{"t": 1, "dir": "up", "kind": "serial", "data": ""}',
                                 '{"t": 1, "dir": "rx", "kind": "serial", "data": "zz"}',
                                 '{"t": 1, "dir": "rx", "kind": "can", "data": "00"}',
                                 "not json"])
def test_bad_capture_line_names_file_and_line(tmp_path: Path, bad: str) -> None:
    path = tmp_path / "cap.jsonl"
    path.write_text('{"t": 0, "dir": "rx", "kind": "serial", "data": "00"}\n' + bad + "\n")
    with pytest.raises(CaptureError, match=r"cap\.jsonl:2"):
        read_capture(path)


# ----------------------------------------------------------------------------- emulator


def test_emulator_boot_swallows_first_command_then_speaks_mmi() -> None:
    dev = LW20Device(lambda _t, _a: 12.345, banner=b"hello\r\n")
    assert dev.receive(b"?P\r\n", 0.0) == b"hello\r\n"  # swallowed; banner only
    assert dev.receive(b"?p\r\n", 0.0) == b"p:LW20,1.6.4,12\r\n"
    assert dev.receive(b"?LDL,1\r", 0.0) == b"ldl,1:12.35\r\n"
    assert dev.receive(b"#LM,4\r\n#LO,0.50\r\n?LM\r\n", 0.0) == b"lm:4\r\nlo:0.50\r\nlm:4\r\n"
    assert dev.receive(b"#LM,9\r\n", 0.0) == b"lm:4\r\n"  # invalid code refused
    assert dev.receive(b"#SFL,abc\r\n#XY,7\r\n?XY\r\n", 0.0) == b"sfl:-45\r\nxy:7\r\nxy:7\r\n"
    assert dev.receive(b"d", 0.0) == b"12.35\r\n"
    assert dev.receive(b"www\r\n", 0.0) == b""


def test_emulator_no_return_encodings() -> None:
    dev = LW20Device(lambda _t, _a: None, banner=b"", legacy_no_return_m=130.0)
    dev.receive(b"www\r\n", 0.0)
    assert dev.receive(b"?LDF\r\n", 0.0) == b"ldf,0:-1.00\r\n"
    assert dev.receive(b"D", 0.0) == b"130.00\r\n"
    dev.receive(lwnx.read_request(0), 0.0)  # selects LWNX, ignored
    mask = lwnx.mask_of(("first_median",))
    assert dev.receive(lwnx.write_request(27, lwnx.u32(mask)), 0.0) == \
        lwnx.Packet(27, lwnx.u32(mask)).encode()
    reply = lwnx.decode_packet(dev.receive(lwnx.read_request(44), 0.0))
    assert lwnx.decode_distance_data(reply.data, mask) == {"first_median": -100}


def test_emulator_streams_at_the_configured_rates() -> None:
    dev = LW20Device(lambda _t, _a: 5.0, banner=b"")
    dev.receive(b"www\r\n", 0.0)
    assert dev.receive(b"#LM,8\r\n$1LDF,0\r\n", 0.0) == b"lm:8\r\n$1ldf,0\r\n"
    out = b"".join(dev.tick(k * 0.005) for k in range(200))  # 0 .. 0.995 s
    assert out.count(b"$ldf,0:5.00\r\n") == 48  # 48 Hz for 1 s
    assert dev.receive(b"$\r\n", 1.0) == b"$\r\n" and dev.tick(2.0) == b""
    # LWNX: mode 8 = 388 Hz (the reversed table)
    dev.receive(lwnx.read_request(0), 2.0)
    dev.receive(lwnx.write_request(93, lwnx.u8(8)), 2.0)
    dev.receive(lwnx.write_request(30, lwnx.u32(5)), 2.0)
    parser = lwnx.LwnxStreamParser()
    pkts = parser.feed(b"".join(dev.tick(2.0 + k * 0.001) for k in range(500)))
    assert len(pkts) == 194 and {p.cmd for p in pkts} == {44}


def test_emulator_servo_sweep_bounces_between_limits() -> None:
    dev = LW20Device(lambda _t, a: 30.0 + math.degrees(a), banner=b"", scan_step_deg=10.0)
    dev.receive(b"www\r\n", 0.0)
    dev.receive(b"#LM,8\r\n#SC,1\r\n#SFL,-20\r\n#SFH,20\r\n#SS,1\r\n", 0.0)
    parser = mmi.MmiStreamParser()
    wire = b"".join(dev.tick(k * 0.001) for k in range(round(9 / 48 * 1000)))
    samples = [i for i in parser.feed(wire)
               if isinstance(i, mmi.MmiScanSample)]
    assert [s.angle_deg for s in samples] == [-20, -10, 0, 10, 20, 10, 0, -10, -20]
    assert [s.first_m for s in samples] == [30.0 + s.angle_deg for s in samples]


# ----------------------------------------------------------------------------- driver


def _settings(**kw: object) -> LW20Settings:
    return LW20Settings(**{"sensor_id": "lw20", "sigma_range_m": 0.07,  # type: ignore[arg-type]
                           "sigma_bearing_rad": 0.0, **kw})


async def _replay(driver: LW20Driver) -> list:
    return [m async for m in driver.measurements()]


def test_driver_decodes_a_recording_with_garbage_and_no_returns() -> None:
    chunks = [b"LW20 banner\r\n", b"ldf,0:12.34\r\n$ld", b"f,0:-1.00\r\n\xff\xfe",
              b"130.00\r\n", b"ldf,0:120.00\r\nldf,0:bad\r\n", b"55.5\r\n"]
    records = [CaptureRecord(float(i), "rx", "serial", c) for i, c in enumerate(chunks)]
    replay = ReplaySerialLink(records)
    driver = LW20Driver(_settings(), clock=replay.clock, opener=replay.open)
    got = asyncio.run(_replay(driver))
    assert got == [Return("lw20", 1.0, 12.34, sigma_range_m=0.07),
                   Return("lw20", 2.0, None, sigma_range_m=0.07),
                   Return("lw20", 3.0, None, sigma_range_m=0.07),
                   Return("lw20", 4.0, None, sigma_range_m=0.07),
                   Return("lw20", 5.0, 55.5, sigma_range_m=0.07)]
    snap = driver.health.snapshot(5.0)
    assert (snap["frames"], snap["malformed"], snap["no_return"], snap["out_of_range"]) == \
        (5, 2, 2, 1)
    assert replay.written[0] == mmi.SELECT_SERIAL  # the start-up ran against the replay


def test_driver_decodes_lwnx_distance_packets() -> None:
    mask = lwnx.mask_of(("first_median", "first_strength"))
    data = [lwnx.encode_distance_data({"first_median": cm, "first_strength": 50}, mask)
            for cm in (1234, 0, -100, 9000)]
    wire = b"".join(lwnx.Packet(44, d).encode() for d in data) + lwnx.Packet(44, b"\x01").encode()
    replay = ReplaySerialLink([CaptureRecord(7.0, "rx", "serial", wire)])
    driver = LW20Driver(_settings(protocol="lwnx"), clock=replay.clock, opener=replay.open)
    got = asyncio.run(_replay(driver))
    assert [m.range_m for m in got] == [12.34, None, None, 90.0]
    assert driver.health.malformed == 1  # the cmd 44 packet too short for the mask


def test_settings_from_sensor_and_bad_settings() -> None:
    sensor = SensorConfig(id="nose", kind="lidar", range_m=80.0, fov_rad=math.radians(60),
                          rate_hz=97.0, transport=SerialTransport(port="/dev/x", protocol="mmi"))
    s = LW20Settings.from_sensor(sensor)
    assert (s.sensor_id, s.port, s.mmi_mode, s.max_range_m) == ("nose", "/dev/x", "scan", 80.0)
    assert (s.scan_low_deg, s.scan_high_deg) == pytest.approx((-30.0, 30.0))
    assert s.sigma_range_m == pytest.approx(sensor.sigma_range_m)
    with pytest.raises(ValueError, match="mmi_mode"):
        _settings(mmi_mode="fast")
    with pytest.raises(ValueError, match="lwnx_range_field"):
        _settings(lwnx_range_field="last_median")
    with pytest.raises(lwnx.LwnxError, match="unknown distance field"):
        _settings(lwnx_fields=("nope",), lwnx_range_field="nope")


_COMMANDS = [b"www\r\n", b"?P\r\n", b"#LM,", b"9\r\n", b"#SC,1\r\n", b"#SS,1\r\n", b"#SFL,",
             b"$1LDF,0\r\n", b"$\r\n", b"d", b"#ST,1\r\n", lwnx.read_request(0),
             lwnx.write_request(30, lwnx.u32(5)), lwnx.write_request(93, lwnx.u8(9)),
             lwnx.write_request(27, lwnx.u32(0))]


@given(st.lists(st.one_of(st.binary(max_size=20), st.sampled_from(_COMMANDS)), max_size=25))
def test_emulator_survives_any_input_and_keeps_answering(chunks: list[bytes]) -> None:
    dev = LW20Device(lambda _t, _a: 5.0, banner=b"")
    for i, chunk in enumerate(chunks):
        assert isinstance(dev.receive(chunk, i * 0.01) + dev.tick(i * 0.01), bytes)
    if dev.state == "mmi":  # zeros complete (and fail) any pending false packet start
        assert b"p:LW20,1.6.4,12\r\n" in dev.receive(bytes(1100) + b"\r\n?P\r\n", 1.0)
