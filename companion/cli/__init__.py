"""The ``companion`` command: what runs on the aircraft's companion computer.

``companion run --config FILE`` (companion/app.py) and ``companion probe <device>``
(companion/cli/probe.py); the console script is ``companion = "companion.cli:main"``.
"""

from __future__ import annotations

import argparse

from companion import app
from companion.cli import probe


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="companion", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)
    probe.register(commands)
    app.register(commands)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args))  # every subcommand sets func; argparse rejects the rest
