"""Geometry builders for scene scripts: boxes, walls, extruded footprints, cylinders, ground, mesh files.

Every builder returns a :class:`radiomap.geometry.mesh.TriMesh` in the world frame (ENU, z up, metres)
with triangles ordered counter-clockwise seen from outside, so normals point outwards. Closed
solids (boxes, extrusions, cylinders) are watertight: neighbouring faces share vertices.

:meth:`radiomap.scene.Scene.add_box` and its siblings call these functions; use them directly to
compose or transform geometry before adding it.
"""
from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np

from ..geometry.mesh import TriMesh, merge_meshes

__all__ = ["box_mesh", "walls_mesh", "extrude_mesh", "cylinder_mesh", "ground_mesh", "load_mesh_file",
           "waypoints_trajectory", "subdivide_quad_grid"]

log = logging.getLogger(__name__)

# Unit cube corners (signs) and its 12 triangles, counter-clockwise seen from outside.
_BOX_SIGNS = np.array([[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1],
                       [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]], dtype=np.float64)
_BOX_FACES = np.array([
    [0, 2, 1], [0, 3, 2],  # bottom (-z)
    [4, 5, 6], [4, 6, 7],  # top (+z)
    [0, 1, 5], [0, 5, 4],  # -y
    [1, 2, 6], [1, 6, 5],  # +x
    [2, 3, 7], [2, 7, 6],  # +y
    [3, 0, 4], [3, 4, 7],  # -x
], dtype=np.int64)


def _finite(a: np.ndarray, what: str) -> np.ndarray:
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{what} must be finite; got {np.asarray(a).tolist()}")
    return a


def _positive(x: float, what: str) -> float:
    x = float(x)
    if not (np.isfinite(x) and x > 0):
        raise ValueError(f"{what} must be a finite number > 0; got {x}")
    return x


def box_mesh(center, size, yaw: float = 0.0) -> TriMesh:
    """A closed box (8 vertices, 12 triangles, outward normals).

    Parameters
    ----------
    center : (3,) float
        Box centre [m], world frame.
    size : (3,) float
        Edge lengths (dx, dy, dz) [m] along the box's own axes, all > 0.
    yaw : float
        Rotation [rad] of the box about the vertical axis through its centre (counter-clockwise).

    Returns
    -------
    TriMesh
    """
    c = _finite(np.asarray(center, dtype=np.float64).reshape(-1), "box center")
    s = _finite(np.asarray(size, dtype=np.float64).reshape(-1), "box size")
    if c.shape != (3,) or s.shape != (3,):
        raise ValueError(f"box center and size must have 3 values; got {np.shape(center)} and {np.shape(size)}")
    if np.any(s <= 0):
        raise ValueError(f"box size must be > 0 along every axis; got {s.tolist()}")
    v = _BOX_SIGNS * (0.5 * s)
    if yaw:
        cy, sy = np.cos(yaw), np.sin(yaw)
        v = v @ np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]]).T
    return TriMesh(v + c, _BOX_FACES.copy())


