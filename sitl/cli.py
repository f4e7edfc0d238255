"""The ``sitl`` command: ground-side simulation, studies and the SITL autopilot.

The simulator needs the ``[sitl]`` extra (JSBSim, matplotlib); the aircraft's base install
does not carry it, so without it the command says so in one line instead of a traceback.
Any other bad input is one line on stderr and exit status 2 (companion/cli/args.py).
"""

from __future__ import annotations

import argparse
import sys

from companion.cli.args import Parser, dispatch

SITL_EXTRA = ("jsbsim", "matplotlib")


def build_parser() -> argparse.ArgumentParser:
    from sitl import faults as faults_cli
    from sitl import fly as fly_cli
    from sitl import plot as plot_cli
    from sitl.fastsim import cli as fastsim_cli
    from sitl.follow import cli as follow_cli
    from sitl.mavsim import cli as mavsim_cli
    from sitl.studies import cli as studies_cli

    parser = Parser(prog="sitl", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    fastsim_cli.register(sub)
    studies_cli.register(sub)
    mavsim_cli.register(sub)
    fly_cli.register(sub)
    faults_cli.register(sub)
    plot_cli.register(sub)
    follow_cli.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    try:
        parser = build_parser()
    except ModuleNotFoundError as exc:
        if exc.name not in SITL_EXTRA:
            raise
        print(f"sitl: {exc.name} is not installed; the simulator needs the [sitl] extra "
              "(pip install 'fixedwing-avoid[sitl]')", file=sys.stderr)
        return 2
    return dispatch(parser, argv)


if __name__ == "__main__":
    raise SystemExit(main())
