"""The ``companion`` command: what runs on the aircraft's companion computer."""

from __future__ import annotations

import argparse
import sys


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="companion", description=__doc__)
    parser.add_subparsers(dest="command", required=True)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    parser_error = f"unknown command {args.command!r}"
    print(parser_error, file=sys.stderr)
    return 2
