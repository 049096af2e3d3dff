"""``Mapper``: the post-processing chain of the pilot-based paper (section IV) as a configured callable.

Phase I: DBSCAN on the IPs (:mod:`.clustering`); phase II: a hull per cluster (:mod:`.hulls`);
phase III: obstruction-based outlier removal (:mod:`.occlusion`), then the final hulls from the IPs
kept. ``MapResult.save(folder)`` writes::

    folder/cloud.ply        the input cloud + attributes label, final_label, kept, occluded
    folder/hulls/hull_NNN.ply  final hull meshes (NNN = cluster label); initial ones in hulls_initial/
    folder/summary.json     counts, per-cluster hull summaries, timings, notes
"""
from __future__ import annotations

import json
import logging
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ..config import register_config
from ..io import atomic_dir, atomic_write_bytes, write_mesh_ply
from .cloud import RadioCloud
from .clustering import dbscan
from .hulls import cluster_hulls
from .occlusion import occlusion_mask

__all__ = ["MapConfig", "MapResult", "Mapper"]

log = logging.getLogger(__name__)


@register_config("map")
@dataclass
class MapConfig:
    """Post-processing settings.

    Attributes
    ----------
    eps_m : float
        DBSCAN radius [m] (paper: 3 m).
    min_points : int
        DBSCAN minimum neighbourhood size, the point included (paper: 5).
    backend : str
        ``"auto"``, ``"open3d"`` or ``"kdtree"`` (see :mod:`radiomap.mapping.clustering`).
    memory_budget_bytes : float
        ``"auto"`` switches to the KD-tree DBSCAN above this estimated Open3D neighbour-list size.
    concave : bool
        Concave hulls (shapely) instead of convex ones.
    concave_ratio : float
        shapely ``concave_hull`` ratio.
    planar_tol_m : float
        Spread [m] under which a cluster counts as planar / linear.
    occlusion : bool
        Run the obstruction-based outlier removal (needs BS and UE positions).
    margin_m : float
        Hits within this distance of a segment's ends are ignored [m].
    """

    eps_m: float = 3.0
    min_points: int = 5
    backend: str = "auto"
    memory_budget_bytes: float = 2e9
    concave: bool = False
    concave_ratio: float = 0.3
    planar_tol_m: float = 1e-3
    occlusion: bool = True
    margin_m: float = 1e-3

    def __post_init__(self) -> None:
        if not (np.isfinite(self.eps_m) and self.eps_m > 0):
            raise ValueError(f"eps_m must be > 0; got {self.eps_m}")
        if int(self.min_points) < 1:
            raise ValueError(f"min_points must be >= 1; got {self.min_points}")
        if self.backend not in ("auto", "open3d", "kdtree"):
            raise ValueError(f"backend must be 'auto', 'open3d' or 'kdtree'; got {self.backend!r}")
        if not 0 < self.concave_ratio <= 1:
            raise ValueError(f"concave_ratio must be in (0, 1]; got {self.concave_ratio}")


@dataclass
class MapResult:
    """Post-processing output for a cloud of N points.

    Attributes
    ----------
    cloud : RadioCloud
        The input cloud.
    labels : (N,) int64
        DBSCAN labels 0..C-1, -1 noise (non-finite points are noise).
    hulls : list of Hull or None
        Phase-II hull of each cluster.
    visible : (N,) bool
        Obstruction test passed (all clustered points when the test was skipped).
    kept : (N,) bool
        In a cluster and visible: the IPs that make the final map.
    final_labels : (N,) int64
        ``labels`` where kept, else -1.
    final_hulls : list of Hull or None
        Hull of each cluster's kept IPs (None when none is left).
    backend : str
        DBSCAN backend used.
    occlusion_done : bool
        Whether the obstruction test ran.
    notes : list of str
        Warnings (e.g. "no BS/UE positions: occlusion skipped").
    timings_s : dict
        Seconds per phase.
    """

    cloud: RadioCloud
    labels: np.ndarray
    hulls: list
    visible: np.ndarray
    kept: np.ndarray
    final_labels: np.ndarray
    final_hulls: list
    backend: str
    occlusion_done: bool
    notes: list = field(default_factory=list)
    timings_s: dict = field(default_factory=dict)
    config: MapConfig | None = None

    @property
    def n_points(self) -> int:
        return int(len(self.labels))

    @property
    def n_clusters(self) -> int:
        return int(len(self.hulls))

    @property
    def clusters(self) -> list[np.ndarray]:
        """Point indices of each cluster (phase I)."""
        return [np.flatnonzero(self.labels == k) for k in range(self.n_clusters)]

    @property
    def discard_rate(self) -> float:
        """Fraction of the points not kept (noise, non-finite or occluded); NaN for an empty cloud."""
        return float(1.0 - self.kept.mean()) if self.n_points else float("nan")

    def hull_meshes(self, final: bool = True) -> list:
        """Legacy Open3D TriangleMeshes of the (final) hulls that have triangles."""
        return [h.to_open3d() for h in (self.final_hulls if final else self.hulls) if h is not None and len(h.triangles)]

    def summary(self) -> dict:
        n = self.n_points
        return {
            "n_points": n,
            "n_nonfinite": int((~np.all(np.isfinite(self.cloud.points), axis=1)).sum()) if n else 0,
            "n_clusters": self.n_clusters,
            "n_noise": int((self.labels < 0).sum()),
            "n_occluded": int(((self.labels >= 0) & ~self.visible).sum()),
            "n_kept": int(self.kept.sum()),
            "discard_rate": self.discard_rate if n else None,
            "backend": self.backend,
            "occlusion_done": self.occlusion_done,
            "notes": list(self.notes),
            "timings_s": dict(self.timings_s),
            "config": asdict(self.config) if self.config else None,
            "hulls": [None if h is None else h.summary() for h in self.final_hulls],
            "hulls_initial": [None if h is None else h.summary() for h in self.hulls],
        }

    def save(self, folder: str | os.PathLike, extra: dict | None = None) -> Path:
        """Write cloud.ply, hulls/*.ply, hulls_initial/*.ply and summary.json (atomically, as one folder).

        ``extra`` entries (JSON-serialisable) are added to summary.json.
        """
        folder = Path(folder)
        with atomic_dir(folder) as tmp:
            c = RadioCloud.concatenate([self.cloud])
            c.set_attr("label", self.labels)
            c.set_attr("final_label", self.final_labels)
            c.set_attr("kept", self.kept.astype(np.int64))
            c.set_attr("occluded", ((self.labels >= 0) & ~self.visible).astype(np.int64))
            c.save(tmp / "cloud.ply")
            for sub, hulls in (("hulls", self.final_hulls), ("hulls_initial", self.hulls)):
                (tmp / sub).mkdir()
                for k, h in enumerate(hulls):
                    if h is not None and len(h.triangles):
                        write_mesh_ply(tmp / sub / f"hull_{k:03d}.ply", h.vertices, h.triangles)
            summary = self.summary()
            summary.update(extra or {})
            atomic_write_bytes(tmp / "summary.json", (json.dumps(summary, indent=2, default=float) + "\n").encode())
        return folder


