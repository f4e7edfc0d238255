"""Every bad input a user can type into ``companion`` or ``sitl`` is one line on stderr
and exit status 2, never a traceback (issue 11 §6).

One table drives each input through the real entry points in-process (``main(argv)``);
two run as subprocesses to show the installed commands behave the same, one of them the
``sitl study e1 --tol 0`` that used to bisect forever.
"""

from __future__ import annotations

import argparse
import logging
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from companion import app
from companion import cli as companion_cli
from companion.cli.args import DefaultsFormatter, Parser, dispatch, positive_float
from companion.config import parse_config
from companion.errors import LinkError
from sitl import cli as sitl_cli
from sitl.optimise import cli as optimise_cli

ROOT = Path(__file__).resolve().parents[1]
LAYOUTS = ROOT / "examples" / "layouts"
LASER = "{id: l, kind: laser, transport: {kind: serial, port: /dev/null}}"

# what goes in each file the table names; a missing file is simply not written
FILES: dict[str, str | bytes | None] = {
    "missing.yaml": None,
    "empty.yaml": "# nothing but a comment\n",
    "latin1.yaml": "sensors: [{id: caf\xe9, kind: laser}]\n".encode("latin-1"),
    "folder.yaml": None,  # made a directory
    "duplicate.yaml": f"sensors: [{LASER}]\nsensors: [{LASER}]\n",
    "broken.yaml": "sensors: [kind: laser\n",
    "no_sensors.yaml": "sensors: []\n",
    "forward_only.yaml": "sensors: [{id: l, kind: laser, mount_yaw_deg: 0}]\n",
    "radar_only.yaml": "sensors: [{id: r, kind: radar}]\n",
    "mqtt.yaml": f"mavlink: {{endpoint: 'mqtt:broker:1883'}}\nsensors: [{LASER}]\n",
}

FILE_FAULTS = [("missing.yaml", "no such file"), ("empty.yaml", "is empty"),
               ("latin1.yaml", "not UTF-8 text (byte 0xe9"),
               ("folder.yaml", "is a directory"), ("duplicate.yaml", "a key given once"),
               ("broken.yaml", "not valid YAML at line 2")]
# each command that reads a config or layout file, with its file flag last
FILE_COMMANDS = [("companion", ["run", "--config"]),
                 ("sitl", ["scenarios", "--n", "1", "--layout"]),
                 ("sitl", ["landscape", "--n", "1", "--layout"]),
                 ("sitl", ["fly", "--seconds", "1", "--layout"]),
                 ("sitl", ["faults", "--layout"]),
                 ("sitl", ["autopilot", "--lw20-pty", "{tmp}/pty", "--layout"]),
                 ("optimise-layout", ["--vary", "sensors[0]=0:70", "--layout"])]
OPT = "optimise-layout"
SET_A = f"{LAYOUTS}/set_a.yaml"
FAULTS_LAYOUT = f"{LAYOUTS}/tier2_faults.yaml"

