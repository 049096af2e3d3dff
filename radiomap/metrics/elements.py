"""Scores of planar map elements against the truth: kept IPs vs single-bounce surface points (per
interaction kind), IPs of each element kind near the true surfaces of that kind, elements that span
two surfaces, element-area precision / recall and a facade-line IoU.

How each figure is computed:

* **kept-IP precision / recall** (:func:`surface_point_scores`): an IP is a *true surface point* when
  its path has a single interaction of any kind: a specular bounce (``order == 1``, kind 0), a diffuse
  bounce (kind 1) or a point scatterer (``order == -1``, kind 2). Precision = |kept & true| / |kept|,
  recall = |kept & true| / |true|, overall and per kind of the (first) interaction.
* **for estimated paths** (:func:`estimated_surface_truth`), an estimate's order comes from matching it to
  the traced paths of its link (delay and departure angles within a gate, :func:`radiomap.estimation.evaluate.
  match_true_orders`), which fails where the estimator merges paths: with diffuse scattering, neighbouring
  tiles of one wall a few tenths of a nanosecond apart become one estimate that matches neither (order -2),
  yet its IP lies on the wall about 1 m from either tile (t_junction, run 0 of the estimated diffuse
  reproduction: median 0.97 m). Conversely a matched single bounce whose IP the estimation errors (angles,
  the LoS fix of the UE) place a metre off every surface is no map point. The definition used for estimates
  therefore looks at where the IP is, given what it may come from: an IP is a true surface point when its
  estimate matches no traced path of another order (LoS or two interactions and more: a ghost stays a
  ghost), it lies within ``surface_tol_m`` (0.5 m, the planar map's plane tolerance) of a true surface, and
  within ``link_tol_m`` (2 m, one diffuse tile) of a true single-bounce interaction point *of its own link*
  (it is explained by that link's single bounces, not by chance nearness to some wall). The match-based
  definition (true = matched single bounce) is reported beside it.
* **near-surface fractions** (:func:`element_kind_checks`): the share of the IPs kept in facade elements
  within ``threshold_m`` of a true facade (vertical triangles), and the share of the true ground IPs
  (single bounce, within ``ground_tol_m`` of a horizontal triangle and farther from every facade) kept
  in ground elements.
* **elements spanning surfaces**: an element is sampled uniformly over its polygon; it *spans* when more
  than ``span_fraction`` of its area lies farther than ``threshold_m`` from every true surface of its
  kind (a facade element across a street, a hull filling a building).
* **element-area precision / recall** (:func:`element_area_scores`): precision = the share of the
  elements' area (samples on their polygons) within ``threshold_m`` of a true surface of their kind
  (facade: vertical triangles, ground: horizontal ones, other: any); recall = the share of the true
  surface area (samples on the facade and ground triangles) within ``threshold_m`` of an element's
  polygon, counted over the *observed* surface only when ``reference_points`` are given (the true
  surface within ``reference_radius_m`` of a true single-bounce IP: the part the multipath reveals).
* **facade-line IoU** (:func:`facade_line_iou`): the facade elements' horizontal extent (their polygon's
  bottom edge, a segment in x-y) and the true building outlines, both buffered by ``width_m``; IoU of the
  two bands' areas. A footprint IoU of filled hulls against building footprints rewards blobs that fill
  buildings; this one rewards walls in the right place.
"""
from __future__ import annotations

import numpy as np

from .maps import distances_to_mesh, sample_mesh_points

__all__ = ["INTERACTION_KINDS", "surface_point_scores", "estimated_surface_truth", "horizontal_mesh",
           "element_kind_checks", "element_area_scores", "facade_line_iou"]

INTERACTION_KINDS: tuple[str, ...] = ("specular", "diffuse", "scatter")
"""Interaction kind codes of a path's first interaction: 0 specular, 1 diffuse, 2 point scatterer."""


