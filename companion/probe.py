"""``companion probe <device>``: talk to a real device, print live readings and health.

WHY one ``probe`` command with a sub-command per device: an integrator bench-tests each
sensor before flight with the very driver that will fly. Each device module adds its own
sub-command through ``register(devices)`` and sets ``func`` (``args -> exit code``).
"""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> argparse._SubParsersAction:
    """Add ``probe`` to the ``companion`` parser; returns the per-device subparsers."""
    parser = subparsers.add_parser("probe", help="talk to a real device and print readings")
    devices = parser.add_subparsers(dest="device", required=True)
    from companion.drivers.lw20 import probe as lw20_probe

    lw20_probe.register(devices)
    from companion.drivers import radar_probe

    radar_probe.register(devices)
    return devices
