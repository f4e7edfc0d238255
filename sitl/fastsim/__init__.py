"""Tier 1, the fast-time simulator: many scenarios in lock-step through the real core.

``world`` (obstacles, path, ray casting), ``sensors`` (the world seen as sensor frames),
``loop`` (the closed loop), ``scenarios`` (random collision-leading sets), ``metrics``
(zones, Eq. 9), ``evaluate`` (the scenario x layout batch), ``plots`` and ``cli``.
"""
