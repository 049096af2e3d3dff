"""Footprint polygons of planar map elements, in their plane's (u, v) coordinates, and their meshes.

* :func:`element_polygon`: the closing of discs around an element's in-plane points (gaps narrower than
  twice the radius filled, the outline a margin outside the outermost points, concave shapes kept), or
  their convex hull;
* :func:`closing_polygon`: the same closing on a raster, linear in the points, for large elements;
* :func:`polygon_mesh`: a (Multi)Polygon with holes triangulated (constrained Delaunay) and placed in a
  plane;
* :class:`LazyPolygon`: the arguments of an element polygon, built when first read.
"""
from __future__ import annotations

import numpy as np

from ..jit import jit_enabled, njit

__all__ = ["element_polygon", "closing_polygon", "polygon_mesh", "LazyPolygon"]


def element_polygon(uv: np.ndarray, method: str = "buffer", radius_m: float = 1.5, margin_m: float = 0.25,
                    exact_max_points: int = 200):
    """Footprint polygon of in-plane points (see the module docstring).

    Parameters
    ----------
    uv : (M, 2) float64
        In-plane coordinates [m].
    method : str
        ``"buffer"`` (closing of discs) or ``"convex"``.
    radius_m, margin_m : float
        ``"buffer"``: disc radius and the final margin outside the outermost points [m].
    exact_max_points : int
        ``"buffer"`` with more distinct points than this (or more than 4x as many points): the raster closing (:func:`closing_polygon`,
        linear in the points, outline within one cell of ``radius_m / 5``); else the exact union of discs.

    Returns
    -------
    shapely Polygon or MultiPolygon (never empty for M >= 1)
    """
    from shapely.geometry import MultiPoint, Polygon

    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    if len(uv) == 0:
        return Polygon()
    if method == "convex":
        poly = MultiPoint(uv).convex_hull
        if poly.geom_type != "Polygon" or poly.area <= 0:
            poly = poly.buffer(max(margin_m, 1e-3), quad_segs=2)
        return poly
    if method != "buffer":
        raise ValueError(f"polygon method must be 'buffer' or 'convex'; got {method!r}")
    if len(uv) > 4 * exact_max_points:  # no row-unique of a large set (a lexicographic sort: seconds at 1e6)
        return closing_polygon(uv, float(radius_m), float(margin_m))
    uv = np.unique(uv, axis=0)
    if len(uv) > exact_max_points:
        return closing_polygon(uv, float(radius_m), float(margin_m))
    import shapely

    r = float(radius_m)
    # few points: the exact closing (a cascaded union of discs; shapely's MultiPoint.buffer unions one by one)
    discs = shapely.buffer(shapely.points(uv), r, quad_segs=4)
    poly = shapely.union_all(discs).buffer(-(r - float(margin_m)), quad_segs=4)
    if poly.is_empty:
        poly = MultiPoint(uv).buffer(max(margin_m, 1e-3), quad_segs=2)
    return poly.simplify(0.05 * r, preserve_topology=True)


class LazyPolygon:
    """The arguments of :func:`element_polygon` for a :class:`~.planes.MapElement` polygon built when first read.

    Parameters
    ----------
    uv : (M, 2) float64
        In-plane coordinates [m].
    method, radius_m, margin_m
        As :func:`element_polygon`.
    """

    __slots__ = ("uv", "method", "radius_m", "margin_m")

    def __init__(self, uv: np.ndarray, method: str, radius_m: float, margin_m: float) -> None:
        self.uv, self.method, self.radius_m, self.margin_m = uv, method, radius_m, margin_m

    def build(self):
        """The shapely (Multi)Polygon."""
        return element_polygon(self.uv, self.method, self.radius_m, self.margin_m)


@njit
def _dilate_kernel(uv, ij, lo, h, pad_c, bound, n0, n1):
    """numba twin of the KD-tree dilation in :func:`closing_polygon`: the (n0, n1) bool cells whose centre
    ``lo + (index - pad_c + 0.5) h`` lies strictly within ``bound`` of a point, by the KD-tree's test
    (squared distance ``dx * dx + dy * dy < bound * bound``, summed in that order)."""
    dil = np.zeros((n0, n1), np.bool_)
    b2 = bound * bound
    w = int(np.ceil(bound / h)) + 2
    for k in range(uv.shape[0]):
        x, y = uv[k, 0], uv[k, 1]
        i0, j0 = ij[k, 0], ij[k, 1]
        for i in range(max(i0 - w, 0), min(i0 + w + 1, n0)):
            dx = x - (lo[0] + ((i - pad_c) + 0.5) * h)
            dx2 = dx * dx
            if dx2 >= b2:
                continue
            for j in range(max(j0 - w, 0), min(j0 + w + 1, n1)):
                if dil[i, j]:
                    continue
                dy = y - (lo[1] + ((j - pad_c) + 0.5) * h)
                if dx2 + dy * dy < b2:
                    dil[i, j] = True
    return dil


