"""``companion probe radar``: live readings and health from the flight drivers."""

from __future__ import annotations

import json
import math

from companion.cli import main
from sitl.devices.t79_emulator import T79Emulator, TrueTarget
from sitl.devices.usharp_emulator import UsharpHubEmulator
from tests.can_helpers import unique_channel, virtual_bus


def test_probe_usharp_prints_ranges_and_health(capsys, tmp_path) -> None:
    ch = unique_channel()
    cap = tmp_path / "probe.jsonl"
    with virtual_bus(ch) as bus:
        hub = UsharpHubEmulator(bus, lambda t: {0: [12.5], 2: [3.0]}, present=[0, 2]).start()
        try:
            rc = main(["probe", "radar", "--kind", "usharp", "--can", f"virtual:{ch}",
                       "--radar-id", "0", "--radar-id", "2", "--seconds", "0.4",
                       "--led-wait", "0", "--rate-hz", "10", "--capture", str(cap), "--json"])
        finally:
            hub.stop()
    out = capsys.readouterr().out.splitlines()
    assert rc == 0
    assert out[0] == "state frame: received codes=(1, 0, 1, 0, 0, 0, 0, 0)"
    assert "usharp0: 12.50m@+0.0 snr=184, 3.00m@-90.0 snr=184" in out[1]
    final = json.loads(out[-1])
    assert final["frames"] > 4 and final["malformed"] == 0
    assert cap.read_text().count('"dir":"tx"') >= 4  # handshake + polls were recorded


def test_probe_t79_json_health(capsys) -> None:
    ch = unique_channel()
    with virtual_bus(ch) as bus:
        radar = T79Emulator(bus, lambda t: [TrueTarget(20.0, math.radians(-15), -2.0)],
                            radar_id=3).start()
        try:
            rc = main(["probe", "radar", "--kind", "t79", "--can", f"virtual:{ch}",
                       "--radar-id", "3", "--seconds", "0.4", "--json"])
        finally:
            radar.stop()
    out = capsys.readouterr().out.splitlines()
    assert rc == 0
    assert "t793: 20.00m@-15.0 v=-2.00 snr=60" in out[0]
    final = json.loads(out[-1])
    assert final["acks"] >= 1 and final["3"]["frames"] >= 3 and final["3"]["malformed"] == 0


def test_probe_rejects_bad_can_spec(capsys) -> None:
    assert main(["probe", "radar", "--kind", "t79", "--can", "can0", "--seconds", "0"]) == 2
    assert "INTERFACE:CHANNEL" in capsys.readouterr().err
