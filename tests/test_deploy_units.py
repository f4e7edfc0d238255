"""What deploy/ installs on the aircraft: the systemd units, the udev rules, the base install.

The units are read as systemd reads their keys (INI sections, case-sensitive keys) and
checked against what the code they start does: the exit status of a bad input, the
console script, the CAN bitrate default, the notify protocol. (`systemd-analyze verify`
on them is in docs/deploy.md; it needs the installed paths, so it runs on the target.)
"""

from __future__ import annotations

import configparser
import dataclasses
import re
import shlex
import tomllib
from pathlib import Path

from companion.cli import main as companion_main
from companion.config import CanTransport

ROOT = Path(__file__).resolve().parents[1]
DEPLOY = ROOT / "deploy"


def unit(name: str) -> configparser.ConfigParser:
    parser = configparser.ConfigParser(interpolation=None, strict=True,
                                       comment_prefixes=("#", ";"), empty_lines_in_values=False)
    parser.optionxform = str  # type: ignore[assignment,method-assign]  # keys are case-sensitive
    parser.read_string((DEPLOY / name).read_text(encoding="utf-8"))
    return parser


def seconds(value: str) -> float:
    """A systemd time span of this file's forms: ``3s``, ``500ms``, ``2min``, ``4``."""
    m = re.fullmatch(r"(\d+(?:\.\d+)?)\s*(ms|s|min)?", value)
    assert m is not None, value
    return float(m.group(1)) * {"ms": 1e-3, "s": 1.0, None: 1.0, "min": 60.0}[m.group(2)]


def test_the_service_is_a_notify_service_with_a_watchdog_restarted_on_failure():
    svc = unit("companion.service")["Service"]
    assert svc["Type"] == "notify" and svc["NotifyAccess"] == "main"
    assert svc["Restart"] == "on-failure"
    watchdog = seconds(svc["WatchdogSec"])
    # pinged every WatchdogSec/2 from the 10 Hz loop: many ticks per ping
    assert 1.0 <= watchdog <= 10.0
    assert seconds(svc["RestartSec"]) <= watchdog
    assert unit("companion.service")["Unit"]["StartLimitIntervalSec"] == "0"


def test_the_service_runs_as_a_non_root_user_in_dialout_and_logs_to_journald():
    svc = unit("companion.service")["Service"]
    assert svc["User"] not in ("root", "0", "") and svc["Group"] not in ("root", "0")
    assert "dialout" in svc["SupplementaryGroups"].split()
    assert svc["StandardOutput"] == svc["StandardError"] == "journal"
    assert "AF_CAN" in svc["RestrictAddressFamilies"].split()  # the radars' sockets
    assert "AF_UNIX" in svc["RestrictAddressFamilies"].split()  # NOTIFY_SOCKET


def test_exec_start_is_the_console_script_and_a_bad_config_exits_with_the_no_restart_status(
        tmp_path, capsys):
    svc = unit("companion.service")["Service"]
    argv = shlex.split(svc["ExecStart"])
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert Path(argv[0]).name == "companion" and scripts["companion"] == "companion.cli:main"
    assert argv[1:3] == ["run", "--config"]
    bad = tmp_path / "companion.yaml"
    bad.write_text("mavlink: {guidance_rate_hz: -1}\n", encoding="utf-8")
    status = companion_main(["run", "--config", str(bad)])  # the console script's exit status
    assert status != 0 and str(status) in svc["RestartPreventExitStatus"].split()
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_the_can_unit_brings_the_interface_up_at_the_drivers_default_bitrate():
    svc = unit("companion-can@.service")["Service"]
    default = {f.name: f.default for f in dataclasses.fields(CanTransport)}["bitrate"]
    assert svc["Environment"] == f"BITRATE={default}"
    assert shlex.split(svc["ExecStart"])[1:] == ["link", "set", "%i", "up", "type", "can",
                                                 "bitrate", "${BITRATE}", "restart-ms", "100"]
    assert unit("companion-can@.service")["Unit"]["Before"] == "companion.service"


def test_the_slcan_unit_runs_slcand_at_500k_in_the_foreground():
    svc = unit("companion-slcan@.service")["Service"]
    argv = shlex.split(svc["ExecStart"])
    assert Path(argv[0]).name == "slcand" and "-F" in argv and "-s6" in argv  # 6: 500 kbit/s
    assert argv[-2:] == ["/dev/%I", "slcan0"]
    assert unit("companion-slcan@.service")["Unit"]["Before"] == "companion.service"


RULE_TOKEN = re.compile(r'\s*([A-Z_]+(?:\{[^}]+\})?)\s*(==|!=|\+=|=)\s*"([^"]*)"\s*(?:,|$)')


def rules() -> list[dict[str, tuple[str, str]]]:
    """Each active rule of 99-companion.rules as {key: (operator, value)}; a line that is not
    all ``KEY op "value"`` tokens fails the parse."""
    out = []
    for line in (DEPLOY / "99-companion.rules").read_text(encoding="utf-8").splitlines():
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        pos, rule = 0, {}
        while pos < len(line):
            m = RULE_TOKEN.match(line, pos)
            assert m is not None, f"unparsable at {pos}: {line}"
            rule[m.group(1)] = (m.group(2), m.group(3))
            pos = m.end()
        out.append(rule)
    return out


def test_every_udev_rule_links_a_tty_under_dev_companion_for_dialout():
    parsed = rules()
    assert len(parsed) >= 4
    for rule in parsed:
        assert rule["SUBSYSTEM"] == ("==", "tty")
        op, link = rule["SYMLINK"]
        assert op == "+=" and re.fullmatch(r"companion/[a-z0-9_]+", link), link
        assert rule["GROUP"] == ("=", "dialout") and rule["MODE"] == ("=", "0660")
    links = {r["SYMLINK"][1] for r in parsed}
    assert {"companion/autopilot", "companion/slcan", "companion/lw20_left",
            "companion/lw20_right"} <= links
    doc = (ROOT / "docs" / "deploy.md").read_text(encoding="utf-8")
    assert all(f"/dev/{name}" in doc for name in links)  # the names the docs configure


def test_the_aircraft_install_is_the_base_install():
    """``pip install fixedwing-avoid`` on the Pi: no simulator, plotting, optimiser or test
    tool in the base dependencies (tests/test_dependencies.py checks the imports)."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    base = {re.match(r"[A-Za-z0-9_.-]+", d).group(0).lower() for d in project["dependencies"]}
    ground = {"jsbsim", "matplotlib", "pymoo", "dask", "stonesoup", "lupa", "pytest", "mavsdk"}
    assert base & ground == set()
    assert "sdnotify" in base  # the service's notify protocol runs on the aircraft
    extras = project["optional-dependencies"]
    assert {"jsbsim", "matplotlib"} <= {re.match(r"[A-Za-z0-9_.-]+", d).group(0)
                                        for d in extras["sitl"]}
