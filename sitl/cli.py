"""The ``sitl`` command: ground-side simulation, studies and the SITL autopilot."""

from __future__ import annotations

import argparse
import sys

from sitl import fastsim_cli
from sitl.mavsim import cli as mavsim_cli


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sitl", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    fastsim_cli.register(sub)
    mavsim_cli.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if hasattr(args, "func"):
        return args.func(args)
    print(f"unknown command {args.command!r}", file=sys.stderr)
    return 2
