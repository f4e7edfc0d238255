"""The ``companion`` command: what runs on the aircraft's companion computer.

``companion run --config FILE`` (companion/app.py), ``companion replay DIR``
(companion/replay.py) and ``companion probe <device>`` (companion/cli/probe.py); the
console script is ``companion = "companion.cli:main"``.
A bad input is one line on stderr and exit status 2 (companion/cli/args.py).
"""

from __future__ import annotations

import argparse

from companion.cli.args import Parser, dispatch


def build_parser() -> argparse.ArgumentParser:
    # imported here, not at the top, so ``sitl`` can import companion.cli.args cheaply
    from companion import app, replay
    from companion.cli import probe

    parser = Parser(prog="companion", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)
    probe.register(commands)
    app.register(commands)
    replay.register(commands)
    return parser


def main(argv: list[str] | None = None) -> int:
    return dispatch(build_parser(), argv)
