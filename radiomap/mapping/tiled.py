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
import os
import time

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from .chunked import ChunkedCloud, ChunkTile, read_tile
from .cloud import RadioCloud
from .clustering import check_points, grid_core_clusters, grid_core_mask, relabel

__all__ = ["dbscan_tiled", "dbscan_chunked", "map_tiled", "tile_task", "chunk_tile_task", "merge_pieces",
           "neighbour_tiles", "run_tasks"]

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
        ``None`` or ``"local"``: a local cluster of ``n_workers`` processes (closed afterwards); an address: that
        cluster; ``"sync"``: no Dask, the tiles one after the other in this process.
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
    results = run_tasks(tile_task, [(*job, eps, int(min_points)) for job in jobs], scheduler, n_workers)
    return merge_pieces(results, len(p))


def merge_pieces(results: list[dict[str, np.ndarray]], n: int) -> np.ndarray:
    """Global labels (n,) int64 from the tiles' pieces (:func:`tile_task` outputs): pieces sharing a core point are
    joined (union-find by connected components over (tile, piece) ids), border points take their core point's
    cluster, labels are renumbered by first appearance."""
    offsets = np.cumsum([0] + [int(r["core_piece"].max()) + 1 if len(r["core_piece"]) else 0 for r in results])
    n_piece = int(offsets[-1])
    sub = np.full(n, -1, dtype=np.int64)
    if n_piece:
        gi = np.concatenate([r["core_index"] for r in results])
        gp = np.concatenate([r["core_piece"] + offsets[k] for k, r in enumerate(results)])
        order = np.argsort(gi, kind="stable")
        gi_s, gp_s = gi[order], gp[order]
        del order
        same = gi_s[1:] == gi_s[:-1]
        g = coo_matrix((np.ones(int(same.sum()), dtype=np.int8), (gp_s[1:][same], gp_s[:-1][same])),
                       shape=(n_piece, n_piece))
        del gi_s, gp_s, same
        _, comp = connected_components(g, directed=False)
        sub[gi] = comp[gp]
        del gi, gp
        for r in results:
            sub[r["border_index"]] = sub[r["border_core"]]
    return relabel(sub)


def neighbour_tiles(cloud: ChunkedCloud, k: int, halo_m: float) -> list[int]:
    """Tiles of ``cloud`` (indices) other than ``k`` whose x-y bounds come within ``halo_m`` of tile ``k``'s."""
    tiles = cloud.tiles
    me = tiles[k]
    if me.key is None:
        return []
    index = {t.key: i for i, t in enumerate(tiles) if t.key is not None}
    r = int(math.ceil(halo_m / cloud.tile_m)) + 1
    lo, hi = np.asarray(me.lo[:2]), np.asarray(me.hi[:2])
    out = []
    for dx in range(-r, r + 1):
        for dy in range(-r, r + 1):
            j = index.get((me.key[0] + dx, me.key[1] + dy))
            if j is None or j == k or not tiles[j].n_points:
                continue
            gap = np.maximum(0.0, np.maximum(np.asarray(tiles[j].lo[:2]) - hi, lo - np.asarray(tiles[j].hi[:2])))
            if float(gap @ gap) <= halo_m * halo_m:
                out.append(j)
    return out


def chunk_tile_task(folder: str, own: ChunkTile, near: list[ChunkTile], n_total: int, eps: float, min_points: int
                    ) -> dict[str, np.ndarray]:
    """One tile of a chunked cloud as a Dask task: read its geometry file and those of its neighbours (files
    named in the manifest, read and checked by the worker), keep the points within ``2 eps`` (x-y) of the tile's
    bounds, and run :func:`tile_task` (the tile's own bounds stand for the tile)."""
    idx, pts, _ = read_tile(folder, own, None, n_total)
    lo, hi = np.asarray(own.lo[:2]), np.asarray(own.hi[:2])
    parts_i, parts_p, parts_d2 = [idx], [pts], [np.zeros(len(idx))]
    for t in near:
        i, p, _ = read_tile(folder, t, None, n_total)
        gap = np.maximum(0.0, np.maximum(lo - p[:, :2], p[:, :2] - hi))
        d2 = np.sum(gap ** 2, axis=1)
        keep = d2 <= (2 * eps) ** 2
        parts_i.append(i[keep])
        parts_p.append(p[keep])
        parts_d2.append(d2[keep])
    d2 = np.concatenate(parts_d2)
    in_tile = np.zeros(len(d2), dtype=bool)
    in_tile[:len(idx)] = True
    return tile_task(np.concatenate(parts_p), np.concatenate(parts_i), in_tile, d2 <= eps * eps, eps, min_points)


