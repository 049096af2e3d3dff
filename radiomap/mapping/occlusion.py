"""Obstruction-based outlier removal (the pilot-based paper's eqs. 12-14).

An IP of cluster ``c`` stays only if neither the open segment BS -> IP nor the open segment
UE -> IP crosses the hull of any *other* cluster. All hulls go into one Open3D
``RaycastingScene`` (one geometry id per hull); every segment is cast once as a ray of direction
``IP - origin`` and :meth:`RaycastingScene.list_intersections` returns all its hits with their
geometry ids and parametric distances ``t`` (hit = origin + t * direction), so a segment is
blocked when a hit of another cluster's hull has ``t`` strictly between the end margins.
Segments that start inside another hull count as blocked (the exit is hit before the IP).

For the planar map: :func:`occlusion_pairs` keeps every (IP, blocking element) pair so that
:func:`trusted_visibility` can decide, in order of support, which elements are true surfaces (most of
their IPs visible) and which are ghost elements (most hidden behind trusted ones) without casting
again; :func:`facade_occluder` stands a facade element on the ground (its wide gaps left open) and
:func:`~.ghosts.below_ground` flags IPs under the main ground plane.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from ..jit import jit_enabled, njit
from .hulls import Hull
from .polygons import polygon_mesh

__all__ = ["OcclusionResult", "occlusion_mask", "occlusion_pairs", "facade_occluder", 
           "trusted_visibility"]

log = logging.getLogger(__name__)


@dataclass
class OcclusionResult:
    """Obstruction test of N IPs.

    Attributes
    ----------
    visible : (N,) bool
        True where both segments are free of other clusters' hulls (noise IPs: False).
    blocked_bs, blocked_ue : (N,) bool
        Which segment was blocked.
    blocker : (N,) int64
        Cluster of a blocking hull (the lowest index; -1 none).
    """

    visible: np.ndarray
    blocked_bs: np.ndarray
    blocked_ue: np.ndarray
    blocker: np.ndarray


def _check(points, labels, bs_position, ue_position):
    p = np.asarray(points, dtype=np.float64)
    n = len(p)
    lab = np.asarray(labels, dtype=np.int64)
    b = np.asarray(bs_position, dtype=np.float64)
    u = np.asarray(ue_position, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must be (N, 3); got {p.shape}")
    if lab.shape != (n,) or b.shape != (n, 3) or u.shape != (n, 3):
        raise ValueError(f"labels (N,), bs_position and ue_position (N, 3) with N = {n}; got {lab.shape}, "
                         f"{b.shape}, {u.shape}")
    clustered = (lab >= 0) & np.all(np.isfinite(p), 1) & np.all(np.isfinite(b), 1) & np.all(np.isfinite(u), 1)
    return p, lab, b, u, clustered


@njit
def _useful_hits_kernel(splits, t_hit, gids, lut, own, lo):
    """numba twin of the hit filter in :func:`_useful_hits`: per ray its number of useful hits, and their hulls."""
    n = splits.size - 1
    count = np.zeros(n, np.int64)
    hull = np.empty(splits[n], np.int32)
    m = 0
    for r in range(n):
        for h in range(splits[r], splits[r + 1]):
            k = lut[gids[h]]
            t = np.float64(t_hit[h])
            if k != own[r] and t > lo[r] and t < 1.0 - lo[r]:
                hull[m] = k
                m += 1
                count[r] += 1
    return count, hull[:m].copy()


def _useful_hits(hits, lut: np.ndarray, own: np.ndarray, lo: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The hits of one batch of rays that block: of another hull than the ray's IP's (``own``) and strictly between
    the end margins (``lo < t < 1 - lo``). Returns the (R,) int64 count per ray and the (H,) int32 hulls, in ray
    order."""
    splits = hits["ray_splits"].numpy().astype(np.int64)
    t = hits["t_hit"].numpy()
    gids = hits["geometry_ids"].numpy()
    if jit_enabled():
        return _useful_hits_kernel(splits, t, gids, lut, own, lo)
    ray = np.repeat(np.arange(len(own)), np.diff(splits))
    t = t.astype(np.float64)
    hk = lut[gids.astype(np.int64)]
    hit = (hk != own[ray]) & (t > lo[ray]) & (t < 1.0 - lo[ray])
    return np.bincount(ray[hit], minlength=len(own)), hk[hit].astype(np.int32)


