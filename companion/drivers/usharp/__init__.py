"""Aerotenna µSharp Patch radars behind their CAN hub (protocols.md §2)."""
