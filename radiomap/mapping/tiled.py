"""DBSCAN beyond one machine: spatial tiles with a halo as Dask tasks, labels merged across tile borders.

``dbscan_tiled(points, eps, min_points, tile_m=..., scheduler=...)`` gives the same labels as
:func:`radiomap.mapping.clustering.dbscan_grid` on the whole cloud (identical arrays; tests check it):

1. The x-y plane is cut into square tiles of side ``tile_m``. Tile ``T`` is sent with every point within
   ``2 eps`` of it (its *halo*).
2. In its task, the points of ``T`` expanded by ``eps`` (its *core zone*) get their exact core status
   (their whole ``eps`` neighbourhood is in the task), and the core points of the core zone are
   clustered with the grid method. Every DBSCAN edge between core points with one end in ``T`` has its
   other end in the core zone, so each task's clusters are pieces of global clusters, and every global
   edge is seen by some task.
3. The client joins pieces that share a core point (the zones of neighbouring tiles overlap) with a
   union-find over (tile, piece) ids: the components are the global clusters of core points.
4. Non-core points of ``T`` take the cluster of their nearest core point within ``eps`` (found in the
   task: it lies in the core zone), as the single-machine backend does; labels are then renumbered by
   first appearance.

Each task holds only its tile and halo, so a cloud much larger than one worker's memory can be mapped
by a cluster (``scheduler="tcp://host:8786"``); ``scheduler=None`` starts a local cluster of
``n_workers`` processes, ``"sync"`` runs the tiles in this process one after the other.
"""
from __future__ import annotations

import logging
import math

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from .clustering import check_points, grid_core_clusters, grid_core_mask, relabel

__all__ = ["dbscan_tiled", "tile_task"]

log = logging.getLogger(__name__)


def tile_task(points: np.ndarray, index: np.ndarray, in_tile: np.ndarray, in_zone: np.ndarray, eps: float,
              min_points: int) -> dict[str, np.ndarray]:
    """One tile's DBSCAN pieces (a Dask task; plain arrays in and out).

    Parameters
    ----------
    points : (M, 3) float
        The tile's points and its halo (everything within ``2 eps`` of the tile), finite.
    index : (M,) int64
        Their indices in the whole cloud.
    in_tile, in_zone : (M,) bool
        Points of the tile itself, and of its core zone (the tile expanded by ``eps``).
    eps, min_points
        DBSCAN parameters.

    Returns
    -------
    dict
        ``core_index`` (K,) global indices of the core points of the core zone and ``core_piece`` (K,) their
        piece id in this tile; ``border_index`` (B,) the tile's non-core points with a core point within
        ``eps`` and ``border_core`` (B,) the global index of that nearest core point.
    """
    core = np.zeros(len(points), dtype=bool)
    zone = np.flatnonzero(in_zone)
    core[zone] = grid_core_mask(points, eps, min_points, subset=zone)
    ci = np.flatnonzero(core)
    out = {"core_index": index[ci], "core_piece": np.zeros(0, np.int64), "border_index": np.zeros(0, np.int64),
           "border_core": np.zeros(0, np.int64)}
    if not len(ci):
        return out
    out["core_piece"] = grid_core_clusters(points[ci], eps)
    border = np.flatnonzero(in_tile & ~core)
    if len(border):
        d, j = cKDTree(points[ci]).query(points[border], k=1, distance_upper_bound=eps)
        ok = np.isfinite(d) & (d <= eps)
        out["border_index"] = index[border[ok]]
        out["border_core"] = index[ci[j[ok]]]
    return out


