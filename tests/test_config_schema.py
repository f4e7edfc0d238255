"""The declared schema's newer rules: duplicate YAML keys, typed transports, the dump."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.config import (
    SECTIONS,
    CanTransport,
    ConfigError,
    SerialTransport,
    dump_config,
    load_config,
    parse_config,
    spec,
)


def _load(tmp_path: Path, text: str):
    f = tmp_path / "c.yaml"
    f.write_text(text)
    return load_config(f)


@pytest.mark.parametrize(("text", "key", "line"), [
    ("airframe:\n  speed_mps: 12\n  speed_mps: 15\n", "airframe.speed_mps", 2),
    ("sensors:\n  - kind: laser\n    range_m: 100\n    range_m: 10\n", "sensors[0].range_m", 3),
    ("fusion: {}\nsensors: []\nfusion: {gate_chi2: 5}\n", "fusion", 1),
    ("sensors:\n  - {kind: radar}\n  - {kind: radar, transport: {kind: can, kind: serial}}\n",
     "sensors[1].transport.kind", 3),
])
def test_a_key_given_twice_is_an_error_naming_it(tmp_path: Path, text: str, key: str,
                                                  line: int) -> None:
    assert yaml.safe_load(text) is not None  # PyYAML alone keeps the last value silently
    with pytest.raises(ConfigError) as err:
        _load(tmp_path, text)
    assert err.value.key == key
    assert f"first on line {line}" in str(err.value)


def test_anchors_and_merge_keys_still_load(tmp_path: Path) -> None:
    cfg = _load(tmp_path, "sensors:\n  - &l {kind: laser, range_m: 50}\n"
                          "  - {<<: *l, id: other, mount_yaw_deg: 10}\n")
    assert [s.range_m for s in cfg.sensors] == [50.0, 50.0]


def _sensor(transport: object) -> dict:
    return {"sensors": [{"kind": "radar", "transport": transport}]}


def test_typed_transports_of_both_kinds() -> None:
    serial = parse_config({"sensors": [{"kind": "laser", "transport": {
        "kind": "serial", "port": "/dev/ttyUSB0"}}]}).sensors[0].transport
    assert serial == SerialTransport(port="/dev/ttyUSB0", baud=115200, protocol="mmi")
    can = parse_config(_sensor({"kind": "can", "protocol": "t79", "channel": "can1",
                                "radar_id": 3, "azimuth_sign": 1})).sensors[0].transport
    assert can == CanTransport(protocol="t79", interface="socketcan", channel="can1",
                               bitrate=500000, radar_id=3, azimuth_sign=1)


@pytest.mark.parametrize("transport", [None, {}, {"kind": "none"}, {"radar_id": 3},
                                       {"kind": "none", "port": "/dev/x", "protocol": "t79"}])
def test_no_device_is_none(transport: object) -> None:
    """Today's YAML stays valid: no transport, kind none, or keys without a kind."""
    assert parse_config(_sensor(transport)).sensors[0].transport is None
    assert parse_config({"sensors": [{"kind": "radar"}]}).sensors[0].transport is None


@pytest.mark.parametrize(("transport", "key", "fragment"), [
    ({"kind": "usb"}, "kind", "none, serial, can"),
    ({"kind": 7}, "kind", "none, serial, can"),
    ({"kind": "serial"}, "port", "required by a serial transport"),
    ({"kind": "serial", "port": ""}, "port", "a non-empty string"),
    ({"kind": "serial", "port": "/dev/x", "radar_id": 1}, "radar_id",
     "keys of a serial transport: baud, kind, port, protocol"),
    ({"kind": "can"}, "protocol", "required by a can transport"),
    ({"kind": "can", "protocol": ""}, "protocol", "a non-empty string"),
    ({"kind": "can", "protocol": "t79", "port": "/dev/x"}, "port", "keys of a can transport"),
    ({"kind": "can", "protocol": "t79", "azimuth_sign": 0}, "azimuth_sign", "-1 or 1"),
    ({"kind": "can", "protocol": "t79", "bitrate": 1.5e6 + 0.5}, "bitrate", "an integer"),
    ({"prot": "t79"}, "prot", "keys of any transport"),
    ("serial", "", "a mapping"),
])
def test_bad_transport_names_the_key(transport: object, key: str, fragment: str) -> None:
    with pytest.raises(ConfigError) as err:
        parse_config(_sensor(transport))
    assert err.value.key == "sensors[0].transport" + (f".{key}" if key else "")
    assert fragment in str(err.value)


def test_an_lw20_without_a_protocol_key_is_mmi_as_before() -> None:
    from companion.drivers.lw20.driver import LW20Settings

    cfg = parse_config({"sensors": [
        {"id": "a", "kind": "laser", "transport": {"kind": "serial", "port": "/dev/ttyS9"}},
        {"id": "b", "kind": "laser", "transport": {"kind": "serial", "port": "/dev/ttyS8",
                                                   "protocol": "lwnx", "baud": 921600}},
        {"id": "c", "kind": "laser"}]})
    a, b, c = (LW20Settings.from_sensor(s) for s in cfg.sensors)
    assert (a.port, a.baud, a.protocol) == ("/dev/ttyS9", 115200, "mmi")
    assert (b.port, b.baud, b.protocol) == ("/dev/ttyS8", 921600, "lwnx")
    assert (c.port, c.protocol) == ("", "mmi")  # no device: the settings' own defaults


serial = st.builds(lambda port, baud, protocol: {"kind": "serial", "port": port, "baud": baud,
                                                 "protocol": protocol},
                   st.text(min_size=1, max_size=12), st.integers(300, 4_000_000),
                   st.sampled_from(["mmi", "lwnx"]))
can = st.builds(lambda protocol, channel, bitrate, radar_id, sign: {
    "kind": "can", "protocol": protocol, "channel": channel, "bitrate": bitrate,
    "radar_id": radar_id, "azimuth_sign": sign},
    st.sampled_from(["usharp", "t79"]), st.text(min_size=1, max_size=12),
    st.integers(10_000, 8_000_000), st.integers(0, 9), st.sampled_from([-1, 1]))


# deadline: the first example pays for loading on a busy machine; 50 examples keep the
# lean tier's budget (each builds up to four sensors and dumps and parses them twice)
@settings(deadline=None, max_examples=50)
@given(st.lists(st.one_of(st.none(), serial, can), min_size=1, max_size=4),
       st.integers(1, 450).map(lambda n: n / 10) | st.none())
def test_transports_and_optional_keys_round_trip(transports: list, angular: float | None
                                                 ) -> None:
    """Exact equality: a decimal angle in degrees survives radians and back (9 digits)."""
    doc = {"sensors": [{"kind": "radar", "angular_accuracy_deg": angular,
                        **({"transport": t} if t else {})} for t in transports]}
    cfg = parse_config(doc)
    assert parse_config(yaml.safe_load(yaml.safe_dump(dump_config(cfg)))) == cfg


def test_the_dump_holds_every_declared_key() -> None:
    out = dump_config(parse_config({"sensors": [{"kind": "lidar"}]}))
    for name, cls in SECTIONS.items():
        declared = {s.yaml for s in spec(cls)}
        optional_unset = {"waypoint_radius_m", "autopilot_sysid", "signing"}
        assert set(out[name]) == declared - optional_unset, name
    assert set(out["sensors"][0]) == {"id", "kind", "mount_yaw_deg", "range_m", "fov_deg",
                                      "accuracy_m", "rate_hz", "angular_step_deg"}
