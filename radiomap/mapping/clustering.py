"""DBSCAN clustering of radio point clouds.

Two backends with the same semantics (a point is *core* when at least ``min_points`` points,
itself included, lie within ``eps`` of it; clusters are the connected components of core points
under the ``eps`` relation, each border point joins a cluster of one of its core neighbours,
everything else is noise, label -1):

* ``"open3d"``: :meth:`open3d.geometry.PointCloud.cluster_dbscan`. Fast, but it stores every
  point's full neighbour list at once (about 12 bytes per neighbour pair), so memory grows with
  N times the mean neighbour count: dense clouds of 1e6 points need tens of GB.
* ``"kdtree"``: a memory-bounded implementation on :class:`scipy.spatial.cKDTree`: neighbour
  *counts* (no lists) for the core test, then core-core neighbour pairs in chunks of at most
  ``max_pairs_per_chunk`` pairs (core points sorted by 4-eps cells so that a chunk is spatially
  compact), each chunk reduced to a spanning forest, the forests compressed to one edge per point
  whenever they pass 4 N entries, and one final connected-components pass (scipy.sparse.csgraph).
  Peak memory is O(N + max_pairs_per_chunk), independent of the total pair count; time is
  O(pairs), like Open3D's.
* ``"grid"``: exact DBSCAN on eps-cells (:func:`dbscan_grid`, below): time and memory linear in the
  cloud, whatever its neighbour count.
* ``"auto"`` (default): Open3D for clouds of up to ``grid_min_points`` points (20000) while its
  estimated neighbour-list memory stays below ``memory_budget_bytes``, else the grid backend.

Labels are renumbered 0..C-1 in order of first appearance, so both backends give identical label
arrays whenever the clustering is the same partition (border points shared by two clusters may
differ, as DBSCAN allows). Non-finite points are always noise.
"""
from __future__ import annotations

import logging
import math

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from ..jit import jit_enabled, njit

__all__ = ["dbscan", "dbscan_open3d", "dbscan_kdtree", "dbscan_grid", "grid_core_mask", "grid_core_clusters",
           "cell_offsets", "neighbour_counts", "relabel", "check_points", "query_workers"]

log = logging.getLogger(__name__)

BYTES_PER_NEIGHBOUR_OPEN3D = 12  # int index + double distance per pair in Open3D's neighbour lists


def query_workers(n_queries: int, min_queries: int = 20000) -> int:
    """``workers`` for a KD-tree query of ``n_queries`` points: all cores (-1) for large queries, 1 for small ones
    (thread start-up). Each query point's answer is the same either way."""
    return -1 if n_queries >= min_queries else 1