CASES = [
    *[(cli, [*argv, f"{{tmp}}/{name}"], says)
      for name, says in FILE_FAULTS for cli, argv in FILE_COMMANDS],
    # a layout without the sensors the command needs
    ("companion", ["run", "--config", "{tmp}/no_sensors.yaml"], "at least one sensor"),
    ("sitl", ["scenarios", "--n", "1", "--layout", "{tmp}/no_sensors.yaml"],
     "at least one sensor"),
    ("sitl", ["fly", "--layout", "{tmp}/no_sensors.yaml"], "no sensor"),
    ("sitl", ["faults", "--layout", "{tmp}/no_sensors.yaml"], "no sensor"),
    ("sitl", ["faults", "--layout", FAULTS_LAYOUT, "--only", "nope"],
     "--only 'nope': not a fault"),
    ("sitl", ["faults", "--layout", FAULTS_LAYOUT, "--obstacle", "1,2"], "--obstacle '1,2'"),
    ("sitl", ["faults", "--layout", FAULTS_LAYOUT, "--jobs", "0"], "argument --jobs"),
    ("sitl", ["landscape", "--n", "1", "--layout", "{tmp}/no_sensors.yaml"], "±β sensor pair"),
    ("sitl", ["landscape", "--n", "1", "--layout", "{tmp}/forward_only.yaml"], "±β sensor pair"),
    ("sitl", ["autopilot", "--lw20-pty", "{tmp}/pty", "--layout", "{tmp}/radar_only.yaml"],
     "no laser or lidar"),
    # numbers out of range, refused where they are typed
    ("sitl", ["scenarios", "--layout", f"{LAYOUTS}/set_a.yaml", "--seed", "-1"],
     "argument --seed: expected an integer ≥ 0, got '-1'"),
    ("sitl", ["landscape", "--seed", "-1"], "argument --seed"),
    ("sitl", ["fly", "--layout", f"{LAYOUTS}/tier2_radar.yaml", "--seed", "-1"],
     "argument --seed"),
    ("sitl", ["landscape", "--step", "0"], "argument --step: expected a finite number > 0"),
    ("sitl", ["landscape", "--step", "nan"], "argument --step"),
    ("sitl", ["study", "e1", "--tol", "0"], "argument --tol: expected a finite number > 0"),
    ("sitl", ["study", "e1", "--tol", "-1"], "argument --tol"),
    ("sitl", ["study", "e1", "--speeds", ","], "argument --speeds"),
    ("sitl", ["scenarios", "--layout", f"{LAYOUTS}/set_a.yaml", "--n", "0"],
     "argument --n: expected an integer ≥ 1, got '0'"),
    ("sitl", ["landscape", "--n", "two"], "argument --n: expected an integer ≥ 1, got 'two'"),
    ("sitl", ["study", "e2", "--runs", "0"], "argument --runs"),
    ("sitl", ["study", "e3", "--seeds", "0"], "argument --seeds: expected an integer ≥ 1"),
    ("sitl", ["study", "e1", "--seeds", "-2"], "argument --seeds"),
    ("sitl", ["study", "e3", "--profile", "{tmp}/missing.yaml"], "no such file"),
    ("sitl", ["study", "e3", "--profile", "{tmp}/radar_only.yaml"], "a sensor with id e3_radar"),
    ("sitl", ["calibrate", "e1", "--seeds", "0"], "argument --seeds"),
    ("sitl", ["calibrate", "e1", "--r-a", "x"], "argument --r-a"),
    ("sitl", ["calibrate", "e1", "--swirl", "0"], "argument --swirl"),
    ("sitl", ["calibrate", "e2"], "argument name: invalid choice"),
    ("sitl", ["autopilot", "--duration", "nan"], "argument --duration"),
    ("sitl", ["autopilot", "--flavour", "px4", "--px4-param", "NAV_DLL_ACT=0"],
     "unknown PX4 parameter(s) ['NAV_DLL_ACT']"),
    ("sitl", ["autopilot", "--px4-param", "COM_OF_LOSS_T=1"], "need the px4 flavour"),
    ("sitl", ["autopilot", "--flavour", "inav"], "argument --flavour: invalid choice"),
    ("companion", ["probe", "lw20", "--port", "/dev/null", "--print-hz", "0"],
     "argument --print-hz"),
    ("companion", ["probe", "radar", "--kind", "t79", "--can", "virtual:x", "--radar-id", "-1"],
     "argument --radar-id"),
    # the link's endpoint, and no command at all
    ("companion", ["run", "--config", "{tmp}/mqtt.yaml"], "mavlink.endpoint"),
    ("sitl", [], "the following arguments are required: command"),
    ("companion", ["run"], "the following arguments are required: --config"),
    # the optimiser: what to optimise, the variables, the run's options
    (OPT, [], "give either --set or --layout"),
    (OPT, ["--set", "e"], "argument --set: invalid choice: 'e'"),
    (OPT, ["--set", "a", "--layout", SET_A], "give either --set or --layout"),
    (OPT, ["--set", "a", "--vary", "sensors[0]=0:70"], "--vary goes with --layout"),
    (OPT, ["--layout", SET_A], "--layout needs --vary"),
    (OPT, ["--layout", SET_A, "--vary", "sensors[0]=70:0"], "expected finite bounds LO < HI"),
    (OPT, ["--layout", SET_A, "--vary", "sensors[5]=0:70"], "no key 'sensors[5].mount_yaw_deg'"),
    (OPT, ["--layout", SET_A, "--vary", "sensors[1]=-sensors[0]"], "not a variable given"),
    (OPT, ["--layout", SET_A, "--vary", "sensors[0].range_m=0:50"], "sensors[0].range_m"),
    (OPT, ["--set", "a", "--layouts", "{tmp}"], "set_a.yaml: no such file"),
    (OPT, ["--set", "a", "--n", "0"], "argument --n: expected an integer ≥ 1, got '0'"),
    (OPT, ["--set", "a", "--seed", "-1"], "argument --seed"),
    (OPT, ["--set", "a", "--validate", "0"], "argument --validate"),
    (OPT, ["--set", "a", "--max-generations", "x"], "argument --max-generations"),
    (OPT, ["--set", "a", "--placement", "anywhere"], "argument --placement"),
    (OPT, ["--set", "a", "--executor", "bogus"], "--executor: unknown executor 'bogus'"),
    (OPT, ["--set", "a", "--resume", "--out", "{tmp}/out"], "--resume: no checkpoint"),
    (OPT, ["--set", "a", "--slots", "3"], "--catalogue and --slots go with --mode pareto"),
]

