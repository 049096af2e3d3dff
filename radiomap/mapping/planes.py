"""Planar map elements: each DBSCAN cluster split into planes, each plane into connected pieces.

A radio map of a street holds facades (vertical), the ground (horizontal) and, rarely, other
planes. DBSCAN alone joins them wherever they touch (ground-bounce IPs in the street reach the
facade IPs at a building's base, two facades meet at a corner), and one hull per cluster then
spans the street or fills a building. :func:`segment_elements` therefore splits every cluster:

1. **RANSAC planes** (numpy, seeded): ``ransac_iterations`` planes through random point triplets of
   the cluster's unassigned points; the plane with the most points within ``plane_tol_m`` wins and
   is refitted by PCA on those inliers (twice, recollecting the inliers each time). Planes are
   taken greedily, largest first, until fewer than ``min_points`` inliers remain.
2. **Connected pieces**: the inliers of a plane are split into the connected components of the
   ``eps_m`` neighbour graph (scipy ``cKDTree``), so coplanar facades across a street (the east
   walls of two buildings on one line) are two elements. A piece with fewer than ``min_points``
   points is left unassigned (element -1); it is never a map element.
3. **Kind** by the unit normal ``n``: ``"ground"`` (horizontal) when ``|n_z| >= cos(max_tilt_rad)``,
   ``"facade"`` (vertical) when ``|n_z| <= sin(max_tilt_rad)``, ``"other"`` otherwise.
4. **Footprint polygon** in the fitted plane (in-plane axes ``e1``, ``e2``: for a facade ``e1``
   horizontal along the wall and ``e2`` up, for the ground ``e1`` along x): with
   ``polygon="buffer"`` (default) the union of discs of radius ``polygon_radius_m`` around the
   element's points, eroded by ``polygon_radius_m - polygon_margin_m`` (a morphological closing:
   gaps narrower than twice the radius are filled, the outline lies ``polygon_margin_m`` outside the
   outermost points, a concave L or T of ground stays concave; above 200 points on a raster of
   ``polygon_radius_m / 5`` cells, linear in the points: :func:`closing_polygon`); with ``polygon="convex"`` the convex
   hull of the points in the plane. Either is a flat polygon mesh (constrained Delaunay), never a
   solid blob across a corner: a facade element is a strip with the wall's extent and height.

No element ever spans two planes (by construction: every element is one RANSAC plane's connected
piece). The greedy order matters only for points within ``plane_tol_m`` of two planes (the line
where a facade meets the ground): they go to the larger plane.

Long module: the element type, the RANSAC search and its scoring, the segmentation, the front-envelope refit and
the test and resolution of an element's undetermined tilt share the plane conventions (normal signs, in-plane
axes, kinds) and read best together.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from .polygons import LazyPolygon, closing_polygon, element_polygon, polygon_mesh

__all__ = ["MapElement", "ELEMENT_KINDS", "KIND_CODES", "fit_plane", "ransac_plane", "segment_elements",
           "element_polygon", "polygon_mesh", "closing_polygon", "plane_axes"]

log = logging.getLogger(__name__)

ELEMENT_KINDS: tuple[str, ...] = ("facade", "ground", "other")
"""Element kinds; their index is the ``element_kind`` code of saved clouds (0 facade, 1 ground, 2 other)."""
KIND_CODES: dict[str, int] = {k: i for i, k in enumerate(ELEMENT_KINDS)}


@dataclass
class MapElement:
    """One planar map element.

    Attributes
    ----------
    kind : str
        ``"facade"`` (vertical), ``"ground"`` (horizontal) or ``"other"``.
    normal : (3,) float64
        Unit plane normal (world frame; facades: horizontal; ground: +z up).
    offset : float
        Plane offset [m]: ``normal . x = offset``.
    center : (3,) float64
        Origin of the in-plane coordinates [m] (the points' mean, on the plane).
    axes : (2, 3) float64
        In-plane unit axes ``e1``, ``e2`` (``e1 x e2 = normal``).
    polygon : shapely Polygon or MultiPolygon
        Footprint in in-plane coordinates ``(u, v) = ((x - center) . e1, (x - center) . e2)`` [m]. Given as a
        :class:`LazyPolygon` (as :func:`make_element` does), it is built on first access and kept: the chain
        replaces most elements (front refit, ground ghosts) before anything reads their polygons.
    indices : (M,) int64
        Indices of the element's points in the cloud.
    cluster : int
        DBSCAN cluster it came from.
    rms_m : float
        RMS distance of its points to the plane [m].
    polygon_radius_m : float
        Disc radius its polygon was built with [m] (rebuilds use the same).
    """

    kind: str
    normal: np.ndarray
    offset: float
    center: np.ndarray
    axes: np.ndarray
    polygon: object
    indices: np.ndarray
    cluster: int = -1
    rms_m: float = 0.0
    polygon_radius_m: float = 1.5
    _mesh: tuple | None = field(default=None, repr=False, compare=False)

    @property
    def kind_code(self) -> int:
        """0 facade, 1 ground, 2 other."""
        return KIND_CODES[self.kind]

    @property
    def n_points(self) -> int:
        return int(len(self.indices))

    @property
    def area_m2(self) -> float:
        """Polygon area [m^2] (one side)."""
        return float(self.polygon.area)

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """In-plane bounding box ``(umin, umax, vmin, vmax)`` [m] of the polygon."""
        x0, y0, x1, y1 = self.polygon.bounds if not self.polygon.is_empty else (0.0, 0.0, 0.0, 0.0)
        return float(x0), float(x1), float(y0), float(y1)

    def to_world(self, uv: np.ndarray) -> np.ndarray:
        """(K, 2) in-plane coordinates -> (K, 3) world points [m]."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        return self.center + uv[:, :1] * self.axes[0] + uv[:, 1:2] * self.axes[1]

    def mesh(self) -> tuple[np.ndarray, np.ndarray]:
        """(V, 3) float64 vertices [m] and (F, 3) int64 triangles of the polygon in its plane."""
        if self._mesh is None:
            self._mesh = polygon_mesh(self.polygon, self)
        return self._mesh

    @property
    def vertices(self) -> np.ndarray:
        return self.mesh()[0]

    @property
    def triangles(self) -> np.ndarray:
        return self.mesh()[1]

    def outline(self) -> list[np.ndarray]:
        """The polygon's rings as (K, 3) world polylines (exteriors and holes)."""
        out = []
        for p in getattr(self.polygon, "geoms", [self.polygon]):
            if p.is_empty or p.geom_type != "Polygon":
                continue
            for ring in [p.exterior, *p.interiors]:
                out.append(self.to_world(np.asarray(ring.coords)[:, :2]))
        return out

    def summary(self) -> dict:
        """JSON-able description (plane, kind, extent, area, world outline of the exterior rings)."""
        lo, hi = (self.vertices.min(0).tolist(), self.vertices.max(0).tolist()) if len(self.vertices) else (None, None)
        return {"kind": self.kind, "kind_code": self.kind_code, "n_points": self.n_points, "cluster": int(self.cluster),
                "normal": self.normal.tolist(), "offset_m": float(self.offset), "center": self.center.tolist(),
                "axes": self.axes.tolist(), "extent_uv_m": list(self.extent), "area_m2": self.area_m2,
                "rms_m": float(self.rms_m), "bounds_min": lo, "bounds_max": hi}


def _get_polygon(self: MapElement):
    poly = self.__dict__["_polygon"]
    if isinstance(poly, LazyPolygon):
        poly = self.__dict__["_polygon"] = poly.build()
    return poly


def _set_polygon(self: MapElement, value) -> None:
    self.__dict__["_polygon"] = value


# a property over the dataclass field: its generated __init__, repr and comparison go through it
MapElement.polygon = property(_get_polygon, _set_polygon, doc="Footprint polygon (see :class:`MapElement`).")
__all__ += ["LazyPolygon"]


def fit_plane(points: np.ndarray, vertical: bool = False) -> tuple[np.ndarray, float, np.ndarray, np.ndarray]:
    """Least-squares plane of (N, 3) points (PCA of the 3 x 3 scatter matrix; with ``vertical`` the
    best vertical plane: PCA of the x-y coordinates, normal horizontal).

    Returns
    -------
    normal : (3,) float64
        Unit normal (smallest principal axis); a mostly vertical normal points up (+z), a mostly
        horizontal one has its largest component positive.
    offset : float
        ``normal . x = offset`` [m].
    center : (3,) float64
        Mean of the points [m].
    sigma : (3,) float64
        Standard deviations along the principal axes, largest first [m].
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
        raise ValueError(f"points must be (N, 3) with N >= 1; got {p.shape}")
    c = p.mean(axis=0)
    x = p - c
    if vertical:
        w2, v2 = np.linalg.eigh(x[:, :2].T @ x[:, :2] / len(p))
        n = np.array([v2[0, 0], v2[1, 0], 0.0])
        w = np.array([w2[0], w2[1], float(np.mean(x[:, 2] ** 2))])
    else:
        w, v = np.linalg.eigh(x.T @ x / len(p))
        n = v[:, 0]
    if n[int(np.argmax(np.abs(n)))] < 0:
        n = -n
    return n, float(n @ c), c, np.sqrt(np.maximum(np.sort(w)[::-1], 0.0))


def plane_scores(points: np.ndarray, normals: np.ndarray, offsets: np.ndarray, tol_m: float,
                 bs_position: np.ndarray | None = None, ue_position: np.ndarray | None = None,
                 chunk: int = 1 << 15) -> np.ndarray:
    """RANSAC score of K candidate planes: inliers minus twice the smaller of the two side bands.

    ``score = #(|t| <= tol) - 2 min(#(tol < t <= 3 tol), #(-3 tol <= t < -tol))`` with ``t`` the signed
    distance of each point to the plane. A plane with points just outside it on *both* sides lies
    inside a thick layer or bridges two parallel layers (a facade and the multi-bounce ghosts behind
    it, which a slightly rotated plane can join when they do not overlap); a surface with ghosts on
    one side only (behind it) keeps its full score. With device positions, an inlier counts only
    when its BS and UE lie on the same side of the plane, each farther than ``tol_m`` from it: a surface
    reflects or scatters towards its own side only, so a plane with the BS on one side and the UE on
    the other (a horizontal plane through a facade strip between the BS and UE heights) explains none
    of its points, and neither does a plane through a device (a device stands in free space, not on a
    wall: estimates whose departure direction points away from the UE, e.g. a front-back ambiguity of
    the BS array, put IPs on a cap around the BS, and a plane through that cap contains the BS).

    Parameters
    ----------
    points : (N, 3) float64
    normals : (K, 3) float64
        Unit normals.
    offsets : (K,) float64
    tol_m : float
    bs_position, ue_position : (N, 3) float64, optional
        Per-point device positions [m].
    chunk : int
        Distances held at once (points x planes; small blocks stay in cache: 8x faster than 1e6 at once).

    Returns
    -------
    (K,) float64
    """
    p = np.asarray(points, dtype=np.float64)
    nrm = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    off = np.asarray(offsets, dtype=np.float64).reshape(-1)
    inl = np.zeros(len(nrm), dtype=np.int64)
    front = np.zeros(len(nrm), dtype=np.int64)
    back = np.zeros(len(nrm), dtype=np.int64)
    rows = max(64, int(chunk) // max(len(nrm), 1))
    for s in range(0, len(p), rows):
        t = p[s:s + rows] @ nrm.T - off
        a = np.abs(t)
        if bs_position is not None and ue_position is not None:
            same = plane_serves(nrm.T, off, bs_position[s:s + rows], ue_position[s:s + rows], tol_m)
            inl += np.count_nonzero((a <= tol_m) & same, axis=0)
        else:
            inl += np.count_nonzero(a <= tol_m, axis=0)
        band = (a > tol_m) & (a <= 3.0 * tol_m)
        front += np.count_nonzero(band & (t > 0), axis=0)
        back += np.count_nonzero(band & (t < 0), axis=0)
    return inl - 2.0 * np.minimum(front, back)


def ransac_plane(points: np.ndarray, tol_m: float, rng: np.random.Generator, iterations: int = 256,
                 snap_vertical_rad: float = 0.0, bs_position: np.ndarray | None = None,
                 ue_position: np.ndarray | None = None, score_points: int = 4096,
                 device_rows: np.ndarray | None = None, horizontal: bool = False) -> tuple[np.ndarray, float, np.ndarray]:
    """The best of ``iterations`` random-triplet planes (:func:`plane_scores`), refined by PCA.

    Parameters
    ----------
    points : (N, 3) float64
        Finite points [m], N >= 3.
    tol_m : float
        Inlier distance [m].
    rng : numpy.random.Generator
    iterations : int
        Candidate planes (all scored at once).
    snap_vertical_rad : float
        Candidates within this angle of vertical are made vertical (facades are vertical; a free fit
        tilts towards multi-bounce ghosts that lie behind the facade's lower part), and so is their
        refit.
    bs_position, ue_position : (N, 3) float64, optional
        Per-point device positions for the side test of :func:`plane_scores`.
    score_points : int
        Candidates are scored on a random subset of at most this many points, the PCA refinement on one
        of at most ``4 * score_points``; the inliers returned are over all points.
    device_rows : (N,) int, optional
        Row of each point in ``bs_position`` and ``ue_position`` (the whole cloud's device arrays: only the
        scored subsets and the plane's inliers are gathered, not all the points' devices for every plane).
        An exactly flat set (a 2D cloud at z = const) also gets the vertical planes through random pairs of its
        points as candidates: its triplets span only the horizontal plane through its devices.
    horizontal : bool
        Horizontal planes only: the candidates are the horizontal planes through ``iterations`` random points
        (a sparse set of ground bounces, often along a line, does not determine a tilt, and few random triplets
        of a sparse 3D set span a near-horizontal plane); the best one's height then moves to the densest layer
        of its band (5 median shifts over half the tolerance: estimates placed above the ground, sparser than
        the ground's own IPs, would otherwise pull a band that holds both upwards).

    Returns
    -------
    normal (3,), offset float, inliers (N,) bool
        A PCA refit (on the inliers) replaces the best candidate only when it scores at least as well.
        The inliers are the points the plane explains (:func:`plane_inliers`: with device positions, only
        those whose BS and UE it can serve).
    """
    p = np.asarray(points, dtype=np.float64)
    n = len(p)
    if n < 3:
        raise ValueError(f"a plane needs >= 3 points; got {n}")
    tri = rng.integers(0, n, size=(int(iterations), 3))
    a, b, c = p[tri[:, 0]], p[tri[:, 1]], p[tri[:, 2]]
    nrm = np.cross(b - a, c - a)
    ln = np.linalg.norm(nrm, axis=1)
    ok = ln > 1e-9
    if horizontal:  # the horizontal planes through as many random points (collinear triplets or not)
        off = p[rng.integers(0, n, size=int(iterations)), 2]
        nrm = np.tile([0.0, 0.0, 1.0], (len(off), 1))
    elif not ok.any():  # all triplets collinear: a line or a point; take the PCA plane
        nv, d, _, _ = fit_plane(p)
        return nv, d, np.abs(p @ nv - d) <= tol_m
    else:
        nrm = nrm[ok] / ln[ok, None]
        snap = np.abs(nrm[:, 2]) <= np.sin(snap_vertical_rad)
        if snap.any():  # near-vertical candidates become vertical
            h = nrm[snap].copy()
            h[:, 2] = 0.0
            nrm[snap] = h / np.linalg.norm(h, axis=1, keepdims=True)
        off = np.einsum("ij,ij->i", nrm, a[ok])
        if np.ptp(p[:, 2]) <= 1e-9 * max(1.0, float(np.abs(p).max())):
            # an exactly flat set (a 2D cloud, z = const): every triplet spans its horizontal plane, which passes
            # through devices at that height; the vertical planes through random pairs are candidates too (after
            # the triplets' ones, so a tie keeps the horizontal plane)
            pr2 = rng.integers(0, n, size=(int(iterations), 2))
            t = p[pr2[:, 1], :2] - p[pr2[:, 0], :2]
            lt = np.linalg.norm(t, axis=1)
            good = lt > 1e-9
            if good.any():
                vn = np.column_stack([-t[good, 1] / lt[good], t[good, 0] / lt[good], np.zeros(int(good.sum()))])
                nrm = np.concatenate([nrm, vn])
                off = np.concatenate([off, np.einsum("ij,ij->i", vn, p[pr2[good, 0]])])
    dv = dict(bs_position=bs_position, ue_position=ue_position)

    def rows(sel):
        return sel if device_rows is None else np.asarray(device_rows)[sel]

    sub = np.sort(rng.choice(n, size=score_points, replace=False)) if n > score_points else slice(None)
    dsub = {k: (None if v is None else np.asarray(v)[rows(sub)]) for k, v in dv.items()}
    score = plane_scores(p[sub], nrm, off, tol_m, **dsub)
    best = int(np.argmax(score))
    nv, d = nrm[best], float(off[best])
    # the refits on a larger random subset (all points up to 4 score_points): a PCA of 1e4 inliers is exact
    # enough, and the cost per plane stays bounded however large the cluster
    ref = np.sort(rng.choice(n, size=4 * score_points, replace=False)) if n > 4 * score_points else slice(None)
    pr = p[ref]
    dvr = {k: (None if v is None else np.asarray(v)[rows(ref)]) for k, v in dv.items()}
    sc = float(plane_scores(pr, nv[None], np.array([d]), tol_m, **dvr)[0])
    if horizontal:  # the densest layer of the band: a median shift in half the tolerance
        for _ in range(5):
            near = np.abs(pr[:, 2] - d) <= 0.5 * tol_m
            if near.sum() < 3:
                break
            d = float(np.median(pr[near, 2]))
        return nv, d, plane_inliers(p, nv, d, tol_m, bs_position, ue_position, device_rows)
    for _ in range(2):
        inl = np.abs(pr @ nv - d) <= tol_m
        if inl.sum() < 3:
            break
        n2, d2, _, _ = fit_plane(pr[inl])
        if abs(n2[2]) <= np.sin(snap_vertical_rad):
            n2, d2, _, _ = fit_plane(pr[inl], vertical=True)
        s2 = float(plane_scores(pr, n2[None], np.array([d2]), tol_m, **dvr)[0])
        if s2 < sc:
            break
        nv, d, sc = n2, d2, s2
    if nv[int(np.argmax(np.abs(nv)))] < 0:
        nv, d = -nv, -d
    return nv, float(d), plane_inliers(p, nv, d, tol_m, bs_position, ue_position, device_rows)


def plane_inliers(points: np.ndarray, normal: np.ndarray, offset: float, tol_m: float,
                  bs_position: np.ndarray | None = None, ue_position: np.ndarray | None = None,
                  device_rows: np.ndarray | None = None) -> np.ndarray:
    """(N,) bool: the points a plane explains, as :func:`plane_scores` counts them: within ``tol_m`` of it and,
    with device positions, with their BS and UE on one side of it, each farther than ``tol_m``. The device test
    runs on the points within ``tol_m`` only; with ``device_rows`` (N,) the device arrays are the whole cloud's and
    ``device_rows[i]`` is point ``i``'s row (no gather of all rows)."""
    p = np.asarray(points, dtype=np.float64)
    inl = np.abs(p @ normal - offset) <= tol_m
    if bs_position is not None and ue_position is not None:
        sel = np.flatnonzero(inl)
        rows = sel if device_rows is None else np.asarray(device_rows)[sel]
        inl[sel] = plane_serves(normal, offset, np.asarray(bs_position)[rows], np.asarray(ue_position)[rows], tol_m)
    return inl


def plane_serves(normal: np.ndarray, offset: float, bs_position: np.ndarray, ue_position: np.ndarray,
                 clearance_m: float) -> np.ndarray:
    """(N,) bool: the plane ``normal . x = offset`` can reflect or scatter between each (BS, UE) pair: both
    on one side of it, each farther than ``clearance_m`` [m] from it."""
    sb = np.asarray(bs_position, dtype=np.float64) @ normal - offset
    su = np.asarray(ue_position, dtype=np.float64) @ normal - offset
    return sides_serve(sb, su, clearance_m)


def sides_serve(bs_depth: np.ndarray, ue_depth: np.ndarray, clearance_m: float) -> np.ndarray:
    """:func:`plane_serves` from the devices' signed distances to the plane [m] (any matching shapes)."""
    return (bs_depth * ue_depth > 0) & (np.abs(bs_depth) > clearance_m) & (np.abs(ue_depth) > clearance_m)


__all__ += ["plane_scores", "plane_inliers", "plane_serves", "sides_serve"]


def plane_axes(normal: np.ndarray, kind: str, points: np.ndarray | None = None) -> np.ndarray:
    """(2, 3) in-plane axes: facade ``e1`` horizontal, ``e2`` up-ish; ground ``e1`` along x; other PCA."""
    n = np.asarray(normal, dtype=np.float64)
    if kind == "facade":
        e1 = np.cross([0.0, 0.0, 1.0], n)
    elif kind == "ground":
        e1 = np.array([1.0, 0.0, 0.0]) - n[0] * n
    else:
        x = np.asarray(points, dtype=np.float64) - np.mean(points, axis=0) if points is not None and len(points) > 1 \
            else None
        if x is not None:
            x = x - np.outer(x @ n, n)
            w, v = np.linalg.eigh(x.T @ x)
            e1 = v[:, 2]
        else:
            e1 = np.cross(n, [1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.cross(n, [0.0, 1.0, 0.0])
    if np.linalg.norm(e1) < 1e-9:
        e1 = np.cross(n, [1.0, 0.0, 0.0])
    e1 = e1 / np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    return np.stack([e1, e2 / np.linalg.norm(e2)])


def _kind(normal: np.ndarray, max_tilt_rad: float) -> str:
    nz = abs(float(normal[2]))
    if nz >= np.cos(max_tilt_rad):
        return "ground"
    if nz <= np.sin(max_tilt_rad):
        return "facade"
    return "other"


def _components(points: np.ndarray, eps_m: float) -> np.ndarray:
    """Connected-component labels of the ``eps_m`` neighbour graph of (M, 3) points (the grid DBSCAN with
    ``min_points = 1``: every point is core, so its clusters are the components; linear in M, never
    enumerating neighbour pairs, of which dense facades have thousands per point)."""
    from .clustering import dbscan_grid

    return dbscan_grid(points, float(eps_m), 1)


def make_element(points: np.ndarray, indices: np.ndarray, normal: np.ndarray, offset: float, kind: str,
                 cluster: int = -1, polygon: str = "buffer", radius_m: float = 1.5, margin_m: float = 0.25
                 ) -> MapElement:
    """A :class:`MapElement` from its points (indices into ``points``) and plane."""
    q = points[indices]
    n = np.asarray(normal, dtype=np.float64)
    d = float(offset)
    c = q.mean(axis=0)
    c = c - (n @ c - d) * n
    ax = plane_axes(n, kind, q)
    uv = (q - c) @ ax.T
    if polygon not in ("buffer", "convex"):
        raise ValueError(f"polygon method must be 'buffer' or 'convex'; got {polygon!r}")
    poly = LazyPolygon(uv, polygon, float(radius_m), float(margin_m))  # built when first read
    rms = float(np.sqrt(np.mean((q @ n - d) ** 2)))
    return MapElement(kind, n, d, c, ax, poly, np.asarray(indices, dtype=np.int64), int(cluster), rms, float(radius_m))


__all__ += ["make_element"]


def segment_elements(points: np.ndarray, labels: np.ndarray, eps_m: float = 3.0, min_points: int = 5,
                     plane_tol_m: float = 0.5, max_tilt_rad: float = float(np.deg2rad(15.0)),
                     ransac_iterations: int = 256, max_planes: int = 64, polygon: str = "buffer",
                     polygon_radius_m: float | None = None, polygon_margin_m: float = 0.25, seed: int = 0,
                     snap_vertical_rad: float = float(np.deg2rad(40.0)), bs_position: np.ndarray | None = None,
                     ue_position: np.ndarray | None = None, ground_eps_m: float | None = None,
                     ground_only: bool = False) -> tuple[list[MapElement], np.ndarray]:
    """Split every DBSCAN cluster into planar, connected map elements (see the module docstring).

    Parameters
    ----------
    points : (N, 3) float
        IPs [m], world frame.
    labels : (N,) int
        DBSCAN labels, -1 noise (never in an element).
    eps_m, min_points : float, int
        Connectivity radius [m] and the smallest element (points).
    plane_tol_m : float
        RANSAC inlier distance [m].
    max_tilt_rad : float
        Largest tilt of a facade from vertical, and of the ground from horizontal [rad].
    ransac_iterations, max_planes : int
        Candidate planes per RANSAC round; most planes taken from one cluster.
    polygon, polygon_radius_m, polygon_margin_m
        Footprint polygon (:func:`element_polygon`; radius default ``eps_m / 2``).
    seed : int
        Cluster ``k`` uses ``numpy.random.default_rng([seed, k])``.
    snap_vertical_rad : float
        Planes within this angle of vertical are fitted as vertical planes (0: never).
    bs_position, ue_position : (N, 3) float, optional
        Per-point device positions: RANSAC then counts only inliers with both devices on one side
        (:func:`plane_scores`).
    ground_eps_m : float, optional
        With device positions: a ground plane below every BS and UE of its inliers is split into connected
        pieces with this radius [m] instead of ``eps_m``. Ground bounces are sparse (one specular bounce per
        link, metres apart), so at ``eps_m`` the ground plane of a cluster falls into one patch and many
        pieces of fewer than ``min_points`` IPs that no element takes; the ground is one surface under the
        devices, and an IP on its plane a few metres from the patch is on it.
    ground_only : bool
        Search horizontal planes only (:func:`ransac_plane` ``horizontal``): for a sparse set in which only the
        ground is wanted (DBSCAN's noise), so that tilted planes through ghosts do not take ground points first.

    Returns
    -------
    elements : list of MapElement
        Ordered by cluster, then by plane size (largest first).
    element_labels : (N,) int64
        Element index of each point, -1 for noise and unassigned points.
    """
    p = np.asarray(points, dtype=np.float64)
    lab = np.asarray(labels, dtype=np.int64)
    if p.ndim != 2 or p.shape[1] != 3 or lab.shape != (len(p),):
        raise ValueError(f"points (N, 3) and labels (N,) expected; got {p.shape} and {lab.shape}")
    if not (np.isfinite(plane_tol_m) and plane_tol_m > 0):
        raise ValueError(f"plane_tol_m must be > 0; got {plane_tol_m}")
    radius = float(eps_m) / 2.0 if polygon_radius_m is None else float(polygon_radius_m)
    out = np.full(len(p), -1, dtype=np.int64)
    elements: list[MapElement] = []
    valid = (lab >= 0) & np.all(np.isfinite(p), axis=1)
    order = np.argsort(np.where(valid, lab, -1), kind="stable")
    sl = np.where(valid, lab, -1)[order]
    nc = int(sl.max() + 1) if valid.any() else 0
    bounds = np.searchsorted(sl, np.arange(nc + 1))
    dv = {} if bs_position is None or ue_position is None else \
        dict(bs_position=np.asarray(bs_position, float), ue_position=np.asarray(ue_position, float))
    for k in range(nc):
        rest = order[bounds[k]:bounds[k + 1]]
        rng = np.random.default_rng([int(seed), k])
        for _ in range(int(max_planes)):
            if len(rest) < max(int(min_points), 3):
                break
            nv, d, inl = ransac_plane(p[rest], plane_tol_m, rng, ransac_iterations, snap_vertical_rad, **dv,
                                      device_rows=rest if dv else None,  # devices gathered only where needed
                                      horizontal=ground_only)
            if inl.sum() < int(min_points):
                break
            idx = rest[inl]
            rest = rest[~inl]
            kind = _kind(nv, max_tilt_rad)
            link_m = float(eps_m)
            if ground_eps_m is not None and dv and kind == "ground":
                up = 1.0 if nv[2] >= 0 else -1.0  # heights above the plane
                hb = up * (dv["bs_position"][idx] @ nv - d)
                hu = up * (dv["ue_position"][idx] @ nv - d)
                if np.all(hb > 0) and np.all(hu > 0):  # below every device of its IPs: the ground
                    link_m = max(link_m, float(ground_eps_m))
            comp = _components(p[idx], link_m)
            sizes = np.bincount(comp)
            for c in np.argsort(-sizes, kind="stable"):
                if sizes[c] < int(min_points):
                    break
                members = np.sort(idx[comp == c])
                out[members] = len(elements)
                elements.append(make_element(p, members, nv, d, kind, k, polygon, radius, polygon_margin_m))
    return elements, out


def front_refit(points: np.ndarray, element: MapElement, bs_position: np.ndarray, ue_position: np.ndarray,
                depth_m: float = 0.3, max_tilt_rad: float = float(np.deg2rad(15.0)), iterations: int = 3,
                clearance_m: float | None = None, **polygon_kw) -> tuple[MapElement, np.ndarray, np.ndarray]:
    """Refit an element's plane to its front envelope and flag the points behind it.

    A single-bounce IP lies on the surface; the IP of a multi-bounce path (computed from its delay and
    its departure direction) lies beyond its first bounce point, i.e. *behind* the surface seen from
    the devices: |BS - P| + |P - UE| = L >= |BS - W| + |W - UE| for the first bounce point W on the ray
    BS -> P. Ghosts of a facade-then-ground path lie 0.3-1.5 m behind the facade, close enough to
    join its plane. The true surface is therefore the element's *front* envelope:

    1. the front side is the side of the plane where most of the element's BSs and UEs are;
    2. ``iterations`` times: signed depths ``t`` (positive in front); the plane is moved along its
       normal to the median depth of the points with ``t`` at or above the median, then refitted (PCA;
       a vertical plane stays vertical) to the points within ``depth_m`` of it: the front layer alone
       (a refit to all inliers could rotate the plane to join ghost and surface points that do not
       overlap);
    3. points deeper than ``max(depth_m, 4 sigma)`` behind that plane are flagged, with ``sigma`` the
       RMS depth of the points in front of it (ghosts are never in front, so these measure the
       noise alone), so that noisier clouds get a wider tolerance.

    Parameters
    ----------
    points : (N, 3) float
        The whole cloud [m]; ``element.indices`` index it.
    element : MapElement
    bs_position, ue_position : (N, 3) float
        Per-point device positions [m].
    depth_m : float
        Smallest tolerance behind the front plane [m].
    max_tilt_rad : float
        Kind thresholds, as in :func:`segment_elements`.
    clearance_m : float, optional
        With it, points whose BS and UE the refitted plane cannot serve (:func:`plane_serves`: not both on
        one side, each farther than ``clearance_m``) are flagged too: the refit may move a plane onto a
        device.
    **polygon_kw
        ``polygon``, ``radius_m``, ``margin_m`` of :func:`element_polygon`.

    Returns
    -------
    element : MapElement
        Refitted plane and kind; polygon and indices from the points in front only.
    depth : (M,) float64
        Signed depth of each of the element's points [m] (positive in front).
    behind : (M,) bool
        Points flagged as behind the surface (ghosts), or not served by it (``clearance_m``).
    """
    idx = element.indices
    q = np.asarray(points, dtype=np.float64)[idx]
    n, d = element.normal.copy(), float(element.offset)
    dev = np.concatenate([np.asarray(bs_position, dtype=np.float64)[idx], np.asarray(ue_position, dtype=np.float64)[idx]])
    s = 1.0 if np.median(dev @ n - d) >= 0 else -1.0
    n, d = s * n, s * d
    vertical = abs(n[2]) < 1e-12
    for _ in range(int(iterations)):
        t = q @ n - d
        d = d + float(np.median(t[t >= np.median(t)]))
        near = np.abs(q @ n - d) <= depth_m
        if near.sum() >= 3:  # re-orient on the front layer alone (the RANSAC refit may have yawed towards ghosts)
            n2, d2, _, _ = fit_plane(q[near], vertical=vertical)
            n, d = (n2, d2) if n2 @ n >= 0 else (-n2, -d2)
    t = q @ n - d
    ahead = t[t > 0]
    sigma = float(np.sqrt(np.mean(ahead ** 2))) if len(ahead) > 2 else 0.0
    behind = t < -max(float(depth_m), 4.0 * sigma)
    if clearance_m is not None:  # the refitted plane must still stand clear of each IP's devices
        behind |= ~plane_serves(n, d, np.asarray(bs_position, dtype=np.float64)[idx],
                                np.asarray(ue_position, dtype=np.float64)[idx], float(clearance_m))
    kind = _kind(n, max_tilt_rad)
    if n[int(np.argmax(np.abs(n)))] < 0:
        n, d = -n, -d
    keep = idx[~behind] if (~behind).any() else idx
    return make_element(points, keep, n, d, kind, element.cluster, **polygon_kw), t, behind


__all__ += ["front_refit"]


def undetermined_tilt(points: np.ndarray, elements: list, el: np.ndarray, members: np.ndarray, tol_m: float,
                      kinds: tuple = ("other",)) -> np.ndarray:
    """(E,) bool: elements of kind ``other`` (or of ``kinds``) whose tilt their IPs do not determine.

    A plane through points that lie along a line, or in a blob narrower than the inlier tolerance, can be
    rotated about their long axis by tens of degrees and still hold them all within ``tol_m``: for a minor
    in-plane spread ``s`` (the standard deviation across the long axis) the points stay inliers of planes
    tilted up to about ``atan(tol_m / s)`` from the fitted one, 45 degrees at ``s = tol_m``. A facade or the
    ground carries its orientation in its kind (vertical, horizontal: a line of bounces along a wall's foot
    or along a street fixes a vertical or horizontal plane); an element of kind ``other`` has no such prior,
    so with ``s < tol_m`` its tilt, hence its kind, is not observed (:func:`resolve_tilt` then tries the vertical
    and the horizontal plane through the line, or drops the element). In the
    estimated diffuse reproduction of t_junction such elements are columns of 4-9 IPs 2-4 m straight above a
    BS (departure estimates at the zenith), fitted by planes tilted 30-60 degrees, and lines of ground bounces
    along a wall's foot fitted by a 45-degree plane.

    Parameters
    ----------
    points : (N, 3) float
        The cloud [m].
    elements : list of MapElement (None entries are never flagged)
    el : (N,) int
        Element of each IP (-1 none).
    members : (N,) bool
        The IPs that count (e.g. those in the map so far).
    tol_m : float
        The plane inlier tolerance [m].
    kinds : tuple of str
        The kinds tested (:func:`resolve_tilt` tests all three on the fitted elements: RANSAC fits a line of wall IPs
        at the devices' height a plane a few degrees off horizontal, kind ground).

    Returns
    -------
    (E,) bool
    """
    ne = len(elements)
    out = np.zeros(ne, dtype=bool)
    other = np.array([e is not None and e.kind in kinds for e in elements], dtype=bool)
    el = np.asarray(el, dtype=np.int64)
    idx = np.flatnonzero(np.asarray(members, dtype=bool) & (el >= 0))
    idx = idx[other[el[idx]]]
    if not len(idx):
        return out
    e = el[idx]
    cen = np.stack([x.center if x is not None else np.zeros(3) for x in elements])
    axes = np.stack([x.axes if x is not None else np.eye(3)[:2] for x in elements])
    uv = np.einsum("ij,ikj->ik", np.asarray(points, dtype=np.float64)[idx] - cen[e], axes[e])
    cnt = np.bincount(e, minlength=ne).astype(np.float64)
    m = np.maximum(cnt, 1.0)
    su, sv = np.bincount(e, uv[:, 0], ne) / m, np.bincount(e, uv[:, 1], ne) / m
    cuu = np.bincount(e, uv[:, 0] ** 2, ne) / m - su ** 2
    cvv = np.bincount(e, uv[:, 1] ** 2, ne) / m - sv ** 2
    cuv = np.bincount(e, uv[:, 0] * uv[:, 1], ne) / m - su * sv
    # smallest eigenvalue of the 2 x 2 in-plane covariance
    lam = 0.5 * (cuu + cvv) - np.sqrt(np.maximum(0.25 * (cuu - cvv) ** 2 + cuv ** 2, 0.0))
    out[:] = other & (cnt > 0) & (np.sqrt(np.maximum(lam, 0.0)) < float(tol_m))
    return out


__all__ += ["undetermined_tilt"]



def resolve_tilt(points: np.ndarray, elements: list, el: np.ndarray, members: np.ndarray, tol_m: float,
                 bs_position: np.ndarray | None = None, ue_position: np.ndarray | None = None,
                 clearance_m: float | None = None, kinds: tuple = ("other",),
                 vertical_clearance_m: float | None = None, max_axis_tilt_rad: float = float(np.deg2rad(15.0)),
                 hold_fraction: float = 0.9) -> tuple[np.ndarray, dict]:
    """Elements of undetermined tilt (:func:`undetermined_tilt`): refit to a determined orientation, or drop.

    The IPs of such an element lie along a line (or in a narrow blob), so their plane may turn about the line.
    The two orientations a line fixes are tried: the vertical plane through it (when the line is within
    ``max_axis_tilt_rad`` of horizontal, as the specular points of a track along a wall are, and the IPs' extent
    in x-y, the largest standard deviation there, is at least ``tol_m``: a column has none; sloped lines, such as
    the lines of ghosts across a junction's corners in t_junction, are no wall guessed) and the
    horizontal plane at their median height. One holds the element when at least ``hold_fraction`` of its IPs
    are within ``tol_m`` of it and, with device positions, it serves that share of the IPs' BS and UE
    (:func:`plane_serves` with ``clearance_m``: one noisy IP, or one UE of hundreds passing close to a wall, does
    not unmap the wall; the horizontal one from below every device only: a cap of IPs above a BS, from departure
    estimates at the zenith, is no ceiling). A line of facade IPs at the devices' height (a 2D cloud, a single BS and a straight trajectory)
    keeps its wall: the horizontal plane through it passes the devices, the vertical one stands clear. When both
    hold, the one nearer the fitted normal is taken; when neither does (a column above a BS: no vertical plane is
    fixed by it, the horizontal one does not hold it) the element is dropped.

    Parameters
    ----------
    points, elements, el, members, tol_m
        As in :func:`undetermined_tilt` ((N, 3) cloud [m], elements, (N,) element of each IP, (N,) bool IPs that
        count, the plane inlier tolerance [m]).
    bs_position, ue_position : (N, 3) float, optional
        Per-point device positions [m]; without them only the inlier test decides.
    clearance_m : float, optional
        Device clearance of :func:`plane_serves` (default ``tol_m``).
    vertical_clearance_m : float, optional
        Device clearance of the vertical candidate (default ``clearance_m``). The mapper passes its DBSCAN radius:
        departure-direction errors put lines of estimates within a few metres of a BS (in the estimated diffuse
        reproduction of t_junction a line of 7 IPs 2-5 m from a BS, 1 m below it, became a wall across the street
        at 0.5 m), and a wall guessed from a line is taken only farther out.
    kinds : tuple of str
        The kinds tested (:func:`undetermined_tilt`); only elements of kind ``other`` are dropped (a facade or
        ground line that neither orientation holds keeps its plane).
    hold_fraction : float
        Share of the IPs, in (0, 1], that a candidate plane must hold and serve (default 0.9).

    Returns
    -------
    drop : (E,) bool
        Elements of kind other that no determined orientation holds.
    refit : dict
        ``{k: (normal (3,), offset, kind)}`` for the elements given a determined plane.
    """
    p = np.asarray(points, dtype=np.float64)
    el = np.asarray(el, dtype=np.int64)
    mem = np.asarray(members, dtype=bool)
    flagged = undetermined_tilt(p, elements, el, mem, tol_m, kinds)
    drop = np.zeros(len(elements), dtype=bool)
    refit: dict = {}
    tol = float(tol_m)
    clear = tol if clearance_m is None else float(clearance_m)
    vclear = clear if vertical_clearance_m is None else float(vertical_clearance_m)
    frac = float(hold_fraction)
    if not 0.0 < frac <= 1.0:
        raise ValueError(f"hold_fraction must be in (0, 1]; got {hold_fraction}")
    dev = bs_position is not None and ue_position is not None
    sel = np.flatnonzero(mem & (el >= 0))
    sel = sel[flagged[el[sel]]]
    sel = sel[np.argsort(el[sel], kind="stable")]  # the flagged elements' IPs, grouped once (not one pass each)
    ks, starts = np.unique(el[sel], return_index=True)
    for k, i in zip(ks, np.split(sel, starts[1:])):  # few elements (lines, narrow blobs)
        q = p[i]
        cands = []
        x = q - q.mean(axis=0)
        w, v = np.linalg.eigh(x.T @ x / len(q))
        xy = x[:, :2]
        if abs(v[2, 2]) <= np.sin(max_axis_tilt_rad) and \
                np.sqrt(max(float(np.linalg.eigvalsh(xy.T @ xy / len(q))[-1]), 0.0)) >= tol:
            nv, dv, _, _ = fit_plane(q, vertical=True)
            cands.append((nv, dv, "facade"))
        cands.append((np.array([0.0, 0.0, 1.0]), float(np.median(q[:, 2])), "ground"))
        ok = []
        for nv, dv, kind in cands:
            good = bool(np.mean(np.abs(q @ nv - dv) <= tol) >= frac)
            if good and dev:
                b, u = np.asarray(bs_position, dtype=np.float64)[i], np.asarray(ue_position, dtype=np.float64)[i]
                good = bool(plane_serves(nv, dv, b, u, clear if kind == "ground" else vclear).mean() >= frac)
                if kind == "ground":  # below the devices: no ceiling (a cap of IPs above a BS is none)
                    good &= bool((b[:, 2] > dv).all() and (u[:, 2] > dv).all())
            if good:
                ok.append((abs(float(nv @ elements[k].normal)), nv, dv, kind))
        if not ok:
            drop[k] = elements[k].kind == "other"
            continue
        _, nv, dv, kind = max(ok, key=lambda c: c[0])
        refit[int(k)] = (nv, float(dv), kind)
    return drop, refit


__all__ += ["resolve_tilt"]
