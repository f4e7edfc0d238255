"""Progress of the long study commands (E1, calibration, the landscape) on stderr.

WHY a callable passed in: the studies' functions stay pure and quiet (tests, the results
tool and the optimiser call them), and only the command line turns progress on. stdout
keeps the result alone, so ``--json`` stays machine-readable.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable

Progress = Callable[[str], None]


def quiet(_message: str) -> None:
    """The default: say nothing."""


def to_stderr(name: str) -> Progress:
    """A reporter printing ``name: message (elapsed s)`` on stderr, flushed at once."""
    start = time.monotonic()

    def report(message: str) -> None:
        print(f"{name}: {message} ({time.monotonic() - start:.0f} s)", file=sys.stderr,
              flush=True)

    return report
