"""Ainstein T-79 (ZOI firmware) range-azimuth radar on CAN (ainstein_can.md §1)."""