def _ratio(a: int, b: int) -> float:
    return float(a / b) if b else float("nan")


def surface_point_scores(kept: np.ndarray, order: np.ndarray, kind: np.ndarray | None = None,
                         n_interactions: np.ndarray | None = None, truth: np.ndarray | None = None) -> dict:
    """Precision / recall of the kept IPs against the single-bounce surface points, overall and per kind.

    Parameters
    ----------
    kept : (N,) bool
        IPs kept in the map.
    order : (N,) int
        Path order (0 LoS, 1, 2 bounces, -1 point scatterer, -2 unknown / unmatched: false).
    kind : (N,) int, optional
        Kind of the first interaction (0 specular, 1 diffuse, 2 scatter, -1 unknown); default from
        ``order`` (-1 scatter, else specular).
    n_interactions : (N,) int, optional
        Interactions per path when ``order`` does not give it (a diffuse bounce may record order 1);
        default ``|order|`` with -1 counting as one.
    truth : (N,) bool, optional
        Which IPs are true surface points, when another definition decides (:func:`estimated_surface_truth`);
        default: a single interaction.

    Returns
    -------
    dict
        ``precision``, ``recall``, ``n_kept``, ``n_true``, ``n_kept_true`` and ``per_kind``
        ({kind name: the same five}) for the kinds present.
    """
    k = np.asarray(kept, dtype=bool).reshape(-1)
    o = np.asarray(order, dtype=np.int64).reshape(-1)
    if k.shape != o.shape:
        raise ValueError(f"kept and order must have the same length; got {k.shape} and {o.shape}")
    if kind is None:
        kd = np.where(o == -1, 2, 0)
    else:
        kd = np.asarray(kind, dtype=np.int64).reshape(-1)
        if kd.shape != o.shape:
            raise ValueError(f"kind must be ({len(o)},); got {kd.shape}")
    ni = np.where(o == -1, 1, o) if n_interactions is None else np.asarray(n_interactions, dtype=np.int64).reshape(-1)
    true = ni == 1
    if truth is not None:
        true = np.asarray(truth, dtype=bool).reshape(-1)
        if true.shape != o.shape:
            raise ValueError(f"truth must be ({len(o)},); got {true.shape}")

    def score(m):
        kt = int((k & true & m).sum())
        return {"precision": _ratio(kt, int((k & m).sum())), "recall": _ratio(kt, int((true & m).sum())),
                "n_kept": int((k & m).sum()), "n_true": int((true & m).sum()), "n_kept_true": kt}

    out = score(np.ones(len(k), dtype=bool))
    out["per_kind"] = {name: score(kd == c) for c, name in enumerate(INTERACTION_KINDS) if (kd == c).any()}
    return out