@njit
def _merge_pairs_kernel(points, start_bs, count_bs, hull_bs, start_ue, count_ue, hull_ue):
    """numba twin of the key sort in :func:`occlusion_pairs`: each point's (hull, segment) pairs of both
    segments (point ``r``'s hulls of a segment: ``hull[start[r]:start[r] + count[r]]``), sorted and unique,
    points in input order (``points`` ascending)."""
    n = points.size
    total = hull_bs.size + hull_ue.size
    out_p = np.empty(total, np.int64)
    out_h = np.empty(total, np.int64)
    out_s = np.empty(total, np.int8)
    width = 1
    for r in range(n):
        width = max(width, count_bs[r] + count_ue[r])
    buf = np.empty(width, np.int64)
    m = 0
    for r in range(n):
        k = 0
        for j in range(start_bs[r], start_bs[r] + count_bs[r]):
            buf[k] = 2 * hull_bs[j]
            k += 1
        for j in range(start_ue[r], start_ue[r] + count_ue[r]):
            buf[k] = 2 * hull_ue[j] + 1
            k += 1
        for i in range(1, k):  # insertion sort: a handful of hits per ray
            x = buf[i]
            j = i - 1
            while j >= 0 and buf[j] > x:
                buf[j + 1] = buf[j]
                j -= 1
            buf[j + 1] = x
        for i in range(k):
            if i == 0 or buf[i] != buf[i - 1]:
                out_p[m] = points[r]
                out_h[m] = buf[i] >> 1
                out_s[m] = buf[i] & 1
                m += 1
    return out_p[:m], out_h[:m], out_s[:m]


