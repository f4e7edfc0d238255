"""Ainstein T-79 (ZOI firmware) range-azimuth radar on CAN (docs/protocols.md §4.1)."""
