"""``Mapper``: the post-processing chain of radio point clouds as a configured callable.

Two methods (``MapConfig.method``):

* ``"hulls"``, the pilot-based paper's (section IV): phase I DBSCAN on the IPs (:mod:`.clustering`);
  phase II a convex hull per cluster (:mod:`.hulls`); phase III obstruction-based outlier removal
  (:mod:`.occlusion`) against the other clusters' hulls, then the final hulls from the IPs kept.
  One hull per cluster: where ground IPs touch facade IPs, or two facades meet at a corner, a hull
  spans the street or fills a building, and the occlusion step then removes true facade points.
* ``"planar"`` (default): DBSCAN, then each cluster split into planar, connected map elements
  (:mod:`.planes`: RANSAC planes, connected pieces, kind facade / ground / other, a footprint
  polygon in the fitted plane); the obstruction test runs against the other *elements'* polygons;
  the final elements' polygons are rebuilt from their kept IPs. IPs below the main ground element are
  ghosts; only *trusted* elements block (decided in order of support: an element is trusted when most
  of its IPs are visible against the trusted ones before it), and ghost elements lose their IPs. Clustered IPs on no plane
  (fewer than ``min_points`` coplanar neighbours) are discarded. Here ``hulls`` and
  ``final_hulls`` hold the elements' polygon meshes (one :class:`~.hulls.Hull` of kind ``planar`` per
  element, index = element id).

``MapResult.save(folder)`` writes::

    folder/cloud.ply        the input cloud + attributes label, final_label, kept, occluded, element, element_kind
    folder/hulls/hull_NNN.ply  final hull / element meshes (NNN = cluster label or element id); initial in hulls_initial/
    folder/summary.json     counts, per-cluster hull or per-element summaries, timings, notes

Long module: the configuration (every field documented), the result with its files and the two chains that
compose the steps of :mod:`.planes`, :mod:`.ghosts`, :mod:`.occlusion` and :mod:`.polygons` read best together.
"""
from __future__ import annotations

import logging
import os
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from ..config import register_config
from ..io import atomic_dir, atomic_write_bytes, strict_json_bytes, write_mesh_ply
from ..results import describe
from .cloud import RadioCloud
from .clustering import dbscan
from .hulls import cluster_hulls
from .hulls import Hull
from .ghosts import (adopt_onto, below_ground, dense_columns, front_layer_of, ground_bounce_ghosts,
                     link_residual_outliers, nearer_ground, reassign_behind, row_keys, uncovered_ground)
from .occlusion import facade_occluder, occlusion_mask, trusted_visibility
from .planes import KIND_CODES, MapElement, front_refit, make_element, resolve_tilt, segment_elements

__all__ = ["MapConfig", "MapResult", "Mapper", "DISCARD_REASONS"]

log = logging.getLogger(__name__)


DISCARD_REASONS: tuple[str, ...] = ("kept", "noise", "off_plane", "behind_surface", "below_ground",
                                     "ground_bounce_ghost", "ghost_element", "occluded", "other_kind", "front_layer",
                                     "one_link", "link_residual", "undetermined_tilt")