def _hull_scene(hulls: list):
    """An Open3D ``RaycastingScene`` of the hulls with triangles, and the lookup geometry id -> hull index
    (None, None when no hull has triangles)."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    gid_to_hull = {}
    for k, h in enumerate(hulls):
        if h is None or len(h.triangles) == 0:
            continue
        gid = scene.add_triangles(o3d.core.Tensor(h.vertices.astype(np.float32)),
                                  o3d.core.Tensor(h.triangles.astype(np.uint32)))
        gid_to_hull[int(gid)] = k
    if not gid_to_hull:
        return None, None
    lut = np.full(max(gid_to_hull) + 1, -1, dtype=np.int64)
    for g, k in gid_to_hull.items():
        lut[g] = k
    return scene, lut


def _coherent_order(points: np.ndarray, origins: np.ndarray, origin_cell_m: float = 8.0, point_cell_m: float = 2.0
                    ) -> np.ndarray:
    """A permutation of rays (origin -> point) that groups them by origin cell, then by end-point cell: coherent rays
    traverse the same BVH nodes one after the other (1.5-2x faster casts than the cloud's order; each ray's hits are
    its own whatever the order)."""
    def cells(x: np.ndarray, side: float) -> tuple[np.ndarray, float]:
        lo, hi = x.min(axis=0), x.max(axis=0)
        dims = np.floor((hi - lo) / side).astype(np.int64) + 1
        while float(np.prod(dims.astype(np.float64))) >= 2.0 ** 62:  # coarser cells for a huge extent
            side *= 2.0
            dims = np.floor((hi - lo) / side).astype(np.int64) + 1
        c = ((x - lo) * (1.0 / side)).astype(np.int64)  # >= 0: truncation is the floor
        return (c[:, 0] * dims[1] + c[:, 1]) * dims[2] + c[:, 2], float(np.prod(dims.astype(np.float64)))

    kp, n_p = cells(points, point_cell_m)
    ko, n_o = cells(origins, origin_cell_m)
    if n_p * n_o < 2.0 ** 62:  # one key: one sort
        return np.argsort(ko * int(n_p) + kp)
    return np.lexsort((kp, ko))


def occlusion_pairs(points: np.ndarray, labels: np.ndarray, hulls: list[Hull | None], bs_position: np.ndarray,
                    ue_position: np.ndarray, margin_m: float = 1e-3, batch_rays: int = 1 << 17
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every (IP, blocking hull) pair: the hulls of other clusters that cross an IP's BS or UE segment.

    One ray cast per segment (Open3D ``list_intersections``), as in :func:`occlusion_mask`; linear in
    the IPs and their hits. Callers that decide which hulls to trust (the planar map's ghost elements
    must not hide the surfaces in front of them) recount blocking from these pairs without casting again.
    The rays are cast in a spatially coherent order (:func:`_coherent_order`), in batches of ``batch_rays``
    (Open3D's hit lists of all rays at once take about 20 bytes per hit, and dense clouds have tens of hits per
    ray); with numba (:mod:`radiomap.jit`) the hits are filtered and merged into sorted pairs in one pass each,
    else by numpy (the same pairs).

    Parameters
    ----------
    points, labels, hulls, bs_position, ue_position, margin_m
        As :func:`occlusion_mask`.
    batch_rays : int
        Rays per ``list_intersections`` call.

    Returns
    -------
    point : (P,) int64
        IP index of each pair (sorted, unique with ``hull`` and ``segment``).
    hull : (P,) int64
        Index of the blocking hull in ``hulls``.
    segment : (P,) int8
        0 the BS segment, 1 the UE segment.
    """
    import open3d as o3d

    p, lab, b, u, clustered = _check(points, labels, bs_position, ue_position)
    scene, lut = _hull_scene(hulls)
    idx = np.flatnonzero(clustered)
    empty = (np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int8))
    if scene is None or not idx.size:
        return empty
    step = max(1, int(batch_rays))
    starts, counts, found, rows = [], [], [], []
    for origin in (b, u):
        perm = _coherent_order(p[idx], origin[idx])
        order = idx[perm]
        own = lab[order]
        cs, hs = [], []
        for s in range(0, len(order), step):
            j = order[s:s + step]
            o = origin[j]
            d = p[j] - o
            lo = margin_m / np.maximum(np.linalg.norm(d, axis=1), 1e-12)
            rays = np.concatenate([o, d], axis=1).astype(np.float32)
            c, h = _useful_hits(scene.list_intersections(o3d.core.Tensor(rays)), lut, own[s:s + step], lo)
            cs.append(c)
            hs.append(h)
        c = np.concatenate(cs)
        start, count = np.empty(len(idx), dtype=np.int64), np.empty(len(idx), dtype=np.int64)
        start[perm] = np.cumsum(c) - c  # by the rays' positions in idx
        count[perm] = c
        starts.append(start)
        counts.append(count)
        found.append(np.concatenate(hs))
        if not jit_enabled():
            rows.append(np.repeat(order, c))
    if jit_enabled():
        return _merge_pairs_kernel(idx, starts[0], counts[0], found[0], starts[1], counts[1], found[1])
    nh = max(len(hulls), 1)
    key = np.sort(np.concatenate([(r * nh + h) * 2 + seg for seg, (r, h) in enumerate(zip(rows, found))]))
    key = key[np.r_[True, key[1:] != key[:-1]]] if len(key) else key  # sort + runs: faster than np.unique's hash
    return key // (2 * nh), (key // 2) % nh, (key % 2).astype(np.int8)


