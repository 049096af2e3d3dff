"""Geometric tests of multi-bounce ghosts in a planar map, beyond the front envelope of :func:`.planes.front_refit`.

The IP of a path with two interactions, computed from its delay and its departure direction, lies
beyond its first bounce point on the BS ray. The tests here use that (and, last, the IPs' spread on their
element):

* :func:`below_ground`: the ground is opaque, so an IP below the main ground plane (devices above it)
  is a ghost (a ground-then-facade path's IP is the facade point's mirror image); :func:`uncovered_ground` leaves
  ghost layers under the ground out of its local reference;
* :func:`ground_bounce_ghosts`: a facade IP whose excess length matches the facade-then-ground double
  bounce predicted by the image method better than the single bounce (ghosts a few tenths behind
  the facade, inside the front-envelope test's noise band);
* :func:`reassign_behind`: IPs flagged behind their element that lie on another element (where two
  walls meet) move to it instead of being discarded;
* :func:`front_layers` / :func:`front_layer_of`: a small element just *in front of* a larger, established one and
  parallel to it is a duplicate of that surface (estimates of its paths placed off it), not a surface of its own;
  :func:`adopt_onto` picks those of its IPs that the surface's plane explains (they join it);
* :func:`nearer_ground`: facade IPs at a wall's foot nearer the ground plane than the wall's go to the ground;
* :func:`link_residual_outliers`: among several IPs of one link on one element, those off its plane by more
  than the element's own robust spread are outliers of their estimates.
"""
from __future__ import annotations

import numpy as np

__all__ = ["below_ground", "uncovered_ground", "ground_bounce_ghosts", "reassign_behind", "front_layers"]


def below_ground(pts: np.ndarray, dev, ground, depth_m: float, k_local: int = 16,
                 local_indices: np.ndarray | None = None) -> np.ndarray:
    """(N,) bool: IPs deeper than ``max(depth_m, 4 rms)`` below the main ground element's plane while their
    BS and UE are above it, and as deep below the local ground: the median height (over the plane) of the
    ``k_local`` ground IPs nearest in the plane (``local_indices``: the IPs of every ground element, by default
    the main one's). The ground is opaque: an IP below it lies beyond the first bounce of its path (a
    ground-then-facade path's IP is the mirror image of the facade point, metres below), so it is a ghost. The
    local test keeps a plane fitted a degree off level (a street's grade, or ghost layers on one side of it)
    from flagging true ground IPs tens of metres away: in the estimated diffuse reproduction of t_junction a
    ground element tilted 0.8 degrees put its plane 0.6-1 m above the street 60 m away and flagged 20 true
    ground IPs there, all in a ground element of their own. ``k_local = 0``: the plane alone."""
    n, d = ground.normal, ground.offset
    if n[2] < 0:
        n, d = -n, -d
    tol = max(float(depth_m), 4.0 * float(ground.rms_m))
    above = (dev[0] @ n - d > 0) & (dev[1] @ n - d > 0)
    h = pts @ n - d
    out = (h < -tol) & above
    gi = np.asarray(ground.indices if local_indices is None else local_indices, dtype=np.int64)
    if k_local and out.any() and len(gi):
        from scipy.spatial import cKDTree

        ax = ground.axes
        k = min(int(k_local), len(gi))
        q = np.flatnonzero(out)
        _, j = cKDTree(pts[gi] @ ax.T).query(pts[q] @ ax.T, k=k)
        local = np.median(h[gi][np.asarray(j).reshape(len(q), k)], axis=1)
        out[q] = h[q] - local < -tol
    return out