def check_points(points: np.ndarray, eps: float, min_points: int) -> np.ndarray:
    """The (N, 3) float64 points, with ``eps`` and ``min_points`` checked (ValueError naming what was got)."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must be (N, 3); got {p.shape}")
    if not (np.isfinite(eps) and eps > 0):
        raise ValueError(f"eps must be a finite number > 0; got {eps}")
    if int(min_points) < 1:
        raise ValueError(f"min_points must be >= 1; got {min_points}")
    return p


def relabel(labels: np.ndarray) -> np.ndarray:
    """Renumber cluster labels 0..C-1 by first appearance; negative labels become -1."""
    lab = np.asarray(labels, dtype=np.int64)
    out = np.full(len(lab), -1, dtype=np.int64)
    m = lab >= 0
    if m.any():
        _, first, inv = np.unique(lab[m], return_index=True, return_inverse=True)
        rank = np.empty(len(first), dtype=np.int64)
        rank[np.argsort(first, kind="stable")] = np.arange(len(first))
        out[m] = rank[inv]
    return out


def neighbour_counts(points: np.ndarray, eps: float, chunk_size: int = 5000) -> np.ndarray:
    """(N,) number of points within ``eps`` of each point (itself included), without storing lists."""

    p = np.asarray(points, dtype=np.float64)
    if len(p) == 0:
        return np.zeros(0, dtype=np.int64)
    tree = cKDTree(p)
    out = np.empty(len(p), dtype=np.int64)
    for s in range(0, len(p), chunk_size):
        out[s:s + chunk_size] = tree.query_ball_point(p[s:s + chunk_size], eps, return_length=True)
    return out


def dbscan_open3d(points: np.ndarray, eps: float = 3.0, min_points: int = 5) -> np.ndarray:
    """DBSCAN labels (N,) int64 through Open3D (-1 noise); non-finite points are noise."""
    import open3d as o3d

    p = check_points(points, eps, min_points)
    lab = np.full(len(p), -1, dtype=np.int64)
    fin = np.all(np.isfinite(p), axis=1)
    if fin.sum() == 0:
        return lab
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p[fin]))
    lab[fin] = np.asarray(pcd.cluster_dbscan(eps=float(eps), min_points=int(min_points), print_progress=False))
    return relabel(lab)


def dbscan_kdtree(points: np.ndarray, eps: float = 3.0, min_points: int = 5, max_pairs_per_chunk: int = 4_000_000
                  ) -> np.ndarray:
    """Memory-bounded DBSCAN labels (N,) int64 (-1 noise) on a KD-tree, see the module docstring.

    The core points are processed in chunks holding at most about ``max_pairs_per_chunk``
    neighbour pairs (sized from the neighbour counts); each chunk's pairs come from
    ``cKDTree.sparse_distance_matrix`` (no Python lists) and are reduced to a spanning forest
    before the next chunk, so peak memory is O(N + max_pairs_per_chunk).
    """
    p = check_points(points, eps, min_points)
    n = len(p)
    lab = np.full(n, -1, dtype=np.int64)
    fin_idx = np.flatnonzero(np.all(np.isfinite(p), axis=1))
    if fin_idx.size == 0:
        return lab
    q = p[fin_idx]
    counts = neighbour_counts(q, eps)
    core = np.flatnonzero(counts >= min_points)
    if core.size == 0:
        return lab
    # spatially sorted core points (cells of 4 eps): a chunk's rows then share most neighbours, so the
    # nodes a chunk touches stay close to the chunk size instead of growing with the pair count
    cell = np.floor((q[core] - q[core].min(axis=0)) / (4.0 * eps)).astype(np.int64)
    core = core[np.lexsort((cell[:, 2], cell[:, 1], cell[:, 0]))]
    cq = q[core]
    ctree = cKDTree(cq)
    m = len(cq)
    # chunk boundaries: at most ~max_pairs_per_chunk pairs (counts bound the core-core pairs)
    cum = np.cumsum(counts[core])
    bounds = [0]
    while bounds[-1] < m:
        start = bounds[-1]
        base = cum[start - 1] if start else 0
        stop = int(np.searchsorted(cum, base + max(int(max_pairs_per_chunk), 1), side="right"))
        bounds.append(min(max(stop, start + 1), m))
    kept_r, kept_c = [np.arange(m)], [np.arange(m)]
    kept_n = m
    mark = np.zeros(m, dtype=bool)
    lut = np.zeros(m, dtype=np.int64)
    for s0, s1 in zip(bounds[:-1], bounds[1:]):
        sub = cKDTree(cq[s0:s1])
        sp = sub.sparse_distance_matrix(ctree, eps, output_type="ndarray")
        rows = sp["i"].astype(np.int64) + s0
        cols = sp["j"].astype(np.int64)
        if rows.size == 0:
            continue
        # reduce the chunk's edges to a forest: every touched node -> its component's smallest node
        mark[:] = False
        mark[rows] = True
        mark[cols] = True
        nodes = np.flatnonzero(mark)
        k = len(nodes)
        lut[nodes] = np.arange(k)
        g = coo_matrix((np.ones(len(rows), dtype=np.int8), (lut[rows], lut[cols])), shape=(k, k))
        _, comp = connected_components(g, directed=False)
        rep = np.full(comp.max() + 1, np.iinfo(np.int64).max)
        np.minimum.at(rep, comp, nodes)
        kept_r.append(nodes)
        kept_c.append(rep[comp])
        kept_n += len(nodes)
        del sp, rows, cols, g
        if kept_n > 4 * m:  # compress the forest collected so far to one edge per node: O(m) memory
            r, c = np.concatenate(kept_r), np.concatenate(kept_c)
            _, comp_all = connected_components(coo_matrix((np.ones(len(r), dtype=np.int8), (r, c)), shape=(m, m)),
                                               directed=False)
            rep_all = np.full(comp_all.max() + 1, np.iinfo(np.int64).max)
            np.minimum.at(rep_all, comp_all, np.arange(m))
            kept_r, kept_c, kept_n = [np.arange(m)], [rep_all[comp_all]], m
    r, c = np.concatenate(kept_r), np.concatenate(kept_c)
    g = coo_matrix((np.ones(len(r), dtype=np.int8), (r, c)), shape=(m, m))
    _, comp = connected_components(g, directed=False)
    sub_lab = np.full(len(q), -1, dtype=np.int64)
    sub_lab[core] = comp
    border = np.flatnonzero(counts < min_points)
    if border.size:
        d, j = ctree.query(q[border], k=1, distance_upper_bound=eps)
        ok = np.isfinite(d) & (d <= eps)
        sub_lab[border[ok]] = comp[j[ok]]
    lab[fin_idx] = sub_lab
    return relabel(lab)


def dbscan(points: np.ndarray, eps: float = 3.0, min_points: int = 5, backend: str = "auto",
           memory_budget_bytes: float = 2e9, grid_min_points: int = 20000) -> tuple[np.ndarray, str]:
    """DBSCAN with backend choice.

    Parameters
    ----------
    points : (N, 3) float
        Points [m]; non-finite rows are noise.
    eps : float
        Neighbourhood radius [m].
    min_points : int
        Minimum neighbourhood size (the point itself included) of a core point.
    backend : {"auto", "open3d", "kdtree", "grid"}
        See the module docstring.
    memory_budget_bytes : float
        ``"auto"`` uses Open3D only while its estimated neighbour-list memory stays below this.
    grid_min_points : int
        ``"auto"`` uses the grid backend for clouds of more finite points than this.

    Returns
    -------
    labels : (N,) int64
        Cluster labels 0..C-1, -1 noise.
    backend : str
        The backend used.
    """
    p = check_points(points, eps, min_points)
    if backend not in ("auto", "open3d", "kdtree", "grid"):
        raise ValueError(f"backend must be 'auto', 'open3d', 'kdtree' or 'grid'; got {backend!r}")
    if backend == "auto":
        fin = p[np.all(np.isfinite(p), axis=1)]
        backend = "grid"
        if len(fin) <= grid_min_points:
            pairs = int(neighbour_counts(fin, eps).sum()) if len(fin) else 0
            need = pairs * BYTES_PER_NEIGHBOUR_OPEN3D
            if need <= memory_budget_bytes:
                backend = "open3d"
            else:
                log.info("DBSCAN: %d neighbour pairs (~%.1f GB in Open3D) exceed the %.1f GB budget; using the grid "
                         "backend", pairs, need / 1e9, memory_budget_bytes / 1e9)
    if backend == "open3d":
        labels = dbscan_open3d(p, eps, min_points)
    elif backend == "kdtree":
        labels = dbscan_kdtree(p, eps, min_points)
    else:
        labels = dbscan_grid(p, eps, min_points)
    return labels, backend


# ---------------------------------------------------------------------------------------------- grid backend
_PAD = 2  # cell coordinates are shifted by this, so that neighbour offsets of +-2 never wrap a key


def cell_offsets(half: bool = True) -> np.ndarray:
    """(K, 3) int64 cell offsets whose cells can hold points within ``eps`` of each other (cell side
    ``eps / sqrt(3)``): ``sum_i max(|d_i| - 1, 0)^2 <= 3``, i.e. every offset in [-2, 2]^3, without (0, 0, 0);
    with ``half`` only one of each pair ``d, -d``."""
    r = np.arange(-2, 3)
    d = np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3)
    gap = np.maximum(np.abs(d) - 1, 0)
    d = d[(np.sum(gap ** 2, axis=1) <= 3) & np.any(d != 0, axis=1)]
    if half:
        first = d[np.arange(len(d)), np.argmax(d != 0, axis=1)]
        d = d[first > 0]
    return d.astype(np.int64)


def _cell_keys(q: np.ndarray, side: float) -> tuple[np.ndarray, np.ndarray]:
    """Integer cell key of every point and the key strides (x, y, z)."""
    c = np.floor((q - q.min(axis=0)) / side).astype(np.int64) + _PAD
    dims = c.max(axis=0) + 1 + _PAD
    if float(dims[0]) * float(dims[1]) * float(dims[2]) >= 2.0 ** 62:
        raise ValueError(f"the cloud spans {dims - 2 * _PAD} cells of {side:.3g} m: too many for 64-bit cell keys; "
                         f"got an extent of {np.ptp(q, axis=0)} m")
    strides = np.array([dims[1] * dims[2], dims[2], 1], dtype=np.int64)
    return c @ strides, strides


def _segments(sorted_keys: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unique keys of a sorted key array, their start positions and counts."""
    if len(sorted_keys) == 0:
        z = np.zeros(0, dtype=np.int64)
        return z, z, z
    new = np.concatenate([[True], sorted_keys[1:] != sorted_keys[:-1]])
    start = np.flatnonzero(new)
    count = np.diff(np.concatenate([start, [len(sorted_keys)]]))
    return sorted_keys[start], start, count