def dbscan_chunked(cloud: ChunkedCloud | str | os.PathLike, eps: float = 3.0, min_points: int = 5,
                   scheduler: str | None = "sync", n_workers: int = 2, progress: bool = False) -> np.ndarray:
    """DBSCAN of a chunked cloud (:mod:`.chunked`) tile by tile, the tiles as Dask tasks that read their own files.

    Each task reads its tile's geometry and that of the tiles within ``2 eps`` (the halo), so no process ever
    holds more than a tile and its neighbours' points, nor any neighbour structure beyond them; the driver
    holds the manifest, the tasks' core-point pieces (two int64 per core point of each task's core zone) and
    the (N,) labels. With an address, every worker must see ``cloud``'s folder under the same path (a shared
    file system).

    Parameters
    ----------
    cloud : ChunkedCloud or path
        The chunked cloud (or its folder).
    eps, min_points
        DBSCAN parameters (as :func:`radiomap.mapping.clustering.dbscan`).
    scheduler : str, optional
        ``"sync"`` (default): the tiles one after the other in this process; ``None`` or ``"local"``: a local
        cluster of ``n_workers`` processes; an address: that cluster.
    n_workers : int
        Workers of the local cluster.
    progress : bool
        Show a tqdm bar of the tiles.

    Returns
    -------
    (N,) int64
        Labels in the cloud's original point order (:meth:`ChunkedCloud.load`'s), 0..C-1 by first appearance,
        -1 noise: the same array as :func:`~radiomap.mapping.clustering.dbscan_grid` on the loaded cloud.
    """
    cc = cloud if isinstance(cloud, ChunkedCloud) else ChunkedCloud(cloud)
    check_points(np.zeros((0, 3)), eps, min_points)
    fin = [k for k, t in enumerate(cc.tiles) if t.key is not None and t.n_points]
    jobs = [(str(cc.folder), cc.tiles[k], [cc.tiles[j] for j in neighbour_tiles(cc, k, 2 * eps)], len(cc),
             float(eps), int(min_points)) for k in fin]
    log.info("chunked DBSCAN: %d points in %d tiles of %g m (%s)", len(cc), len(fin), cc.tile_m,
             scheduler or "local")
    return merge_pieces(run_tasks(chunk_tile_task, jobs, scheduler, n_workers, progress), len(cc))


def map_tiled(cloud, config=None, scheduler: str | None = "local", n_workers: int = 2, tile_m: float | None = None,
              sidecar: dict | None = None, progress: bool = False):
    """The :class:`~.mapper.Mapper` chain with its DBSCAN run over spatial tiles as Dask tasks.

    Parameters
    ----------
    cloud : RadioCloud, (N, 3) array, ChunkedCloud or path of a chunked cloud folder
        A chunked cloud is clustered from its tile files (:func:`dbscan_chunked`); the steps after DBSCAN
        (planar elements or hulls, the obstruction test) then load it whole.
    config : MapConfig, optional
        The mapping settings (``eps_m``, ``min_points`` for the DBSCAN; ``backend`` is not used).
    scheduler, n_workers
        As :func:`dbscan_chunked` (``"local"``: a local cluster of ``n_workers`` processes).
    tile_m : float, optional
        In-memory clouds: the tile side (:func:`dbscan_tiled`); chunked clouds use their own tiles.
    sidecar : dict, optional
        Device positions (see :meth:`~.cloud.RadioCloud.device_positions`).
    progress : bool
        Show a tqdm bar of the tiles (chunked clouds).

    Returns
    -------
    MapResult
        As ``Mapper(config)(cloud)``, with ``backend`` ``"tiled"`` and labels identical to the single-machine
        grid backend's.
    """
    from .mapper import MapConfig, Mapper

    cfg = config or MapConfig()
    t0 = time.perf_counter()
    if isinstance(cloud, (str, os.PathLike, ChunkedCloud)):
        cc = cloud if isinstance(cloud, ChunkedCloud) else ChunkedCloud(cloud)
        labels = dbscan_chunked(cc, cfg.eps_m, cfg.min_points, scheduler, n_workers, progress)
        dt = time.perf_counter() - t0
        cloud = cc.load()
    else:
        if not isinstance(cloud, RadioCloud):
            cloud = RadioCloud(np.asarray(cloud, dtype=float))
        t0 = time.perf_counter()
        labels = dbscan_tiled(cloud.points, cfg.eps_m, cfg.min_points, tile_m, scheduler, n_workers)
        dt = time.perf_counter() - t0
    res = Mapper(cfg)(cloud, sidecar=sidecar, labels=labels, labels_from="tiled")
    res.timings_s["dbscan"] = dt  # the tiled DBSCAN's wall time (Dask: cluster start included)
    return res


def run_tasks(fn, jobs: list[tuple], scheduler: str | None, n_workers: int = 2, progress: bool = False) -> list:
    """``[fn(*job) for job in jobs]``, in order: in this process for ``"sync"``, else as Dask tasks (a local cluster
    of ``n_workers`` processes for None / ``"local"``, closed afterwards; or the cluster at an address)."""
    from tqdm.auto import tqdm

    bar = tqdm(total=len(jobs), desc="tiles", unit="tile", disable=not progress, leave=False)
    if scheduler == "sync":
        out = []
        for job in jobs:
            out.append(fn(*job))
            bar.update()
        bar.close()
        return out
    from distributed import as_completed

    from ..blas import dask_client

    try:
        with dask_client(scheduler, n_workers, silence_logs=logging.WARNING) as client:
            futures = [client.submit(fn, *job, pure=False) for job in jobs]
            pos = {f.key: k for k, f in enumerate(futures)}
            out = [None] * len(jobs)
            for f in as_completed(futures):
                out[pos[f.key]] = f.result()
                f.release()
                bar.update()
            return out
    finally:
        bar.close()
