"""Aerotenna µSharp Patch radars behind their CAN hub (docs/protocols.md §2)."""