def occlusion_mask(points: np.ndarray, labels: np.ndarray, hulls: list[Hull | None], bs_position: np.ndarray,
                   ue_position: np.ndarray, margin_m: float = 1e-3) -> OcclusionResult:
    """Visibility of every clustered IP against the hulls of the other clusters.

    Parameters
    ----------
    points : (N, 3) float
        IPs [m], world frame.
    labels : (N,) int
        Cluster labels (index into ``hulls``), -1 noise (never visible).
    hulls : list of Hull or None
        Hull of each cluster.
    bs_position, ue_position : (N, 3) float
        Segment origins [m] of each IP.
    margin_m : float
        Hits closer than this to either end of a segment are ignored [m].

    Returns
    -------
    OcclusionResult
        ``blocker``: the lowest-index blocking hull of each IP (-1 none).
    """
    p, lab, b, u, clustered = _check(points, labels, bs_position, ue_position)
    n = len(p)
    pi, ph, ps = occlusion_pairs(p, lab, hulls, b, u, margin_m)
    blocked_bs = np.zeros(n, dtype=bool)
    blocked_ue = np.zeros(n, dtype=bool)
    blocked_bs[pi[ps == 0]] = True
    blocked_ue[pi[ps == 1]] = True
    blocker = np.full(n, -1, dtype=np.int64)
    if len(pi):
        first = np.r_[True, pi[1:] != pi[:-1]]  # pairs are sorted by point, then hull
        blocker[pi[first]] = ph[first]
    visible = clustered & ~blocked_bs & ~blocked_ue
    return OcclusionResult(visible, blocked_bs, blocked_ue, blocker)


def facade_occluder(element, ground_z: float, max_gap_m: float = 12.0, column_m: float | None = None
                    ) -> Hull:
    """A facade element as an opaque wall for the obstruction test: from ``ground_z`` [m] up to its top, over
    its horizontal extent except its wide gaps (walls stand on the ground; the IPs of a facade show only
    the band of heights where its reflection points fall, and the ghosts of facade-ground double bounces
    lie behind the facade *below* that band).

    The extent is cut into columns ``column_m`` wide (default half the element's polygon radius); a column
    is wall when the polygon reaches into it, or when it lies in a run of empty columns no wider than
    ``max_gap_m`` [m] (sparse IPs leave gaps in a real wall). A wider gap stays open: a street between
    two coplanar walls, where dense multipath may still leave a piece of the plane, is not bridged by the
    element's bounding box."""
    import shapely

    u0, u1, v0, v1 = element.extent
    lo = min(v0, float(ground_z) - float(element.center[2]))
    h = float(column_m) if column_m is not None else 0.5 * float(element.polygon_radius_m)
    nc = max(1, int(np.ceil((u1 - u0) / h)))
    edges = np.linspace(u0, u1, nc + 1)
    strips = shapely.box(edges[:-1], v0 - 1.0, edges[1:], v1 + 1.0)
    wall = shapely.intersects(element.polygon, strips)  # a predicate: no overlay computed (10x faster)
    if not wall.any():
        return Hull(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), "planar", 0.0, 0.0, element.n_points)
    # fill the runs of empty columns between two wall columns that are at most max_gap_m wide
    idx = np.flatnonzero(wall)
    gaps = np.diff(idx) - 1
    for a, g in zip(idx[:-1][(gaps > 0) & (gaps * (u1 - u0) / nc <= max_gap_m)],
                    gaps[(gaps > 0) & (gaps * (u1 - u0) / nc <= max_gap_m)]):
        wall[a + 1:a + 1 + g] = True
    e = np.diff(np.concatenate([[0], wall.astype(np.int8), [0]]))
    s0, s1 = np.flatnonzero(e == 1), np.flatnonzero(e == -1)
    shape = shapely.union_all(shapely.box(edges[s0], lo, edges[s1], v1))
    v, t = polygon_mesh(shape, element)
    return Hull(v, t, "planar", 0.0, float(shape.area), element.n_points)