"""Why an IP is not in the map, by code (``MapResult.discard_reason``, the ``discard_reason`` attribute of a
saved cloud): 0 kept; 1 DBSCAN noise (or non-finite) and in no noise-plane element; 2 clustered but on no
plane piece of ``min_points`` IPs (or in an element that the ghost tests 3-5 emptied: at least half of its IPs
flagged and fewer than ``min_points`` left); 3 deeper than the tolerance behind its element's front envelope
(:func:`~.planes.front_refit`); 4 below the main ground element (:func:`~.ghosts.below_ground`); 5 a
facade-then-ground double bounce by its excess length (:func:`~.ghosts.ground_bounce_ghosts`); 6 in an
element that is not trusted (most of its IPs hidden behind trusted ones, :func:`~.occlusion.trusted_visibility`);
7 a segment to its BS or UE crosses a (trusted) element; 8 in an element of kind ``other`` with
``keep_other=False``; 9 in a front layer of a larger established element (:func:`~.ghosts.front_layers`); 10 in
an element of fewer than ``min_links`` links; 11 off its element's plane by more than the element's robust spread,
among several IPs of its link on that element (:func:`~.ghosts.link_residual_outliers`); 12 in an element of kind
``other`` whose IPs do not determine its tilt (a line or a blob narrower than ``plane_inlier_m`` across,
:func:`~.planes.undetermined_tilt`) and that neither the vertical nor the horizontal plane through them holds
(:func:`~.planes.resolve_tilt`; an element of any kind along a near-horizontal line takes the one that serves its
devices: a wall's line of specular points at the devices' height stays a facade). The first test that discards an IP names it, in this order: 1-2, 3-5, 10, 12, 8,
6, 7, 9, 11. A front layer's IPs within ``plane_inlier_m`` of its surface's plane join that surface (kept), and
facade IPs nearer the main ground plane than their wall's (at a wall's foot) join the ground element
(:func:`~.ghosts.nearer_ground`)."""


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
        ``"auto"``, ``"open3d"``, ``"kdtree"`` or ``"grid"`` (see :mod:`radiomap.mapping.clustering`).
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
    method : str
        ``"planar"`` (planar map elements, default) or ``"hulls"`` (the pilot-based paper's convex hull
        per DBSCAN cluster).
    plane_inlier_m : float
        ``planar``: RANSAC inlier distance to a plane [m].
    max_tilt_rad : float
        ``planar``: largest tilt of a facade from vertical and of the ground from horizontal [rad].
    ransac_iterations : int
        ``planar``: candidate planes per RANSAC round.
    polygon : str
        ``planar``: element footprint, ``"buffer"`` (closing of discs) or ``"convex"``.
    polygon_radius_m, polygon_margin_m : float
        ``planar``, ``buffer``: disc radius and the margin of the outline outside the points [m].
    keep_other : bool
        ``planar``: keep elements of kind ``other`` (neither vertical nor horizontal) in the map.
    surface_depth_m : float or None
        ``planar`` with device positions: each element's plane is refitted to its front envelope and
        its IPs deeper than ``max(surface_depth_m, 3 sigma)`` behind it are discarded as multi-bounce
        ghosts (:func:`~.planes.front_refit`); None skips the step.
    noise_planes : bool
        ``planar``: the points in no element after the plane search (DBSCAN's noise, and clustered points on no
        plane piece of ``min_points``) get a second, sparser search of horizontal planes only (connectivity radius
        ``noise_plane_eps_factor * eps_m``, :func:`~.planes.ransac_plane` ``horizontal``) that keeps the planes below
        every BS and UE of their IPs: specular ground bounces are one IP per link, metres apart, too sparse for
        DBSCAN, yet coplanar with both devices above them. Inside DBSCAN clusters, a ground plane below every
        device of its IPs is split into connected pieces at that radius too (:func:`~.planes.segment_elements`
        ``ground_eps_m``).
    noise_plane_eps_factor : float
        See ``noise_planes``.
    extend_facades : bool
        ``planar``: in the obstruction test a facade element blocks over its horizontal extent from the
        ground (the lowest ground element, else the clustered IPs' 1st height percentile) up to its top
        (:func:`facade_occluder`), not only over the band of heights its IPs cover.
    snap_vertical_rad : float
        ``planar``: planes within this angle of vertical are fitted as vertical planes (0: never).
    trust_fraction : float or None
        ``planar``: only *trusted* elements block in the obstruction test: those of which at least this
        share of IPs is visible against the trusted ones (iterated from all; :func:`~.occlusion.trusted_visibility`);
        the IPs of the other (ghost) elements are discarded. None: every element blocks and an element's
        visible IPs are kept whatever the share.
    ranked_occlusion : bool
        ``planar`` with ``trust_fraction``: an IP is hidden only by trusted elements with more IPs than its own
        (for dense multipath, where planes chained through ghosts cross streets; on sparse specular clouds
        it keeps ghosts that only a smaller wall hides, so it is off by default).
    ground_ghost_separation : float or None
        ``planar`` with a ground element and devices: facade IPs whose excess length matches the facade-then-ground
        double bounce better than the single bounce are ghosts, where the two hypotheses are at least this many
        noise sigmas apart (:func:`~.ghosts.ground_bounce_ghosts`); None skips the test.
    established_fraction : float or None
        ``planar`` with ``trust_fraction`` and without ``ranked_occlusion``: an IP hidden only by trusted elements
        with fewer IPs than its own stays when at least this share of its element's IPs is visible against all
        trusted elements (:func:`~.occlusion.trusted_visibility`: a small occluder can expose a larger ghost
        element, hidden whole behind it, but does not overrule a larger surface that is mostly seen). None: every
        trusted element hides every IP behind it.
    front_layer_depth_m : float or None
        ``planar`` with ``trust_fraction``: a smaller element parallel to an established one of its kind, at most this
        far in front of it and overlapping it, is a duplicate of that surface (estimates placed off it): its IPs within
        ``plane_inlier_m`` of the surface's plane (which it serves) join the surface, the others leave the map
        (:func:`~.ghosts.front_layer_of`); None: off.
    min_links : int
        ``planar`` with ``bs`` and ``ue`` attributes: an element must hold IPs of at least this many
        distinct (BS, UE sample) links, else it is no element and no occluder. The IPs of one link share its UE fix
        and its estimator run: a wrong LoS fix (in the estimated diffuse reproduction of t_junction, a UE placed
        13 m off) moves all of them by one error, and they are coplanar enough to make an element that no other
        link corroborates. 1: off; skipped when the whole cloud holds fewer links.
    residual_sigma : float or None
        ``planar`` with devices and ``bs`` / ``ue`` attributes: after the obstruction test, a kept IP whose link has at
        least ``residual_min_link_ips`` kept IPs on its element, and that lies off the element's plane by more than
        ``max(residual_sigma * 1.4826 MAD, residual_floor_m)`` of the element's kept IPs' residuals, is an outlier of
        its estimate (:func:`~.ghosts.link_residual_outliers`: each element against its own spread; specular maps,
        one IP per link and wall, are untouched). In the estimated diffuse reproduction of t_junction, diffuse IPs
        0.5-0.7 m off walls inside true elements. None: off.
    residual_floor_m : float
        See ``residual_sigma`` [m]; by default the RANSAC tolerance ``plane_inlier_m``, so no IP that the plane
        search would admit is rejected for being too far from a very tight element.
    residual_min_link_ips : int
        See ``residual_sigma``.
    seed : int
        ``planar``: RANSAC seed.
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
    method: str = "planar"
    plane_inlier_m: float = 0.5
    max_tilt_rad: float = float(np.deg2rad(15.0))
    ransac_iterations: int = 256
    polygon: str = "buffer"
    polygon_radius_m: float = 1.5
    polygon_margin_m: float = 0.25
    keep_other: bool = True
    surface_depth_m: float | None = 0.3
    noise_planes: bool = True
    noise_plane_eps_factor: float = 2.0
    extend_facades: bool = True
    snap_vertical_rad: float = float(np.deg2rad(40.0))
    trust_fraction: float | None = 0.5
    ranked_occlusion: bool = False
    ground_ghost_separation: float | None = 2.0
    established_fraction: float | None = 0.5
    front_layer_depth_m: float | None = 1.5
    min_links: int = 2
    residual_sigma: float | None = 2.5
    residual_floor_m: float = 0.5
    residual_min_link_ips: int = 3
    seed: int = 0

    def __post_init__(self) -> None:
        if self.method not in ("planar", "hulls"):
            raise ValueError(f"method must be 'planar' or 'hulls'; got {self.method!r}")
        if self.polygon not in ("buffer", "convex"):
            raise ValueError(f"polygon must be 'buffer' or 'convex'; got {self.polygon!r}")
        if not (np.isfinite(self.plane_inlier_m) and self.plane_inlier_m > 0):
            raise ValueError(f"plane_inlier_m must be > 0; got {self.plane_inlier_m}")
        if not 0 < self.max_tilt_rad < np.pi / 4:
            raise ValueError(f"max_tilt_rad must be in (0, pi/4); got {self.max_tilt_rad}")
        if not (self.polygon_radius_m > 0 and 0 <= self.polygon_margin_m <= self.polygon_radius_m):
            raise ValueError(f"need polygon_radius_m > 0 and 0 <= polygon_margin_m <= polygon_radius_m; got "
                             f"{self.polygon_radius_m}, {self.polygon_margin_m}")
        if isinstance(self.min_links, bool) or int(self.min_links) != self.min_links or self.min_links < 1:
            raise ValueError(f"min_links must be an integer >= 1; got {self.min_links!r}")
        if int(self.ransac_iterations) < 1:
            raise ValueError(f"ransac_iterations must be >= 1; got {self.ransac_iterations}")
        if self.residual_sigma is not None and not (np.isfinite(self.residual_sigma) and self.residual_sigma > 0):
            raise ValueError(f"residual_sigma must be None or > 0; got {self.residual_sigma}")
        if not (np.isfinite(self.residual_floor_m) and self.residual_floor_m >= 0):
            raise ValueError(f"residual_floor_m must be >= 0; got {self.residual_floor_m}")
        if (isinstance(self.residual_min_link_ips, bool) or int(self.residual_min_link_ips) != self.residual_min_link_ips
                or self.residual_min_link_ips < 1):
            raise ValueError(f"residual_min_link_ips must be an integer >= 1; got {self.residual_min_link_ips!r}")
        if not (np.isfinite(self.noise_plane_eps_factor) and self.noise_plane_eps_factor > 0):
            raise ValueError(f"noise_plane_eps_factor must be > 0; got {self.noise_plane_eps_factor}")
        if not (np.isfinite(self.eps_m) and self.eps_m > 0):
            raise ValueError(f"eps_m must be > 0; got {self.eps_m}")
        if int(self.min_points) < 1:
            raise ValueError(f"min_points must be >= 1; got {self.min_points}")
        if self.backend not in ("auto", "open3d", "kdtree", "grid"):
            raise ValueError(f"backend must be 'auto', 'open3d', 'kdtree' or 'grid'; got {self.backend!r}")
        if not 0 < self.concave_ratio <= 1:
            raise ValueError(f"concave_ratio must be in (0, 1]; got {self.concave_ratio}")
        if self.trust_fraction is not None and not 0 <= self.trust_fraction <= 1:
            raise ValueError(f"trust_fraction must be None or in [0, 1]; got {self.trust_fraction}")
        if self.front_layer_depth_m is not None and not self.front_layer_depth_m > 0:
            raise ValueError(f"front_layer_depth_m must be None or > 0; got {self.front_layer_depth_m}")
        if self.established_fraction is not None and not 0 <= self.established_fraction <= 1:
            raise ValueError(f"established_fraction must be None or in [0, 1]; got {self.established_fraction}")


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
        ``hulls``: phase-II hull of each cluster; ``planar``: the initial polygon mesh of each element.
    visible : (N,) bool
        Obstruction test passed (all clustered points, or all element points, when the test was skipped).
    kept : (N,) bool
        The IPs that make the final map: in a cluster (``planar``: in an element of a kept kind) and visible.
    final_labels : (N,) int64
        ``labels`` where kept, else -1.
    final_hulls : list of Hull or None
        Hull of each cluster's (``planar``: each element's) kept IPs (None when none is left).
    backend : str
        DBSCAN backend used.
    occlusion_done : bool
        Whether the obstruction test ran.
    notes : list of str
        Warnings (e.g. "no BS/UE positions: occlusion skipped").
    timings_s : dict
        Seconds per phase.
    config : MapConfig
    method : str
        ``"planar"`` or ``"hulls"``.
    elements : list of MapElement
        ``planar``: the final map elements, polygons from their kept IPs (None where none is left);
        empty for ``hulls``.
    initial_elements : list of MapElement
        ``planar``: the elements before the obstruction test.
    element_labels : (N,) int64
        Element of each point (-1 none); kept points keep theirs, the others -1 in :attr:`final_element_labels`.
    discard_reason : (N,) int8
        Why each point is not in the map (:data:`DISCARD_REASONS`; 0 kept). ``hulls``: 1 noise, 7 occluded.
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
    method: str = "hulls"
    elements: list = field(default_factory=list)
    initial_elements: list = field(default_factory=list)
    element_labels: np.ndarray | None = None
    discard_reason: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.element_labels is None:
            self.element_labels = np.full(len(self.labels), -1, dtype=np.int64)
        if self.discard_reason is None:
            self.discard_reason = np.where(self.kept, 0, np.where(self.labels < 0, 1, 7)).astype(np.int8)

    @property
    def n_points(self) -> int:
        return int(len(self.labels))

    @property
    def n_clusters(self) -> int:
        """DBSCAN clusters."""
        return int(self.labels.max() + 1) if self.n_points and (self.labels >= 0).any() else 0

    @property
    def n_elements(self) -> int:
        """Final map elements with at least one kept IP (0 for ``hulls``)."""
        return sum(e is not None for e in self.elements)

    @property
    def clusters(self) -> list[np.ndarray]:
        """Point indices of each cluster (phase I)."""
        return [np.flatnonzero(self.labels == k) for k in range(self.n_clusters)]

    @property
    def final_element_labels(self) -> np.ndarray:
        """(N,) int64 element of each kept point, -1 elsewhere."""
        return np.where(self.kept, self.element_labels, -1)

    @property
    def element_kinds(self) -> np.ndarray:
        """(N,) int64 kind code of each kept point's element (0 facade, 1 ground, 2 other; -1 not in the map)."""
        codes = np.array([KIND_CODES[e.kind] for e in self.initial_elements] + [-1], dtype=np.int64)
        return codes[self.final_element_labels]

    @property
    def discard_rate(self) -> float:
        """Fraction of the points not kept (noise, non-finite, off-plane or occluded); NaN for an empty cloud."""
        return float(1.0 - self.kept.mean()) if self.n_points else float("nan")

    def hull_meshes(self, final: bool = True) -> list:
        """Legacy Open3D TriangleMeshes of the (final) hulls that have triangles."""
        return [h.to_open3d() for h in (self.final_hulls if final else self.hulls) if h is not None and len(h.triangles)]

    def summary(self) -> dict:
        n = self.n_points
        in_el = self.element_labels >= 0
        out = {
            "method": self.method,
            "n_points": n,
            "n_nonfinite": int((~np.all(np.isfinite(self.cloud.points), axis=1)).sum()) if n else 0,
            "n_clusters": self.n_clusters,
            "n_noise": int((self.labels < 0).sum()),
            "n_occluded": int((((self.labels >= 0) if self.method == "hulls" else in_el) & ~self.visible).sum()),
            "n_kept": int(self.kept.sum()),
            "n_by_discard_reason": {name: int(c) for name, c in
                                    zip(DISCARD_REASONS, np.bincount(self.discard_reason, minlength=len(DISCARD_REASONS)))},
            "discard_rate": self.discard_rate if n else None,
            "backend": self.backend,
            "occlusion_done": self.occlusion_done,
            "notes": list(self.notes),
            "timings_s": dict(self.timings_s),
            "config": asdict(self.config) if self.config else None,
        }
        if self.method == "planar":
            kinds = self.element_kinds
            out.update({
                "n_off_plane": int(((self.labels >= 0) & ~in_el).sum()),
                "n_elements": self.n_elements,
                "n_kept_by_kind": {k: int((kinds == c).sum()) for k, c in KIND_CODES.items()},
                "elements": [None if e is None else e.summary() for e in self.elements],
            })
        else:
            out.update({"hulls": [None if h is None else h.summary() for h in self.final_hulls],
                        "hulls_initial": [None if h is None else h.summary() for h in self.hulls]})
        return out

    def save(self, folder: str | os.PathLike, extra: dict | None = None) -> Path:
        """Write cloud.ply, hulls/*.ply, hulls_initial/*.ply and summary.json (atomically, as one folder).

        ``cloud.ply`` gains ``label``, ``final_label``, ``kept``, ``occluded``, ``element`` (int, -1 when
        not in the map) and ``element_kind`` (0 facade / vertical, 1 ground / horizontal, 2 other, -1).
        ``extra`` entries (JSON-serialisable) are added to summary.json.
        """
        folder = Path(folder)
        with atomic_dir(folder) as tmp:
            c = RadioCloud.concatenate([self.cloud])
            c.set_attr("label", self.labels)
            c.set_attr("final_label", self.final_labels)
            c.set_attr("kept", self.kept.astype(np.int64))
            base = (self.labels >= 0) if self.method == "hulls" else (self.element_labels >= 0)
            c.set_attr("occluded", (base & ~self.visible).astype(np.int64))
            c.set_attr("element", self.final_element_labels)
            c.set_attr("element_kind", self.element_kinds)
            c.set_attr("discard_reason", self.discard_reason.astype(np.int64))
            c.save(tmp / "cloud.ply")
            for sub, hulls in (("hulls", self.final_hulls), ("hulls_initial", self.hulls)):
                (tmp / sub).mkdir()
                for k, h in enumerate(hulls):
                    if h is not None and len(h.triangles):
                        write_mesh_ply(tmp / sub / f"hull_{k:03d}.ply", h.vertices, h.triangles)
            summary = self.summary()
            summary.update(extra or {})
            atomic_write_bytes(tmp / "summary.json", strict_json_bytes(describe(summary)))
        return folder