def uncovered_ground(pts: np.ndarray, groups: list, main: int, ground, depth_m: float, radius_m: float,
                     k_nearest: int = 8, min_above: int = 3) -> np.ndarray:
    """Concatenated IPs of the ground elements that may stand for the local ground in :func:`below_ground`.

    The ground is opaque: a layer of IPs with ground IPs of another element right above it (within ``radius_m`` in
    the plane, more than ``tol = max(depth_m, 4 rms)`` higher) lies under the ground, a mirror-image ghost layer,
    however dense; as the local reference it would hide itself (the median of its own nearest IPs). A group whose
    median height is more than ``tol`` below the main ground plane is left out when most of its IPs have at least
    ``min_above`` of their ``k_nearest`` nearest IPs of the other groups (in the plane, within ``radius_m``) more
    than ``tol`` above them. The main group and groups at the plane's height always count, so a true ground piece
    below a plane fitted off level, with no ground above it, still does.

    Parameters
    ----------
    pts : (N, 3) float
        The cloud [m].
    groups : list of (M_i,) int
        IP indices of each ground element.
    main : int
        Position of the main ground element in ``groups``.
    ground : MapElement
        The main ground element (plane, axes, rms).
    depth_m : float
        Smallest tolerance [m] (as in :func:`below_ground`).
    radius_m : float
        In-plane search radius [m].
    k_nearest, min_above : int
        Neighbours queried, and how many of them above make an IP covered.

    Returns
    -------
    (M,) int64
        The indices of the groups kept, concatenated (empty for no groups).
    """
    if not groups:
        return np.zeros(0, dtype=np.int64)
    n, d = ground.normal, ground.offset
    if n[2] < 0:
        n, d = -n, -d
    tol = max(float(depth_m), 4.0 * float(ground.rms_m))
    ax = ground.axes
    keep = np.ones(len(groups), dtype=bool)
    for g, gi in enumerate(groups):  # few groups; only those below the plane are tested
        h = pts[gi] @ n - d
        if g == main or not len(gi) or np.median(h) >= -tol:
            continue
        other = np.concatenate([x for j, x in enumerate(groups) if j != g and keep[j]] or [np.zeros(0, np.int64)])
        if not len(other):
            continue
        from scipy.spatial import cKDTree

        k = min(int(k_nearest), len(other))
        dist, j = cKDTree(pts[other] @ ax.T).query(pts[gi] @ ax.T, k=k, distance_upper_bound=float(radius_m))
        dist, j = np.asarray(dist).reshape(len(gi), k), np.asarray(j).reshape(len(gi), k)
        found = np.isfinite(dist)
        ho = np.where(found, (pts[other[np.where(found, j, 0)]] @ n - d), -np.inf)
        covered = ((ho > h[:, None] + tol) & found).sum(axis=1) >= int(min_above)
        keep[g] = covered.mean() <= 0.5
    return np.concatenate([x for x, kp in zip(groups, keep) if kp] or [np.zeros(0, np.int64)]).astype(np.int64)