def grid_core_mask(points: np.ndarray, eps: float, min_points: int, subset: np.ndarray | None = None
                   ) -> np.ndarray:
    """Core status of ``points[subset]`` (default all) among all of ``points`` (finite, (N, 3)) by the grid rule:
    every point of a cell with at least ``min_points`` points is core; the others have their neighbours
    counted (a KD-tree ``return_length`` query, no lists)."""
    q = np.asarray(points, dtype=np.float64)
    sub = np.arange(len(q)) if subset is None else np.asarray(subset, dtype=np.int64)
    out = np.zeros(len(sub), dtype=bool)
    if not len(q) or not len(sub):
        return out
    if int(min_points) <= 1:  # every point is core (its own neighbourhood): no cell counts
        return np.ones(len(sub), dtype=bool)
    key, _ = _cell_keys(q, _cell_side(eps))
    order = np.argsort(key, kind="stable")
    _, _, count = _segments(key[order])
    size = np.empty(len(q), dtype=np.int64)
    size[order] = np.repeat(count, count)  # the size of each point's cell
    out = size[sub] >= min_points
    sparse = np.flatnonzero(~out)
    if len(sparse):
        n_nb = cKDTree(q).query_ball_point(q[sub[sparse]], eps, return_length=True,
                                           workers=query_workers(len(sparse)))
        out[sparse[np.asarray(n_nb) >= min_points]] = True
    return out


