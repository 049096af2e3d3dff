"""Point clouds coloured by a per-point attribute, as labelled layers with one legend entry each.

:func:`split_cloud` turns one cloud into ``{legend label: (points, colour)}`` groups that every
figure of radiomap accepts as ``clouds`` (2D top views and 3D renders alike), so the legend names
each colour:

* ``kept``: kept (green) and discarded (grey) IPs;
* ``label``, ``final_label``, ``element``: one colour per cluster or map element (a 20-colour cycle),
  -1 (noise / not in the map) grey;
* ``element_kind``: facade, ground, other, not in the map;
* ``order``: path orders in :data:`~radiomap.render.style.ORDER_COLORS`;
* ``power_db`` (or any float attribute): ``n_bins`` equal-count bins on the viridis scale, each
  labelled with its range.

An attribute the cloud does not carry raises ``ValueError`` naming the attributes it has.
"""
from __future__ import annotations

import numpy as np

from .style import order_color, order_name, to_rgb

__all__ = ["COLOR_BY", "split_cloud", "category_color", "NOT_IN_MAP_COLOR", "KEPT_COLOR", "KIND_COLORS"]

COLOR_BY: tuple[str, ...] = ("kept", "label", "final_label", "element", "element_kind", "order", "power_db")
"""Attributes ``radiomap render --color-by`` offers (any other numeric attribute works from Python)."""

NOT_IN_MAP_COLOR = "#b0b0b0"
KEPT_COLOR = "#2ca02c"
KIND_COLORS: dict[int, tuple[str, str]] = {0: ("facade element", "#1f77b4"), 1: ("ground element", "#e6a100"),
                                           2: ("other element", "#9467bd")}
_CYCLE = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22",
          "#5254a3", "#637939", "#8c6d31", "#ad494a", "#a55194", "#3182bd", "#e6550d", "#31a354", "#756bb1",
          "#de9ed6", "#6baed6")


def category_color(k: int) -> str:
    """Colour of cluster / element ``k`` (cycle of 20); grey for ``k < 0``."""
    return NOT_IN_MAP_COLOR if k < 0 else _CYCLE[int(k) % len(_CYCLE)]


def split_cloud(cloud, attribute: str, prefix: str = "", n_bins: int = 5, max_groups: int = 12) -> dict:
    """Groups of a cloud's points by ``attribute``, each with its colour (see the module docstring).

    Parameters
    ----------
    cloud : RadioCloud
    attribute : str
    prefix : str
        Prepended to each legend label (e.g. the file name when several clouds are drawn).
    n_bins : int
        Bins of a continuous attribute.
    max_groups : int
        Categorical attributes with more values: the largest ``max_groups - 1`` groups keep their colour,
        the rest share one entry ("N more").

    Returns
    -------
    dict
        ``{label: ((M, 3) points, colour)}`` in legend order (the figures add the point counts).
    """
    if not cloud.has(attribute):
        raise ValueError(f"--color-by {attribute}: the cloud has no such attribute; it has {cloud.attributes}")
    pts = cloud.points
    a = cloud.attr(attribute)[:, 0]
    fin = np.all(np.isfinite(pts), axis=1)
    pts, a = pts[fin], a[fin]
    pre = f"{prefix}: " if prefix else ""
    out: dict = {}

    def add(label: str, m: np.ndarray, color: str) -> None:
        if m.any():
            out[f"{pre}{label}"] = (pts[m], to_rgb(color))

    if attribute == "kept":
        add("kept", a > 0, KEPT_COLOR)
        add("discarded", a <= 0, NOT_IN_MAP_COLOR)
        return out
    if attribute == "element_kind":
        for k, (name, col) in KIND_COLORS.items():
            add(name, a == k, col)
        add("not in the map", a < 0, NOT_IN_MAP_COLOR)
        return out
    if attribute == "order":
        for o in sorted({int(v) for v in a}, key=lambda k: (k < 0, -k if k < 0 else k)):
            add(order_name(o) if o > -2 else "unknown", a == o, order_color(o))
        return out
    if np.issubdtype(a.dtype, np.integer):
        vals, counts = np.unique(a[a >= 0], return_counts=True)
        order = vals[np.argsort(-counts, kind="stable")]
        shown = order[:max_groups - 1] if len(order) > max_groups else order
        name = {"label": "cluster", "final_label": "cluster", "element": "element"}.get(attribute, attribute)
        for v in np.sort(shown):
            add(f"{name} {int(v)}", a == v, category_color(int(v)))
        rest = np.isin(a, order[len(shown):])
        add(f"{len(order) - len(shown)} more {name}s", rest, "#555555")
        add("noise" if attribute in ("label", "final_label") else "not in the map", a < 0, NOT_IN_MAP_COLOR)
        return out
    from matplotlib import colormaps

    cmap = colormaps["viridis"]
    edges = np.unique(np.quantile(a, np.linspace(0, 1, int(n_bins) + 1))) if len(a) else np.zeros(1)
    if len(edges) < 2:
        add(f"{attribute} {edges[0]:.3g}" if len(a) else attribute, np.ones(len(a), dtype=bool), cmap(0.5))
        return out
    b = np.clip(np.searchsorted(edges, a, side="right") - 1, 0, len(edges) - 2)
    for i in range(len(edges) - 1):
        from matplotlib.colors import to_hex

        add(f"{attribute} {edges[i]:.3g} .. {edges[i + 1]:.3g}", b == i, to_hex(cmap(i / max(len(edges) - 2, 1))))
    return out
