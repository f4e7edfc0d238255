"""The YAML schema: defaults from the spec, validation that names the key, round trips."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st

from companion.config import (
    Config,
    ConfigError,
    dump_config,
    load_config,
    parse_config,
)

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "layouts"


def test_defaults_are_the_spec_values() -> None:
    cfg = parse_config({})
    assert cfg.airframe.max_yaw_rate_rad_s == pytest.approx(math.radians(168.0))
    assert cfg.avoidance.alpha_pf == 0.7
    assert (cfg.avoidance.r_c_m, cfg.avoidance.r_s_m, cfg.avoidance.r_a_m) == (2.0, 3.0, 6.0)
    assert cfg.avoidance.cutoff_rad == pytest.approx(math.pi / 2)
    assert cfg.fusion.gate_chi2 == 9.21
    assert (cfg.fusion.confirm_m, cfg.fusion.confirm_n) == (2, 3)
    assert cfg.fusion.radar_conversion == "unbiased"


def test_sensor_kind_defaults_follow_table_1() -> None:
    cfg = parse_config({"sensors": [{"kind": "laser"}, {"kind": "lidar"}, {"kind": "radar"}]})
    laser, lidar, radar = cfg.sensors
    assert laser.range_m == 100.0 and laser.fov_rad == pytest.approx(math.radians(0.3))
    assert lidar.angular_step_rad == pytest.approx(math.radians(0.5))
    assert radar.range_m == 120.0 and radar.accuracy_m == 0.22 and radar.rate_hz == 90.0
    # σ = A/3; angular σ: cross-range accuracy at half range at 3σ (docs/maths.md §0)
    assert radar.sigma_range_m == pytest.approx(0.22 / 3)
    assert radar.sigma_bearing_rad == pytest.approx(math.atan(0.22 / 60.0) / 3)
    assert [s.id for s in cfg.sensors] == ["laser0", "lidar1", "radar2"]


def test_degrees_at_the_edge_radians_inside() -> None:
    cfg = parse_config({"sensors": [{"kind": "radar", "mount_yaw_deg": -30, "fov_deg": 20}],
                        "airframe": {"max_yaw_rate_dps": 45}})
    assert cfg.sensors[0].mount_yaw_rad == pytest.approx(math.radians(-30))
    assert cfg.sensors[0].fov_rad == pytest.approx(math.radians(20))
    assert cfg.airframe.max_yaw_rate_rad_s == pytest.approx(math.radians(45))


@pytest.mark.parametrize(
    ("doc", "key", "fragment"),
    [
        ({"airframe": {"speed_mps": 0.5}}, "airframe.speed_mps", "[3, 40]"),
        ({"airframe": {"speed_mps": "fast"}}, "airframe.speed_mps", "a number"),
        ({"airframe": {"speed_mps": float("nan")}}, "airframe.speed_mps", "a number"),
        ({"airframe": {"speedd": 12}}, "airframe.speedd", "speed_mps"),
        ({"sensors": [{"kind": "sonar"}]}, "sensors[0].kind", "laser, lidar, radar"),
        ({"sensors": [{"kind": "laser"}, {"kind": "radar", "fov_deg": 400}]},
         "sensors[1].fov_deg", "[0, 360]"),
        ({"sensors": [{"kind": "laser", "id": "a"}, {"kind": "laser", "id": "a"}]},
         "sensors[1].id", "not used"),
        ({"sensors": {"kind": "laser"}}, "sensors", "a list"),
        ({"fusion": {"max_tracks": 2.5}}, "fusion.max_tracks", "an integer"),
        ({"fusion": {"radar_conversion": "magic"}}, "fusion.radar_conversion", "unbiased"),
        ({"fusion": {"confirm_m": 4, "confirm_n": 3}}, "fusion.confirm_m", "confirm_n"),
        ({"avoidance": {"r_s_m": 10}}, "avoidance.r_s_m", "r_c_m"),
        ({"avoidance": {"swirl_gain": 1.0}}, "avoidance.swirl_gain", "1.0001"),
        ({"mavlink": {"flavour": "inav"}}, "mavlink.flavour", "ardupilot, px4"),
        ({"sensors": [{"kind": "radar", "transport": {"kind": "usb"}}]},
         "sensors[0].transport.kind", "serial, can"),
        ({"sensors": [{"kind": "radar", "transport": {"radar_id": 12}}]},
         "sensors[0].transport.radar_id", "[0, 9]"),
        ({"gps": {}}, "gps", "top-level"),
    ],
)
def test_bad_config_names_the_key_value_and_range(doc: dict, key: str, fragment: str) -> None:
    with pytest.raises(ConfigError) as err:
        parse_config(doc)
    assert err.value.key == key
    assert key in str(err.value) and fragment in str(err.value)


def test_unparseable_yaml_names_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("sensors: [kind: laser\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml"):
        load_config(bad)


@pytest.mark.parametrize("path", sorted(EXAMPLES.glob("*.yaml")), ids=lambda p: p.name)
def test_example_layouts_load_and_round_trip(path: Path) -> None:
    cfg = load_config(path)
    assert cfg.sensors, "an example layout has at least one sensor"
    assert parse_config(yaml.safe_load(yaml.safe_dump(dump_config(cfg)))) == cfg


@given(
    speed=st.floats(3.0, 40.0),
    yaw=st.floats(-180.0, 180.0),
    fov=st.floats(0.0, 360.0),
    r_c=st.floats(0.0, 10.0),
    gap1=st.floats(0.01, 10.0),
    gap2=st.floats(0.01, 10.0),
)
def test_any_valid_document_round_trips(speed: float, yaw: float, fov: float, r_c: float,
                                        gap1: float, gap2: float) -> None:
    doc = {
        "airframe": {"speed_mps": speed},
        "sensors": [{"kind": "radar", "mount_yaw_deg": yaw, "fov_deg": fov}],
        "avoidance": {"r_c_m": r_c, "r_s_m": r_c + gap1, "r_a_m": r_c + gap1 + gap2},
    }
    cfg = parse_config(doc)
    again = parse_config(dump_config(cfg))
    assert again.airframe == cfg.airframe and again.avoidance == cfg.avoidance
    assert again.sensors[0].mount_yaw_rad == pytest.approx(cfg.sensors[0].mount_yaw_rad, abs=1e-9)


def test_with_sensors_swaps_only_the_layout() -> None:
    cfg = parse_config({"sensors": [{"kind": "laser"}], "airframe": {"speed_mps": 9}})
    other = parse_config({"sensors": [{"kind": "radar"}, {"kind": "radar"}]})
    swapped = cfg.with_sensors(other.sensors)
    assert isinstance(swapped, Config)
    assert swapped.airframe.speed_mps == 9 and len(swapped.sensors) == 2
