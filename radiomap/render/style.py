"""The colours and labels every radiomap figure shares: path orders, materials, devices, clouds, hulls.

Colours are matplotlib colour strings (hex); :func:`to_rgb` turns them into (3,) float RGB in
[0, 1], the form the 3D renderer takes. Nothing here draws.
"""
from __future__ import annotations

import hashlib
from typing import Any

import numpy as np

__all__ = [
    "ORDER_NAMES", "ORDER_COLORS", "MATERIAL_COLORS", "BS_COLOR", "TRAJECTORY_COLORS", "CLOUD_COLORS", "HULL_COLOR",
    "BACKGROUND_COLOR", "EDGE_COLOR", "order_color", "order_name", "material_color", "to_rgb", "lighten",
    "nice_length",
]

ORDER_NAMES: dict[int, str] = {0: "LoS", 1: "1 bounce", 2: "2 bounces", -1: "scatter"}
"""Label of each path order (``Paths.order``: 0 LoS, 1 and 2 specular bounces, -1 point scattering)."""

ORDER_COLORS: dict[int, str] = {0: "#d62728", 1: "#1f77b4", 2: "#2ca02c", -1: "#9467bd"}
"""Colour of each path order: LoS red, 1 bounce blue, 2 bounces green, scatter purple."""

MATERIAL_COLORS: dict[str, str] = {
    "concrete": "#a3a3a3", "brick": "#c98b6b", "plasterboard": "#e4dccb", "wood": "#8d6a3f", "glass": "#9ccfe3",
    "ceiling_board": "#ece6d6", "chipboard": "#c9b27c", "floorboard": "#b08d57", "metal": "#5f7286",
    "very_dry_ground": "#e1d2a6", "medium_dry_ground": "#c7b98c", "wet_ground": "#8f8468", "vacuum": "#ffffff",
}
"""Fill colour of each ITU-R P.2040 material (custom materials get a stable colour from their name)."""

BS_COLOR = "#111111"
TRAJECTORY_COLORS: tuple[str, ...] = ("#ff7f0e", "#17becf", "#e377c2", "#bcbd22", "#8c564b", "#7f7f7f")
CLOUD_COLORS: tuple[str, ...] = ("#000000", "#ff00ff", "#8c564b", "#00a0a0", "#ffbf00", "#7f7f7f")
HULL_COLOR = "#ff00aa"
BACKGROUND_COLOR = "#ffffff"
EDGE_COLOR = "#3a3a3a"
"""Colour of object outlines (2D) and crease edges (3D)."""
_CUSTOM_PALETTE = ("#b07aa1", "#59a14f", "#edc948", "#76b7b2", "#ff9da7", "#9c755f", "#bab0ac", "#4e79a7")


def to_rgb(color: Any) -> np.ndarray:
    """(3,) float RGB in [0, 1] of a matplotlib colour (name, hex, or RGB(A) tuple)."""
    from matplotlib.colors import to_rgb as _to_rgb

    try:
        return np.array(_to_rgb(color), dtype=np.float64)
    except ValueError as e:
        raise ValueError(f"not a colour: {e}; got {color!r}") from None


def order_name(order: int) -> str:
    """Label of a path order (``"LoS"``, ``"1 bounce"``, ``"2 bounces"``, ``"scatter"``, else ``"order k"``)."""
    return ORDER_NAMES.get(int(order), f"order {int(order)}")


def order_color(order: int) -> str:
    """Colour of a path order (:data:`ORDER_COLORS`; higher orders grey)."""
    return ORDER_COLORS.get(int(order), "#555555")


def _material_key(name: str) -> str:
    key = str(name).lower()
    return key[4:] if key.startswith("itu_") else key


def material_color(name: str) -> str:
    """Fill colour of a material name (:data:`MATERIAL_COLORS`, or a stable hash colour for custom ones)."""
    key = _material_key(name)
    if key in MATERIAL_COLORS:
        return MATERIAL_COLORS[key]
    h = int(hashlib.sha1(key.encode()).hexdigest(), 16)
    return _CUSTOM_PALETTE[h % len(_CUSTOM_PALETTE)]


def lighten(color: Any, amount: float) -> np.ndarray:
    """(3,) float RGB of ``color`` moved towards white by ``amount`` (0: unchanged, 1: white)."""
    c = to_rgb(color)
    return c + (1.0 - c) * amount


def nice_length(x: float) -> float:
    """1, 2 or 5 times a power of ten, at most ``x`` (a scale bar's length [m]; 1 for ``x <= 0``)."""
    if not x > 0:
        return 1.0
    e = 10.0 ** np.floor(np.log10(x))
    for m in (5.0, 2.0, 1.0):
        if m * e <= x:
            return m * e
    return e