def _tiles(q: np.ndarray, tile_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Tile (ix, iy) of every point and the unique tiles."""
    t = np.floor((q[:, :2] - q[:, :2].min(axis=0)) / tile_m).astype(np.int64)
    return t, np.unique(t, axis=0)


def _tile_inputs(q: np.ndarray, fin: np.ndarray, t: np.ndarray, tile: np.ndarray, origin: np.ndarray,
                 tile_m: float, eps: float):
    lo = origin + tile * tile_m
    hi = lo + tile_m
    xy = q[:, :2]
    gap = np.maximum(0.0, np.maximum(lo - xy, xy - hi))  # distance of each point's x, y to the tile
    d2 = np.sum(gap ** 2, axis=1)
    sel = np.flatnonzero(d2 <= (2 * eps) ** 2)
    in_tile = np.all(t[sel] == tile, axis=1)
    in_zone = d2[sel] <= eps * eps
    return q[sel], fin[sel], in_tile, in_zone


def dbscan_tiled(points: np.ndarray, eps: float = 3.0, min_points: int = 5, tile_m: float | None = None,
                 scheduler: str | None = None, n_workers: int = 2) -> np.ndarray:
    """DBSCAN of a cloud in x-y tiles as Dask tasks (see the module docstring).

    Parameters
    ----------
    points : (N, 3) float
        Points [m]; non-finite rows are noise.
    eps, min_points
        DBSCAN parameters (as :func:`radiomap.mapping.clustering.dbscan`).
    tile_m : float, optional
        Tile side [m] (at least ``4 eps``); default: about 16 tiles over the cloud's x-y extent.
    scheduler : str, optional
        ``None``: a local cluster of ``n_workers`` processes (closed afterwards); an address: that cluster;
        ``"sync"``: no Dask, the tiles one after the other in this process.
    n_workers : int
        Workers of the local cluster.

    Returns
    -------
    (N,) int64
        Labels 0..C-1 in order of first appearance, -1 noise: the same array as
        :func:`~radiomap.mapping.clustering.dbscan_grid` on the whole cloud.
    """
    p = check_points(points, eps, min_points)
    lab = np.full(len(p), -1, dtype=np.int64)
    fin = np.flatnonzero(np.all(np.isfinite(p), axis=1))
    if not len(fin):
        return lab
    q = p[fin]
    ext = float(np.max(np.ptp(q[:, :2], axis=0)))
    tile_m = float(tile_m) if tile_m is not None else max(4 * eps, ext / 4.0 + 1e-9)
    if not (math.isfinite(tile_m) and tile_m >= 4 * eps):
        raise ValueError(f"tile_m must be at least 4 eps = {4 * eps} m; got {tile_m}")
    origin = q[:, :2].min(axis=0)
    t, tiles = _tiles(q, tile_m)
    jobs = [_tile_inputs(q, fin, t, tile, origin, tile_m, eps) for tile in tiles]
    log.info("tiled DBSCAN: %d points in %d tiles of %.0f m", len(q), len(tiles), tile_m)
    if scheduler == "sync":
        results = [tile_task(*job, eps, int(min_points)) for job in jobs]
    else:
        results = _run_dask(jobs, eps, int(min_points), scheduler, n_workers)
    # union-find over (tile, piece) through the core points the tiles share
    offsets = np.cumsum([0] + [int(r["core_piece"].max()) + 1 if len(r["core_piece"]) else 0 for r in results])
    gi = np.concatenate([r["core_index"] for r in results])
    gp = np.concatenate([r["core_piece"] + offsets[k] for k, r in enumerate(results)])
    n_piece = int(offsets[-1])
    sub = np.full(len(p), -1, dtype=np.int64)
    if n_piece:
        order = np.argsort(gi, kind="stable")
        gi_s, gp_s = gi[order], gp[order]
        same = gi_s[1:] == gi_s[:-1]
        g = coo_matrix((np.ones(int(same.sum()), dtype=np.int8), (gp_s[1:][same], gp_s[:-1][same])),
                       shape=(n_piece, n_piece))
        _, comp = connected_components(g, directed=False)
        sub[gi] = comp[gp]
        bi = np.concatenate([r["border_index"] for r in results])
        bc = np.concatenate([r["border_core"] for r in results])
        sub[bi] = sub[bc]
    lab[:] = sub
    return relabel(lab)


def _run_dask(jobs: list, eps: float, min_points: int, scheduler: str | None, n_workers: int) -> list:
    from distributed import Client, LocalCluster

    cluster = None
    if scheduler is None:
        cluster = LocalCluster(n_workers=int(n_workers), threads_per_worker=1, processes=True,
                               dashboard_address=":0", silence_logs=logging.WARNING)
        client = Client(cluster)
    else:
        client = Client(scheduler)
    try:
        futures = [client.submit(tile_task, *job, eps, min_points, pure=False) for job in jobs]
        return client.gather(futures)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