def walls_mesh(segments, height: float, base_z: float = 0.0, thickness: float = 0.0) -> TriMesh:
    """Vertical walls from 2D segments.

    Parameters
    ----------
    segments : (K, 2, 2) float
        Wall foot segments ``[[x0, y0], [x1, y1]]`` [m]. A single (2, 2) segment is accepted.
    height : float
        Wall height [m] above ``base_z``.
    base_z : float
        Height [m] of the wall foot.
    thickness : float
        0 (default): each wall is one thin quad (2 triangles) whose normal points to the right of the
        direction ``p0 -> p1`` (reflections work from both sides: the tracer mirrors through planes).
        > 0: each wall is a closed box of that thickness [m] centred on the segment.

    Returns
    -------
    TriMesh
        ``2 K`` triangles (thin) or ``12 K`` (thick).
    """
    seg = np.asarray(segments, dtype=np.float64)
    if seg.shape == (2, 2):
        seg = seg[None]
    if seg.ndim != 3 or seg.shape[1:] != (2, 2) or len(seg) == 0:
        raise ValueError(f"wall segments must be (K, 2, 2) with K >= 1; got {seg.shape}")
    _finite(seg, "wall segments")
    height = _positive(height, "wall height")
    thickness = float(thickness)
    if not (np.isfinite(thickness) and thickness >= 0):
        raise ValueError(f"wall thickness must be >= 0; got {thickness}")
    d = seg[:, 1] - seg[:, 0]
    length = np.hypot(d[:, 0], d[:, 1])
    if np.any(length <= 0):
        raise ValueError(f"wall segments must have non-zero length; got zero-length segment(s) "
                         f"{np.flatnonzero(length <= 0).tolist()}")
    if thickness > 0:
        mid = 0.5 * (seg[:, 0] + seg[:, 1])
        yaw = np.arctan2(d[:, 1], d[:, 0])
        boxes = [box_mesh((m[0], m[1], base_z + 0.5 * height), (L, thickness, height), yaw=a)
                 for m, L, a in zip(mid, length, yaw)]
        return merge_meshes(boxes)[0]
    k = len(seg)
    v = np.empty((k, 4, 3))
    v[:, 0, :2], v[:, 1, :2], v[:, 2, :2], v[:, 3, :2] = seg[:, 0], seg[:, 1], seg[:, 1], seg[:, 0]
    v[:, :2, 2] = base_z
    v[:, 2:, 2] = base_z + height
    # (p0, p1, p1 top): normal (p1 - p0) x z = right of the direction of travel.
    base = 4 * np.arange(k)[:, None]
    f = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]], axis=1).reshape(-1, 3)
    return TriMesh(v.reshape(-1, 3), f)


def _polygons(footprint):
    import shapely
    from shapely.geometry import MultiPolygon, Polygon

    if isinstance(footprint, Polygon):
        polys = [footprint]
    elif isinstance(footprint, MultiPolygon):
        polys = list(footprint.geoms)
    else:
        ring = np.asarray(footprint, dtype=np.float64)
        if ring.ndim != 2 or ring.shape[1] != 2 or len(ring) < 3:
            raise ValueError(f"footprint must be a shapely (Multi)Polygon or an (N, 2) ring with N >= 3; "
                             f"got {type(footprint).__name__} of shape {ring.shape}")
        _finite(ring, "footprint ring")
        polys = [Polygon(ring)]
    out = []
    for p in polys:
        if p.is_empty or not p.area > 0:
            raise ValueError(f"footprint polygon must have a positive area; got area {p.area}")
        if not p.is_valid:
            raise ValueError(f"footprint polygon is invalid ({shapely.is_valid_reason(p)})")
        # Exterior counter-clockwise, holes clockwise; drop repeated vertices.
        out.append(shapely.geometry.polygon.orient(shapely.remove_repeated_points(p), 1.0))
    return out


def _ring_xy(ring) -> np.ndarray:
    xy = np.asarray(ring.coords, dtype=np.float64)[:, :2]
    return xy[:-1] if len(xy) > 1 and np.array_equal(xy[0], xy[-1]) else xy


def _triangulate_polygon(poly) -> tuple[np.ndarray, np.ndarray]:
    """Constrained triangulation of a polygon with holes using the polygon's own vertices.

    Returns ``(xy (N, 2), triangles (F, 3))`` where ``xy`` stacks the exterior then the hole rings and
    triangles are counter-clockwise seen from +z.
    """
    import shapely

    rings = [_ring_xy(poly.exterior)] + [_ring_xy(r) for r in poly.interiors]
    xy = np.concatenate(rings)
    tris = shapely.get_parts(shapely.constrained_delaunay_triangles(poly))
    if len(tris) == 0:
        raise ValueError("footprint triangulation produced no triangles")
    corners = np.stack([np.asarray(shapely.get_coordinates(t))[:3] for t in tris])  # (F, 3, 2)
    # Map triangle corners to ring vertices (the triangulation adds no Steiner points).
    index = {(float(x), float(y)): i for i, (x, y) in enumerate(xy)}
    try:
        f = np.array([[index[(float(x), float(y))] for x, y in tri] for tri in corners], dtype=np.int64)
    except KeyError:
        # Fall back to nearest vertex if the triangulator perturbed coordinates.
        from scipy.spatial import cKDTree

        dist, f = cKDTree(xy).query(corners.reshape(-1, 2))
        if dist.max() > 1e-9 * max(1.0, float(np.abs(xy).max())):
            raise ValueError("footprint triangulation introduced new vertices") from None
        f = f.reshape(-1, 3).astype(np.int64)
    a, b, c = xy[f[:, 0]], xy[f[:, 1]], xy[f[:, 2]]
    cross = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    f[cross < 0] = f[cross < 0][:, [0, 2, 1]]
    f = f[cross != 0]
    return xy, f


