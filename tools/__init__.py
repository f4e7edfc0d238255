"""Thin command-line front ends over companion/ and sitl/ (reports, the layout optimiser)."""
