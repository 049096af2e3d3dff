"""radiomap: exact radio positioning and mapping workbench on Open3D.

>>> import radiomap as rm
>>> scene = rm.Scene.load("scenes/t_junction")
>>> paths = rm.trace(scene, max_order=2)
"""
from __future__ import annotations

__version__ = "0.1.0"

from .materials import ITU_MATERIALS, Material
from .mesh import TriMesh
from .paths import Paths
from .scene import BaseStation, Scene, SceneError, Trajectory

__all__ = ["Scene", "SceneError", "BaseStation", "Trajectory", "Material", "ITU_MATERIALS", "TriMesh", "Paths",
           "trace", "__version__"]


def __getattr__(name: str):
    # Lazy: importing radiomap does not import Open3D until tracing is used.
    if name == "trace":
        from .tracing import trace

        return trace
    raise AttributeError(f"module 'radiomap' has no attribute {name!r}")