def ground_bounce_ghosts(points: np.ndarray, element, bs_position: np.ndarray, ue_position: np.ndarray,
                         ground_normal: np.ndarray, ground_offset: float, min_separation: float = 2.0) -> np.ndarray:
    """Per-link test of the facade-then-ground double bounce: which of a facade element's IPs are its ghosts.

    For an IP ``X`` of element plane ``P`` with devices ``B`` and ``U``, let ``W`` be where the ray
    ``B -> X`` meets ``P`` (the first bounce if ``X`` is a ghost of it). Its measured excess length
    ``e = |BX| + |XU| - |BW| - |WU|`` is 0 for a single bounce at ``W`` (up to noise) and, for the path
    ``B -> W -> ground -> U``, equals ``g = |W U'| - |W U|`` with ``U'`` the UE mirrored in the ground
    plane (image method). ``g`` grows with the bounce height and the UE height and falls with range
    (``g ~ 2 h_W h_U / rho``); such a ghost lies ``~ g / 2`` behind the facade, inside the noise band of
    the front-envelope test when ``g`` is small. Given ``g`` per IP, the two hypotheses are told apart by
    ``e > g / 2`` (equal noise on both, equal priors), wherever they are far enough apart to decide:
    ``g > min_separation * sigma_e``, with ``sigma_e`` the RMS of the negative excesses (true IPs scatter
    on both sides of 0, ghosts only above it). Elsewhere nothing is flagged.

    Parameters
    ----------
    points : (N, 3) float
        The cloud [m]; ``element.indices`` index it.
    element : MapElement
        A facade element (its plane).
    bs_position, ue_position : (N, 3) float
        Per-point devices [m].
    ground_normal, ground_offset : (3,) float, float
        The ground plane ``n . x = offset``.
    min_separation : float
        Smallest ``g / sigma_e`` at which the test decides.

    Returns
    -------
    (M,) bool
        For each of ``element.indices``: a ghost of the facade-ground double bounce.
    """
    idx = element.indices
    x = np.asarray(points, dtype=np.float64)[idx]
    b = np.asarray(bs_position, dtype=np.float64)[idx]
    u = np.asarray(ue_position, dtype=np.float64)[idx]
    n, d = element.normal, float(element.offset)
    sb, sx = b @ n - d, x @ n - d
    den = sb - sx
    ok = np.abs(den) > 1e-9
    t = np.where(ok, sb / np.where(ok, den, 1.0), np.nan)
    ok &= t > 0
    w = b + t[:, None] * (x - b)
    ng = np.asarray(ground_normal, dtype=np.float64)
    u_img = u - 2.0 * (u @ ng - float(ground_offset))[:, None] * ng
    nrm = np.linalg.norm
    g = nrm(w - u_img, axis=1) - nrm(w - u, axis=1)
    e = nrm(x - b, axis=1) + nrm(x - u, axis=1) - nrm(w - b, axis=1) - nrm(w - u, axis=1)
    neg = e[ok & (e < 0)]
    if len(neg) < 3:
        return np.zeros(len(idx), dtype=bool)
    sigma = float(np.sqrt(np.mean(neg ** 2)))
    return ok & (g > float(min_separation) * sigma) & (e > 0.5 * g)


def reassign_behind(pts: np.ndarray, el: np.ndarray, elements: list, behind: np.ndarray, depth_m: float,
              margin_m: float, k_nearest: int = 16, dev: tuple | None = None,
              clearance_m: float | None = None) -> np.ndarray:
    """Points flagged behind their element, or clustered in none, that lie on another element (within
    ``depth_m`` of its plane, within ``margin_m`` of its in-plane extent: a point where two walls meet, given
    to the larger one, or one of a piece too small to be an element; candidates: the elements of its
    ``k_nearest`` nearest element IPs) move to that element (``el`` is updated in place); the others stay flagged (points in no element stay in none). With ``dev`` (per-point BS and UE
    positions) and ``clearance_m`` a point moves only to a plane that can serve its devices
    (:func:`~.planes.plane_serves`). Returns the new ``behind`` mask."""
    idx = np.flatnonzero(behind)
    if not len(idx) or len(elements) < 2:
        return behind
    from scipy.spatial import cKDTree

    from .clustering import query_workers

    # candidates: the elements of the k nearest element IPs within margin + depth (linear; a dense
    # M x E test costs 1e5 x 1e3 on dense multipath)
    members = np.concatenate([e.indices for e in elements])
    owner = np.repeat(np.arange(len(elements)), [len(e.indices) for e in elements])
    if not len(members):
        return behind
    k = min(k_nearest, len(members))
    q = pts[idx]
    dist_nn, j = cKDTree(pts[members]).query(q, k=k, distance_upper_bound=margin_m + depth_m,
                                             workers=query_workers(len(q)))
    j = j.reshape(len(idx), k)
    ok = np.isfinite(np.asarray(dist_nn).reshape(len(idx), k))
    rows, cols = np.nonzero(ok)
    cand = owner[j[rows, cols]]
    key = np.sort(rows * len(elements) + cand)  # unique (point, element) pairs on one int64 key
    key = key[np.r_[True, key[1:] != key[:-1]]] if len(key) else key
    rows, cand = key // len(elements), key % len(elements)
    n = np.stack([e.normal for e in elements])
    d = np.array([e.offset for e in elements])
    ext = np.array([e.extent for e in elements])
    cen = np.stack([e.center for e in elements])
    axes = np.stack([e.axes for e in elements])
    x = q[rows]
    dist = np.abs(np.einsum("ij,ij->i", x, n[cand]) - d[cand])
    uv = np.einsum("ij,ikj->ik", x - cen[cand], axes[cand])
    m, ex = margin_m, ext[cand]
    good = ((dist <= depth_m) & (uv[:, 0] >= ex[:, 0] - m) & (uv[:, 0] <= ex[:, 1] + m)
            & (uv[:, 1] >= ex[:, 2] - m) & (uv[:, 1] <= ex[:, 3] + m) & (cand != el[idx[rows]]))
    if dev is not None and clearance_m is not None:
        from .planes import sides_serve

        pt = idx[rows]
        good &= sides_serve(np.einsum("ij,ij->i", dev[0][pt], n[cand]) - d[cand],
                            np.einsum("ij,ij->i", dev[1][pt], n[cand]) - d[cand], clearance_m)
    rows, cand, dist = rows[good], cand[good], dist[good]
    o = np.lexsort((dist, rows))  # nearest plane first within each point
    rows, cand = rows[o], cand[o]
    first = np.r_[True, rows[1:] != rows[:-1]] if len(rows) else np.zeros(0, dtype=bool)
    el[idx[rows[first]]] = cand[first]
    out = behind.copy()
    out[idx[rows[first]]] = False
    out[el < 0] = False
    return out