def closing_polygon(uv: np.ndarray, radius_m: float, margin_m: float, cell_m: float | None = None,
                    max_cells: int = 1_000_000):
    """The closing of discs of ``radius_m`` around (M, 2) points, eroded to ``margin_m`` outside them, on a grid.

    The exact union of M discs costs O(M log M) shapely work with a large constant (seconds for 1e5
    points); on a raster it is linear: a grid of ``cell_m`` cells (default ``radius_m / 6``, coarsened so
    that the grid holds at most ``max_cells`` cells); the dilation keeps the cells whose centre lies within
    ``radius_m`` of a point (KD-tree distances to the points themselves, for the cells a distance transform
    of the marked cells puts near them), a Euclidean distance transform (scipy.ndimage) erodes it by
    ``radius_m - margin_m``; the outline of the cells left is traced by contourpy (the 0.5 level, midway
    between cell centres in and out). It is the exact closing's to within about half a cell, simplified
    to half a cell. Cost: O(M + cells).

    Returns
    -------
    shapely Polygon or MultiPolygon [m] (a disc of ``margin_m`` when the closing leaves no cell)
    """
    import shapely
    from scipy.ndimage import distance_transform_edt
    from scipy.spatial import cKDTree
    from shapely.geometry import MultiPoint

    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    r, m = float(radius_m), float(margin_m)
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    h = r / 6.0 if cell_m is None else float(cell_m)
    pad = r + 2.0 * h
    h = max(h, float(np.sqrt(np.prod(hi - lo + 2 * pad) / max_cells)))
    pad_c = int(np.ceil(pad / h)) + 1
    ij = np.floor((uv - lo) / h).astype(np.int64) + pad_c
    shape = tuple(int(x) for x in ij.max(axis=0) + pad_c + 1)
    # dilation: cells whose centre lies within r of a point (exact distances, not snapped)
    bound = r * (1 + 1e-9)
    if jit_enabled():  # each point marks the cells around it
        dil = _dilate_kernel(uv, ij, lo, h, pad_c, bound, shape[0], shape[1])
    else:  # the cells a distance transform of the marked cells puts near the points, KD-tree distances
        occ = np.zeros(shape, dtype=bool)
        occ[ij[:, 0], ij[:, 1]] = True
        near = np.flatnonzero(distance_transform_edt(~occ) * h <= r + h)
        centres = lo + (np.column_stack(np.unravel_index(near, shape)) - pad_c + 0.5) * h
        dist, _ = cKDTree(uv).query(centres, k=1, distance_upper_bound=bound)
        dil = np.zeros(shape, dtype=bool)
        dil.flat[near[np.isfinite(dist)]] = True
    # erosion by r - m: cells whose centre is farther than that from every cell left out
    closed = distance_transform_edt(dil) * h > (r - m)
    if not closed.any():
        return MultiPoint(uv).buffer(max(m, 1e-3), quad_segs=2)
    # the outline: the 0.5 level of the closed cells (contourpy, matplotlib's contour engine), midway between
    # cell centres in and out, rings with their holes
    import contourpy
    from shapely.geometry import MultiPolygon, Polygon

    gen = contourpy.contour_generator(z=closed.astype(np.float64), fill_type="OuterOffset")
    polys = []
    for xy, off in zip(*gen.filled(0.5, 1.5)):
        ring_uv = np.column_stack([lo[0] + (xy[:, 1] - pad_c + 0.5) * h, lo[1] + (xy[:, 0] - pad_c + 0.5) * h])
        rings = [ring_uv[off[i]:off[i + 1]] for i in range(len(off) - 1)]
        polys.append(Polygon(rings[0], [r_ for r_ in rings[1:] if len(r_) >= 4]))
    poly = polys[0] if len(polys) == 1 else MultiPolygon(polys)
    if not poly.is_valid:
        poly = shapely.make_valid(poly)
    return poly.simplify(0.5 * h, preserve_topology=True)


def polygon_mesh(polygon, element=None, center=None, axes=None) -> tuple[np.ndarray, np.ndarray]:
    """Triangulate a shapely (Multi)Polygon, holes included, and place it in a plane.

    Parameters
    ----------
    polygon : shapely Polygon or MultiPolygon
        In-plane coordinates [m].
    element : MapElement, optional
        Supplies ``center`` and ``axes`` (any object with both); else give them.

    Returns
    -------
    vertices (V, 3) float64 [m], triangles (F, 3) int64 (counter-clockwise about ``e1 x e2``)
    """
    import shapely
    from scipy.spatial import cKDTree

    if element is not None:
        center, axes = element.center, element.axes
    center = np.asarray(center, dtype=np.float64)
    axes = np.asarray(axes, dtype=np.float64)
    vs, fs, off = [], [], 0
    for p in getattr(polygon, "geoms", [polygon]):
        if p.is_empty or p.geom_type != "Polygon" or p.area <= 0:
            continue
        xy = np.concatenate([np.asarray(r.coords)[:-1, :2] for r in [p.exterior, *p.interiors]])
        tris = shapely.get_parts(shapely.constrained_delaunay_triangles(p))
        if len(tris) == 0:
            continue
        corners = shapely.get_coordinates(tris).reshape(len(tris), 4, 2)[:, :3]
        _, f = cKDTree(xy).query(corners.reshape(-1, 2))
        f = f.reshape(-1, 3).astype(np.int64)
        a, b, c = xy[f[:, 0]], xy[f[:, 1]], xy[f[:, 2]]
        cross = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
        f[cross < 0] = f[cross < 0][:, [0, 2, 1]]
        f = f[cross != 0]
        vs.append(center + xy[:, :1] * axes[0] + xy[:, 1:2] * axes[1])
        fs.append(f + off)
        off += len(xy)
    if not vs:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    return np.concatenate(vs), np.concatenate(fs)
