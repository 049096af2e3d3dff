"""Planar facets: coplanar, edge-adjacent triangles of one object grouped into one reflector.

A wall cut into many triangles must reflect once, never zero times (a reflection point on an
internal edge) nor twice (the point lies in two triangles). The image method therefore works on
facets, not triangles: every object's triangles are grouped by union-find over shared edges whose
two triangles lie in the same plane (normals within ``angle_tol_rad``, the far vertex within
``dist_tol_m`` of the other triangle's plane). Vertices are welded (positions equal to
``weld_tol_m``) first, so meshes with duplicated vertices group correctly. In open objects,
coplanar neighbours group whatever their winding (such meshes are often wound inconsistently);
the facet takes the orientation of its first triangle.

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

from ..jit import jit_enabled, njit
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
    basis_u, basis_v : (K, 3) float64
        Orthonormal in-plane axes; ``(basis_u, basis_v, normal)`` is right-handed. In-plane
        coordinates of a point are ``(p . basis_u, p . basis_v)``.
    edge_a, edge_b, edge_c : (K, M) float64
        Hull edge lines in plane coordinates: inside iff ``a u + b v >= c`` for every edge (unit
        ``(a, b)``; padded edges always pass).
    bbox : (K, 4) float64
        In-plane bounding box ``(umin, umax, vmin, vmax)`` [m].
    rect : (K,) bool
        Facet is exactly its bounding box (rectangle): the box test is the whole in-facet test.
    object_convex : (n_objects,) bool
        Object is closed, has outward normals and is convex (every vertex on the inner side of every
        facet plane): a valid occluder for shadow tests.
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
    basis_u: np.ndarray
    basis_v: np.ndarray
    edge_a: np.ndarray
    edge_b: np.ndarray
    edge_c: np.ndarray
    bbox: np.ndarray
    rect: np.ndarray
    object_convex: np.ndarray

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
        u = np.einsum("ij,ij->i", points, self.basis_u[facet])
        v = np.einsum("ij,ij->i", points, self.basis_v[facet])
        return self.contains_uv(u, v, facet, tol_m)

    def contains_uv(self, u: np.ndarray, v: np.ndarray, facet: np.ndarray, tol_m: float = 1e-9) -> np.ndarray:
        """Like :meth:`contains` for in-plane coordinates ``u, v`` (N,) [m] (see ``basis_u``, ``basis_v``)."""
        facet = np.asarray(facet, dtype=np.int64).reshape(-1)
        u, v = np.asarray(u, dtype=np.float64).reshape(-1), np.asarray(v, dtype=np.float64).reshape(-1)
        if not len(u) == len(v) == len(facet):
            raise ValueError(f"u, v and facet must have one length; got {len(u)}, {len(v)}, {len(facet)}")
        if len(facet) and (facet.min() < 0 or facet.max() >= len(self)):
            raise ValueError(f"facet ids must be in [0, {len(self)}); got {facet.min()} .. {facet.max()}")
        if jit_enabled() and len(facet):  # the same tests compiled, each facet's own edges only
            c = np.ascontiguousarray
            inside, tri = _in_hulls_kernel(c(u, dtype=np.float64), c(v, dtype=np.float64), c(facet), self.bbox,
                                           self.rect, self.convex, self.edge_a, self.edge_b, self.edge_c,
                                           self.hull_count, float(tol_m))
            todo = np.flatnonzero(tri)
        else:
            bb = self.bbox[facet]
            inside = ((u >= bb[:, 0] - tol_m) & (u <= bb[:, 1] + tol_m) & (v >= bb[:, 2] - tol_m)
                      & (v <= bb[:, 3] + tol_m))
            todo = np.flatnonzero(inside & ~self.rect[facet])
            if len(todo) == 0:
                return inside
            f = facet[todo]
            ok = np.all(self.edge_a[f] * u[todo, None] + self.edge_b[f] * v[todo, None] >= self.edge_c[f] - tol_m,
                        axis=1)
            inside[todo] = ok
            todo = todo[ok & ~self.convex[f]]
        if len(todo):  # non-convex facets: the exact test on their triangles
            f = facet[todo]
            p = (self.basis_u[f] * u[todo, None] + self.basis_v[f] * v[todo, None]
                 + self.normal[f] * self.offset[f, None])
            inside[todo] = self._in_triangles(p, f, tol_m)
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
        # orient the test like each triangle's winding (open objects may mix windings in one facet)
        n = n * np.sign(np.einsum("ij,ij->i", np.cross(b - a, c - a), n))[:, None]
        p = points[owner]
        ok = np.ones(len(owner), dtype=bool)
        for u, v in ((a, b), (b, c), (c, a)):
            e = v - u
            # seen along the (re-oriented) normal, the triangle's interior is on the left of each edge
            ok &= np.einsum("ij,ij->i", np.cross(e, p - u), n) >= -tol_m * np.linalg.norm(e, axis=1)
        out = np.zeros(len(points), dtype=bool)
        np.logical_or.at(out, owner, ok)
        return out


@njit
def _in_hulls_kernel(u: np.ndarray, v: np.ndarray, facet: np.ndarray, bbox: np.ndarray, rect: np.ndarray,
                     convex: np.ndarray, ea: np.ndarray, eb: np.ndarray, ec: np.ndarray, hull_count: np.ndarray,
                     tol: float):
    """Compiled box and hull-edge tests of :meth:`Facets.contains_uv` (the same formulas): inside (N,) and whether the
    point still needs the exact triangle test of a non-convex facet (N,). Of the padded edge lines only the real ones
    are tested: edges ``0 .. hull_count - 2`` and the closing edge, stored last (the padding between joins a repeated
    vertex to itself and always passes)."""
    n = u.shape[0]
    m = ea.shape[1]
    inside = np.zeros(n, np.bool_)
    tri = np.zeros(n, np.bool_)
    for i in range(n):
        f = facet[i]
        if not (u[i] >= bbox[f, 0] - tol and u[i] <= bbox[f, 1] + tol and v[i] >= bbox[f, 2] - tol
                and v[i] <= bbox[f, 3] + tol):
            continue
        if rect[f]:
            inside[i] = True
            continue
        ok = True
        for j in range(hull_count[f]):
            e = j if j < hull_count[f] - 1 else m - 1
            if not (ea[f, e] * u[i] + eb[f, e] * v[i] >= ec[f, e] - tol):
                ok = False
                break
        if not ok:
            continue
        if convex[f]:
            inside[i] = True
        else:
            tri[i] = True
    return inside, tri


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


def _closed_per_owner(wf: np.ndarray, owner: np.ndarray, n_owner: int) -> np.ndarray:
    """(n_owner,) bool: every directed welded edge of the owner's triangles is used once and once reversed."""
    closed = np.zeros(n_owner, dtype=bool)
    if len(wf) == 0:
        return closed
    d = np.concatenate([wf[:, [0, 1]], wf[:, [1, 2]], wf[:, [2, 0]]])
    o = np.tile(owner, 3)
    keep = d[:, 0] != d[:, 1]
    d, o = d[keep], o[keep]
    nv = int(wf.max()) + 1
    fwd = (o * nv + d[:, 0]) * nv + d[:, 1]
    rev = (o * nv + d[:, 1]) * nv + d[:, 0]
    fs = np.sort(fwd)
    dup = np.zeros(len(fs), dtype=bool)
    dup[1:] = fs[1:] == fs[:-1]
    bad_owner = np.zeros(n_owner, dtype=bool)
    bad_owner[(fs[dup] // (nv * nv)).astype(np.int64)] = True  # a directed edge used twice
    pos = np.clip(np.searchsorted(fs, rev), 0, len(fs) - 1)
    bad_owner[o[fs[pos] != rev]] = True  # an edge without its reverse (a border)
    has = np.bincount(o, minlength=n_owner) > 0
    return has & ~bad_owner


def object_is_closed(mesh: TriMesh, weld_tol_m: float = 1e-6) -> bool:
    """Whether a mesh is closed and consistently oriented (every welded edge used once each way)."""
    wf = _weld(mesh.vertices, weld_tol_m)[mesh.triangles]
    return bool(_closed_per_owner(wf, np.zeros(len(wf), dtype=np.int64), 1)[0])


def _hull_indices(p: np.ndarray) -> np.ndarray:
    """Counter-clockwise convex-hull vertex indices of 2D points (Qhull; monotone chain as a fallback)."""
    if len(p) > 8:
        try:
            from scipy.spatial import ConvexHull, QhullError

            return ConvexHull(p).vertices.astype(np.int64)  # 2D: counter-clockwise, extreme points only
        except (QhullError, ValueError):
            pass
    return _hull_2d(p)


def _hull_2d(p: np.ndarray) -> np.ndarray:
    """Indices of the convex hull of 2D points, counter-clockwise (Andrew's monotone chain)."""
    order = np.lexsort((p[:, 1], p[:, 0]))
    pts = p[order]

    scale = float(np.ptp(pts, axis=0).max()) if len(pts) else 0.0
    tol = 1e-12 * scale * scale  # drop (nearly) collinear points

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list[int] = []
    for i in range(len(pts)):
        while len(lower) >= 2 and cross(pts[lower[-2]], pts[lower[-1]], pts[i]) <= tol:
            lower.pop()
        lower.append(i)
    upper: list[int] = []
    for i in range(len(pts) - 1, -1, -1):
        while len(upper) >= 2 and cross(pts[upper[-2]], pts[upper[-1]], pts[i]) <= tol:
            upper.pop()
        upper.append(i)
    return order[np.array(lower[:-1] + upper[:-1], dtype=np.int64)]


def _coplanar_groups(v: np.ndarray, f: np.ndarray, owner: np.ndarray, tn: np.ndarray, wf: np.ndarray,
                     closed: np.ndarray, angle_tol_rad: float, dist_tol_m: float) -> np.ndarray:
    """(T,) facet id of each triangle: union-find over shared welded edges of coplanar neighbours of one object,
    numbered in order of each facet's first triangle (stable ids)."""
    nt = len(f)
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
    dot = np.einsum("ij,ij->i", tn[a], tn[b])
    # same orientation, or (open objects only, whose triangles may be wound either way) opposite orientation
    open_obj = ~closed
    coplanar = (dot >= cos_tol) | ((dot <= -cos_tol) & open_obj[owner[a]])
    da = np.abs(np.einsum("ij,ij->i", tn[a], v[third[1:][same]] - v[f[a, 0]]))
    db = np.abs(np.einsum("ij,ij->i", tn[b], v[third[:-1][same]] - v[f[b, 0]]))
    coplanar &= (da <= dist_tol_m) & (db <= dist_tol_m)
    a, b = a[coplanar], b[coplanar]
    g = coo_matrix((np.ones(len(a)), (a, b)), shape=(nt, nt))
    _, label = connected_components(g, directed=False)
    _, first = np.unique(label, return_index=True)
    rank = np.empty(len(first), dtype=np.int64)
    rank[np.argsort(first)] = np.arange(len(first))
    return rank[label].astype(np.int64)


def _facet_planes(v: np.ndarray, f: np.ndarray, raw: np.ndarray, tri_area2: np.ndarray, tri_facet: np.ndarray,
                  order: np.ndarray, indptr: np.ndarray, counts: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit normal (k, 3), offset (k,) [m] and area (k,) [m^2] of each facet."""
    k = len(counts)
    # orient every triangle like its facet's first triangle (flips only happen in open objects)
    ref = raw[order[indptr[:-1]]]
    flip = np.einsum("ij,ij->i", raw, ref[tri_facet]) < 0
    nsum = np.zeros((k, 3))
    np.add.at(nsum, tri_facet, np.where(flip[:, None], -raw, raw))
    normal = nsum / np.linalg.norm(nsum, axis=1, keepdims=True)
    area = np.bincount(tri_facet, weights=0.5 * tri_area2, minlength=k)
    # offset: mean over the facet's triangle vertices
    vd = np.einsum("tij,tj->ti", v[f], normal[tri_facet]).mean(axis=1)
    offset = np.bincount(tri_facet, weights=vd, minlength=k) / counts
    return normal, offset, area


def _facet_axes(v: np.ndarray, f: np.ndarray, order: np.ndarray, indptr: np.ndarray, normal: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """In-plane unit axes (k, 3): ``basis_u`` along the shortest edge of each facet's first triangle (rectangles
    align with it), ``basis_v = normal x basis_u``."""
    k = len(normal)
    t0 = f[order[indptr[:-1]]]
    te = np.stack([v[t0[:, 1]] - v[t0[:, 0]], v[t0[:, 2]] - v[t0[:, 1]], v[t0[:, 0]] - v[t0[:, 2]]], axis=1)
    e0 = te[np.arange(k), np.argmin(np.linalg.norm(te, axis=2), axis=1)]  # shortest edge: a rectangle's side
    e0 -= np.einsum("ij,ij->i", e0, normal)[:, None] * normal
    bu = e0 / np.linalg.norm(e0, axis=1, keepdims=True)
    return bu, np.cross(normal, bu)


def _facet_polygons(v: np.ndarray, f: np.ndarray, tri_facet: np.ndarray, order: np.ndarray, indptr: np.ndarray,
                    counts: np.ndarray, area: np.ndarray, normal: np.ndarray, offset: np.ndarray, bu: np.ndarray,
                    bv: np.ndarray) -> dict[str, np.ndarray]:
    """Each facet's in-plane bounding box, convex hull (padded to a common length), hull edge lines, centre and
    radius, and whether it is a rectangle / convex (see :class:`Facets`)."""
    k = len(counts)
    tv = v[f[order]]  # (T, 3, 3) in facet order
    tf = tri_facet[order]
    tu = np.einsum("tij,tj->ti", tv, bu[tf])
    tw = np.einsum("tij,tj->ti", tv, bv[tf])
    starts = indptr[:-1]
    bbox = np.stack([np.minimum.reduceat(tu.min(axis=1), starts), np.maximum.reduceat(tu.max(axis=1), starts),
                     np.minimum.reduceat(tw.min(axis=1), starts), np.maximum.reduceat(tw.max(axis=1), starts)], 1)
    bb_area = (bbox[:, 1] - bbox[:, 0]) * (bbox[:, 3] - bbox[:, 2])
    rect = (counts > 1) & (np.abs(bb_area - area) <= 1e-9 * np.maximum(area, 1e-12))
    hulls2: list[np.ndarray] = [None] * k  # type: ignore[list-item]
    convex = rect.copy()
    rect_h = bbox[:, [0, 1, 1, 0, 2, 2, 3, 3]].reshape(k, 2, 4).transpose(0, 2, 1)
    for i in np.flatnonzero(rect):
        hulls2[i] = rect_h[i]
    for i in np.flatnonzero(counts == 1):  # one triangle: already counter-clockwise about its normal
        hulls2[i] = np.stack([tu[indptr[i]], tw[indptr[i]]], axis=1)
        convex[i] = True
    for i in np.flatnonzero(~rect & (counts > 1)):
        sl = slice(indptr[i], indptr[i + 1])
        p2 = np.stack([tu[sl].ravel(), tw[sl].ravel()], axis=1)  # duplicates are harmless for the hull
        hp = p2[_hull_indices(p2)]
        hull_area = 0.5 * abs(np.sum(hp[:, 0] * np.roll(hp[:, 1], -1) - np.roll(hp[:, 0], -1) * hp[:, 1]))
        convex[i] = abs(hull_area - area[i]) <= 1e-9 * max(area[i], 1e-12)
        hulls2[i] = hp
    hull_count = np.array([len(h) for h in hulls2], dtype=np.int64)
    m = int(hull_count.max())
    h2 = np.empty((k, m, 2))
    for i, h in enumerate(hulls2):
        h2[i, :len(h)] = h
        h2[i, len(h):] = h[-1]
    hull = (h2[:, :, :1] * bu[:, None, :] + h2[:, :, 1:] * bv[:, None, :] + (offset[:, None] * normal)[:, None, :])
    # edge lines: inward (left) unit normals of the counter-clockwise hull edges
    ed = np.roll(h2, -1, axis=1) - h2
    el = np.linalg.norm(ed, axis=2)
    pad = el <= 1e-12 * (1.0 + np.abs(h2).max(axis=2))
    el = np.where(pad, 1.0, el)
    ea = -ed[:, :, 1] / el
    eb = ed[:, :, 0] / el
    ec = ea * h2[:, :, 0] + eb * h2[:, :, 1]
    ea[pad], eb[pad], ec[pad] = 0.0, 0.0, -np.inf
    valid = np.arange(m)[None, :] < hull_count[:, None]
    c2 = (h2 * valid[:, :, None]).sum(axis=1) / hull_count[:, None]
    center = c2[:, :1] * bu + c2[:, 1:] * bv + offset[:, None] * normal
    radius = np.max(np.linalg.norm(hull - center[:, None, :], axis=2), axis=1)
    return {"bbox": bbox, "rect": rect, "hull": hull, "hull_count": hull_count, "convex": convex, "ea": ea, "eb": eb,
            "ec": ec, "center": center, "radius": radius}


def _convex_objects(meshes: list[TriMesh], v: np.ndarray, f: np.ndarray, owner: np.ndarray, closed: np.ndarray,
                    fobj: np.ndarray, normal: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """(n_objects,) bool: closed objects with positive volume whose every vertex lies on or behind every one of
    their facet planes (within 1e-9 of the scene size)."""
    k = len(normal)
    n_obj = len(meshes)
    vstart = np.concatenate([[0], np.cumsum([len(mm.vertices) for mm in meshes])]).astype(np.int64)
    nv_obj = np.diff(vstart)
    scale = np.ptp(v, axis=0).max() if len(v) else 1.0
    bad = np.zeros(n_obj, dtype=bool)
    # only closed objects can be convex: test their facets, in bounded slices of (facet, vertex) pairs
    fc_ids = np.flatnonzero(closed[fobj])
    fcnt = nv_obj[fobj[fc_ids]]
    ends = np.cumsum(fcnt)
    step = 4_000_000
    s0 = 0
    while s0 < len(fc_ids):
        s1 = max(s0 + 1, int(np.searchsorted(ends, ends[s0] - fcnt[s0] + step, side="right")))
        ids, cnt = fc_ids[s0:s1], fcnt[s0:s1]
        fk = np.repeat(ids, cnt)
        vk = np.repeat(vstart[fobj[ids]], cnt) + (np.arange(len(fk)) - np.repeat(np.cumsum(cnt) - cnt, cnt))
        dist = np.einsum("ij,ij->i", v[vk], normal[fk]) - offset[fk]
        fmax = np.maximum.reduceat(dist, np.concatenate([[0], np.cumsum(cnt)[:-1]])) if len(dist) else dist
        bad[fobj[ids[fmax > 1e-9 * max(scale, 1.0)]]] = True
        s0 = s1
    object_convex = closed & ~bad
    tv6 = np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])) / 6.0
    vols = np.bincount(owner, weights=tv6, minlength=n_obj)
    return object_convex & (vols > 0)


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
    if nt == 0:
        z3 = np.zeros((0, 3))
        z1 = np.zeros((0, 1))
        return Facets(v, f, owner, np.zeros(0, np.int64), np.zeros(0, np.int64), z3, np.zeros(0), np.zeros(0, bool),
                      np.zeros(1, np.int64), np.zeros(0, np.int64), np.zeros((0, 1, 3)), np.zeros(0, np.int64),
                      np.zeros(0, bool), np.zeros(0), z3, np.zeros(0), z3, z3, z1, z1, z1, np.zeros((0, 4)),
                      np.zeros(0, bool), np.zeros(len(meshes), bool))
    raw = merged.raw_normals()
    tri_area2 = np.linalg.norm(raw, axis=1)
    w = _weld(v, weld_tol_m)
    if closed is None:
        closed = _closed_per_owner(w[f], owner, len(meshes))
    closed_arr = np.asarray(closed, dtype=bool)
    tri_facet = _coplanar_groups(v, f, owner, raw / tri_area2[:, None], w[f], closed_arr, angle_tol_rad, dist_tol_m)
    k = int(tri_facet.max()) + 1
    order = np.argsort(tri_facet, kind="stable")
    counts = np.bincount(tri_facet, minlength=k)
    indptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    fobj = owner[order[indptr[:-1]]]
    normal, offset, area = _facet_planes(v, f, raw, tri_area2, tri_facet, order, indptr, counts)
    two_sided = ~closed_arr[fobj]
    bu, bv = _facet_axes(v, f, order, indptr, normal)
    poly = _facet_polygons(v, f, tri_facet, order, indptr, counts, area, normal, offset, bu, bv)
    object_convex = _convex_objects(meshes, v, f, owner, closed_arr, fobj, normal, offset)
    log.debug("facets: %d triangles -> %d facets (%d non-convex)", nt, k, int((~poly["convex"]).sum()))
    return Facets(v, f, owner, tri_facet, fobj, normal, offset, two_sided, indptr, order.astype(np.int64),
                  poly["hull"], poly["hull_count"], poly["convex"], area, poly["center"], poly["radius"], bu, bv,
                  poly["ea"], poly["eb"], poly["ec"], poly["bbox"], poly["rect"], object_convex)


def scene_facets(scene, **kwargs) -> Facets:
    """Facets of every object of a :class:`radiomap.Scene` (object order)."""
    return build_facets([o.mesh for o in scene.objects], **kwargs)


__all__ += ["scene_facets"]
