"""The ``companion`` command: what runs on the aircraft's companion computer."""

from __future__ import annotations

import argparse
import sys

from companion import probe


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="companion", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)
    probe.register(commands)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if hasattr(args, "func"):
        return int(args.func(args))
    parser_error = f"unknown command {args.command!r}"
    print(parser_error, file=sys.stderr)
    return 2