def front_layers(pts: np.ndarray, elements: list, el: np.ndarray, members: np.ndarray, dev, established: np.ndarray,
                 max_depth_m: float = 1.5, margin_m: float = 1.5, max_angle_rad: float = float(np.deg2rad(10.0)),
                 min_overlap: float = 0.5, min_ratio: float = 4.0) -> np.ndarray:
    """(E,) bool: elements that are front layers of a larger established element of their kind
    (:func:`front_layer_of` ``>= 0``)."""
    return front_layer_of(pts, elements, el, members, dev, established, max_depth_m, margin_m, max_angle_rad,
                          min_overlap, min_ratio) >= 0


def front_layer_of(pts: np.ndarray, elements: list, el: np.ndarray, members: np.ndarray, dev, established: np.ndarray,
                   max_depth_m: float = 1.5, margin_m: float = 1.5, max_angle_rad: float = float(np.deg2rad(10.0)),
                   min_overlap: float = 0.5, min_ratio: float = 4.0) -> np.ndarray:
    """(E,) int: for each element, the larger established element of its kind it is a front layer of (-1: none).

    Ghosts lie *behind* a surface (:func:`~.planes.front_refit`); in front of it, within a metre or so, lie
    the surface's own IPs from estimates placed off it (a delay or departure-angle bias shared by a few paths
    of one link: in the estimated diffuse reproduction of t_junction, patches of 5-13 matched single bounces
    0.7-0.9 m in front of the walls, and layers of 30-70 IPs 0.5-0.9 m above the ground). Such a patch makes
    a small element of its own, parallel to the surface; it is no second surface, and as an occluder it
    stands a wall in front of the true one. Element ``S`` is a front layer of ``L`` when both have the same
    kind, their normals are within ``max_angle_rad``, ``L`` has at least ``min_ratio`` times as many IPs and
    is *established* (most of its IPs seen). Both guard the true wall in front of a ghost layer: a ghost plane
    hidden behind the wall is not established, and one that is (the wall's IPs cover only a band of heights)
    is not much larger than the wall (true paths + noise, t_junction with the ground, run 11: a 17-IP strip
    of the wall 1.1 m in front of a 41-IP ghost element; the duplicates of the estimated runs are 1/8 to
    1/60 of their surface). The median depth of ``S``'s IPs in front of ``L``'s plane (on the side of ``L``'s devices)
    is in (0, ``max_depth_m``], and at least ``min_overlap`` of them project into ``L``'s in-plane extent
    grown by ``margin_m``. Of several such ``L``, the largest.

    Parameters
    ----------
    pts : (N, 3) float
        The cloud [m].
    elements : list of MapElement
    el : (N,) int
        Element of each IP (-1 none).
    members : (N,) bool
        The IPs that count (e.g. in the map and not flagged as ghosts).
    dev : ((N, 3), (N, 3)) float
        Per-IP BS and UE positions [m].
    established : (E,) bool
        Elements most of whose IPs are seen (:func:`~.occlusion.trusted_visibility`).

    Returns
    -------
    (E,) int64
    """
    ne = len(elements)
    out = np.full(ne, -1, dtype=np.int64)
    if ne < 2:
        return out
    el = np.asarray(el, dtype=np.int64)
    idx = np.flatnonzero(np.asarray(members, dtype=bool) & (el >= 0))
    idx = idx[np.argsort(el[idx], kind="stable")]  # member IPs grouped by element
    e_of = el[idx]
    size = np.bincount(e_of, minlength=ne)
    start = np.searchsorted(e_of, np.arange(ne + 1))
    nrm = np.stack([e.normal for e in elements])
    off = np.array([e.offset for e in elements])
    kind = np.array([e.kind for e in elements])
    # the front side of each element: where most of its IPs' devices are (one grouped median)
    depth_dev = np.concatenate([np.einsum("ij,ij->i", dev[0][idx], nrm[e_of]) - off[e_of],
                                np.einsum("ij,ij->i", dev[1][idx], nrm[e_of]) - off[e_of]])
    med = _group_median(depth_dev, np.concatenate([e_of, e_of]), ne) if len(idx) else np.zeros(ne)
    side = np.where(np.nan_to_num(med, nan=1.0) >= 0, 1.0, -1.0)
    parallel = np.abs(nrm @ nrm.T) >= np.cos(max_angle_rad)
    cand = (parallel & (kind[:, None] == kind[None, :]) & (size[None, :] >= min_ratio * size[:, None]) & (size[:, None] > 0)
            & np.asarray(established, dtype=bool)[None, :])
    np.fill_diagonal(cand, False)
    pa, pb = np.nonzero(cand)
    o = np.lexsort((-size[pb], pa))  # per small element, its larger candidates largest first
    for a, b in zip(pa[o], pb[o]):  # a: the small element, b: the larger one (candidate pairs are few)
        if out[a] >= 0:
            continue
        q = pts[idx[start[a]:start[a + 1]]]
        t = side[b] * (q @ nrm[b] - off[b])
        dmed = float(np.median(t))
        if not 0.0 < dmed <= max_depth_m:
            continue
        e = elements[b]
        uv = (q - e.center) @ e.axes.T
        u0, u1, v0, v1 = e.extent
        inside = ((uv[:, 0] >= u0 - margin_m) & (uv[:, 0] <= u1 + margin_m) & (uv[:, 1] >= v0 - margin_m)
                  & (uv[:, 1] <= v1 + margin_m))
        if inside.mean() >= min_overlap:
            out[a] = b
    return out