@njit
def _trust_sweep_kernel(pi, ph, lab, rank, order, size, trust_fraction, ranked, n_points):
    """numba twin of :func:`trusted_visibility`'s sweep: the pairs whose blocker is ranked before the IP's element,
    bucketed by that element's rank (a counting sort, stable: by IP within a bucket), each element's distinct IPs
    blocked by trusted elements counted in rank order; returns the (E,) trusted and the (N,) blocked masks."""
    ne = order.size
    start = np.zeros(ne + 1, np.int64)
    for q in range(pi.size):
        ro = rank[lab[pi[q]]]
        if rank[ph[q]] < ro:
            start[ro + 1] += 1
    for r in range(ne):
        start[r + 1] += start[r]
    fill = start[:ne].copy()
    bp = np.empty(start[ne], np.int64)
    bh = np.empty(start[ne], np.int64)
    for q in range(pi.size):
        ro = rank[lab[pi[q]]]
        if rank[ph[q]] < ro:
            bp[fill[ro]] = pi[q]
            bh[fill[ro]] = ph[q]
            fill[ro] += 1
    trusted = np.zeros(ne, np.bool_)
    for r in range(ne):
        k = order[r]
        if size[k] == 0:
            break
        n_blocked = 0
        last = -1
        for q in range(start[r], start[r + 1]):
            if trusted[bh[q]] and bp[q] != last:
                n_blocked += 1
                last = bp[q]
        trusted[k] = (size[k] - n_blocked) >= trust_fraction * size[k]
    blocked = np.zeros(n_points, np.bool_)
    if ranked:
        for q in range(start[ne]):
            if trusted[bh[q]]:
                blocked[bp[q]] = True
    else:
        for q in range(pi.size):
            if trusted[ph[q]]:
                blocked[pi[q]] = True
    return trusted, blocked


@njit
def _established_blocked_kernel(pi, ph, lab, rank, trusted, est, n_points):
    """numba twin of :func:`_trusted_tail`'s established rule: IPs with a trusted blocker ranked before their
    element, or any trusted blocker when their element is not established."""
    blocked = np.zeros(n_points, np.bool_)
    for q in range(pi.size):
        h = ph[q]
        if trusted[h]:
            own = lab[pi[q]]
            if rank[h] < rank[own] or not est[own]:
                blocked[pi[q]] = True
    return blocked