MAINS: dict[str, Callable[[list[str]], int]] = {"companion": companion_cli.main,
                                                 "sitl": sitl_cli.main,
                                                 OPT: optimise_cli.main}


@pytest.fixture
def files(tmp_path: Path) -> Path:
    for name, body in FILES.items():
        if isinstance(body, bytes):
            (tmp_path / name).write_bytes(body)
        elif body is not None:
            (tmp_path / name).write_text(body, encoding="utf-8")
    (tmp_path / "folder.yaml").mkdir()
    return tmp_path


def _one_line(code: int | str | None, err: str, prog: str, says: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2, err
    assert "Traceback" not in err
    assert len(lines) == 1, err
    assert lines[0].startswith(f"{prog}"), lines[0]
    assert says in lines[0], lines[0]
    return lines[0]


@pytest.mark.parametrize(("cli", "argv", "says"), CASES,
                         ids=[f"{c} {' '.join(a)}".replace("{tmp}/", "") for c, a, _ in CASES])
def test_a_bad_input_is_one_line_and_exit_2(capsys, monkeypatch, files, cli, argv, says):
    monkeypatch.chdir(ROOT)  # landscape finds examples/layouts from the working directory
    argv = [a.replace("{tmp}", str(files)) for a in argv]
    try:
        code: int | str | None = MAINS[cli]([*argv, "--out", str(files / "out")]
                                            if argv[:1] in (["fly"], ["study"]) else argv)
    except SystemExit as exc:  # argparse's refusal: the same exit status as the script's
        code = exc.code
    captured = capsys.readouterr()
    _one_line(code, captured.err, cli, says)
    assert captured.out == ""


@pytest.mark.parametrize(("script", "argv", "says"), [
    ("sitl", ["study", "e1", "--tol", "0"], "argument --tol"),
    ("companion", ["run", "--config", "nowhere.yaml"], "nowhere.yaml: no such file"),
])
def test_the_installed_commands_refuse_the_same_way(tmp_path, script, argv, says):
    """The console script where it is installed beside this Python, else ``-m``: exit 2, one
    line, at once (``--tol 0`` used to bisect forever; the timeout would catch it)."""
    installed = Path(sys.executable).with_name(script)
    command = [str(installed)] if installed.exists() else [sys.executable, "-m",
                                                           f"{script}.cli"]
    done = subprocess.run([*command, *argv], cwd=tmp_path, capture_output=True, text=True,
                          timeout=60, env={**os.environ, "PYTHONPATH": str(ROOT)})
    _one_line(done.returncode, done.stderr, script, says)
    assert done.stdout == ""


def test_companion_run_says_at_start_which_serial_port_is_missing(tmp_path, monkeypatch,
                                                                   caplog):
    """The sensor's and the autopilot's serial devices are absent: one warning each, then
    the app runs (its driver and link keep retrying; tests/test_link_transport.py)."""
    cfg = tmp_path / "serial.yaml"
    cfg.write_text("sensors: [{id: l, kind: laser, transport: {kind: serial, "
                   f"port: {tmp_path}/ttyLW20}}}}]\n"
                   f"mavlink: {{endpoint: '{tmp_path}/ttyAP,57600'}}\n", encoding="utf-8")
    ran = []
    monkeypatch.setattr(app.asyncio, "run", lambda coro: ran.append(coro.close()))
    with caplog.at_level(logging.WARNING, logger="companion"):
        assert companion_cli.main(["run", "--config", str(cfg)]) == 0
    assert ran, "the app was started"
    said = [r.getMessage() for r in caplog.records]
    assert said == [f"serial port {tmp_path}/ttyLW20 (sensors[0].transport.port) does not "
                    "exist yet; retrying",
                    f"serial port {tmp_path}/ttyAP (mavlink.endpoint) does not exist yet; "
                    "retrying"]


def test_only_absent_serial_devices_are_reported(tmp_path):
    present = tmp_path / "ttyACM0"
    present.touch()
    cfg = parse_config({"sensors": [
        {"id": "a", "kind": "laser", "transport": {"kind": "serial", "port": str(present)}},
        {"id": "b", "kind": "radar", "transport": {"kind": "can", "protocol": "t79",
                                                   "interface": "slcan",
                                                   "channel": str(tmp_path / "ttyACM1")}},
        {"id": "c", "kind": "radar", "transport": {"kind": "can", "protocol": "t79",
                                                   "interface": "socketcan",
                                                   "channel": "can0", "radar_id": 1}}]})
    assert app.missing_serial_ports(cfg) == [("sensors[1].transport.channel",
                                              str(tmp_path / "ttyACM1"))]


def _parsers(parser: argparse.ArgumentParser) -> list[argparse.ArgumentParser]:
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return [parser, *[q for a in subs for sub in a.choices.values() for q in _parsers(sub)]]


@pytest.mark.parametrize("build", [companion_cli.build_parser, sitl_cli.build_parser,
                                   optimise_cli.build_parser],
                         ids=["companion", "sitl", OPT])
def test_every_option_has_help_and_the_help_shows_its_default(build):
    for parser in _parsers(build()):
        assert parser.formatter_class is DefaultsFormatter, parser.prog
        silent = [a.option_strings[0] for a in parser._actions
                  if a.option_strings and not a.help]
        assert silent == [], parser.prog
        shown = parser.format_help()
        for a in parser._actions:
            if a.option_strings and a.default not in (None, False, [], argparse.SUPPRESS):
                assert f"(default: {a.default})" in " ".join(shown.split()) \
                    or "(default" in (a.help or ""), f"{parser.prog} {a.option_strings[0]}"


def test_landscape_help_prints_the_defaults(capsys):
    with pytest.raises(SystemExit) as done:
        sitl_cli.main(["landscape", "--help"])
    assert done.value.code == 0
    out = capsys.readouterr().out
    assert "β grid step in degrees (default: 2.0)" in out and "(default: 50)" in out


@pytest.mark.parametrize("text", ["0", "-1", "nan", "inf", "x", ""])
def test_positive_float_refuses_what_is_not_a_finite_positive_number(text):
    with pytest.raises(argparse.ArgumentTypeError):
        positive_float(text)


def test_e1_bisection_ends_whatever_the_tolerance(monkeypatch):
    """A tolerance the bisection can never reach (0, or below an ulp of ω) used to loop
    forever; the halvings are bounded. The encounter is faked: it passes from 100 °/s."""
    from types import SimpleNamespace

    import numpy as np

    from sitl.studies import e1_yaw_rate as e1

    probes: list[float] = []

    def fly(cfg, speeds, omega_dps, seed, seeds, record=False):
        probes.append(float(omega_dps[0]))
        d = np.repeat(np.where(np.asarray(omega_dps) >= 100.0, 10.0, 0.0)[:, None], seeds, 1)
        return SimpleNamespace(d_min=d, result=SimpleNamespace(
            zones=SimpleNamespace(r_s=np.array([[4.0]]), r_c=np.array([[2.0]]))))

    monkeypatch.setattr(e1, "_fly", fly)
    for tol in (0.0, -1.0, 1e-300):
        probes.clear()
        yr = e1.min_yaw_rates(None, (10.0,), seeds=3, seed=1, tol_dps=tol)
        assert len(probes) == 1 + e1.MAX_HALVINGS
        assert round(float(yr.omega_min_dps[0]), 2) == 100.0  # from above, to an ulp


@pytest.mark.parametrize(("raised", "code", "says"), [
    (FileExistsError(17, "File exists", "out/fly"), 2, "demo go: error: out/fly: File exists"),
    (LinkError("transport\n  failed"), 2, "demo go: error: transport failed"),
    (KeyboardInterrupt(), 130, "demo go: interrupted"),
])
def test_the_one_guard_turns_what_a_user_can_cause_into_one_line(capsys, raised, code, says):
    parser = Parser(prog="demo")
    commands = parser.add_subparsers(dest="command", required=True)

    def go(args: argparse.Namespace) -> int:
        raise raised

    commands.add_parser("go").set_defaults(func=go)
    assert dispatch(parser, ["go"]) == code
    assert capsys.readouterr().err == says + "\n"


def test_the_guard_lets_a_bug_show_its_traceback():
    """A ``ValueError`` from deep inside is a bug, not something the user typed."""
    parser = Parser(prog="demo")
    commands = parser.add_subparsers(dest="command", required=True)
    commands.add_parser("go").set_defaults(func=lambda args: int("x"))
    with pytest.raises(ValueError):
        dispatch(parser, ["go"])
