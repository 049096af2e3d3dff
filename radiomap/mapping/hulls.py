"""Hulls of IP clusters: 3D convex hulls (Qhull through Open3D), planar and degenerate fallbacks,
and concave hulls (shapely) as an option.

A cluster's shape is classified by the spread of its points along their principal axes
(standard deviations ``s1 >= s2 >= s3`` from an SVD):

* ``"3d"``: ``s3 > planar_tol_m`` and at least 4 points: the 3D convex hull (Open3D / Qhull).
  When Qhull still fails (near-degenerate input) the planar fallback below is used.
* ``"planar"``: ``s3 <= planar_tol_m`` (e.g. noise-free IPs on a facade): the 2D convex hull of
  the points projected on their best-fit plane, triangulated in that plane (a flat polygon mesh,
  volume 0). This is the "2D hull plus its extent along the normal" with a zero extent.
* ``"linear"``: also ``s2 <= planar_tol_m``: a thin strip along the line, ``planar_tol_m`` wide.
* ``"point"``: all points coincide: no triangles.

With ``concave=True`` the polygon in the best-fit plane is shapely's ``concave_hull`` (``ratio``
as in shapely: 1 = convex, smaller = tighter) and it is extruded over the points' extent along
the plane normal (flat when that extent is below ``planar_tol_m``).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

__all__ = ["Hull", "hull_of_points", "cluster_hulls", "triangle_areas", "mesh_volume"]

log = logging.getLogger(__name__)


@dataclass
class Hull:
    """A hull mesh.

    Attributes
    ----------
    vertices : (V, 3) float64
        Vertices [m], world frame.
    triangles : (F, 3) int64
        Triangles (outward normals for closed hulls).
    kind : str
        ``"3d"``, ``"planar"``, ``"linear"``, ``"point"`` or ``"concave"``.
    volume_m3 : float
        Enclosed volume [m^3] (0 for flat hulls).
    area_m2 : float
        Surface area [m^2] (for flat hulls: the polygon area, one side).
    n_points : int
        Points the hull was built from.
    """

    vertices: np.ndarray
    triangles: np.ndarray
    kind: str
    volume_m3: float
    area_m2: float
    n_points: int

    @property
    def centroid(self) -> np.ndarray:
        return self.vertices.mean(axis=0) if len(self.vertices) else np.full(3, np.nan)

    def to_open3d(self):
        """Legacy ``open3d.geometry.TriangleMesh``."""
        import open3d as o3d

        return o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(self.vertices),
                                         o3d.utility.Vector3iVector(self.triangles.astype(np.int32)))

    def summary(self) -> dict:
        lo = self.vertices.min(axis=0).tolist() if len(self.vertices) else None
        hi = self.vertices.max(axis=0).tolist() if len(self.vertices) else None
        return {"kind": self.kind, "n_points": self.n_points, "n_vertices": int(len(self.vertices)),
                "n_triangles": int(len(self.triangles)), "volume_m3": self.volume_m3, "area_m2": self.area_m2,
                "bounds_min": lo, "bounds_max": hi}


def triangle_areas(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(F,) triangle areas [m^2]."""
    v = np.asarray(vertices, dtype=float)
    t = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    return 0.5 * np.linalg.norm(np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]]), axis=1)


def mesh_volume(vertices: np.ndarray, triangles: np.ndarray) -> float:
    """|signed volume| [m^3] of a closed triangle mesh (divergence theorem)."""
    v = np.asarray(vertices, dtype=float)
    t = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    if len(t) == 0:
        return 0.0
    c = v.mean(axis=0)
    a, b, d = v[t[:, 0]] - c, v[t[:, 1]] - c, v[t[:, 2]] - c
    return float(abs(np.einsum("ij,ij->i", a, np.cross(b, d)).sum()) / 6.0)


def _triangulate(poly) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 2) of a polygon's exterior and triangles (F, 3) indexing them (CCW)."""
    import shapely
    from scipy.spatial import cKDTree

    xy = np.asarray(poly.exterior.coords, dtype=float)[:-1]
    tris = shapely.get_parts(shapely.constrained_delaunay_triangles(poly))
    if len(tris) == 0:
        return xy, np.zeros((0, 3), dtype=np.int64)
    corners = np.stack([np.asarray(shapely.get_coordinates(t))[:3] for t in tris])
    _, f = cKDTree(xy).query(corners.reshape(-1, 2))
    f = f.reshape(-1, 3).astype(np.int64)
    a, b, c = xy[f[:, 0]], xy[f[:, 1]], xy[f[:, 2]]
    cross = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    f[cross < 0] = f[cross < 0][:, [0, 2, 1]]
    return xy, f[cross != 0]


def _polygon_mesh(poly, centroid, e1, e2, e3, lo: float, hi: float, flat: bool) -> tuple[np.ndarray, np.ndarray]:
    xy, f = _triangulate(poly)
    base = centroid + xy[:, :1] * e1 + xy[:, 1:2] * e2
    if flat:
        return base + 0.5 * (lo + hi) * e3, f
    n = len(xy)
    verts = np.concatenate([base + lo * e3, base + hi * e3])
    i = np.arange(n)
    j = (i + 1) % n
    side = np.concatenate([np.stack([i, j, j + n], 1), np.stack([i, j + n, i + n], 1)])
    tris = np.concatenate([f[:, [0, 2, 1]], f + n, side])
    return verts, tris