def _cell_side(eps: float) -> float:
    return eps / math.sqrt(3.0) * (1.0 - 1e-9)  # any two points of a cell within eps, rounding included


def _exact_links(cp: np.ndarray, cstart: np.ndarray, ccount: np.ndarray, a: np.ndarray, b: np.ndarray, eps: float,
                 max_pairs: int) -> np.ndarray:
    """Whether core cells ``a[k]`` and ``b[k]`` have core points within ``eps`` (all point pairs, in chunks)."""
    out = np.zeros(len(a), dtype=bool)
    work = ccount[a].astype(np.int64) * ccount[b]
    big = work > max_pairs
    for k in np.flatnonzero(big):  # one huge pair: a KD-tree query of the smaller cell against the larger
        i, j = (a[k], b[k]) if ccount[a[k]] >= ccount[b[k]] else (b[k], a[k])
        pi = cp[cstart[i]:cstart[i] + ccount[i]]
        pj = cp[cstart[j]:cstart[j] + ccount[j]]
        d, _ = cKDTree(pi).query(pj, k=1, distance_upper_bound=eps)
        out[k] = bool(np.any(d <= eps))
    small = np.flatnonzero(~big)
    if not len(small):
        return out
    cum = np.cumsum(work[small])
    bounds = np.searchsorted(cum, np.arange(max_pairs, int(cum[-1]) + max_pairs, max_pairs), side="right")
    lo = 0
    for hi in np.unique(np.concatenate([bounds, [len(small)]])):
        if hi <= lo:
            continue
        ks = small[lo:hi]
        na, nb = ccount[a[ks]], ccount[b[ks]]
        w = na * nb
        pair = np.repeat(np.arange(len(ks)), w)  # one row per point pair
        r = np.arange(len(pair)) - np.repeat(np.cumsum(w) - w, w)
        ia = cstart[a[ks]][pair] + r // nb[pair]
        ib = cstart[b[ks]][pair] + r % nb[pair]
        d2 = np.sum((cp[ia] - cp[ib]) ** 2, axis=1)
        hit = np.zeros(len(ks), dtype=bool)
        np.logical_or.at(hit, pair[d2 <= eps * eps], True)
        out[ks] = hit
        lo = hi
    return out