def extrude_mesh(footprint, height: float, base_z: float = 0.0, levels: int = 1) -> TriMesh:
    """A closed prism from a 2D footprint (holes allowed), with outward normals.

    Parameters
    ----------
    footprint : shapely Polygon or MultiPolygon, or (N, 2) float
        Footprint [m] in the x-y plane; polygons may have holes (courtyards). An (N, 2) array is a
        simple ring (closing vertex optional).
    height : float
        Extrusion height [m] above ``base_z``.
    base_z : float
        Height [m] of the bottom cap.
    levels : int
        Number of equal-height rows each side quad is split into (>= 1): ``levels`` coplanar quads
        per footprint edge. Together with a footprint densified along its edges (e.g.
        ``shapely.segmentize``) this subdivides facades into grids of coplanar triangles.

    Returns
    -------
    TriMesh
        Bottom and top caps triangulated (constrained Delaunay, no added vertices), ``levels`` quads
        (2 triangles each) per footprint edge on the sides. Watertight.
    """
    height = _positive(height, "extrusion height")
    if int(levels) != levels or levels < 1:
        raise ValueError(f"levels must be an integer >= 1; got {levels}")
    levels = int(levels)
    z = base_z + height * np.arange(levels + 1) / levels
    z[-1] = base_z + height
    meshes = []
    for poly in _polygons(footprint):
        xy, cap = _triangulate_polygon(poly)
        n = len(xy)
        v = np.concatenate([np.column_stack([xy, np.full(n, zk)]) for zk in z])
        faces = [cap[:, [0, 2, 1]], cap + levels * n]  # bottom faces -z, top +z
        start = 0
        rings = [_ring_xy(poly.exterior)] + [_ring_xy(r) for r in poly.interiors]
        for ring in rings:
            m = len(ring)
            i = start + np.arange(m)
            j = start + (np.arange(m) + 1) % m
            for k in range(levels):
                ik, jk = i + k * n, j + k * n
                # Exterior is CCW, holes CW (from orient): the outside of the solid is right of i -> j.
                faces.append(np.column_stack([ik, jk, jk + n]))
                faces.append(np.column_stack([ik, jk + n, ik + n]))
            start += m
        meshes.append(TriMesh(v, np.concatenate(faces)))
    return merge_meshes(meshes)[0]


def cylinder_mesh(center_xy, radius: float, height: float, base_z: float = 0.0, segments: int = 32) -> TriMesh:
    """A closed vertical prism approximating a cylinder with ``segments`` flat side facets.

    Parameters
    ----------
    center_xy : (2,) float
        Axis position [m].
    radius : float
        Circumradius [m] (the polygon's vertices lie on the circle).
    height : float
        Height [m] above ``base_z``.
    segments : int
        Number of side facets (>= 3).

    Returns
    -------
    TriMesh
        ``4 * segments`` triangles (fans on the caps around a centre vertex), watertight.
    """
    c = _finite(np.asarray(center_xy, dtype=np.float64).reshape(-1), "cylinder center")
    if c.shape != (2,):
        raise ValueError(f"cylinder center_xy must have 2 values; got shape {np.shape(center_xy)}")
    radius = _positive(radius, "cylinder radius")
    height = _positive(height, "cylinder height")
    if int(segments) != segments or segments < 3:
        raise ValueError(f"cylinder segments must be an integer >= 3; got {segments}")
    m = int(segments)
    a = 2.0 * np.pi * np.arange(m) / m
    ring = c + radius * np.column_stack([np.cos(a), np.sin(a)])
    z0, z1 = float(base_z), float(base_z) + height
    v = np.concatenate([np.column_stack([ring, np.full(m, z0)]), np.column_stack([ring, np.full(m, z1)]),
                        [[c[0], c[1], z0], [c[0], c[1], z1]]])
    i = np.arange(m)
    j = (i + 1) % m
    cb, ct = 2 * m, 2 * m + 1
    f = np.concatenate([
        np.column_stack([i, j, j + m]), np.column_stack([i, j + m, i + m]),  # sides
        np.column_stack([np.full(m, cb), j, i]),  # bottom (-z)
        np.column_stack([np.full(m, ct), i + m, j + m]),  # top (+z)
    ])
    return TriMesh(v, f)


