"""Matplotlib figures without a display: creation at an exact pixel size, PNG writing, pixel read-back.

Every figure of radiomap is written with :func:`save_figure` (atomic PNG through
:func:`radiomap.io.atomic_path`). Figures use matplotlib's Agg canvas, never pyplot's state.
"""
from __future__ import annotations

import os

import numpy as np

from ..io import atomic_path

__all__ = ["check_size", "new_figure", "save_figure", "figure_to_array"]


def check_size(size: tuple[int, int]) -> tuple[int, int]:
    """(width, height) in pixels of ``size``, each within 64..8192.

    Raises
    ------
    ValueError
        If ``size`` is not two integers in range.
    """
    try:
        w, h = (int(s) for s in size)
    except (TypeError, ValueError):
        raise ValueError(f"size must be (width, height) in pixels; got {size!r}") from None
    if not (64 <= w <= 8192 and 64 <= h <= 8192):
        raise ValueError(f"size must be 64..8192 pixels per side; got {w}x{h}")
    return w, h


def new_figure(size: tuple[int, int], dpi: float = 100.0):
    """A white matplotlib ``Figure`` of ``size`` (width, height) pixels at ``dpi``, on an Agg canvas."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    w, h = check_size(size)
    fig = Figure(figsize=(w / dpi, h / dpi), dpi=dpi, facecolor="white")
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig, path: str | os.PathLike, dpi: float | None = None,
                bbox_inches: str | None = None) -> os.PathLike:
    """Write a matplotlib figure as PNG atomically (temporary file, then rename).

    The image has exactly the figure's size in pixels unless ``bbox_inches = "tight"`` (crop to the
    drawn content, as matplotlib's ``savefig``).
    """
    from pathlib import Path

    path = Path(path)
    if path.suffix.lower() != ".png":
        raise ValueError(f"figures are written as PNG; the file name must end in .png; got {str(path)!r}")
    if fig.canvas is None or not hasattr(fig.canvas, "print_png"):
        from matplotlib.backends.backend_agg import FigureCanvasAgg

        FigureCanvasAgg(fig)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=dpi or fig.dpi, facecolor=fig.get_facecolor(), bbox_inches=bbox_inches)
    return path


def figure_to_array(fig) -> np.ndarray:
    """(H, W, 3) uint8 RGB pixels of a figure (Agg canvas)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = fig.canvas if isinstance(fig.canvas, FigureCanvasAgg) else FigureCanvasAgg(fig)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[:, :, :3].copy()
