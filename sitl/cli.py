"""The ``sitl`` command: ground-side simulation, studies and the SITL autopilot."""

from __future__ import annotations

import argparse

from sitl.fastsim import cli as fastsim_cli
from sitl.mavsim import cli as mavsim_cli


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sitl", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    fastsim_cli.register(sub)
    mavsim_cli.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args))  # every subcommand sets func; argparse rejects the rest
