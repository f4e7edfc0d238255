"""The ``companion`` command: what runs on the aircraft's companion computer."""

from __future__ import annotations

import argparse

from companion import app, probe


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="companion", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)
    probe.register(commands)
    app.register(commands)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args))  # every subcommand sets func; argparse rejects the rest