def hull_of_points(points: np.ndarray, concave: bool = False, concave_ratio: float = 0.3,
                   planar_tol_m: float = 1e-3) -> Hull | None:
    """The hull of one cluster (see the module docstring for the cases).

    Parameters
    ----------
    points : (N, 3) float
        Finite points [m].
    concave : bool
        Concave hull in the best-fit plane, extruded along its normal, instead of the convex hull.
    concave_ratio : float
        shapely ``concave_hull`` ratio in (0, 1].
    planar_tol_m : float
        Spread [m] below which a principal direction counts as flat.

    Returns
    -------
    Hull or None
        None for an empty input.
    """
    import shapely
    from shapely.geometry import MultiPoint, Polygon

    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must be (N, 3); got {p.shape}")
    p = p[np.all(np.isfinite(p), axis=1)]
    n = len(p)
    if n == 0:
        return None
    c = p.mean(axis=0)
    x = p - c
    w, v = np.linalg.eigh(x.T @ x / n)  # principal axes from the 3 x 3 scatter matrix (O(N) memory)
    s = np.sqrt(np.maximum(w[::-1], 0.0))
    e1, e2, e3 = v[:, 2], v[:, 1], v[:, 0]
    if s[0] <= planar_tol_m:
        return Hull(c[None].copy(), np.zeros((0, 3), dtype=np.int64), "point", 0.0, 0.0, n)
    if s[1] <= planar_tol_m:
        t = x @ e1
        w = 0.5 * planar_tol_m
        perp = np.cross(e1, [0.0, 0.0, 1.0])
        perp = perp / np.linalg.norm(perp) if np.linalg.norm(perp) > 1e-9 else e2
        v = np.stack([c + t.min() * e1 - w * perp, c + t.max() * e1 - w * perp,
                      c + t.max() * e1 + w * perp, c + t.min() * e1 + w * perp])
        tri = np.array([[0, 1, 2], [0, 2, 3]])
        return Hull(v, tri, "linear", 0.0, float(triangle_areas(v, tri).sum()), n)
    q = np.column_stack([x @ e1, x @ e2])
    h3 = x @ e3
    flat = s[2] <= planar_tol_m
    if concave:
        poly = shapely.concave_hull(MultiPoint(q), ratio=float(concave_ratio))
        if not isinstance(poly, Polygon) or poly.area <= 0:
            poly = MultiPoint(q).convex_hull
        poly = shapely.geometry.polygon.orient(poly, 1.0)
        v, tri = _polygon_mesh(poly, c, e1, e2, e3, float(h3.min()), float(h3.max()), flat)
        vol = 0.0 if flat else float(poly.area * (h3.max() - h3.min()))
        area = float(poly.area) if flat else float(triangle_areas(v, tri).sum())
        return Hull(v, tri, "concave", vol, area, n)
    if not flat and n >= 4:
        try:
            import open3d as o3d

            pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
            mesh, _ = pcd.compute_convex_hull(joggle_inputs=False)
            v = np.asarray(mesh.vertices, dtype=np.float64)
            tri = np.asarray(mesh.triangles, dtype=np.int64)
            if len(tri) >= 4:
                return Hull(v, tri, "3d", mesh_volume(v, tri), float(triangle_areas(v, tri).sum()), n)
        except RuntimeError as e:  # Qhull precision errors on nearly flat input
            log.debug("Qhull failed (%s); using the planar hull", e)
    poly = shapely.geometry.polygon.orient(MultiPoint(q).convex_hull, 1.0)
    if not isinstance(poly, Polygon):
        poly = MultiPoint(q).convex_hull.buffer(0.5 * planar_tol_m)
    v, tri = _polygon_mesh(poly, c, e1, e2, e3, float(h3.min()), float(h3.max()), True)
    return Hull(v, tri, "planar", 0.0, float(poly.area), n)


def cluster_hulls(points: np.ndarray, labels: np.ndarray, n_clusters: int | None = None, **kwargs) -> list[Hull | None]:
    """One hull per cluster label 0..C-1 (None for a cluster without finite points).

    Parameters
    ----------
    points : (N, 3) float
    labels : (N,) int
        Cluster labels, -1 noise.
    n_clusters : int, optional
        C (default ``labels.max() + 1``).
    **kwargs
        Passed to :func:`hull_of_points`.
    """
    p = np.asarray(points, dtype=np.float64)
    lab = np.asarray(labels, dtype=np.int64)
    if lab.shape != (len(p),):
        raise ValueError(f"labels must be ({len(p)},); got {lab.shape}")
    c = int(n_clusters if n_clusters is not None else (lab.max() + 1 if lab.size else 0))
    if c == 0:
        return []
    order = np.argsort(lab, kind="stable")
    bounds = np.searchsorted(lab[order], np.arange(c + 1))
    return [hull_of_points(p[order[bounds[k]:bounds[k + 1]]], **kwargs) for k in range(c)]
