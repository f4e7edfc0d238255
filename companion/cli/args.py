"""What both command lines (``companion`` and ``sitl``) share: one-line refusals, help
that shows every default, the numeric argument types and the one error guard.

WHY one module: a user who types a bad value meets the same rule and the same kind of
message on the aircraft's command and on the ground side's, and a range is checked where
it is typed (argparse ``type=``), before anything runs. ``sitl`` imports this module
(the ground side may import the companion, never the other way round).
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable, Sequence
from typing import Any, NoReturn

from companion.errors import CompanionError


class DefaultsFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """``(default: X)`` after each option's help, except where there is no default to show
    (``None``, a flag's ``False``, an empty repeatable list)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        if action.default is None or action.default is False or action.default == []:
            return action.help
        return super()._get_help_string(action)


class Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose refusal is one line (``prog: error: message``, exit 2,
    no usage block) and whose help shows the defaults; its subcommands inherit both."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", DefaultsFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())}\n")


def _number(text: str, kind: Callable[[str], float], ok: Callable[[float], bool],
            expected: str) -> Any:
    try:
        value = kind(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and ok(value)):
        raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}")
    return value


def positive_int(text: str) -> int:
    """argparse type: an integer ≥ 1 (a count: ``--n``, ``--runs``)."""
    return int(_number(text, int, lambda v: v >= 1, "an integer ≥ 1"))


def non_negative_int(text: str) -> int:
    """argparse type: an integer ≥ 0 (a seed: numpy's ``SeedSequence`` takes no negative)."""
    return int(_number(text, int, lambda v: v >= 0, "an integer ≥ 0"))


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0 (a step, a tolerance, a rate, a duration)."""
    return float(_number(text, float, lambda v: v > 0, "a finite number > 0"))


def non_negative_float(text: str) -> float:
    """argparse type: a finite number ≥ 0 (a wait that may be skipped)."""
    return float(_number(text, float, lambda v: v >= 0, "a finite number ≥ 0"))


def describe(exc: BaseException) -> str:
    """One line for the user: an ``OSError`` as ``file: reason``, anything else its text."""
    if isinstance(exc, OSError) and exc.filename is not None and exc.strerror:
        return f"{exc.filename}: {exc.strerror}"
    return " ".join(str(exc).split()) or type(exc).__name__


def dispatch(parser: argparse.ArgumentParser, argv: Sequence[str] | None) -> int:
    """Parse ``argv`` and run the subcommand's ``func``; a ``CompanionError`` (a bad config,
    a driver or link refusal) or an ``OSError`` (a file that cannot be read or written)
    becomes ``prog command: error: message`` on stderr and exit status 2."""
    args = parser.parse_args(argv)
    where = f"{parser.prog} {args.command}"
    try:
        return int(args.func(args))  # every subcommand sets func; argparse rejects the rest
    except (CompanionError, OSError) as exc:
        print(f"{where}: error: {describe(exc)}", file=sys.stderr, flush=True)
        return 2
    except KeyboardInterrupt:
        print(f"{where}: interrupted", file=sys.stderr, flush=True)
        return 130
