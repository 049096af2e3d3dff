"""Physical constants shared by every stage (SI units)."""
from __future__ import annotations

__all__ = ["SPEED_OF_LIGHT"]

SPEED_OF_LIGHT = 299_792_458.0
"""Speed of light in vacuum [m/s]."""
