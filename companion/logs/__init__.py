"""The companion's flight logs: what it heard, what it tracked, what it decided.

``companion run --log-dir DIR`` writes them (``recorder.Recorder``), ``companion replay``
reads them back (companion/replay.py), ``sitl plot`` draws them; formats, columns and
units are in docs/logs.md.
"""

from companion.errors import CompanionError


class RecordingError(CompanionError):
    """A log directory that cannot be recorded into or replayed (missing, empty, no tlog,
    no capture of a driver); the message names the path and what is missing."""