def adopt_onto(pts: np.ndarray, el: np.ndarray, idx: np.ndarray, target: np.ndarray, elements: list, dev,
               tol_m: float) -> np.ndarray:
    """(M,) int: the IPs among ``idx`` that element ``target[el[i]]``'s plane explains as the RANSAC search counts
    inliers (:func:`~.planes.plane_inliers`: within ``tol_m`` of it, its BS and UE on one side and clear of it by
    ``tol_m``), so that they may move to it. ``el`` is not changed."""
    from .planes import sides_serve

    idx = np.asarray(idx, dtype=np.int64)
    if not len(idx):
        return idx
    b = np.asarray(target, dtype=np.int64)[np.asarray(el)[idx]]
    has = b >= 0  # -1: the IP's layer has no surface to move to
    idx, b = idx[has], b[has]
    if not len(idx):
        return idx
    nrm = np.stack([e.normal for e in elements])[b]
    off = np.array([e.offset for e in elements])[b]
    near = np.abs(np.einsum("ij,ij->i", pts[idx], nrm) - off) <= tol_m
    ok = near & sides_serve(np.einsum("ij,ij->i", dev[0][idx], nrm) - off, np.einsum("ij,ij->i", dev[1][idx], nrm) - off,
                            tol_m)
    return idx[ok]