class Mapper:
    """Configured callable: ``Mapper(cfg)(cloud) -> MapResult``.

    Examples
    --------
    >>> import numpy as np
    >>> from radiomap.mapping import RadioCloud
    >>> rng = np.random.default_rng(0)
    >>> pts = np.column_stack([np.full(40, 10.0), rng.uniform(0, 5, 40), rng.uniform(0, 5, 40)])
    >>> res = Mapper(MapConfig(occlusion=False))(RadioCloud(pts))
    >>> res.n_clusters, res.hulls[0].kind
    (1, 'planar')
    """

    def __init__(self, config: MapConfig | None = None) -> None:
        self.config = config or MapConfig()

    def __call__(self, cloud: RadioCloud | np.ndarray, bs_position: np.ndarray | None = None,
                 ue_position: np.ndarray | None = None, sidecar: dict | None = None) -> MapResult:
        """Cluster, hull and (when device positions are known) remove occluded IPs.

        Parameters
        ----------
        cloud : RadioCloud or (N, 3) array
            IPs [m], world frame.
        bs_position, ue_position : (N, 3) float, optional
            Per-point BS and UE positions; default from the cloud (see
            :meth:`RadioCloud.device_positions`), with ``sidecar`` as the last resort.
        """
        cfg = self.config
        if not isinstance(cloud, RadioCloud):
            cloud = RadioCloud(np.asarray(cloud, dtype=float))
        pts = cloud.points
        n = len(pts)
        notes: list[str] = []
        times: dict[str, float] = {}
        fin = np.all(np.isfinite(pts), axis=1)
        if n and not fin.all():
            notes.append(f"{int((~fin).sum())} non-finite points treated as noise")
        t0 = time.perf_counter()
        labels, backend = dbscan(pts, cfg.eps_m, cfg.min_points, cfg.backend, cfg.memory_budget_bytes)
        times["dbscan"] = time.perf_counter() - t0
        nc = int(labels.max() + 1) if n and (labels >= 0).any() else 0
        hk = dict(concave=cfg.concave, concave_ratio=cfg.concave_ratio, planar_tol_m=cfg.planar_tol_m)
        t0 = time.perf_counter()
        hulls = cluster_hulls(pts, labels, nc, **hk)
        times["hulls"] = time.perf_counter() - t0
        visible = labels >= 0
        done = False
        if cfg.occlusion:
            if bs_position is None or ue_position is None:
                dev = cloud.device_positions(sidecar)
            else:
                dev = (np.asarray(bs_position, float), np.asarray(ue_position, float))
            if dev is None:
                msg = ("no BS/UE positions (attributes bs_position/ue_position, bs_x.. ue_z, or a devices sidecar): "
                       "occlusion-based outlier removal skipped")
                log.warning(msg)
                notes.append(msg)
            else:
                t0 = time.perf_counter()
                occ = occlusion_mask(pts, labels, hulls, dev[0], dev[1], cfg.margin_m)
                visible = occ.visible
                times["occlusion"] = time.perf_counter() - t0
                done = True
        kept = (labels >= 0) & visible
        final_labels = np.where(kept, labels, -1)
        t0 = time.perf_counter()
        final_hulls = cluster_hulls(pts, final_labels, nc, **hk) if done else list(hulls)
        times["final_hulls"] = time.perf_counter() - t0
        return MapResult(cloud, labels, hulls, visible, kept, final_labels, final_hulls, backend, done, notes, times,
                         cfg)