def element_hull(element: MapElement | None) -> Hull | None:
    """The polygon mesh of a map element as a flat :class:`~.hulls.Hull` (kind ``planar``)."""
    if element is None:
        return None
    v, t = element.mesh()
    return Hull(v, t, "planar", 0.0, element.area_m2, element.n_points)


__all__ += ["element_hull", "facade_occluder"]  # facade_occluder lives in .occlusion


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
                 ue_position: np.ndarray | None = None, sidecar: dict | None = None, labels: np.ndarray | None = None,
                 labels_from: str = "given") -> MapResult:
        """Cluster, hull and (when device positions are known) remove occluded IPs.

        Parameters
        ----------
        cloud : RadioCloud or (N, 3) array
            IPs [m], world frame.
        bs_position, ue_position : (N, 3) float, optional
            Per-point BS and UE positions; default from the cloud (see
            :meth:`RadioCloud.device_positions`), with ``sidecar`` as the last resort.
        labels : (N,) int, optional
            DBSCAN labels computed elsewhere (e.g. :func:`~.tiled.map_tiled`'s tiles on Dask), -1 noise: the
            DBSCAN step is skipped; ``labels_from`` names their source as the result's ``backend``.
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
        if labels is None:
            labels, backend = dbscan(pts, cfg.eps_m, cfg.min_points, cfg.backend, cfg.memory_budget_bytes)
        else:
            labels, backend = np.asarray(labels), str(labels_from)
            if labels.shape != (n,) or labels.dtype.kind not in "iu" or (n and labels.min() < -1):
                raise ValueError(f"labels must be ({n},) integers >= -1; got {labels.dtype} {labels.shape}")
            labels = labels.astype(np.int64)
        times["dbscan"] = time.perf_counter() - t0
        dev = self._devices(cloud, bs_position, ue_position, sidecar, notes) if cfg.occlusion else None
        if cfg.method == "planar":
            return self._planar(cloud, labels, backend, dev, notes, times)
        nc = int(labels.max() + 1) if n and (labels >= 0).any() else 0
        hk = dict(concave=cfg.concave, concave_ratio=cfg.concave_ratio, planar_tol_m=cfg.planar_tol_m)
        t0 = time.perf_counter()
        hulls = cluster_hulls(pts, labels, nc, **hk)
        times["hulls"] = time.perf_counter() - t0
        visible = labels >= 0
        done = dev is not None
        if done:
            t0 = time.perf_counter()
            visible = occlusion_mask(pts, labels, hulls, dev[0], dev[1], cfg.margin_m).visible
            times["occlusion"] = time.perf_counter() - t0
        kept = (labels >= 0) & visible
        final_labels = np.where(kept, labels, -1)
        t0 = time.perf_counter()
        final_hulls = cluster_hulls(pts, final_labels, nc, **hk) if done else list(hulls)
        times["final_hulls"] = time.perf_counter() - t0
        return MapResult(cloud, labels, hulls, visible, kept, final_labels, final_hulls, backend, done, notes, times,
                         cfg, method="hulls")

    @staticmethod
    def _devices(cloud: RadioCloud, bs_position, ue_position, sidecar, notes: list) -> tuple | None:
        """Per-point (BS, UE) positions for the obstruction test, or None (noted) when unknown."""
        if bs_position is not None and ue_position is not None:
            return np.asarray(bs_position, float), np.asarray(ue_position, float)
        dev = cloud.device_positions(sidecar)
        if dev is None:
            msg = ("no BS/UE positions (attributes bs_position/ue_position, bs_x.. ue_z, or a devices sidecar): "
                   "occlusion-based outlier removal skipped")
            log.warning(msg)
            notes.append(msg)
        return dev

    @staticmethod
    def _few_links(cloud: RadioCloud, el: np.ndarray, members: np.ndarray, n_elements: int, min_links: int) -> np.ndarray:
        """(E,) bool: elements whose ``members`` come from fewer than ``min_links`` distinct (bs, ue) links (all False
        when the cloud has no ``bs`` and ``ue`` attributes)."""
        names = set(cloud.attributes)
        if min_links <= 1 or not {"bs", "ue"} <= names or not n_elements:
            return np.zeros(n_elements, dtype=bool)
        # dense ids per column, then per link (ids may be negative or near 2^63; every key stays below N^2)
        pair = dense_columns(np.column_stack([cloud.attr(a)[:, 0].astype(np.int64) for a in ("bs", "ue")]))
        ulinks, key = np.unique(row_keys(pair), return_inverse=True)
        if len(ulinks) < int(min_links):  # the whole cloud is one link (or fewer than asked)
            return np.zeros(n_elements, dtype=bool)
        idx = np.flatnonzero(members)
        _, first = np.unique(row_keys(np.column_stack([el[idx], key.reshape(-1)[idx]])), return_index=True)  # pairs
        return np.bincount(el[idx][first], minlength=n_elements) < int(min_links)

    @staticmethod
    def _ground(elements: list, dev=None) -> int | None:
        """Index of the ground element with the most IPs (the true ground: mirror-image ghost layers
        below it are sparser), or None. With device positions only ground elements below every BS and UE
        of their IPs count (dense multipath makes horizontal ghost planes at any height)."""
        def below(e):
            return dev is None or e.center[2] < min(dev[0][e.indices, 2].min(), dev[1][e.indices, 2].min())

        g = [(e.n_points, -k) for k, e in enumerate(elements)
             if e is not None and e.kind == "ground" and len(e.indices) and below(e)]
        return -max(g)[1] if g else None

    @staticmethod
    def _ground_z(pts: np.ndarray, labels: np.ndarray, elements: list, g: int | None) -> float:
        """Height [m] facades are extended down to: the main ground element ``g`` (:meth:`_ground`), else the
        clustered IPs' 1st percentile."""
        if g is not None:
            return float(elements[g].center[2])
        z = pts[labels >= 0, 2]
        z = z[np.isfinite(z)]
        return float(np.percentile(z, 1)) if len(z) else 0.0

    def _resolve_tilt(self, pts: np.ndarray, elements: list, el: np.ndarray, members: np.ndarray, dev, poly: dict,
                      kinds: tuple = ("other",)) -> np.ndarray:
        """:func:`~.planes.resolve_tilt`: elements of undetermined tilt refitted in place; returns the (E,) bool
        elements to drop."""
        tol = self.config.plane_inlier_m
        drop, refits = resolve_tilt(pts, elements, el, members, tol, *(dev if dev is not None else (None, None)),
                                    clearance_m=tol, kinds=kinds, vertical_clearance_m=max(tol, self.config.eps_m),
                                    max_axis_tilt_rad=self.config.max_tilt_rad)
        for k, (nv, dv, kind) in refits.items():
            e = elements[k]
            elements[k] = make_element(pts, e.indices, nv, dv, kind, e.cluster, **{**poly, "radius_m": e.polygon_radius_m})
        return drop

    def _planar(self, cloud: RadioCloud, labels: np.ndarray, backend: str, dev, notes: list, times: dict) -> MapResult:
        """Planar elements, the obstruction test against the other elements, final element polygons."""
        cfg = self.config
        pts = cloud.points
        t0 = time.perf_counter()
        poly = dict(polygon=cfg.polygon, radius_m=cfg.polygon_radius_m, margin_m=cfg.polygon_margin_m)
        elements, el = segment_elements(pts, labels, cfg.eps_m, cfg.min_points, cfg.plane_inlier_m, cfg.max_tilt_rad,
                                        cfg.ransac_iterations, polygon=cfg.polygon,
                                        polygon_radius_m=cfg.polygon_radius_m,
                                        polygon_margin_m=cfg.polygon_margin_m, seed=cfg.seed,
                                        snap_vertical_rad=cfg.snap_vertical_rad,
                                        bs_position=None if dev is None else dev[0],
                                        ue_position=None if dev is None else dev[1],
                                        ground_eps_m=cfg.noise_plane_eps_factor * cfg.eps_m if cfg.noise_planes else None)
        times["elements"] = time.perf_counter() - t0
        done = dev is not None
        # a plane RANSAC fitted to IPs along a line may be tilted about it (a wall's line at the devices' height fitted
        # a few degrees off horizontal): the line's vertical or horizontal plane that serves its devices replaces it
        self._resolve_tilt(pts, elements, el, el >= 0, dev, poly, ("other", "facade", "ground"))
        behind = np.zeros(len(pts), dtype=bool)
        if done and cfg.surface_depth_m is not None:
            t0 = time.perf_counter()
            for k, e in enumerate(elements):
                elements[k], _, b = front_refit(pts, e, dev[0], dev[1], cfg.surface_depth_m, cfg.max_tilt_rad,
                                                clearance_m=cfg.plane_inlier_m, **{**poly, "radius_m": e.polygon_radius_m})
                behind[e.indices[b]] = True
            behind = reassign_behind(pts, el, elements, behind | ((labels >= 0) & (el < 0)), cfg.surface_depth_m,
                                     cfg.polygon_radius_m, dev=dev, clearance_m=cfg.plane_inlier_m)
            times["front_refit"] = time.perf_counter() - t0
        if cfg.noise_planes:
            noise = (el < 0) & np.all(np.isfinite(pts), axis=1)
            if noise.sum() >= cfg.min_points:
                more, el2 = segment_elements(pts[noise], np.zeros(int(noise.sum()), dtype=np.int64),
                                             cfg.noise_plane_eps_factor * cfg.eps_m, cfg.min_points,
                                             cfg.plane_inlier_m, cfg.max_tilt_rad, cfg.ransac_iterations,
                                             polygon=cfg.polygon,
                                             polygon_radius_m=cfg.polygon_radius_m * cfg.noise_plane_eps_factor,
                                             polygon_margin_m=cfg.polygon_margin_m, seed=cfg.seed + 1,
                                             snap_vertical_rad=cfg.snap_vertical_rad,
                                             bs_position=None if dev is None else dev[0][noise],
                                             ue_position=None if dev is None else dev[1][noise], ground_only=True)
                idx = np.flatnonzero(noise)
                # a ground element lies below every BS and UE of its IPs (ghost lines inside buildings do not)
                low = [np.inf if dev is None else min(dev[0][idx[e.indices], 2].min(), dev[1][idx[e.indices], 2].min())
                       for e in more]
                ground = np.array([e.kind == "ground" and e.center[2] < z for e, z in zip(more, low)] + [False])
                el2 = np.where(ground[el2], np.cumsum(ground)[el2] - 1, -1)
                more = [e for e, g in zip(more, ground) if g]
                for e in more:
                    e.indices = idx[e.indices]
                    e.cluster = -1
                el[idx[el2 >= 0]] = el2[el2 >= 0] + len(elements)
                elements += more
        reason = np.zeros(len(pts), dtype=np.int8)
        reason[behind] = 3
        ground = self._ground(elements, dev)
        # each element's IPs before the moves below (an element the ghost tests mostly emptied is itself a ghost)
        total = np.bincount(el[el >= 0], minlength=len(elements))
        if done and ground is not None:
            # IPs at a wall's foot nearer the ground plane than the wall's go to the ground
            moves = nearer_ground(pts, elements, ground, dev, cfg.plane_inlier_m)
            gone = np.concatenate(moves)
            if len(gone):
                for k, mv in enumerate(moves):
                    if len(mv):
                        e = elements[k]
                        rest = np.setdiff1d(e.indices, mv)
                        elements[k] = make_element(pts, rest, e.normal, e.offset, e.kind, e.cluster,
                                                   **{**poly, "radius_m": e.polygon_radius_m}) if len(rest) \
                            else replace(e, indices=rest)  # emptied: no IPs, no occluder
                g = elements[ground]
                el[gone] = ground
                elements[ground] = make_element(pts, np.union1d(g.indices, gone), g.normal, g.offset, g.kind, g.cluster,
                                                **{**poly, "radius_m": g.polygon_radius_m})
        if done and ground is not None and cfg.surface_depth_m is not None:
            gk = [k for k, e in enumerate(elements) if e is not None and e.kind == "ground" and len(e.indices)
                  and e.center[2] < min(dev[0][e.indices, 2].min(), dev[1][e.indices, 2].min())]
            # the local reference: the ground elements under the devices, less ghost layers under the ground
            local = uncovered_ground(pts, [elements[k].indices for k in gk], gk.index(ground) if ground in gk else -1,
                                     elements[ground], cfg.surface_depth_m, cfg.noise_plane_eps_factor * cfg.eps_m)
            under = below_ground(pts, dev, elements[ground], cfg.surface_depth_m,
                                 local_indices=local if len(local) else None) & (el >= 0)
            reason[under & ~behind] = 4
            if cfg.ground_ghost_separation is not None:
                gn, gd = elements[ground].normal, elements[ground].offset
                for e in elements:
                    if e.kind == "facade":
                        under[e.indices] |= ground_bounce_ghosts(pts, e, dev[0], dev[1], gn, gd,
                                                                 cfg.ground_ghost_separation)
            reason[under & ~behind & (reason == 0)] = 5
            behind |= under
            # elements with IPs below the ground lose them before their polygons become occluders (the mirror
            # images of facades in the ground extend a facade's plane under the street)
            for k in np.unique(el[under]):
                e = elements[k]
                rest = e.indices[~under[e.indices]]
                if len(rest):
                    elements[k] = make_element(pts, rest, e.normal, e.offset, e.kind, e.cluster,
                                               **{**poly, "radius_m": e.polygon_radius_m})
        # elements whose IPs lie along a line: the vertical or horizontal plane through it that holds them and serves
        # their devices, else none (a column above a BS)
        loose = self._resolve_tilt(pts, elements, el, (el >= 0) & ~behind, dev, poly)
        hulls = [element_hull(e) for e in elements]
        ground_z = self._ground_z(pts, labels, elements, ground)
        occluders = [facade_occluder(e, ground_z) if cfg.extend_facades and
                     e.kind == "facade" else h for e, h in zip(elements, hulls)]
        # an element that the ghost tests mostly emptied, leaving fewer than min_points IPs, is itself a ghost (as an
        # occluder its one or two remaining IPs would stand a wall on the ground)
        left = np.bincount(el[(el >= 0) & ~behind], minlength=len(elements))
        small = np.append((left < cfg.min_points) & (2 * left <= total), False)
        few = np.append(self._few_links(cloud, el, (el >= 0) & ~behind, len(elements), cfg.min_links), False) & ~small
        loose = np.append(loose, False) & ~small & ~few
        occluders = [None if small[k] or few[k] or loose[k] else o for k, o in enumerate(occluders)]
        in_map = (el >= 0) & ~small[el] & ~few[el] & ~loose[el]
        reason[small[el] & ~behind] = 2
        reason[few[el] & ~behind] = 10
        reason[loose[el] & ~behind] = 12
        if not cfg.keep_other and elements:
            other = np.array([e.kind == "other" for e in elements] + [False])
            in_map &= ~other[el]
        visible = in_map.copy()
        if done:
            t0 = time.perf_counter()
            if cfg.trust_fraction is None:
                visible = occlusion_mask(pts, el, occluders, dev[0], dev[1], cfg.margin_m).visible & ~behind
            else:
                visible, trusted, established = trusted_visibility(
                    pts, el, in_map & ~behind, occluders, dev, cfg.margin_m, cfg.trust_fraction, cfg.ranked_occlusion,
                    cfg.established_fraction)
                reason[in_map & ~behind & ~np.append(trusted, True)[el]] = 6
                if cfg.front_layer_depth_m is not None:
                    of = front_layer_of(pts, elements, el, in_map & ~behind, dev, established, cfg.front_layer_depth_m,
                                        cfg.polygon_radius_m)
                    # a front layer's IPs that its surface's plane explains (within the RANSAC tolerance, devices
                    # clear of it) are that surface's points: they join it; the others are discarded
                    moved = adopt_onto(pts, el, np.flatnonzero(in_map & ~behind & visible & (np.append(of, -1)[el] >= 0)),
                                       of, elements, dev, cfg.plane_inlier_m)
                    layer = np.append(of >= 0, False)
                    reason[in_map & ~behind & visible & layer[el]] = 9
                    visible &= ~layer[el]
                    el[moved] = of[el[moved]]
                    visible[moved] = True
                notes_n = int((~trusted & (np.bincount(el[in_map], minlength=len(elements)) > 0)).sum())
                if notes_n:
                    log.info("%d of %d elements are ghost elements (mostly hidden behind trusted ones)", notes_n,
                             len(elements))
            times["occlusion"] = time.perf_counter() - t0
        kept = in_map & visible
        if done and cfg.residual_sigma is not None and {"bs", "ue"} <= set(cloud.attributes) and elements:
            link = np.column_stack([cloud.attr("bs")[:, 0], cloud.attr("ue")[:, 0]]).astype(np.int64)
            off = link_residual_outliers(pts, el, kept, link, np.stack([e.normal for e in elements]),
                                         np.array([e.offset for e in elements]), cfg.residual_sigma,
                                         cfg.residual_floor_m, cfg.residual_min_link_ips)
            reason[off] = 11
            kept &= ~off
        reason[in_map & ~kept & (reason == 0)] = 7
        reason[(el >= 0) & ~in_map & (reason == 0)] = 8
        reason[el < 0] = np.where(labels[el < 0] < 0, 1, 2)
        reason[kept] = 0
        t0 = time.perf_counter()
        final = []
        for k, e in enumerate(elements):
            idx = np.flatnonzero(kept & (el == k))
            if not done:
                final.append(e if len(idx) else None)
            else:
                final.append(make_element(pts, idx, e.normal, e.offset, e.kind, e.cluster,
                                          **{**poly, "radius_m": e.polygon_radius_m}) if len(idx) else None)
        times["final_elements"] = time.perf_counter() - t0
        final_labels = np.where(kept, labels, -1)
        return MapResult(cloud, labels, hulls, visible, kept, final_labels, [element_hull(e) for e in final], backend,
                         done, notes, times, cfg, method="planar", elements=final, initial_elements=elements,
                         element_labels=el, discard_reason=reason)