def ground_mesh(extent, z: float = 0.0) -> TriMesh:
    """A horizontal rectangle (2 triangles, normal +z).

    Parameters
    ----------
    extent : (xmin, xmax, ymin, ymax) float
        Rectangle [m]; ``xmin < xmax`` and ``ymin < ymax``.
    z : float
        Height [m].
    """
    e = _finite(np.asarray(extent, dtype=np.float64).reshape(-1), "ground extent")
    if e.shape != (4,):
        raise ValueError(f"ground extent must be (xmin, xmax, ymin, ymax); got shape {np.shape(extent)}")
    x0, x1, y0, y1 = e
    if not (x0 < x1 and y0 < y1):
        raise ValueError(f"ground extent needs xmin < xmax and ymin < ymax; got {e.tolist()}")
    v = np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]], dtype=np.float64)
    return TriMesh(v, np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int64))


def subdivide_quad_grid(corner, edge_u, edge_v, nu: int, nv: int) -> TriMesh:
    """A planar parallelogram split into an ``nu`` x ``nv`` grid of coplanar quads (2 triangles each).

    Parameters
    ----------
    corner : (3,) float
        First corner [m].
    edge_u, edge_v : (3,) float
        Edge vectors [m]; the normal is ``edge_u x edge_v``.
    nu, nv : int
        Grid cells along each edge (>= 1).

    Returns
    -------
    TriMesh
        ``2 nu nv`` triangles.
    """
    nu, nv = int(nu), int(nv)
    if nu < 1 or nv < 1:
        raise ValueError(f"grid cells must be >= 1; got nu={nu}, nv={nv}")
    c, u, w = (np.asarray(x, dtype=np.float64).reshape(3) for x in (corner, edge_u, edge_v))
    s = np.linspace(0.0, 1.0, nu + 1)
    t = np.linspace(0.0, 1.0, nv + 1)
    v = c + s[:, None, None] * u + t[None, :, None] * w  # (nu+1, nv+1, 3)
    idx = np.arange((nu + 1) * (nv + 1)).reshape(nu + 1, nv + 1)
    a, b, cc, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    f = np.concatenate([np.stack([a, b, cc], -1).reshape(-1, 3), np.stack([a, cc, d], -1).reshape(-1, 3)])
    return TriMesh(v.reshape(-1, 3), f)


_Y_UP_TO_Z_UP = np.array([[1.0, 0, 0, 0], [0, 0, -1.0, 0], [0, 1.0, 0, 0], [0, 0, 0, 1.0]])


