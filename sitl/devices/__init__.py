"""Simulated devices that speak the real wire protocols through the companion's codecs."""
