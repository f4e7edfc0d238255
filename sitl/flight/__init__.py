"""Flight dynamics for the SITL: the JSBSim aircraft, a low-level autopilot, L1 navigation, and
the fast-time loop that steps them together."""
