"""LW20 update-rate codes, as two explicit tables because the two protocols disagree.

WHY two tables: MMI ``#LM,n`` lists 1 = 388 Hz … 8 = 48 Hz [API ``lwModeSpeed``], while
LWNX cmd 93 lists the opposite order, 1 = 48 Hz … 8 = 388 Hz [LWD cmd 93; SMP; PX4-I]. No
source reconciles them, so neither is derived from the other; the driver takes the table
as a setting (overridable) and verifies the code by read-back. See docs/lw20.md.
"""

from __future__ import annotations

from collections.abc import Mapping

from companion.errors import DriverConfigError

MMI_LM_RATE_HZ: Mapping[int, float] = {
    1: 388.0, 2: 194.0, 3: 129.0, 4: 97.0, 5: 77.0, 6: 64.0, 7: 55.0, 8: 48.0,
}
LWNX_MODE_RATE_HZ: Mapping[int, float] = {
    1: 48.0, 2: 55.0, 3: 64.0, 4: 77.0, 5: 97.0, 6: 129.0, 7: 194.0, 8: 388.0,
}


def code_for_rate(table: Mapping[int, float], rate_hz: float) -> int:
    """The code whose rate is nearest to ``rate_hz`` (ties: the faster one)."""
    if not table:
        raise DriverConfigError("empty rate table")
    return min(table, key=lambda c: (abs(table[c] - rate_hz), -table[c]))


def rate_for_code(table: Mapping[int, float], code: int) -> float:
    """The readings/s of ``code``; a ``DriverConfigError`` names the valid codes."""
    try:
        return table[code]
    except KeyError:
        raise DriverConfigError(f"rate code {code!r} not in {sorted(table)}") from None