def grid_core_clusters(core_points: np.ndarray, eps: float, max_pairs: int = 4_000_000) -> np.ndarray:
    """Cluster id (0..C-1, in no particular order) of every core point: the components of the eps relation
    among ``core_points`` (finite, (K, 3)), computed on cells (see :func:`dbscan_grid`)."""
    qc = np.asarray(core_points, dtype=np.float64)
    if not len(qc):
        return np.zeros(0, dtype=np.int64)
    key_c, strides = _cell_keys(qc, _cell_side(eps))
    order = np.argsort(key_c, kind="stable")
    cp = qc[order]
    ucell, cstart, ccount = _segments(key_c[order])
    n_cells = len(ucell)
    lo = np.minimum.reduceat(cp, cstart, axis=0)
    hi = np.maximum.reduceat(cp, cstart, axis=0)
    centroid = np.add.reduceat(cp, cstart, axis=0) / ccount[:, None]
    # representative: the core point nearest the cell's centroid
    cell_of = np.repeat(np.arange(n_cells), ccount)
    d_c = np.sum((cp - centroid[cell_of]) ** 2, axis=1)
    best = np.full(n_cells, np.inf)
    np.minimum.at(best, cell_of, d_c)
    is_best = d_c == best[cell_of]
    rep = np.zeros(n_cells, dtype=np.int64)
    rep[cell_of[is_best][::-1]] = np.flatnonzero(is_best)[::-1]  # the first such point of each cell
    offsets = cell_offsets(half=True) @ strides
    if jit_enabled():
        ea, eb, ca, cb = _cell_links_kernel(ucell, offsets, lo, hi, cp, rep, float(eps) * float(eps))
        return _join_cells(cp, cstart, ccount, cell_of, order, n_cells, ea, eb, ca, cb, eps, max_pairs, len(qc))
    ra, rb, cand_a, cand_b = [], [], [], []
    for off in offsets:
        target = ucell + int(off)
        j = np.searchsorted(ucell, target)
        ok = j < n_cells
        ok[ok] = ucell[j[ok]] == target[ok]
        i = np.flatnonzero(ok)
        j = j[ok]
        if not len(i):
            continue
        gap = np.maximum(0.0, np.maximum(lo[j] - hi[i], lo[i] - hi[j]))
        near = np.sum(gap ** 2, axis=1) <= eps * eps
        i, j = i[near], j[near]
        linked = np.sum((cp[rep[i]] - cp[rep[j]]) ** 2, axis=1) <= eps * eps
        ra.append(i[linked])
        rb.append(j[linked])
        cand_a.append(i[~linked])
        cand_b.append(j[~linked])
    ea = np.concatenate(ra) if ra else np.zeros(0, np.int64)
    eb = np.concatenate(rb) if rb else np.zeros(0, np.int64)
    ca = np.concatenate(cand_a) if cand_a else np.zeros(0, np.int64)
    cb = np.concatenate(cand_b) if cand_b else np.zeros(0, np.int64)
    return _join_cells(cp, cstart, ccount, cell_of, order, n_cells, ea, eb, ca, cb, eps, max_pairs, len(qc))