def trusted_visibility(pts: np.ndarray, el: np.ndarray, cand: np.ndarray, occluders: list, dev,
                        margin_m: float, trust_fraction: float, ranked: bool = False,
                        established_fraction: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Visibility against the *trusted* elements only, and which elements are trusted.

    Dense multipath makes elements of ghosts (mirror images of facades below the ground, layers behind
    walls, planes chained through ghost IPs across a street); as occluders they hide the true surface
    IPs in front of them, and if every element blocks every other, the true walls and the ghosts hide
    each other. A true surface is seen from its devices: most of its IPs are visible; a ghost lies
    beyond the first bounce of its paths, so most of its IPs are hidden behind true surfaces. The
    elements are therefore decided in order of support (most candidate IPs first): an element is
    trusted when at least ``trust_fraction`` of its candidate IPs (``cand``) are visible against the
    trusted elements ranked before it. An IP is then visible when no trusted element crosses its
    segments, or with ``ranked`` no trusted element ranked before its own (a smaller element never hides
    a larger one's IPs: on dense multipath the walls keep their IPs where a plane chained through ghosts
    still crosses the street, but on sparse clouds a large element then keeps the ghosts that only a
    smaller wall hides). Between the two, ``established_fraction``: an IP hidden only by trusted elements
    ranked after its own stays visible when its element is *established*, at least this share of its
    IPs visible against every trusted element. A ghost plane behind a true wall is hidden whole by that
    wall (in the specular clouds of t_junction 100 % of such an element's IPs), whereas a small element in
    front of a true wall (a few IPs of one link placed 0.7 m off the wall, a patch of estimates around a
    BS that its ground-standing occluder turns into a wall across the street) hides 2-50 % of a larger
    true surface's IPs: a small, uncertain occluder may expose a larger element as a ghost, but not
    overrule a larger surface that is mostly seen. The segments are cast once (:func:`occlusion_pairs`);
    the sweep only recounts, O(IPs + hits).

    Returns the (N,) bool visibility (False outside trusted elements), the (E,) bool trusted mask and the
    (E,) bool established mask (trusted, with at least ``established_fraction``, else ``trust_fraction``, of
    their IPs visible against every trusted element).
    """
    lab = np.where(cand, el, -1)
    pi, ph, _ = occlusion_pairs(pts, lab, occluders, dev[0], dev[1], margin_m)
    ne = len(occluders)
    size = np.bincount(lab[cand], minlength=ne)
    order = np.argsort(-size, kind="stable")
    rank = np.empty(ne, dtype=np.int64)
    rank[order] = np.arange(ne)
    pi_all, ph_all = pi, ph
    if jit_enabled():  # the sweep in one pass; blocked: by trusted elements ranked ahead (ranked), else by any
        trusted, blocked_k = _trust_sweep_kernel(pi, ph, lab, rank, order, size, float(trust_fraction), bool(ranked),
                                                 len(pts))
        return _trusted_tail(pts, lab, cand, pi_all, ph_all, trusted, blocked_k, rank, size, trust_fraction, ranked,
                             established_fraction)
    own = lab[pi]
    ahead = rank[ph] < rank[own]  # only pairs whose blocker is ranked before the IP's element can count
    pi, ph, own = pi[ahead], ph[ahead], own[ahead]
    # pairs grouped by the rank of the IP's element, then by IP: a stable sort by rank (the pairs are sorted by IP;
    # 16-bit ranks take numpy's radix sort)
    o = np.argsort(rank[own].astype(np.int16 if ne < 1 << 15 else np.int64), kind="stable")
    pi, ph, own = pi[o], ph[o], own[o]
    bounds = np.searchsorted(rank[own], np.arange(ne + 1))
    trusted = np.zeros(ne, dtype=bool)
    for r, k in enumerate(order):
        if size[k] == 0:
            break
        s = slice(bounds[r], bounds[r + 1])
        hit = pi[s][trusted[ph[s]]]  # sorted: its distinct IPs are its runs
        n_blocked = int(np.count_nonzero(hit[1:] != hit[:-1])) + 1 if len(hit) else 0
        trusted[k] = (size[k] - n_blocked) >= trust_fraction * size[k]
    blocked_r = None
    if ranked:
        blocked_r = np.zeros(len(pts), dtype=bool)
        blocked_r[pi[trusted[ph]]] = True
    return _trusted_tail(pts, lab, cand, pi_all, ph_all, trusted, blocked_r, rank, size, trust_fraction, ranked,
                         established_fraction)


def _trusted_tail(pts, lab, cand, pi_all, ph_all, trusted, blocked_r, rank, size, trust_fraction, ranked,
                  established_fraction):
    """:func:`trusted_visibility` after the sweep: the established elements and the visibility. ``blocked_r``:
    with ``ranked`` the IPs blocked by trusted elements ranked before their own, else None or the IPs blocked by
    any trusted element."""
    ne = len(trusted)
    blocked = np.zeros(len(pts), dtype=bool)
    if ranked or blocked_r is None:
        blocked_all = np.zeros(len(pts), dtype=bool)
        blocked_all[pi_all[trusted[ph_all]]] = True
    else:
        blocked_all = blocked_r
    seen = np.bincount(lab[cand & ~blocked_all], minlength=ne)
    frac = float(trust_fraction if established_fraction is None else established_fraction)
    established = trusted & (size > 0) & (seen >= frac * size)
    est = np.append(established, False)
    if ranked:
        blocked = blocked_r
    elif established_fraction is not None:
        # a blocker ranked before the IP's element always counts; one ranked after it only against an element
        # that is not established
        if jit_enabled():
            blocked = _established_blocked_kernel(pi_all, ph_all, lab, rank, trusted, est, len(pts))
        else:
            before = rank[ph_all] < rank[lab[pi_all]]
            blocked[pi_all[trusted[ph_all] & (before | ~est[lab[pi_all]])]] = True
    else:
        blocked = blocked_all
    vis = cand & ~blocked & np.append(trusted, False)[lab]
    return vis, trusted, established
