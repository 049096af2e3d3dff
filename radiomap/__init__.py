"""radiomap: exact radio positioning and mapping workbench on Open3D.

>>> import radiomap as rm
>>> scene = rm.Scene.load("scenes/t_junction")
>>> paths = rm.trace(scene, max_order=2)
"""
from __future__ import annotations

__version__ = "0.1.0"

from .compat import install as _install_old_import_paths

_install_old_import_paths()

from .geometry.mesh import TriMesh  # noqa: E402
from .scene import ITU_MATERIALS, BaseStation, Material, Scene, SceneError, Trajectory  # noqa: E402
from .tracing import Paths, trace  # noqa: E402

__all__ = ["Scene", "SceneError", "BaseStation", "Trajectory", "Material", "ITU_MATERIALS", "TriMesh", "Paths",
           "trace", "__version__"]