def estimated_surface_truth(points: np.ndarray, order: np.ndarray, link: np.ndarray, true_points: np.ndarray,
                            true_link: np.ndarray, surfaces: list, surface_tol_m: float = 0.5,
                            link_tol_m: float = 2.0) -> np.ndarray:
    """Which IPs of estimated paths are true surface points (the definition of the module docstring).

    Parameters
    ----------
    points : (N, 3) float
        IPs [m].
    order : (N,) int
        Matched true order of each estimate (-2 unmatched, -1 point scatterer, 0 LoS, 1, 2, ...).
    link : (N, 2) int
        (BS, UE sample) of each IP.
    true_points : (G, 3) float
        Interaction points of the traced single-bounce paths [m] (non-finite rows ignored).
    true_link : (G, 2) int
        Their (BS, UE sample).
    surfaces : list of (vertices, triangles)
        True surface meshes (facades, ground); None or empty entries skipped.
    surface_tol_m, link_tol_m : float
        Largest distance [m] to a true surface, and to a true single-bounce point of the IP's own link.

    Returns
    -------
    (N,) bool
    """
    from scipy.spatial import cKDTree

    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    o = np.asarray(order, dtype=np.int64).reshape(-1)
    lk = np.asarray(link, dtype=np.int64).reshape(-1, 2)
    tp = np.asarray(true_points, dtype=np.float64).reshape(-1, 3)
    tl = np.asarray(true_link, dtype=np.int64).reshape(-1, 2)
    if not (len(o) == len(lk) == len(p)) or len(tp) != len(tl):
        raise ValueError(f"points, order and link need one row per IP, true_points and true_link one per true point; "
                         f"got {len(p)}, {len(o)}, {len(lk)} and {len(tp)}, {len(tl)}")
    ok = np.isin(o, (1, -1, -2)) & np.all(np.isfinite(p), axis=1)
    fin = np.all(np.isfinite(tp), axis=1)
    tp, tl = tp[fin], tl[fin]
    if not ok.any() or not len(tp):
        return np.zeros(len(p), dtype=bool)
    d_surf = np.full(len(p), np.inf)
    for m in surfaces:
        if m is not None and len(m[1]):
            d_surf[ok] = np.minimum(d_surf[ok], _dist(p[ok], m))
    # nearest true single-bounce point of the same link: the link index as a fourth coordinate, spaced farther
    # apart than any distance in the data, so a KD-tree never pairs points of two links within link_tol_m
    _, inv = np.unique(np.concatenate([lk[ok], tl]), axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    both = np.concatenate([p[ok], tp])
    gap = 10.0 * (float(np.ptp(both, axis=0).max()) + float(link_tol_m) + 1.0)
    tree = cKDTree(np.column_stack([tp, inv[ok.sum():] * gap]))
    d_link, _ = tree.query(np.column_stack([p[ok], inv[:ok.sum()] * gap]), distance_upper_bound=float(link_tol_m) * 1.001)
    out = np.zeros(len(p), dtype=bool)
    out[ok] = (d_surf[ok] <= surface_tol_m) & (d_link <= link_tol_m)
    return out


def horizontal_mesh(scene, min_abs_normal_z: float = 0.9) -> tuple[np.ndarray, np.ndarray]:
    """The horizontal triangles (|n_z| >= ``min_abs_normal_z``) of a scene: ground and roofs.

    Returns
    -------
    vertices (V, 3) float64, triangles (F, 3) int64 (F may be 0)
    """
    vs, ts, off = [], [], 0
    for o in scene.objects:
        v = np.asarray(o.mesh.vertices, dtype=np.float64)
        t = np.asarray(o.mesh.triangles, dtype=np.int64)
        n = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])
        nn = np.linalg.norm(n, axis=1)
        keep = (nn > 0) & (np.abs(n[:, 2]) >= min_abs_normal_z * np.maximum(nn, 1e-300))
        vs.append(v)
        ts.append(t[keep] + off)
        off += len(v)
    if not vs:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    return np.concatenate(vs), np.concatenate(ts)


def _dist(points: np.ndarray, mesh: tuple[np.ndarray, np.ndarray] | None) -> np.ndarray:
    if mesh is None or len(mesh[1]) == 0:
        return np.full(len(points), np.inf)
    return np.nan_to_num(distances_to_mesh(points, *mesh), nan=np.inf)


def _element_samples(element, n: int, rng: np.random.Generator) -> np.ndarray:
    v, t = element.vertices, element.triangles
    if len(t) == 0:
        return np.zeros((0, 3))
    return sample_mesh_points(v, t, n, rng)


