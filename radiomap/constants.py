"""Physical constants shared by every stage (SI units)."""
from __future__ import annotations

__all__ = ["SPEED_OF_LIGHT", "FREQUENCY_RANGE_HZ"]

SPEED_OF_LIGHT = 299_792_458.0
"""Speed of light in vacuum [m/s]."""

FREQUENCY_RANGE_HZ = (1e3, 1e13)
"""Carrier frequencies [Hz] a scene or paths file may hold (1 kHz to 10 THz): outside it wavelengths
and phases overflow or lose all precision."""
