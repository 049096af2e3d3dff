"""Boundary checks of scene files: mesh paths that stay in the folder, array descriptions, coordinates.

Used by :meth:`radiomap.scene.Scene.from_dict` (``scene.toml`` and the Mitsuba side file) and by the
Mitsuba reader. Errors are :class:`~radiomap.scene.errors.SceneError` naming the file and field.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..io import MAX_COORD_M, check_finite_array, contained_path
from .errors import SceneError

__all__ = ["ARRAY_KINDS", "MAX_ARRAY_ELEMENTS", "mesh_path", "check_array_description", "check_scene_coordinates"]

ARRAY_KINDS = {"ura": {"nx", "nz", "spacing_wl", "spacing_x_wl", "spacing_z_wl"}, "ula": {"n", "nx", "spacing_wl"},
               "ue2x2": {"spacing_wl"}, "custom": {"positions_wl"}}
"""Array description kinds and their keys (besides ``kind`` and ``orientation``), as
:func:`radiomap.channel.arrays.array_from_dict` reads them (a test keeps the two equal)."""
MAX_ARRAY_ELEMENTS = 4096
"""Largest number of antenna elements per axis (or positions) an array description may declare."""


def mesh_path(folder: Path, rel: str, allow_outside: bool, where: str) -> Path:
    """``folder / rel``, refused (:class:`SceneError`) when it leaves ``folder`` unless ``allow_outside``
    (:func:`radiomap.io.contained_path`)."""
    try:
        return contained_path(folder, rel, allow_outside, where)
    except ValueError as e:
        raise SceneError(str(e)) from None


def check_array_description(a: dict | None, where: str) -> dict | None:
    """Check an array table's types and sizes (kind, integer sizes in [1, MAX_ARRAY_ELEMENTS], finite spacings).

    Raises
    ------
    SceneError
    """
    if a is None:
        return None
    kind = a.get("kind", "ura")
    if not isinstance(kind, str) or kind.lower() not in ARRAY_KINDS:
        raise SceneError(f"{where}.kind must be one of {sorted(ARRAY_KINDS)}; got {kind!r}")
    allowed = ARRAY_KINDS[kind.lower()] | {"kind", "orientation"}
    unknown = sorted(set(a) - allowed)
    if unknown:
        raise SceneError(f"{where}: unknown keys {unknown} for kind {kind!r}; expected some of {sorted(allowed)}")
    for k, v in a.items():
        if k in ("n", "nx", "nz"):
            if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= MAX_ARRAY_ELEMENTS:
                raise SceneError(f"{where}.{k} must be an integer in [1, {MAX_ARRAY_ELEMENTS}]; got {v!r:.40}")
        elif k.startswith("spacing"):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v <= 1e3:
                raise SceneError(f"{where}.{k} must be a number in (0, 1000] wavelengths; got {v!r:.40}")
        elif k in ("orientation", "positions_wl"):
            try:
                arr = np.asarray(v, dtype=np.float64)
            except (TypeError, ValueError):
                raise SceneError(f"{where}.{k} must be numbers; got {v!r:.60}") from None
            shape_ok = arr.shape == (3,) if k == "orientation" else (arr.ndim == 2 and arr.shape[1] == 3 and
                                                                       1 <= len(arr) <= MAX_ARRAY_ELEMENTS)
            if not shape_ok or not np.all(np.isfinite(arr)) or np.abs(arr).max(initial=0) > 1e6:
                raise SceneError(f"{where}.{k} must be {'3 finite angles' if k == 'orientation' else '(K, 3) finite positions, K <= ' + str(MAX_ARRAY_ELEMENTS)}; "
                                 f"got shape {arr.shape}")
    return a


def check_scene_coordinates(scene, source: str) -> None:
    """Every position of ``scene`` finite and within MAX_COORD_M (a scene file's coordinates, checked once)."""
    groups = [("base_stations", scene.bs_positions if scene.base_stations else np.zeros((0, 3))),
              ("trajectories", scene.ue_positions if scene.trajectories else np.zeros((0, 3))),
              ("scatterers", scene.scatterers)]
    groups += [(f"objects[{i}] ({o.name!r}) vertices", o.mesh.vertices) for i, o in enumerate(scene.objects)]
    for what, pts in groups:
        try:
            check_finite_array(np.asarray(pts, dtype=np.float64), f"{source}: {what}", MAX_COORD_M)
        except ValueError as e:
            raise SceneError(str(e)) from None
    for i, t in enumerate(scene.trajectories):
        if len(t.times_s) and np.abs(t.times_s).max() > 1e12:
            raise SceneError(f"{source}: trajectories[{i}].times_s must be within 1e12 s; got {np.abs(t.times_s).max():g}")