def element_kind_checks(points: np.ndarray, element_kind: np.ndarray, order: np.ndarray, facades, ground=None,
                        elements: list | None = None, threshold_m: float = 2.0, ground_tol_m: float = 0.5,
                        span_fraction: float = 0.1, samples_per_element: int = 400, rng=0) -> dict:
    """Where the IPs of each element kind lie, and which elements span two surfaces.

    Parameters
    ----------
    points : (N, 3) float
        IPs [m].
    element_kind : (N,) int
        Kind code of each IP's element (0 facade, 1 ground, 2 other, -1 not in the map).
    order : (N,) int
        True path order (single bounce: 1 or -1).
    facades, ground : (vertices, triangles)
        True facade (vertical) and horizontal meshes (:func:`radiomap.metrics.maps.facade_mesh`,
        :func:`horizontal_mesh`).
    elements : list of MapElement, optional
        For the spanning test (None entries skipped).
    threshold_m, ground_tol_m, span_fraction, samples_per_element
        See the module docstring.

    Returns
    -------
    dict
        ``facade_ips``, ``facade_ips_within``, ``facade_within_fraction``, ``ground_ips_true``,
        ``ground_ips_in_ground_elements``, ``ground_in_ground_fraction``, ``n_elements_spanning``,
        ``spanning_elements`` (indices), ``n_elements_checked``.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    ek = np.asarray(element_kind, dtype=np.int64).reshape(-1)
    o = np.asarray(order, dtype=np.int64).reshape(-1)
    if not (len(ek) == len(o) == len(p)):
        raise ValueError(f"points, element_kind and order must have one row per IP; got {len(p)}, {len(ek)}, {len(o)}")
    df = _dist(p, facades)
    dg = _dist(p, ground)
    fac = ek == 0
    n_fw = int((fac & (df <= threshold_m)).sum())
    on_ground = ((o == 1) | (o == -1)) & (dg <= ground_tol_m) & (dg < df)
    n_gg = int((on_ground & (ek == 1)).sum())
    g = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    spanning, checked = [], 0
    for i, e in enumerate(elements or []):
        if e is None or len(e.triangles) == 0:
            continue
        s = _element_samples(e, samples_per_element, g)
        mesh = facades if e.kind == "facade" else ground if e.kind == "ground" else None
        d = _dist(s, mesh) if mesh is not None else np.minimum(_dist(s, facades), _dist(s, ground))
        checked += 1
        if np.mean(d > threshold_m) > span_fraction:
            spanning.append(i)
    return {"facade_ips": int(fac.sum()), "facade_ips_within": n_fw, "facade_within_fraction": _ratio(n_fw, int(fac.sum())),
            "ground_ips_true": int(on_ground.sum()), "ground_ips_in_ground_elements": n_gg,
            "ground_in_ground_fraction": _ratio(n_gg, int(on_ground.sum())), "n_elements_spanning": len(spanning),
            "spanning_elements": spanning, "n_elements_checked": checked}


def element_area_scores(elements: list, facades, ground=None, threshold_m: float = 1.0, n_samples: int = 20000,
                        reference_points: np.ndarray | None = None, reference_radius_m: float = 5.0,
                        z_range: tuple[float, float] | None = None, rng=0) -> dict:
    """Precision / recall of the map elements' area against the true surfaces (see the module docstring).

    Parameters
    ----------
    elements : list of MapElement
        None entries and empty polygons skipped.
    facades, ground : (vertices, triangles)
        True vertical and horizontal meshes (``ground`` optional).
    threshold_m : float
        Distance [m] within which an element sample or a surface sample counts as matched.
    n_samples : int
        Samples over the elements' total area and over the true surfaces, each.
    reference_points : (K, 3) float, optional
        True single-bounce IPs: the recall then counts only true surface within ``reference_radius_m``.
    z_range : (float, float), optional
        Only the facade band with z in this range [m] for the recall.

    Returns
    -------
    dict
        ``precision``, ``recall``, ``area_m2`` (elements), ``per_kind`` precision, ``recall_per_kind``
        (facade, ground), ``n_surface_samples`` (true-surface samples the recall counted).
    """
    g = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    els = [e for e in elements if e is not None and len(e.triangles)]
    out = {"precision": float("nan"), "recall": 0.0, "area_m2": float(sum(e.area_m2 for e in els)), "per_kind": {}}
    surf = [m for m in (facades, ground) if m is not None and len(m[1])]
    if not surf:
        raise ValueError("element_area_scores needs at least one true surface mesh; got none")
    if els:
        areas = np.array([e.area_m2 for e in els])
        counts = np.maximum(1, np.round(n_samples * areas / max(areas.sum(), 1e-12)).astype(int))
        hit, tot = {}, {}
        for e, c in zip(els, counts):
            s = _element_samples(e, int(c), g)
            mesh = facades if e.kind == "facade" else ground if e.kind == "ground" else None
            d = _dist(s, mesh) if mesh is not None else np.min([_dist(s, m) for m in surf], axis=0)
            hit[e.kind] = hit.get(e.kind, 0) + int((d <= threshold_m).sum())
            tot[e.kind] = tot.get(e.kind, 0) + len(s)
        out["precision"] = _ratio(sum(hit.values()), sum(tot.values()))
        out["per_kind"] = {k: _ratio(hit[k], tot[k]) for k in tot}
    kinds = [("facade", facades, z_range), ("ground", ground, None)]
    kinds = [(k, m, z) for k, m, z in kinds if m is not None and len(m[1])]
    area = np.array([float(np.sum(0.5 * np.linalg.norm(np.cross(m[0][m[1][:, 1]] - m[0][m[1][:, 0]],
                                                                 m[0][m[1][:, 2]] - m[0][m[1][:, 0]]), axis=1)))
                     for _, m, _ in kinds])
    parts = []
    for (k, m, z), a_k in zip(kinds, area):
        s = sample_mesh_points(m[0], m[1], max(1, int(round(n_samples * a_k / area.sum()))), g, z)
        if reference_points is not None:
            from .maps import nearest_distances

            ref = np.asarray(reference_points, dtype=np.float64).reshape(-1, 3)
            ref = ref[np.all(np.isfinite(ref), axis=1)]
            s = s[nearest_distances(s, ref) <= reference_radius_m] if len(ref) else s[:0]
        parts.append((k, s))
    samples = np.concatenate([s for _, s in parts]) if parts else np.zeros((0, 3))
    if els and len(samples):
        vs, ts, off = [], [], 0
        for e in els:
            vs.append(e.vertices)
            ts.append(e.triangles + off)
            off += len(e.vertices)
        d = distances_to_mesh(samples, np.concatenate(vs), np.concatenate(ts))
        out["recall"] = float(np.mean(d <= threshold_m))
        i = 0
        out["recall_per_kind"] = {}
        for k, s in parts:
            out["recall_per_kind"][k] = float(np.mean(d[i:i + len(s)] <= threshold_m)) if len(s) else float("nan")
            i += len(s)
    out["n_surface_samples"] = int(len(samples))
    return out


def facade_line_iou(elements: list, footprints: list, width_m: float = 1.0) -> float:
    """IoU of the facade elements' x-y lines and the true building outlines, both buffered by ``width_m``.

    Parameters
    ----------
    elements : list of MapElement
        Only kind ``facade`` counts (None skipped).
    footprints : list of shapely polygons
        True building footprints (:func:`radiomap.metrics.maps.building_footprints`).

    Returns
    -------
    float
        In [0, 1]; 0 without facade elements.
    """
    import shapely
    from shapely.geometry import LineString

    lines = []
    for e in elements:
        if e is None or e.kind != "facade" or e.polygon.is_empty:
            continue
        u0, u1, _, _ = e.extent
        a, b = e.to_world(np.array([[u0, 0.0], [u1, 0.0]]))
        lines.append(LineString([a[:2], b[:2]]).buffer(width_m, cap_style="flat"))
    if not lines or not footprints:
        return 0.0
    est = shapely.union_all(lines)
    ref = shapely.union_all([f.boundary.buffer(width_m, cap_style="flat") for f in footprints])
    u = est.union(ref).area
    return float(est.intersection(ref).area / u) if u > 0 else 0.0