def load_mesh_file(path: str | os.PathLike, y_up: bool | None = None) -> TriMesh:
    """Read a triangle mesh from PLY, OBJ, STL, OFF, glTF or GLB.

    Parameters
    ----------
    path : str or PathLike
        Mesh file. Files holding several meshes (OBJ groups, glTF scenes) are merged into one, with
        each node's scene-graph transform applied.
    y_up : bool, optional
        Whether the file uses a y-up frame (glTF does): vertices are then mapped to radiomap's z-up
        frame by ``(x, y, z) -> (x, -z, y)`` (a +90 degree turn about x). ``None`` (default) means
        True for ``.gltf``/``.glb`` and False otherwise.

    Returns
    -------
    TriMesh
        Vertices [m] in the world frame, triangles as stored (no merging or reordering).

    Raises
    ------
    ValueError
        Naming the file, when it is missing, empty, unreadable, or holds no triangles (e.g. a point
        cloud PLY).
    """
    import trimesh

    path = Path(path)
    if not path.exists():
        raise ValueError(f"{path}: mesh file not found")
    if path.is_dir():
        raise ValueError(f"{path}: expected a mesh file; got a folder")
    if path.stat().st_size == 0:
        raise ValueError(f"{path}: mesh file is empty (0 bytes)")
    suffix = path.suffix.lower()
    if y_up is None:
        y_up = suffix in (".gltf", ".glb")
    try:
        loaded = trimesh.load(str(path), process=False)
    except Exception as e:  # trimesh raises many kinds
        raise ValueError(f"{path}: cannot read mesh: {e}") from None
    if isinstance(loaded, trimesh.Scene):
        parts = []
        for node in loaded.graph.nodes_geometry:
            transform, geom_name = loaded.graph[node]
            g = loaded.geometry[geom_name]
            if isinstance(g, trimesh.Trimesh) and len(g.faces):
                parts.append(TriMesh(np.asarray(g.vertices, dtype=np.float64),
                                     np.asarray(g.faces, dtype=np.int64)).transformed(np.asarray(transform)))
        if not parts:
            raise ValueError(f"{path}: file holds no triangle mesh (got {len(loaded.geometry)} geometries "
                             f"without triangles)")
        mesh = merge_meshes(parts)[0]
    elif isinstance(loaded, trimesh.Trimesh):
        if len(loaded.faces) == 0:
            raise ValueError(f"{path}: mesh has no triangles (a point cloud or an empty mesh)")
        mesh = TriMesh(np.asarray(loaded.vertices, dtype=np.float64), np.asarray(loaded.faces, dtype=np.int64))
    else:
        raise ValueError(f"{path}: not a triangle mesh; got {type(loaded).__name__}")
    if not np.all(np.isfinite(mesh.vertices)):
        raise ValueError(f"{path}: mesh has non-finite (NaN or inf) vertex coordinates")
    if y_up:
        mesh = mesh.transformed(_Y_UP_TO_Z_UP)
    return mesh


def waypoints_trajectory(waypoints, spacing_m: float | None = None, count: int | None = None) -> np.ndarray:
    """Samples along a polyline through waypoints, by fixed spacing or fixed count.

    Parameters
    ----------
    waypoints : (K, 3) float
        Polyline vertices [m], K >= 1 (consecutive duplicates are allowed).
    spacing_m : float, optional
        Distance [m] between consecutive samples measured along the polyline (arc length). Samples
        sit at arc lengths ``0, s, 2 s, ...`` up to the total length; the end point is included
        when the length is a multiple of ``s`` (up to 1e-9 relative rounding).
    count : int, optional
        Exactly ``count`` samples evenly spaced by arc length, both ends included (``count >= 2``,
        or 1 for the start point only). Exactly one of ``spacing_m`` and ``count`` must be given.

    Returns
    -------
    (T, 3) float64
        Sample positions [m].
    """
    p = np.asarray(waypoints, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
        raise ValueError(f"waypoints must be (K, 3) with K >= 1; got {p.shape}")
    _finite(p, "waypoints")
    if (spacing_m is None) == (count is None):
        raise ValueError(f"give exactly one of spacing_m and count; got spacing_m={spacing_m}, count={count}")
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    total = float(cum[-1])
    if spacing_m is not None:
        s = float(spacing_m)
        if not (np.isfinite(s) and s > 0):
            raise ValueError(f"spacing_m must be > 0; got {spacing_m}")
        n = int(np.floor(total / s * (1 + 1e-9) + 1e-9))
        arc = np.arange(n + 1) * s
        arc[-1] = min(arc[-1], total)
    else:
        if int(count) != count or count < 1:
            raise ValueError(f"count must be an integer >= 1; got {count}")
        count = int(count)
        arc = np.linspace(0.0, total, count) if count > 1 else np.zeros(1)
    if total == 0:
        return np.repeat(p[:1], len(arc), axis=0)
    # Locate each arc length in a segment of non-zero length.
    k = np.clip(np.searchsorted(cum, arc, side="right") - 1, 0, len(seg) - 1)
    # Skip zero-length segments: move to the last segment starting at or before arc with positive length.
    nz = seg > 0
    last_nz = np.maximum.accumulate(np.where(nz, np.arange(len(seg)), -1))
    first_nz = int(np.argmax(nz))
    k = np.where(last_nz[k] >= 0, last_nz[k], first_nz)
    t = np.clip((arc - cum[k]) / seg[k], 0.0, 1.0)
    out = p[k] + t[:, None] * (p[k + 1] - p[k])
    if arc[-1] == total:
        out[-1] = p[-1]  # exact end point
    return out
