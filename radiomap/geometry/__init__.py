"""The geometric kernel shared by every stage: frames and angles, triangle meshes, planar facets, ray casting.

* :mod:`.frames` — rotations from (yaw, pitch, roll), poses, azimuth / elevation <-> unit directions.
* :mod:`.mesh` — :class:`TriMesh`, a float64 triangle mesh with per-object bookkeeping.
* :mod:`.facets` — coplanar triangles grouped into planar reflectors (the tracer's facets), closedness tests.
* :mod:`.raycast` — Open3D ray casting (blockage, first hits, points inside closed objects).

The frame and mesh names are re-exported here (``from radiomap.geometry import angles_to_directions``);
:mod:`.raycast` imports Open3D only when used.
"""
from __future__ import annotations

from .frames import (angles_to_directions, directions_to_angles, pose_matrix, rotation_from_ypr, wrap_angle,
                     ypr_from_rotation)
from .mesh import TriMesh, merge_meshes

__all__ = ["rotation_from_ypr", "ypr_from_rotation", "pose_matrix", "directions_to_angles", "angles_to_directions",
           "wrap_angle", "TriMesh", "merge_meshes"]
