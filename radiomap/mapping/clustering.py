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
* ``"auto"`` (default): counts the neighbour pairs first (cheap) and picks Open3D while its
  estimated neighbour-list memory stays below ``memory_budget_bytes``, else the KD-tree backend.

Labels are renumbered 0..C-1 in order of first appearance, so both backends give identical label
arrays whenever the clustering is the same partition (border points shared by two clusters may
differ, as DBSCAN allows). Non-finite points are always noise.
"""
from __future__ import annotations

import logging

import numpy as np

__all__ = ["dbscan", "dbscan_open3d", "dbscan_kdtree", "neighbour_counts", "relabel"]

log = logging.getLogger(__name__)

BYTES_PER_NEIGHBOUR_OPEN3D = 12  # int index + double distance per pair in Open3D's neighbour lists


def _check(points: np.ndarray, eps: float, min_points: int) -> np.ndarray:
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
    from scipy.spatial import cKDTree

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

    p = _check(points, eps, min_points)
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
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    p = _check(points, eps, min_points)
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
           memory_budget_bytes: float = 2e9) -> tuple[np.ndarray, str]:
    """DBSCAN with backend choice.

    Parameters
    ----------
    points : (N, 3) float
        Points [m]; non-finite rows are noise.
    eps : float
        Neighbourhood radius [m].
    min_points : int
        Minimum neighbourhood size (the point itself included) of a core point.
    backend : {"auto", "open3d", "kdtree"}
        See the module docstring.
    memory_budget_bytes : float
        ``"auto"`` uses Open3D while its estimated neighbour-list memory stays below this.

    Returns
    -------
    labels : (N,) int64
        Cluster labels 0..C-1, -1 noise.
    backend : str
        The backend used.
    """
    p = _check(points, eps, min_points)
    if backend not in ("auto", "open3d", "kdtree"):
        raise ValueError(f"backend must be 'auto', 'open3d' or 'kdtree'; got {backend!r}")
    if backend == "auto":
        fin = p[np.all(np.isfinite(p), axis=1)]
        pairs = int(neighbour_counts(fin, eps).sum()) if len(fin) else 0
        need = pairs * BYTES_PER_NEIGHBOUR_OPEN3D
        backend = "open3d" if need <= memory_budget_bytes else "kdtree"
        if backend == "kdtree":
            log.info("DBSCAN: %d neighbour pairs (~%.1f GB in Open3D) exceed the %.1f GB budget; using the KD-tree "
                     "backend", pairs, need / 1e9, memory_budget_bytes / 1e9)
    labels = dbscan_open3d(p, eps, min_points) if backend == "open3d" else dbscan_kdtree(p, eps, min_points)
    return labels, backend
