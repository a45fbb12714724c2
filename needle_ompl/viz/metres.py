"""The meshcat layer's unit: meshcat draws in metres, the rest of the package in millimetres."""

MM = 1e-3
"""Metres per millimetre: the only unit conversion of the package, applied in the meshcat layer."""
