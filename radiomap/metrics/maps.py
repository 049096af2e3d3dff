"""Map accuracy: distances between point sets (Chamfer) and from points to surfaces."""
from __future__ import annotations

import numpy as np

__all__ = ["nearest_distances", "chamfer_distance"]


def _points(p: np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(p, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] not in (2, 3):
        raise ValueError(f"{name} must be (N, 2) or (N, 3); got {a.shape}")
    if a.shape[1] == 2:
        a = np.concatenate([a, np.zeros((len(a), 1))], axis=1)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite; got {int((~np.isfinite(a).all(1)).sum())} non-finite rows")
    return a


def nearest_distances(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Distance from each source point to its nearest target point (Open3D KD-tree).

    Parameters
    ----------
    source : (N, 3) or (N, 2) float
        Query points [m].
    target : (M, 3) or (M, 2) float
        Reference points [m], M >= 1.

    Returns
    -------
    (N,) float
        Distances [m].
    """
    import open3d as o3d

    s, t = _points(source, "source"), _points(target, "target")
    if len(t) == 0:
        raise ValueError("target must hold at least one point; got 0")
    if len(s) == 0:
        return np.zeros(0)
    ps = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(s))
    pt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(t))
    return np.asarray(ps.compute_point_cloud_distance(pt), dtype=np.float64)


def chamfer_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Symmetric Chamfer distance: mean of the two mean nearest-neighbour distances (not squared) [m].

    ``0.5 * (mean_a min_b |a - b| + mean_b min_a |a - b|)``, the radio point cloud paper's eq. 19.
    """
    a, b = _points(a, "a"), _points(b, "b")
    if len(a) == 0 or len(b) == 0:
        raise ValueError(f"Chamfer distance needs two non-empty sets; got {len(a)} and {len(b)} points")
    da = nearest_distances(a, b)
    db = nearest_distances(b, a)
    return float(0.5 * (da.mean() + db.mean()))


# ---------------------------------------------------------------------------------------------------
# Distances to the true scene, outlier-removal quality, facade coverage, footprint IoU
# (the pilot-based paper's mapping figures).

__all__ += ["distances_to_mesh", "facade_mesh", "within_distance", "outlier_precision_recall", "sample_mesh_points",
            "facade_coverage", "building_footprints", "hull_footprint_iou"]


def _mesh_arrays(vertices: np.ndarray, triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(vertices, dtype=np.float64)
    t = np.asarray(triangles, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or t.ndim != 2 or t.shape[1] != 3:
        raise ValueError(f"mesh must be (V, 3) vertices and (F, 3) triangles; got {v.shape} and {t.shape}")
    if len(t) == 0:
        raise ValueError("mesh must hold at least one triangle; got 0")
    return v, t


def distances_to_mesh(points: np.ndarray, vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Unsigned distance from each point to a triangle mesh (Open3D ``RaycastingScene.compute_distance``).

    Parameters
    ----------
    points : (N, 3) float
        Query points [m]; non-finite rows give NaN.
    vertices, triangles : (V, 3) float, (F, 3) int
        The mesh (e.g. :func:`facade_mesh` of the true scene).

    Returns
    -------
    (N,) float64
        Distances [m] (float32 precision of Open3D's BVH, about 1e-5 m at 100 m).
    """
    import open3d as o3d

    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must be (N, 3); got {p.shape}")
    v, t = _mesh_arrays(vertices, triangles)
    out = np.full(len(p), np.nan)
    fin = np.all(np.isfinite(p), axis=1)
    if not fin.any():
        return out
    sc = o3d.t.geometry.RaycastingScene()
    sc.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(t.astype(np.uint32)))
    out[fin] = sc.compute_distance(o3d.core.Tensor(p[fin].astype(np.float32))).numpy().astype(np.float64)
    return out


def facade_mesh(scene, max_abs_normal_z: float = 0.1, objects: list[str] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The vertical triangles (|n_z| <= ``max_abs_normal_z``) of a scene: its facades.

    Parameters
    ----------
    scene : radiomap.Scene
    max_abs_normal_z : float
        Largest |z component| of a unit normal that counts as vertical (0.1: within 5.7 degrees).
    objects : list of str, optional
        Only these objects (default all; ground planes drop out by their normals anyway).

    Returns
    -------
    vertices (V, 3) float64, triangles (F, 3) int64
    """
    vs, ts, off = [], [], 0
    for o in scene.objects:
        if objects is not None and o.name not in objects:
            continue
        v = np.asarray(o.mesh.vertices, dtype=np.float64)
        t = np.asarray(o.mesh.triangles, dtype=np.int64)
        n = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])
        nn = np.linalg.norm(n, axis=1)
        keep = (nn > 0) & (np.abs(n[:, 2]) <= max_abs_normal_z * np.maximum(nn, 1e-300))
        vs.append(v)
        ts.append(t[keep] + off)
        off += len(v)
    if not ts or sum(len(t) for t in ts) == 0:
        raise ValueError(f"scene {getattr(scene, 'name', '?')!r} has no vertical (facade) triangles")
    return np.concatenate(vs), np.concatenate(ts)


def within_distance(points: np.ndarray, vertices: np.ndarray, triangles: np.ndarray, threshold_m: float = 2.0
                    ) -> tuple[int, float]:
    """How many points lie within ``threshold_m`` of the mesh, and that fraction (NaN for none).

    Non-finite points count as not within.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(p) == 0:
        return 0, float("nan")
    d = distances_to_mesh(p, vertices, triangles)
    k = int(np.sum(np.nan_to_num(d, nan=np.inf) <= threshold_m))
    return k, k / len(p)


def outlier_precision_recall(removed: np.ndarray, is_false: np.ndarray) -> tuple[float, float]:
    """Precision and recall of an outlier removal against ground truth.

    Parameters
    ----------
    removed : (N,) bool
        IPs the removal discarded (the "positive" decisions).
    is_false : (N,) bool
        IPs that are false landmarks (multi-bounce or spurious paths); single-bounce IPs are true.

    Returns
    -------
    precision, recall : float
        ``|removed & false| / |removed|`` and ``|removed & false| / |false|`` (NaN for 0 / 0).
    """
    r = np.asarray(removed, dtype=bool).reshape(-1)
    f = np.asarray(is_false, dtype=bool).reshape(-1)
    if r.shape != f.shape:
        raise ValueError(f"removed and is_false must have the same length; got {r.shape} and {f.shape}")
    tp = int(np.sum(r & f))
    prec = tp / int(r.sum()) if r.any() else float("nan")
    rec = tp / int(f.sum()) if f.any() else float("nan")
    return float(prec), float(rec)


def sample_mesh_points(vertices: np.ndarray, triangles: np.ndarray, n: int, rng=0,
                       z_range: tuple[float, float] | None = None) -> np.ndarray:
    """``n`` points uniformly distributed over a mesh's area (optionally only its part with z in ``z_range``).

    With ``z_range`` the mesh is sampled by rejection: points outside the band are redrawn until
    ``n`` lie inside (so the density stays uniform over the band's area).

    Returns
    -------
    (n, 3) float64
    """
    v, t = _mesh_arrays(vertices, triangles)
    g = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    a = 0.5 * np.linalg.norm(np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]]), axis=1)
    if a.sum() <= 0:
        raise ValueError("mesh has zero area")
    out, have = [], 0
    for _ in range(1000):
        m = max(2 * (n - have), 64)
        tri = t[g.choice(len(t), size=m, p=a / a.sum())]
        r1, r2 = g.random(m), g.random(m)
        s = np.sqrt(r1)
        pts = (1 - s)[:, None] * v[tri[:, 0]] + (s * (1 - r2))[:, None] * v[tri[:, 1]] + (s * r2)[:, None] * v[tri[:, 2]]
        if z_range is not None:
            pts = pts[(pts[:, 2] >= z_range[0]) & (pts[:, 2] <= z_range[1])]
        out.append(pts)
        have += len(pts)
        if have >= n:
            break
    if have < n:
        raise ValueError(f"mesh has (almost) no area within z_range {z_range}")
    return np.concatenate(out)[:n]


def facade_coverage(facade_vertices: np.ndarray, facade_triangles: np.ndarray, hulls: list, threshold_m: float = 1.0,
                    n_samples: int = 20000, rng=0, z_range: tuple[float, float] | None = None) -> float:
    """Fraction of the true facade area within ``threshold_m`` of any hull (Monte Carlo over facade samples).

    Parameters
    ----------
    facade_vertices, facade_triangles : (V, 3), (F, 3)
        The true facades (:func:`facade_mesh`).
    hulls : list
        Objects with ``vertices`` and ``triangles`` (e.g. :class:`radiomap.mapping.hulls.Hull`); None
        entries and hulls without triangles are skipped.
    threshold_m : float
        Distance [m] within which a facade point counts as covered.
    n_samples : int
        Facade points sampled uniformly by area (standard error <= 0.5 / sqrt(n_samples)).
    z_range : (float, float), optional
        Only the facade band with z in this range [m].

    Returns
    -------
    float
        Covered fraction in [0, 1] (0 when there are no hulls).
    """
    hs = [h for h in hulls if h is not None and len(h.triangles)]
    if not hs:
        return 0.0
    samples = sample_mesh_points(facade_vertices, facade_triangles, n_samples, rng, z_range)
    vs, ts, off = [], [], 0
    for h in hs:
        vs.append(np.asarray(h.vertices, float))
        ts.append(np.asarray(h.triangles, np.int64) + off)
        off += len(h.vertices)
    d = distances_to_mesh(samples, np.concatenate(vs), np.concatenate(ts))
    return float(np.mean(d <= threshold_m))


def building_footprints(scene, objects: list[str] | None = None, min_height_m: float = 0.5) -> list:
    """Shapely polygons: the xy convex hull of every object taller than ``min_height_m`` (ground planes drop out)."""
    from shapely.geometry import MultiPoint

    out = []
    for o in scene.objects:
        if objects is not None and o.name not in objects:
            continue
        v = np.asarray(o.mesh.vertices, dtype=np.float64)
        if np.ptp(v[:, 2]) < min_height_m:
            continue
        out.append(MultiPoint(v[:, :2]).convex_hull)
    return out


def hull_footprint_iou(hulls: list, footprints: list) -> float:
    """IoU of the union of the hulls' xy footprints with the union of the true footprints.

    Parameters
    ----------
    hulls : list
        Objects with ``vertices`` (V, 3) (None entries skipped); each contributes the convex hull of
        its vertices' xy (a flat facade hull contributes a sliver of small area).
    footprints : list of shapely geometries
        True building footprints (:func:`building_footprints`).

    Returns
    -------
    float
        Area(intersection) / area(union) in [0, 1]; 0 when there are no hulls.
    """
    import shapely
    from shapely.geometry import MultiPoint

    est = [MultiPoint(np.asarray(h.vertices)[:, :2]).convex_hull for h in hulls if h is not None and len(h.vertices)]
    est = [g for g in est if g.area > 0]
    if not est or not footprints:
        return 0.0
    a = shapely.union_all(est)
    b = shapely.union_all(list(footprints))
    u = a.union(b).area
    return float(a.intersection(b).area / u) if u > 0 else 0.0
