"""How every benchmark prints its figures: one JSON object with ``--json``, else a table.

The scripts under ``benchmarks/`` import this as a sibling module (Python puts the
script's own folder first on ``sys.path``), so ``python benchmarks/<name>.py`` works from
any working directory.
"""

from __future__ import annotations

import json
from collections.abc import Mapping


def emit(result: Mapping[str, object], as_json: bool) -> None:
    """Print ``result`` as one JSON line (for machines) or as aligned ``key  value`` rows."""
    if as_json:
        print(json.dumps(dict(result)))
        return
    width = max((len(k) for k in result), default=0)
    for key, value in result.items():
        print(f"{key:<{width}}  {value}")