def nearer_ground(pts: np.ndarray, elements: list, ground: int, dev, tol_m: float) -> list[np.ndarray]:
    """Per element, the IPs of a facade element that lie nearer the ground element ``ground``'s plane than their own
    facade's plane, within ``tol_m`` of the ground plane with their BS and UE above it by ``tol_m`` (index arrays into
    ``pts``; empty for the other elements).

    The plane search gives a point within the tolerance of two planes to the larger plane (:func:`~.planes.
    segment_elements`); at the foot of a wall that is the facade, whose RANSAC band of ``tol_m`` reaches into the
    street while the bounce there is a ground bounce (in the estimated diffuse reproduction of t_junction, 9-18
    true ground IPs per run). Nearest plane wins instead, as for two walls meeting at a corner
    (:func:`reassign_behind`)."""
    from .planes import plane_serves

    g = elements[ground]
    out = []
    for e in elements:
        if e is None or e.kind != "facade" or not len(e.indices):
            out.append(np.zeros(0, dtype=np.int64))
            continue
        idx = e.indices
        q = pts[idx]
        dg = np.abs(q @ g.normal - g.offset)
        df = np.abs(q @ e.normal - e.offset)
        ok = (dg <= tol_m) & (dg < df)
        if ok.any():
            ok[ok] = plane_serves(g.normal, g.offset, dev[0][idx[ok]], dev[1][idx[ok]], tol_m)
        out.append(idx[ok])
    return out


def link_residual_outliers(pts: np.ndarray, el: np.ndarray, members: np.ndarray, link: np.ndarray, normals: np.ndarray,
                           offsets: np.ndarray, k_sigma: float = 2.5, floor_m: float = 0.5,
                           min_link_ips: int = 3) -> np.ndarray:
    """(N,) bool: IPs off their element's plane by more than the element's own robust spread, among links that put
    several IPs on it.

    A link that meets an element once (a specular bounce) gives it one IP, whose offset from the plane is that link's
    error (its UE fix, its estimates) and cannot be told from the surface's own spread. A link with many IPs on
    one element (diffuse scattering off its tiles: up to tens per wall among the strongest 50 paths) samples the
    wall many times with one fix; among those, one lying far off the plane is an outlier of its estimate, not a
    displaced surface. Per element, over its ``members`` IPs: the signed residuals ``r`` to its plane, their median
    ``m`` and robust spread ``s = 1.4826 MAD(r)``; an IP is flagged when its (element, link) group has at least
    ``min_link_ips`` member IPs and ``|r - m| > max(k_sigma s, floor_m)``. Each element is judged against its
    own noise (tight specular planes, spread diffuse ones); the floor (the RANSAC tolerance by default) keeps a
    very tight element from rejecting IPs a few tenths off. IPs of links seen fewer than ``min_link_ips`` times on the element are never
    flagged, so a specular map (one IP per link and wall) is left as it is.

    Parameters
    ----------
    pts : (N, 3) float
        The cloud [m].
    el : (N,) int
        Element of each IP (-1 none).
    members : (N,) bool
        The IPs that count (e.g. the ones kept so far); only these are flagged and only these set ``m`` and ``s``.
    link : (N, 2) int
        (BS, UE sample) of each IP.
    normals, offsets : (E, 3), (E,) float
        Each element's plane ``n . x = offset``.
    k_sigma, floor_m : float
        Gate in robust sigmas, and its smallest value [m].
    min_link_ips : int
        Smallest (element, link) group the gate applies to.

    Returns
    -------
    (N,) bool
    """
    el = np.asarray(el, dtype=np.int64)
    out = np.zeros(len(el), dtype=bool)
    idx = np.flatnonzero(np.asarray(members, dtype=bool) & (el >= 0))
    if not len(idx):
        return out
    e = el[idx]
    r = np.einsum("ij,ij->i", np.asarray(pts, dtype=np.float64)[idx], np.asarray(normals, dtype=np.float64)[e]) \
        - np.asarray(offsets, dtype=np.float64)[e]
    ne = int(e.max()) + 1
    med = _group_median(r, e, ne)
    dev = np.abs(r - med[e])
    s = 1.4826 * _group_median(dev, e, ne)
    lk = dense_columns(np.asarray(link, dtype=np.int64)[idx].reshape(len(idx), -1))
    _, inv, cnt = np.unique(row_keys(np.column_stack([e, lk])), return_inverse=True, return_counts=True)
    grouped = cnt[inv.reshape(-1)] >= int(min_link_ips)
    out[idx] = grouped & (dev > np.maximum(float(k_sigma) * s[e], float(floor_m)))
    return out


