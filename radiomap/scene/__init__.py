"""Scene description: triangle-mesh objects with materials, base stations, UE trajectories, scatterers.

* :mod:`.scene` — the :class:`Scene` model and its folder format (``scene.toml`` + ``meshes/``).
* :mod:`.builders` — meshes from boxes, wall segments, extruded footprints, cylinders, ground, files.
* :mod:`.materials` — ITU-R P.2040 materials and custom ones.
* :mod:`.mitsuba` — Mitsuba XML (Sionna RT) import and export.
* :mod:`.citygen` — seeded synthetic cities for scale tests.
* :mod:`.errors` — :class:`SceneError`.

Geometry (frames, meshes, ray casting) lives in :mod:`radiomap.geometry`.
"""
from __future__ import annotations

from .errors import SceneError
from .materials import ITU_MATERIALS, Material, get_material
from .scene import FORMAT_VERSION, SCENE_FILE, BaseStation, Scene, SceneObject, Trajectory, headings_from_positions

__all__ = ["Scene", "SceneObject", "BaseStation", "Trajectory", "SceneError", "SCENE_FILE", "FORMAT_VERSION",
           "headings_from_positions", "Material", "ITU_MATERIALS", "get_material"]