def _join_cells(cp, cstart, ccount, cell_of, order, n_cells, ea, eb, ca, cb, eps, max_pairs, n) -> np.ndarray:
    """:func:`grid_core_clusters`' last step: components of the representative links ``ea - eb``, the candidate
    pairs ``ca - cb`` still apart tested exactly, and each core point's cluster (input order)."""
    g = coo_matrix((np.ones(len(ea), dtype=np.int8), (ea, eb)), shape=(n_cells, n_cells))
    _, comp = connected_components(g, directed=False)
    open_ = comp[ca] != comp[cb]
    ca, cb = ca[open_], cb[open_]
    if len(ca):
        exact = _exact_links(cp, cstart, ccount, ca, cb, eps, max_pairs)
        log.debug("grid DBSCAN: %d cells, %d representative links, %d exact tests (%d linked)", n_cells, len(ea),
                  len(ca), int(exact.sum()))
        ea = np.concatenate([ea, ca[exact]])
        eb = np.concatenate([eb, cb[exact]])
        g = coo_matrix((np.ones(len(ea), dtype=np.int8), (ea, eb)), shape=(n_cells, n_cells))
        _, comp = connected_components(g, directed=False)
    out = np.empty(n, dtype=np.int64)
    out[order] = comp[cell_of]
    return out


@njit
def _grow(a, m):
    """``a`` with room for at least ``m + 1`` entries (doubling)."""
    if m < a.size:
        return a
    b = np.empty(2 * a.size, a.dtype)
    b[:a.size] = a
    return b


@njit
def _cell_links_kernel(ucell, offsets, lo, hi, cp, rep, eps2):
    """numba twin of :func:`grid_core_clusters`' loop over cell offsets: for each offset and each core cell ``i``
    (``ucell`` sorted) the cell ``j`` at that offset, when present and its box within eps (``sum(gap**2) <= eps2``)
    goes to the representative links (representatives within eps) or to the candidates of the exact test, in the
    numpy loop's order. A pointer walk replaces the binary searches (the targets grow with ``i``)."""
    n = ucell.size
    ea = np.empty(max(n, 16), np.int64)
    eb = np.empty(max(n, 16), np.int64)
    ca = np.empty(max(n, 16), np.int64)
    cb = np.empty(max(n, 16), np.int64)
    ne = 0
    nc = 0
    for off in offsets:
        j = 0
        for i in range(n):
            target = ucell[i] + off
            while j < n and ucell[j] < target:
                j += 1
            if j >= n:
                break
            if ucell[j] != target:
                continue
            g2 = 0.0
            for d in range(3):
                g = max(0.0, max(lo[j, d] - hi[i, d], lo[i, d] - hi[j, d]))
                g2 += g * g
            if not g2 <= eps2:
                continue
            r2 = 0.0
            for d in range(3):
                x = cp[rep[i], d] - cp[rep[j], d]
                r2 += x * x
            if r2 <= eps2:
                ea = _grow(ea, ne)
                eb = _grow(eb, ne)
                ea[ne] = i
                eb[ne] = j
                ne += 1
            else:
                ca = _grow(ca, nc)
                cb = _grow(cb, nc)
                ca[nc] = i
                cb[nc] = j
                nc += 1
    return ea[:ne].copy(), eb[:ne].copy(), ca[:nc].copy(), cb[:nc].copy()


