"""Obstruction-based outlier removal (the pilot-based paper's eqs. 12-14).

An IP of cluster ``c`` stays only if neither the open segment BS -> IP nor the open segment
UE -> IP crosses the hull of any *other* cluster. All hulls go into one Open3D
``RaycastingScene`` (one geometry id per hull); every segment is cast once as a ray of direction
``IP - origin`` and :meth:`RaycastingScene.list_intersections` returns all its hits with their
geometry ids and parametric distances ``t`` (hit = origin + t * direction), so a segment is
blocked when a hit of another cluster's hull has ``t`` strictly between the end margins.
Segments that start inside another hull count as blocked (the exit is hit before the IP).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from .hulls import Hull

__all__ = ["OcclusionResult", "occlusion_mask"]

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
        Cluster of the first blocking hull found (-1 none).
    """

    visible: np.ndarray
    blocked_bs: np.ndarray
    blocked_ue: np.ndarray
    blocker: np.ndarray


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
    """
    import open3d as o3d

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
    blocked_bs = np.zeros(n, dtype=bool)
    blocked_ue = np.zeros(n, dtype=bool)
    blocker = np.full(n, -1, dtype=np.int64)
    scene = o3d.t.geometry.RaycastingScene()
    gid_to_cluster = {}
    for k, h in enumerate(hulls):
        if h is None or len(h.triangles) == 0:
            continue
        gid = scene.add_triangles(o3d.core.Tensor(h.vertices.astype(np.float32)),
                                  o3d.core.Tensor(h.triangles.astype(np.uint32)))
        gid_to_cluster[int(gid)] = k
    idx = np.flatnonzero(clustered)
    if gid_to_cluster and idx.size:
        lut = np.full(max(gid_to_cluster) + 1, -1, dtype=np.int64)
        for g, k in gid_to_cluster.items():
            lut[g] = k
        for origin, out in ((b, blocked_bs), (u, blocked_ue)):
            o = origin[idx]
            d = p[idx] - o
            length = np.linalg.norm(d, axis=1)
            rays = np.concatenate([o, d], axis=1).astype(np.float32)
            hits = scene.list_intersections(o3d.core.Tensor(rays))
            t = hits["t_hit"].numpy().astype(np.float64)
            gids = hits["geometry_ids"].numpy().astype(np.int64)
            splits = hits["ray_splits"].numpy().astype(np.int64)
            ray = np.repeat(np.arange(len(idx)), np.diff(splits))
            lo = margin_m / np.maximum(length[ray], 1e-12)
            other = lut[gids] != lab[idx][ray]
            hit = other & (t > lo) & (t < 1.0 - lo)
            blocked_rays = np.unique(ray[hit])
            out[idx[blocked_rays]] = True
            first_hit = np.flatnonzero(hit)
            if first_hit.size:
                rr, first = np.unique(ray[first_hit], return_index=True)
                sel = idx[rr]
                newb = blocker[sel] < 0
                blocker[sel[newb]] = lut[gids[first_hit[first]]][newb]
    visible = clustered & ~blocked_bs & ~blocked_ue
    return OcclusionResult(visible, blocked_bs, blocked_ue, blocker)
