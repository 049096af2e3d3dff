"""Multi-panel base stations: ``n`` URA panels evenly spaced in yaw, each receiving the paths of its own sector.

A y-z URA cannot tell front from back (its azimuths fold into [-90, 90] deg). A BS with ``n_panels``
panels, panel ``k`` looking along yaw ``2 pi k / n`` in the BS frame, gives each path to the panel whose
boresight is closest to the path's AoD azimuth; two panels are back to back (the pilot-based paper's
"multi-panel" BS), four keep every path within 45 deg of a boresight.
"""
from __future__ import annotations

import numpy as np

from ..tracing.paths import Paths

__all__ = ["panel_yaws", "panel_of", "panel_paths"]


def panel_yaws(n_panels: int) -> np.ndarray:
    """Yaw [rad] of each panel's boresight in the BS frame: ``2 pi k / n_panels``, k = 0 .. n_panels - 1."""
    return 2.0 * np.pi * np.arange(int(n_panels)) / int(n_panels)


def panel_of(azimuth: np.ndarray, n_panels: int) -> np.ndarray:
    """Index of the panel whose boresight is closest to each azimuth [rad] (BS frame); ties to the lower index.

    For two panels this is the front panel (0) for ``cos(az) >= 0`` and the back panel (1) otherwise
    (exactly: the boresight components are rounded to 0 where they are zero up to rounding, so the
    score of the back panel is exactly ``-cos(az)``).
    """
    az = np.asarray(azimuth, dtype=np.float64).reshape(-1)
    yaw = panel_yaws(n_panels)
    bx, by = np.cos(yaw), np.sin(yaw)
    bx[np.abs(bx) < 1e-12], by[np.abs(by) < 1e-12] = 0.0, 0.0
    score = np.cos(az)[:, None] * bx[None, :] + np.sin(az)[:, None] * by[None, :]  # cos(az - yaw_k)
    return np.argmax(score, axis=1).astype(np.int64)


def panel_paths(p: Paths, k: int, n_panels: int) -> Paths:
    """Paths received by panel ``k`` of ``n_panels`` (:func:`panel_of` of their AoD azimuth), with the AoD
    azimuths in that panel's frame (yaw ``2 pi k / n``); an ideal front-to-back ratio."""
    sel = p.select(panel_of(p.aod[:, 0], n_panels) == k)
    yaw = float(panel_yaws(n_panels)[k])
    if yaw != 0.0:
        aod = sel.aod.copy()
        aod[:, 0] = (aod[:, 0] - yaw + np.pi) % (2 * np.pi) - np.pi
        sel.aod = aod
    return sel