def dbscan_grid(points: np.ndarray, eps: float = 3.0, min_points: int = 5,
                max_pairs_per_chunk: int = 4_000_000) -> np.ndarray:
    """Exact DBSCAN on a grid of eps-cells: time and memory linear in the cloud, not in its neighbour pairs.

    Dense radio point clouds have thousands of neighbours per point within ``eps`` (1e6 IPs on street
    facades: about 2e9 pairs), so any method that enumerates neighbour pairs (Open3D's lists, the KD-tree
    backend's chunks) is slow or large. This one never does, and gives the same clusters (DBSCAN semantics of
    :mod:`radiomap.mapping.clustering`):

    1. **Cells.** Points fall into cubic cells of side ``s = eps / sqrt(3)``: any two points of one cell are
       within ``eps`` of each other.
    2. **Core points.** Every point of a cell holding at least ``min_points`` points is core (its cell alone
       is a large enough neighbourhood). Only the points of sparser cells have their neighbours counted
       (a KD-tree ``return_length`` query, no lists).
    3. **Core cells are joined** when some core point of one is within ``eps`` of some core point of the
       other. Candidates are the pairs of core cells up to two cells apart (farther cells are more than
       ``eps`` apart) whose core-point bounding boxes come within ``eps``. A cheap sufficient test first: each
       core cell's representative (its core point nearest to the cell's centroid of core points) within
       ``eps`` of the other's. The connected components of those edges already join nearly all of a dense
       cloud; the candidate pairs still in different components get the exact test (the closest pair of
       their core points, all pairs in bounded chunks, or a KD-tree query for large cells). All core points
       of a cell share a cluster (they are within ``eps`` of each other), so the components of this cell
       graph are exactly DBSCAN's clusters of core points.
    4. **Border points** (non-core points within ``eps`` of a core point) join the cluster of their nearest
       core point; the rest is noise (-1). DBSCAN leaves a border point near two clusters free to join
       either, so this backend and the others may label such points differently; core points and noise
       never differ.

    Memory is O(N) plus the chunk of the exact tests (``max_pairs_per_chunk`` point pairs); time is
    O(N log N) for the sorting and the KD-tree, plus the exact tests between cells that the cheap test left
    apart (few in dense clouds; in sparse ones the cells are small).

    Parameters
    ----------
    points : (N, 3) float
        Points [m]; non-finite rows are noise.
    eps : float
        Neighbourhood radius [m].
    min_points : int
        Minimum neighbourhood size (the point itself included) of a core point.
    max_pairs_per_chunk : int
        Point pairs held at once by the exact cell tests (bounds their memory).

    Returns
    -------
    (N,) int64
        Cluster labels 0..C-1 in order of first appearance, -1 noise.
    """
    p = check_points(points, eps, min_points)
    n = len(p)
    lab = np.full(n, -1, dtype=np.int64)
    fin = np.flatnonzero(np.all(np.isfinite(p), axis=1))
    if len(fin) == 0:
        return lab
    q = p[fin]
    core = grid_core_mask(q, eps, int(min_points))
    sub = np.full(len(q), -1, dtype=np.int64)
    if core.any():
        ci = np.flatnonzero(core)
        sub[ci] = grid_core_clusters(q[ci], eps, int(max_pairs_per_chunk))
        border = np.flatnonzero(~core)
        if len(border):
            d, j = cKDTree(q[ci]).query(q[border], k=1, distance_upper_bound=eps, workers=query_workers(len(border)))
            ok = np.isfinite(d) & (d <= eps)
            sub[border[ok]] = sub[ci[j[ok]]]
    lab[fin] = sub
    return relabel(lab)