def row_keys(rows: np.ndarray) -> np.ndarray:
    """(N,) int64: one key per row of a (N, K) array of non-negative integers, equal exactly for equal rows (mixed
    radix on the columns' ranges; a 1-D ``np.unique`` on them is several times cheaper than ``np.unique(axis=0)``).
    Raises ValueError when the ranges' product does not fit in int64 or a value is negative."""
    r = np.asarray(rows, dtype=np.int64)
    if r.ndim != 2:
        raise ValueError(f"rows must be (N, K); got {r.shape}")
    if not len(r):
        return np.zeros(0, dtype=np.int64)
    if r.min() < 0:
        raise ValueError(f"rows must be >= 0; got a minimum of {int(r.min())}")
    span = r.max(axis=0) + 1
    if float(np.prod(span.astype(np.float64))) >= 2.0 ** 62:
        raise ValueError(f"rows' ranges {span.tolist()} do not fit one int64 key")
    key = np.zeros(len(r), dtype=np.int64)
    for j in range(r.shape[1]):
        key = key * span[j] + r[:, j]
    return key


def dense_columns(rows: np.ndarray) -> np.ndarray:
    """(N, K) int64: each column's values numbered 0, 1, ... in sorted order (ids that may be negative or far apart,
    e.g. 2^31 steps, made fit for :func:`row_keys`; equal rows stay equal, different rows different)."""
    r = np.asarray(rows, dtype=np.int64)
    if r.ndim != 2:
        raise ValueError(f"rows must be (N, K); got {r.shape}")
    return np.column_stack([np.unique(c, return_inverse=True)[1].reshape(-1) for c in r.T]) if len(r) else r


def _group_median(values: np.ndarray, group: np.ndarray, n_groups: int) -> np.ndarray:
    """(n_groups,) float: the median of ``values`` per ``group`` label (NaN for an empty group), by one sort."""
    o = np.lexsort((values, group))
    v, g = values[o], group[o]
    start = np.searchsorted(g, np.arange(n_groups))
    cnt = np.bincount(g, minlength=n_groups)
    out = np.full(n_groups, np.nan)
    ok = cnt > 0
    lo = start[ok] + (cnt[ok] - 1) // 2
    hi = start[ok] + cnt[ok] // 2
    out[ok] = 0.5 * (v[lo] + v[hi])
    return out


__all__ += ["link_residual_outliers", "front_layer_of", "adopt_onto", "nearer_ground", "row_keys", "dense_columns"]
