"""Top-down outlines of meshes: each object's triangles projected onto z = 0 and merged with shapely.

Used by the 2D top views (filled footprints, dashed hull outlines) and by the 3D assembly (which
objects are ground planes). Frames: world ENU, z up, metres; outlines are in the x-y plane.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["Footprint", "mesh_footprint", "object_footprints"]


@dataclass
class Footprint:
    """The top-down outline of one scene object.

    Attributes
    ----------
    name, material : str
        Object name and material.
    polygon : shapely geometry
        Union of the object's triangles projected onto z = 0 (empty for walls seen edge-on).
    lines : shapely geometry
        Projected edges of vertical faces not covered by ``polygon`` (thin walls), possibly empty.
    z_min, z_max : float
        Height range [m].
    is_ground : bool
        Flat object at the bottom of the scene (a ground plane): drawn under everything, lightly.
    """

    name: str
    material: str
    polygon: Any
    lines: Any
    z_min: float
    z_max: float
    is_ground: bool = False


def mesh_footprint(vertices: np.ndarray, triangles: np.ndarray, scale: float) -> tuple[Any, Any]:
    """The outline of a mesh seen from above.

    Parameters
    ----------
    vertices : (V, 3) float64
        Vertex positions [m].
    triangles : (F, 3) int
        Vertex indices.
    scale : float
        Size of the scene [m]; sets the tolerances (degenerate triangles, snapping grid).

    Returns
    -------
    polygon : shapely (Multi)Polygon
        Union of the triangles facing up or down (one side for closed solids); empty if none.
    lines : shapely (Multi)LineString
        Edges of the triangles seen edge-on (vertical walls) outside ``polygon``; possibly empty.
    """
    import shapely

    tri = vertices[triangles]  # (F, 3, 3)
    xy = tri[:, :, :2]
    cross_z = ((xy[:, 1, 0] - xy[:, 0, 0]) * (xy[:, 2, 1] - xy[:, 0, 1])
               - (xy[:, 1, 1] - xy[:, 0, 1]) * (xy[:, 2, 0] - xy[:, 0, 0]))
    tol = 1e-9 * scale * scale
    up, down = cross_z > tol, cross_z < -tol
    # For closed solids the up- and down-facing triangles cover the same footprint: use one side.
    side = up if cross_z[up].sum() >= -cross_z[down].sum() else down
    if side.any():
        rings = np.concatenate([xy[side], xy[side][:, :1]], axis=1)
        polys = shapely.polygons(rings)
        poly = shapely.union_all(polys, grid_size=max(scale * 1e-7, 1e-9))
    else:
        poly = shapely.Polygon()
    edge_on = ~(up | down)
    if edge_on.any():
        e = xy[edge_on]
        seg = np.stack([e, np.roll(e, -1, axis=1)], axis=2).reshape(-1, 2, 2)
        seg = seg[np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1) > scale * 1e-9]
        lines = shapely.line_merge(shapely.union_all(shapely.linestrings(seg))) if len(seg) else shapely.LineString()
        if not poly.is_empty and not lines.is_empty:
            lines = lines.difference(poly.buffer(scale * 1e-6))
    else:
        lines = shapely.LineString()
    return poly, lines


def object_footprints(scene) -> list[Footprint]:
    """Top-down outline of every object of a scene, lowest objects first (the drawing order).

    Parameters
    ----------
    scene : radiomap.Scene

    Returns
    -------
    list of Footprint
    """
    if not scene.objects:
        return []
    lo, hi = scene.bounds()
    scale = max(float(np.max(hi - lo)), 1.0)
    out = []
    for o in scene.objects:
        v, f = o.mesh.vertices, o.mesh.triangles
        poly, lines = mesh_footprint(v, f, scale)
        z0, z1 = float(v[:, 2].min()), float(v[:, 2].max())
        ground = (z1 - z0) <= 1e-3 * scale and z0 <= lo[2] + 1e-6 * scale and len(scene.objects) > 1
        out.append(Footprint(o.name, o.material, poly, lines, z0, z1, bool(ground)))
    out.sort(key=lambda fp: (not fp.is_ground, fp.z_max))
    return out
