"""Planar facets: coplanar, edge-adjacent triangles of one object grouped into one reflector.

A wall cut into many triangles must reflect once, never zero times (a reflection point on an
internal edge) nor twice (the point lies in two triangles). The image method therefore works on
facets, not triangles: every object's triangles are grouped by union-find over shared edges whose
two triangles lie in the same plane (normals within ``angle_tol_rad``, the far vertex within
``dist_tol_m`` of the other triangle's plane). Vertices are welded (positions equal to
``weld_tol_m``) first, so meshes with duplicated vertices group correctly.

Each facet keeps its unit normal ``n`` and offset ``d`` (plane ``n . x = d``, world frame), its
triangles, the convex hull of its vertices in its plane (counter-clockwise about ``n``), and whether
the facet is convex (hull area equal to the facet area): the in-facet test is the hull test for
convex facets and the exact union-of-triangles test otherwise.

An object is *closed* when every welded edge is used by exactly two of its triangles with opposite
orientations; the facets of closed objects reflect only on their normal side (outside of a building
with outward normals, inside of a room with inward normals), the facets of open objects (thin walls,
ground) on both sides.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from .mesh import TriMesh, merge_meshes

__all__ = ["Facets", "build_facets", "object_is_closed", "signed_volume"]

log = logging.getLogger(__name__)


@dataclass
class Facets:
    """Planar facets of a scene (see the module docstring).

    Attributes
    ----------
    vertices : (V, 3) float64
        Merged scene vertices [m], world frame.
    triangles : (T, 3) int64
        Merged scene triangles (object order, as :meth:`radiomap.Scene.merged_mesh`).
    tri_object : (T,) int64
        Object index of each triangle.
    tri_facet : (T,) int64
        Facet id of each triangle.
    object : (K,) int64
        Object index of each facet.
    normal : (K, 3) float64
        Unit facet normals (orientation of the facet's triangles).
    offset : (K,) float64
        Plane offsets: ``normal . x = offset`` on the facet [m].
    two_sided : (K,) bool
        The facet reflects on both sides (facet of an open object).
    tri_indptr, tri_index : (K + 1,), (T,) int64
        CSR list of the triangles of each facet.
    hull : (K, M, 3) float64
        Convex-hull vertices of each facet in its plane, counter-clockwise about the normal, padded by
        repeating the last vertex.
    hull_count : (K,) int64
        Number of hull vertices.
    convex : (K,) bool
        Facet equals its hull (the hull test is exact).
    area : (K,) float64
        Facet area [m^2].
    center, radius : (K, 3), (K,) float64
        Hull-vertex centroid and bounding-sphere radius [m].
    """

    vertices: np.ndarray
    triangles: np.ndarray
    tri_object: np.ndarray
    tri_facet: np.ndarray
    object: np.ndarray
    normal: np.ndarray
    offset: np.ndarray
    two_sided: np.ndarray
    tri_indptr: np.ndarray
    tri_index: np.ndarray
    hull: np.ndarray
    hull_count: np.ndarray
    convex: np.ndarray
    area: np.ndarray
    center: np.ndarray
    radius: np.ndarray

    def __len__(self) -> int:
        return int(len(self.offset))

    @property
    def n_triangles(self) -> int:
        return int(len(self.triangles))

    def contains(self, points: np.ndarray, facet: np.ndarray, tol_m: float = 1e-9) -> np.ndarray:
        """Whether each point lies inside its facet's polygon (boundary included).

        Parameters
        ----------
        points : (N, 3) float64
            Points [m] assumed to lie in the facet's plane (only their in-plane position is used).
        facet : (N,) int64
            Facet id per point.
        tol_m : float
            Distance [m] by which a point may lie outside the polygon and still count as inside.

        Returns
        -------
        (N,) bool
        """
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        facet = np.asarray(facet, dtype=np.int64).reshape(-1)
        if len(points) != len(facet):
            raise ValueError(f"points and facet must have the same length; got {len(points)} and {len(facet)}")
        if len(points) == 0:
            return np.zeros(0, dtype=bool)
        h = self.hull[facet]  # (N, M, 3)
        e = np.roll(h, -1, axis=1) - h  # hull edges; padded ones are zero
        n = self.normal[facet]
        # ((b - a) x (p - a)) . n >= -tol |b - a|  for every edge
        c = np.einsum("nmk,nk->nm", np.cross(e, points[:, None, :] - h), n)
        inside = np.all(c >= -tol_m * np.linalg.norm(e, axis=2), axis=1)
        todo = np.flatnonzero(inside & ~self.convex[facet])
        if len(todo):
            inside[todo] = self._in_triangles(points[todo], facet[todo], tol_m)
        return inside

    def _in_triangles(self, points: np.ndarray, facet: np.ndarray, tol_m: float) -> np.ndarray:
        """Exact test against each facet's triangles (union), vectorised over (point, triangle) pairs."""
        cnt = self.tri_indptr[facet + 1] - self.tri_indptr[facet]
        owner = np.repeat(np.arange(len(points)), cnt)
        start = np.repeat(self.tri_indptr[facet], cnt)
        local = np.arange(len(owner)) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        tri = self.tri_index[start + local]
        a, b, c = (self.vertices[self.triangles[tri, k]] for k in range(3))
        n = self.normal[facet[owner]]
        p = points[owner]
        ok = np.ones(len(owner), dtype=bool)
        for u, v in ((a, b), (b, c), (c, a)):
            e = v - u
            # triangles of a facet are oriented like its normal, so the interior is on the left
            ok &= np.einsum("ij,ij->i", np.cross(e, p - u), n) >= -tol_m * np.linalg.norm(e, axis=1)
        out = np.zeros(len(points), dtype=bool)
        np.logical_or.at(out, owner, ok)
        return out


def _weld(vertices: np.ndarray, tol: float) -> np.ndarray:
    """(V,) welded vertex id (positions rounded to ``tol``)."""
    if len(vertices) == 0:
        return np.zeros(0, dtype=np.int64)
    q = np.round(vertices / tol).astype(np.int64)
    _, inv = np.unique(q, axis=0, return_inverse=True)
    return inv.reshape(-1)


def signed_volume(mesh: TriMesh) -> float:
    """Signed volume [m^3] enclosed by a mesh (> 0 for outward normals of a closed mesh)."""
    a, b, c = (mesh.vertices[mesh.triangles[:, k]] for k in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def object_is_closed(mesh: TriMesh, weld_tol_m: float = 1e-6) -> bool:
    """Whether a mesh is closed and consistently oriented (every welded edge used once each way)."""
    w = _weld(mesh.vertices, weld_tol_m)
    f = w[mesh.triangles]
    d = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    d = d[d[:, 0] != d[:, 1]]
    if len(d) == 0:
        return False
    fwd = np.unique(d, axis=0, return_counts=True)
    if np.any(fwd[1] != 1):
        return False
    rev = np.unique(d[:, ::-1], axis=0)
    return bool(len(rev) == len(fwd[0]) and np.array_equal(rev, fwd[0]))


def _hull_2d(p: np.ndarray) -> np.ndarray:
    """Indices of the convex hull of 2D points, counter-clockwise (Andrew's monotone chain)."""
    order = np.lexsort((p[:, 1], p[:, 0]))
    pts = p[order]

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list[int] = []
    for i in range(len(pts)):
        while len(lower) >= 2 and cross(pts[lower[-2]], pts[lower[-1]], pts[i]) <= 0:
            lower.pop()
        lower.append(i)
    upper: list[int] = []
    for i in range(len(pts) - 1, -1, -1):
        while len(upper) >= 2 and cross(pts[upper[-2]], pts[upper[-1]], pts[i]) <= 0:
            upper.pop()
        upper.append(i)
    return order[np.array(lower[:-1] + upper[:-1], dtype=np.int64)]


def _plane_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (K, 3) spanning the planes with normals n (K, 3), right-handed with n."""
    ref = np.where(np.abs(n[:, 2:3]) < 0.9, np.array([[0.0, 0.0, 1.0]]), np.array([[1.0, 0.0, 0.0]]))
    u = np.cross(ref, n)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return u, np.cross(n, u)


def build_facets(meshes: list[TriMesh], angle_tol_rad: float = 1e-6, dist_tol_m: float = 1e-6,
                 weld_tol_m: float = 1e-6, closed: list[bool] | None = None) -> Facets:
    """Group the triangles of each mesh into planar facets.

    Parameters
    ----------
    meshes : list of TriMesh
        One mesh per scene object (world frame, metres).
    angle_tol_rad : float
        Largest angle between the normals of two adjacent triangles of one facet [rad].
    dist_tol_m : float
        Largest distance of a triangle's far vertex from its neighbour's plane [m].
    weld_tol_m : float
        Vertices closer than this (on a grid) are one vertex when finding shared edges [m].
    closed : list of bool, optional
        Per object, whether it is closed (default: :func:`object_is_closed`).

    Returns
    -------
    Facets
    """
    merged, owner = merge_meshes(list(meshes))
    v, f = merged.vertices, merged.triangles
    nt = len(f)
    if closed is None:
        closed = [object_is_closed(m, weld_tol_m) for m in meshes]
    if nt == 0:
        z3 = np.zeros((0, 3))
        return Facets(v, f, owner, np.zeros(0, np.int64), np.zeros(0, np.int64), z3, np.zeros(0), np.zeros(0, bool),
                      np.zeros(1, np.int64), np.zeros(0, np.int64), np.zeros((0, 1, 3)), np.zeros(0, np.int64),
                      np.zeros(0, bool), np.zeros(0), z3, np.zeros(0))
    raw = merged.raw_normals()
    tri_area2 = np.linalg.norm(raw, axis=1)
    tn = raw / tri_area2[:, None]
    w = _weld(v, weld_tol_m)
    wf = w[f]
    # undirected edges with their triangle and the triangle's third vertex
    e = np.concatenate([wf[:, [0, 1]], wf[:, [1, 2]], wf[:, [2, 0]]])
    third = np.concatenate([f[:, 2], f[:, 0], f[:, 1]])
    tri = np.tile(np.arange(nt), 3)
    e.sort(axis=1)
    key = np.lexsort((owner[tri], e[:, 1], e[:, 0]))
    e, tri, third = e[key], tri[key], third[key]
    same = np.all(e[1:] == e[:-1], axis=1) & (owner[tri[1:]] == owner[tri[:-1]])
    a, b = tri[:-1][same], tri[1:][same]
    cos_tol = np.cos(angle_tol_rad)
    coplanar = np.einsum("ij,ij->i", tn[a], tn[b]) >= cos_tol
    da = np.abs(np.einsum("ij,ij->i", tn[a], v[third[1:][same]] - v[f[a, 0]]))
    db = np.abs(np.einsum("ij,ij->i", tn[b], v[third[:-1][same]] - v[f[b, 0]]))
    coplanar &= (da <= dist_tol_m) & (db <= dist_tol_m)
    a, b = a[coplanar], b[coplanar]
    g = coo_matrix((np.ones(len(a)), (a, b)), shape=(nt, nt))
    _, label = connected_components(g, directed=False)
    # renumber facets in order of their first triangle (stable ids)
    _, first = np.unique(label, return_index=True)
    rank = np.empty(len(first), dtype=np.int64)
    rank[np.argsort(first)] = np.arange(len(first))
    tri_facet = rank[label].astype(np.int64)
    k = int(tri_facet.max()) + 1
    order = np.argsort(tri_facet, kind="stable")
    counts = np.bincount(tri_facet, minlength=k)
    indptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    fobj = owner[order[indptr[:-1]]]
    nsum = np.zeros((k, 3))
    np.add.at(nsum, tri_facet, raw)
    normal = nsum / np.linalg.norm(nsum, axis=1, keepdims=True)
    area = np.bincount(tri_facet, weights=0.5 * tri_area2, minlength=k)
    # offset: mean over the facet's triangle vertices
    vd = np.einsum("tij,tj->ti", v[f], normal[tri_facet]).mean(axis=1)
    offset = np.bincount(tri_facet, weights=vd, minlength=k) / counts
    two_sided = ~np.asarray(closed, dtype=bool)[fobj]

    # convex hulls in each facet's plane
    bu, bv = _plane_basis(normal)
    hulls: list[np.ndarray] = [None] * k  # type: ignore[list-item]
    convex = np.zeros(k, dtype=bool)
    single = np.flatnonzero(counts == 1)
    for i in single:  # cheap path: one triangle (already counter-clockwise about its normal)
        hulls[i] = v[f[order[indptr[i]]]]
    convex[single] = True
    for i in np.flatnonzero(counts > 1):
        tris = f[order[indptr[i]:indptr[i + 1]]]
        vid = np.unique(tris)
        p3 = v[vid]
        p2 = np.stack([p3 @ bu[i], p3 @ bv[i]], axis=1)
        h = _hull_2d(p2)
        hp = p2[h]
        hull_area = 0.5 * abs(np.sum(hp[:, 0] * np.roll(hp[:, 1], -1) - np.roll(hp[:, 0], -1) * hp[:, 1]))
        convex[i] = abs(hull_area - area[i]) <= 1e-9 * max(area[i], 1e-12) + 1e-12
        hulls[i] = p3[h]
    m = max(len(h) for h in hulls)
    hull = np.empty((k, m, 3))
    hull_count = np.array([len(h) for h in hulls], dtype=np.int64)
    for i, h in enumerate(hulls):
        hull[i, :len(h)] = h
        hull[i, len(h):] = h[-1]
    # project hull onto the plane exactly (removes the tolerance-level out-of-plane noise)
    hull -= (np.einsum("kmj,kj->km", hull, normal) - offset[:, None])[:, :, None] * normal[:, None, :]
    center = np.array([h.mean(axis=0) for h in hulls]).reshape(k, 3)
    radius = np.max(np.linalg.norm(hull - center[:, None, :], axis=2), axis=1)
    log.debug("facets: %d triangles -> %d facets (%d non-convex)", nt, k, int((~convex).sum()))
    return Facets(v, f, owner, tri_facet, fobj, normal, offset, two_sided, indptr, order.astype(np.int64), hull,
                  hull_count, convex, area, center, radius)


def scene_facets(scene, **kwargs) -> Facets:
    """Facets of every object of a :class:`radiomap.Scene` (object order)."""
    return build_facets([o.mesh for o in scene.objects], **kwargs)


__all__ += ["scene_facets"]
