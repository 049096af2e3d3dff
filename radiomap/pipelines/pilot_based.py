"""Reproduction of the pilot-based positioning and mapping paper (Ge et al., GLOBECOM 2025) on t_junction.

Pipeline (``radiomap reproduce pilot-based -o DIR``):

1. once: load ``scenes/t_junction`` (the ground plane is kept by default since the planar map holds on
   it; ``drop_objects = ("ground",)`` / ``--ground drop`` gives the paper's scene of three buildings
   only, whose ground truth IPs all lie on facades), trace LoS + 1 + 2 bounces, keep
   the links whose BS-UE distance is within the 70 m coverage;
2. per Monte Carlo run (seed = ``seed + run``), as independent Dask tasks (:mod:`radiomap.sweep`):

   * measurements, one of
       - ``estimated`` (default): uplink OFDM pilot tensors (:func:`radiomap.channel.synthesise_ofdm`,
         link budget of the paper: 10 dBm, -174 dBm/Hz, 8 dB, 400 MHz at 120 kHz, 12 symbols,
         every ``subcarrier_stride``-th subcarrier) and the SA-CPD estimator
         (:func:`radiomap.estimation.estimate_paths`). An 8 x 8 URA (a y-z array) cannot tell front
         from back, so with ``multi_panel`` (default) each BS carries two back-to-back 8 x 8 panels,
         each receiving the paths of its own half-space (ideal front-to-back ratio): the paper's
         "multi-panel" BS;
       - ``true-noisy``: the traced paths with Gaussian noise on delay (``sigma_delay_s``),
         BS azimuth and elevation (``sigma_angle_rad``);
   * LoS positioning (:mod:`radiomap.positioning.los`): the shortest path of each link among those
     within ``los_dynamic_range_db`` of its strongest, ML with the UE height known, covariance
     diag(``los_sigma_*``)^2;
   * IPs of all other paths (:mod:`radiomap.mapping.incidence`) with the link's estimated UE;
   * fusion into a :class:`~radiomap.mapping.RadioCloud` and post-processing
     (:class:`~radiomap.mapping.Mapper`: DBSCAN 3 m / 5, convex hulls, obstruction-based removal);
   * metrics against the truth: the true order of each estimated path comes from matching it to
     the traced paths of its link (normalised delay/angle distance); an IP is a *true* landmark when
     its path is a single bounce, a false one otherwise (double bounce or no match); beside it the
     geometric definition of :func:`radiomap.metrics.elements.estimated_surface_truth` (on a true
     surface, near a true single bounce of its link, matched to no path of another order: merged
     diffuse tiles count, single bounces placed off every surface do not), and the true surface points
     each mapping step discarded (:data:`radiomap.mapping.mapper.DISCARD_REASONS`).

3. ``DIR/results.json`` (flat, pooled over runs), ``DIR/results.md`` (beside the paper's numbers),
   ``DIR/fig3_ips_2d.png``, ``DIR/fig4_map_2d.png`` (run 0) and, when :mod:`radiomap.render` is
   available, 3D renders; the per-run records in ``DIR/runs/`` make the sweep resumable.

Long module: the reproduction's configuration (every field documented), one run, the pooled table,
its Markdown report and its figures read best together; what is reusable lives in the library
(:mod:`radiomap.channel.panels`, :func:`radiomap.estimation.evaluate.match_true_orders`,
:mod:`radiomap.positioning.los`, :mod:`radiomap.mapping`, :mod:`radiomap.metrics`).
"""
from __future__ import annotations

import argparse
import functools
import json
import logging
import os
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from ..channel.panels import panel_of, panel_paths, panel_yaws
from ..config import register_config
from ..estimation.evaluate import match_true_orders
from ..io import atomic_write_bytes, strict_json_bytes
from ..mapping import MapConfig, Mapper, RadioCloud, directions_from_bs_angles, incidence_points
from ..mapping.mapper import DISCARD_REASONS
from ..metrics.elements import (element_area_scores, element_kind_checks, estimated_surface_truth, facade_line_iou,
                                horizontal_mesh, surface_point_scores)
from ..metrics.maps import (building_footprints, chamfer_distance, facade_coverage, facade_mesh, hull_footprint_iou,
                            outlier_precision_recall, within_distance)
from ..metrics.position import mae, position_errors, rmse, submeter_rate
from ..positioning.los import LosConfig, locate_los, select_los
from ..render import save_figure
from ..tracing.paths import Paths

__all__ = ["PilotBasedConfig", "Setup", "prepare", "run_once", "aggregate", "reproduce", "CLI_NAME", "CLI_HELP",
           "add_arguments", "run_cli", "PAPER", "panel_of", "panel_yaws"]

log = logging.getLogger(__name__)

CLI_NAME = "pilot-based"
CLI_HELP = ("Pilot-based positioning and mapping with extended landmarks (t_junction): LoS ML positioning, IPs, "
            "DBSCAN + convex hulls + obstruction-based outlier removal, Monte Carlo on Dask")
CLI_EPILOG = ("examples:\n  radiomap reproduce pilot-based -o out/pilot\n"
              "  radiomap reproduce pilot-based -o out/pilot --runs 10 --measurements true-noisy\n"
              "  radiomap reproduce pilot-based -o out/pilot --scheduler tcp://10.0.0.5:8786\n"
              "A rerun with the same --out skips finished runs (delete DIR/runs to start over).")


PAPER = {"submeter_rate": 0.959, "ue_mae_m": 0.21, "discard_rate": 0.431, "ips_total": 870,
         "ips_within_2m_before": 379}


@register_config("pilot_based")
@dataclass
class PilotBasedConfig:
    """Settings of the pilot-based reproduction.

    Attributes
    ----------
    scene : str
        Scene folder, Mitsuba XML file or shipped scene name (:func:`radiomap.scenes.load`).
    drop_objects : tuple of str
        Scene objects left out (default none; ``("ground",)`` is the paper's scene, without the ground).
    max_order : int
        Tracing order.
    multipath : str
        ``"specular"`` (the scene's materials as they are: ITU materials scatter nothing) or
        ``"diffuse"``: the materials ``diffuse_materials`` get scattering coefficient
        ``diffuse_scattering`` (pattern ``diffuse_pattern``) and the tracer keeps the
        ``trace_max_paths`` strongest paths per link (:mod:`radiomap.tracing.diffuse`).
    diffuse_scattering : float
        ``"diffuse"``: scattering coefficient S in [0, 1] (default 0.3).
    diffuse_materials : tuple of str
        ``"diffuse"``: materials given S (default brick and concrete).
    diffuse_pattern : str
        ``"diffuse"``: ``"lambertian"`` (default), ``"directive"`` or ``"backscattering"``.
    diffuse_tile_m : float
        ``"diffuse"``: tile edge [m].
    trace_max_paths : int
        ``"diffuse"``: strongest traced paths kept per link (0 = all; Wireless InSite's 50 by default).
    coverage_m : float
        A BS serves a UE sample within this 3D distance [m].
    runs : int
        Monte Carlo runs.
    seed : int
        Run r uses seed ``seed + r``.
    measurements : str
        ``"estimated"`` (OFDM + SA-CPD) or ``"true-noisy"``.
    sigma_delay_s, sigma_angle_rad : float
        ``true-noisy``: noise standard deviations on delay [s] and BS azimuth / elevation [rad].
    subcarrier_stride : int
        ``estimated``: keep every k-th of the 3333 subcarriers (1 = all; 8 keeps 417, 1.04 us range).
    max_paths : int
        ``estimated``: most paths per link (the paper keeps 50).
    multi_panel : bool
        ``estimated``: ``n_panels`` panels per BS (front/back ambiguity resolved).
    n_panels : int
        With ``multi_panel``: panels evenly spaced in yaw about the BS's z axis (panel k at yaw
        ``2 pi k / n_panels`` in the BS frame); each path is received by the panel whose boresight is
        closest to its azimuth (ideal isolation between panels). 2 = back to back (default): paths near
        the panels' common plane arrive near endfire, where an 8 x 8 y-z panel resolves azimuth poorly;
        4 = one panel per side, every path within 45 deg of a boresight (twice the tensors to estimate).
    residual_oversample_space : int
        ``estimated``: spatial oversampling of ESPRIT's order-update grid
        (:attr:`radiomap.estimation.EspritConfig.residual_oversample_space`). 4 (default) keeps the
        estimator's accuracy; 2 takes about 1.5x less estimation CPU, the same table with the ground and
        the planar map (100 runs), but a worse one for the paper's scene with hulls (kept precision
        91.5 % against 94.1 % on 8 runs).
    los_sigma_delay_s, los_sigma_angle_rad : float
        R of the LoS ML (measurement standard deviations assumed by the positioning).
    los_dynamic_range_db : float
        The LoS of a link is its shortest path among those within this many dB of the link's strongest
        (beyond the paper, whose rule is the shortest of all; ``inf`` restores it). Without it a detector
        false alarm at the noise floor that falls before the LoS (about 3 % of links at the default
        ``pfa``) is taken for the LoS and misplaces the UE by tens of metres.
    ue_stride : int
        Use every k-th UE sample (reduced runs; traced paths only).
    paths : str
        A path file (CSV or npz, :mod:`radiomap.tracing.pathfile`, e.g. converted from Sionna RT) or a radiomap
        paths npz to use instead of tracing (empty: trace). Its BS and UE indices are the scene's base stations
        and UE samples (positions checked); ``drop_objects`` and ``max_order`` then only shape the scene used
        for the truth (facades, footprints).
    match_gate : float
        ``estimated``: an estimated path matches a traced one when the normalised distance
        ``sqrt((dtau / 1 ns)^2 + (daz / 2 deg)^2 + (del / 2 deg)^2)`` is below this.
    facade_band_m : tuple of float
        z range [m] of the facade area used for the coverage (default the device heights).
    map : MapConfig
        Post-processing.
    """

    scene: str = "t_junction"
    drop_objects: tuple = ()
    max_order: int = 2
    multipath: str = "specular"
    diffuse_scattering: float = 0.3
    diffuse_materials: tuple = ("brick", "concrete")
    diffuse_pattern: str = "lambertian"
    diffuse_tile_m: float = 2.0
    trace_max_paths: int = 50
    coverage_m: float = 70.0
    runs: int = 100
    seed: int = 0
    measurements: str = "estimated"
    sigma_delay_s: float = 0.1e-9
    sigma_angle_rad: float = float(np.deg2rad(0.2))
    subcarrier_stride: int = 8
    max_paths: int = 50
    multi_panel: bool = True
    n_panels: int = 2
    residual_oversample_space: int = 4
    los_sigma_delay_s: float = 0.1e-9
    los_sigma_angle_rad: float = float(np.deg2rad(0.2))
    los_dynamic_range_db: float = 20.0
    ue_stride: int = 1
    paths: str = ""
    match_gate: float = 3.0
    facade_band_m: tuple = (1.5, 15.0)
    map: MapConfig = field(default_factory=MapConfig)

    def __post_init__(self) -> None:
        if self.multipath not in ("specular", "diffuse"):
            raise ValueError(f"multipath must be 'specular' or 'diffuse'; got {self.multipath!r}")
        if not 0.0 <= self.diffuse_scattering <= 1.0:
            raise ValueError(f"diffuse_scattering must be in [0, 1]; got {self.diffuse_scattering}")
        if isinstance(self.trace_max_paths, bool) or int(self.trace_max_paths) != self.trace_max_paths \
                or self.trace_max_paths < 0:
            raise ValueError(f"trace_max_paths must be an integer >= 0; got {self.trace_max_paths!r}")
        if self.measurements not in ("estimated", "true-noisy"):
            raise ValueError(f"measurements must be 'estimated' or 'true-noisy'; got {self.measurements!r}")
        if isinstance(self.n_panels, bool) or int(self.n_panels) != self.n_panels or self.n_panels < 1:
            raise ValueError(f"n_panels must be an integer >= 1; got {self.n_panels}")
        if isinstance(self.residual_oversample_space, bool) or int(self.residual_oversample_space) != \
                self.residual_oversample_space or self.residual_oversample_space < 1:
            raise ValueError(f"residual_oversample_space must be an integer >= 1; got "
                             f"{self.residual_oversample_space!r}")
        if int(self.runs) < 1:
            raise ValueError(f"runs must be >= 1; got {self.runs}")
        if self.paths and int(self.ue_stride) != 1:
            raise ValueError(f"ue_stride applies to traced paths; got paths {self.paths!r} with ue_stride "
                             f"{self.ue_stride} (keep the UE samples you want in the path file instead)")
        if int(self.ue_stride) < 1 or int(self.subcarrier_stride) < 1:
            raise ValueError(f"ue_stride and subcarrier_stride must be >= 1; got {self.ue_stride}, "
                             f"{self.subcarrier_stride}")
        if isinstance(self.map, dict):
            from ..config import config_from_dict

            self.map = config_from_dict(MapConfig, self.map, "pilot_based.map")


@dataclass
class Setup:
    """What every run shares (picklable): the traced paths of the served links and the truth."""

    paths: Paths                 # paths of the served links only
    links: np.ndarray            # (L, 2) (bs, ue)
    ue_true: np.ndarray          # (L, 3) true UE position of each link
    bs_positions: np.ndarray     # (B, 3)
    bs_rotations: np.ndarray     # (B, 3, 3)
    bs_arrays: list              # array dict per BS
    facade_vertices: np.ndarray
    facade_triangles: np.ndarray
    footprints: list             # shapely polygons
    true_ips: np.ndarray         # (G, 3) reflection points of the single-bounce paths of the served links
    ue_times_s: np.ndarray       # (U,)
    trace_seconds: float
    n_los_blocked: int           # served links whose true LoS is blocked
    scene: object = None         # the traced scene (for the 3D renders)
    horizontal: tuple | None = None  # (vertices, triangles) of the horizontal triangles (ground, roofs)


def prepare(cfg: PilotBasedConfig, scene=None) -> Setup:
    """Load and trace the scene once; select the served links (within ``coverage_m``)."""
    from .. import scenes
    from ..tracing import trace

    scene = scene if scene is not None else scenes.load(cfg.scene)
    scene = scene.copy()
    if cfg.drop_objects:
        scene.objects = [o for o in scene.objects if o.name not in set(cfg.drop_objects)]
    if int(cfg.ue_stride) > 1:
        for t in scene.trajectories:
            k = int(cfg.ue_stride)
            t.positions, t.headings, t.times_s = t.positions[::k], t.headings[::k], t.times_s[::k]
    trace_opts = {}
    if cfg.multipath == "diffuse":  # scattering materials (radiomap.tracing.diffuse)
        for name in cfg.diffuse_materials:
            scene.add_material(replace(scene.material(name), name=name, scattering_coefficient=cfg.diffuse_scattering,
                                       scattering_pattern=cfg.diffuse_pattern))
        trace_opts = dict(diffuse_tile_m=cfg.diffuse_tile_m, max_paths_per_link=int(cfg.trace_max_paths))
    t0 = time.perf_counter()
    paths = trace(scene, max_order=cfg.max_order, **trace_opts) if not cfg.paths else _given_paths(cfg.paths, scene)
    tsec = time.perf_counter() - t0
    bsp, uep = scene.bs_positions, scene.ue_positions
    bi, ui = np.meshgrid(np.arange(len(bsp)), np.arange(len(uep)), indexing="ij")
    links = np.column_stack([bi.ravel(), ui.ravel()])
    dist = np.linalg.norm(bsp[links[:, 0]] - uep[links[:, 1]], axis=1)
    links = links[dist <= cfg.coverage_m]
    served = np.zeros((len(bsp), len(uep)), dtype=bool)
    served[links[:, 0], links[:, 1]] = True
    paths = paths.select(served[paths.bs, paths.ue])
    has_los = np.zeros_like(served)
    los = paths.order == 0
    has_los[paths.bs[los], paths.ue[los]] = True
    blocked = int((served & ~has_los).sum())
    if blocked:
        log.warning("%d served links have no true LoS path", blocked)
    fv, ft = facade_mesh(scene)
    single = (paths.order == 1) & np.isfinite(paths.points[:, 0]).all(axis=1)  # a path file may not know the points
    return Setup(paths, links, uep[links[:, 1]], bsp, np.stack([b.rotation for b in scene.base_stations]),
                 [dict(b.array) for b in scene.base_stations], fv, ft, building_footprints(scene),
                 paths.points[single, 0], scene.ue_times_s, tsec, blocked, scene, horizontal_mesh(scene))


def _given_paths(path: str, scene) -> Paths:
    """The paths of ``--paths`` (a path file or a radiomap paths npz) on the scene's devices, checked."""
    from ..tracing.pathfile import load_paths

    p = load_paths(path, devices=scene)
    for side, mine in (("bs", scene.bs_positions), ("ue", scene.ue_positions)):
        theirs = p.bs_positions if side == "bs" else p.ue_positions
        if theirs.shape != mine.shape or np.abs(theirs - mine).max(initial=0.0) > 1e-3:
            raise ValueError(f"{path}: its {side} devices ({len(theirs)}) are not the scene's ({len(mine)} in "
                             f"{scene.name}); expected the scene's base stations and UE samples, in order, within 1 mm")
    bad = ~np.isfinite(p.aod).all(axis=1)
    if bad.any():
        raise ValueError(f"{path}: {int(bad.sum())} paths have no departure angles (first at row "
                         f"{int(np.flatnonzero(bad)[0])}); the pilot-based pipeline needs the AoD at the BS")
    return p


# ------------------------------------------------------------------------------------------- measurements
def _true_noisy(setup: Setup, cfg: PilotBasedConfig, rng: np.random.Generator) -> dict:
    p = setup.paths
    n = len(p)
    return {"bs": p.bs.copy(), "ue": p.ue.copy(),
            "delay_s": p.delay_s + rng.normal(0.0, cfg.sigma_delay_s, n),
            "azimuth": p.aod[:, 0] + rng.normal(0.0, cfg.sigma_angle_rad, n),
            "elevation": np.clip(p.aod[:, 1] + rng.normal(0.0, cfg.sigma_angle_rad, n), -np.pi / 2, np.pi / 2),
            "power_db": p.power_db, "order": p.order.copy()}


def _estimated(setup: Setup, cfg: PilotBasedConfig, rng: np.random.Generator, times: dict) -> dict:
    from ..channel import OFDMConfig, array_from_dict, synthesise_ofdm
    from ..estimation import EspritConfig, estimate_paths

    ocfg = OFDMConfig(subcarrier_stride=int(cfg.subcarrier_stride))
    n_panels = int(cfg.n_panels) if cfg.multi_panel else 1
    yaws = panel_yaws(n_panels)
    out = {k: [] for k in ("bs", "ue", "delay_s", "azimuth", "elevation", "power_db")}
    ecfg = EspritConfig(residual_oversample_space=int(cfg.residual_oversample_space))
    t_syn = t_est = 0.0
    for b in np.unique(setup.links[:, 0]):
        arr = array_from_dict(setup.bs_arrays[b])
        lk = setup.links[setup.links[:, 0] == b]
        pb = setup.paths.select(setup.paths.bs == b)
        for panel in range(n_panels):
            pp = panel_paths(pb, panel, n_panels) if cfg.multi_panel else pb
            t0 = time.perf_counter()
            obs = synthesise_ofdm(pp, arr, ocfg, rng=rng, links=lk, dtype=np.complex64)
            t_syn += time.perf_counter() - t0
            t0 = time.perf_counter()
            for i in range(len(lk)):
                est = estimate_paths(obs.Y[i].astype(np.complex128), obs.subcarrier_spacing_hz, arr,
                                     max_paths=int(cfg.max_paths), noise_var=float(obs.noise_var[i]), config=ecfg)
                k = len(est)
                az = est.azimuth + yaws[panel]
                out["bs"].append(np.full(k, lk[i, 0]))
                out["ue"].append(np.full(k, lk[i, 1]))
                out["delay_s"].append(est.delay_s)
                out["azimuth"].append((az + np.pi) % (2 * np.pi) - np.pi)
                out["elevation"].append(est.elevation)
                out["power_db"].append(est.power_db)
            t_est += time.perf_counter() - t0
    times["synthesis"] = t_syn
    times["estimation"] = t_est
    m = {k: np.concatenate(v) if v else np.zeros(0) for k, v in out.items()}
    m["bs"] = m["bs"].astype(np.int64)
    m["ue"] = m["ue"].astype(np.int64)
    m["order"] = match_true_orders(setup.paths, m, cfg.match_gate)
    return m


# ------------------------------------------------------------------------------------------- one run
def _locate(setup: Setup, cfg: PilotBasedConfig, m: dict):
    """LoS positioning: the link of each measured path, the chosen LoS path of each link (-1: none) and the
    LoS ML fix of each link (:func:`radiomap.positioning.los.locate_los`)."""
    nue = int(setup.links[:, 1].max() + 1) if len(setup.links) else 0
    link_of = np.full((len(setup.bs_positions), nue), -1, dtype=np.int64)
    link_of[setup.links[:, 0], setup.links[:, 1]] = np.arange(len(setup.links))
    lid = link_of[m["bs"], m["ue"]]
    los = select_los(lid, m["delay_s"], len(setup.links), power_db=m["power_db"],
                     dynamic_range_db=cfg.los_dynamic_range_db)
    has = los >= 0
    z = np.full((len(setup.links), 3), np.nan)
    z[has] = np.column_stack([m["delay_s"], m["azimuth"], m["elevation"]])[los[has]]
    bs_of = setup.links[:, 0]
    lcfg = LosConfig(sigma_delay_s=cfg.los_sigma_delay_s, sigma_azimuth_rad=cfg.los_sigma_angle_rad,
                     sigma_elevation_rad=cfg.los_sigma_angle_rad)
    loc = locate_los(z, setup.bs_positions[bs_of], setup.bs_rotations[bs_of], setup.ue_true[:, 2], lcfg)
    return lid, los, loc


def _radio_cloud(setup: Setup, m: dict, lid: np.ndarray, los: np.ndarray, ue_fix: np.ndarray, times: dict):
    """Incidence points of every non-LoS measured path with its link's UE fix, fused into a RadioCloud."""
    t0 = time.perf_counter()
    has = los >= 0
    nlos = np.ones(len(lid), dtype=bool)
    nlos[los[has]] = False
    nlos &= lid >= 0
    k = np.flatnonzero(nlos)
    bsk = m["bs"][k]
    u = directions_from_bs_angles(m["azimuth"][k], m["elevation"][k], setup.bs_rotations[bsk])
    ue_est = ue_fix[lid[k]]
    ips = incidence_points(setup.bs_positions[bsk], ue_est, u, delay_s=m["delay_s"][k])
    times["incidence"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    v = ips.valid
    kv = k[v]
    cloud = RadioCloud(ips.points[v], bs=m["bs"][kv], ue=m["ue"][kv], t=setup.ue_times_s[m["ue"][kv]],
                       delay_s=m["delay_s"][kv], power_db=m["power_db"][kv], bs_position=setup.bs_positions[bsk[v]],
                       ue_position=ue_est[v], order=m["order"][kv])
    times["fusion"] = time.perf_counter() - t0
    return cloud, ips


def _map_scores(setup: Setup, cfg: PilotBasedConfig, cloud: RadioCloud, res, run_id: int) -> dict:
    """The map against the truth: IPs near facades, outlier precision / recall (a single bounce is a true
    landmark), Chamfer to the true single-bounce IPs, facade coverage and footprint IoU."""
    pts = cloud.points
    order = cloud.attr("order")[:, 0]
    is_false = order != 1
    n_before, _ = within_distance(pts, setup.facade_vertices, setup.facade_triangles, 2.0)
    n_after, _ = within_distance(pts[res.kept], setup.facade_vertices, setup.facade_triangles, 2.0)
    prec, rec = outlier_precision_recall(~res.kept, is_false)
    occ_removed = (res.labels >= 0) & ~res.visible
    clustered = res.labels >= 0
    prec_occ, rec_occ = outlier_precision_recall(occ_removed[clustered], is_false[clustered])
    gt = setup.true_ips
    chamfer_before = chamfer_distance(pts, gt) if len(pts) and len(gt) else float("nan")
    chamfer_after = chamfer_distance(pts[res.kept], gt) if res.kept.any() and len(gt) else float("nan")
    cov = facade_coverage(setup.facade_vertices, setup.facade_triangles, res.final_hulls, 1.0, 20000,
                          rng=int(run_id), z_range=tuple(cfg.facade_band_m))
    iou = hull_footprint_iou(res.final_hulls, setup.footprints)
    sp = surface_point_scores(res.kept, order)
    # the geometric definition for estimates (radiomap.metrics.elements): on a true surface, near a true single
    # bounce of its own link, and matched to no path of another order
    p = setup.paths
    single = np.isin(p.order, (1, -1)) & np.isfinite(p.points[:, 0]).all(axis=1)
    link = np.column_stack([cloud.attr("bs")[:, 0], cloud.attr("ue")[:, 0]]).astype(np.int64)
    geo = estimated_surface_truth(pts, order, link, p.points[single, 0], np.column_stack([p.bs[single], p.ue[single]]),
                                  [(setup.facade_vertices, setup.facade_triangles), setup.horizontal])
    sg = surface_point_scores(res.kept, order, truth=geo)
    out = {"ips_within_2m_before": int(n_before), "ips_within_2m_after": int(n_after),
           "discard_occluded": int(np.sum(occ_removed)), "outlier_precision": prec, "outlier_recall": rec,
           "occlusion_precision": prec_occ, "occlusion_recall": rec_occ, "chamfer_before_m": chamfer_before,
           "chamfer_m": chamfer_after, "facade_coverage": cov, "hull_iou": iou,
           "kept_precision": sp["precision"], "kept_recall": sp["recall"],
           "kept_precision_geometric": sg["precision"], "kept_recall_geometric": sg["recall"],
           "ips_true_geometric": int(geo.sum()),
           "ips_single_off_surface": int(np.sum((order == 1) & ~geo)),
           "ips_unmatched_on_surface": int(np.sum((order == -2) & geo))}
    reasons = np.bincount(res.discard_reason[geo], minlength=len(DISCARD_REASONS))
    out.update({f"true_discarded_{name}": int(c) for name, c in zip(DISCARD_REASONS[1:], reasons[1:])})
    if res.method == "planar":
        fac = (setup.facade_vertices, setup.facade_triangles)
        chk = element_kind_checks(pts, res.element_kinds, order, fac, setup.horizontal, res.elements, rng=int(run_id))
        area = element_area_scores(res.elements, fac, setup.horizontal, 1.0, 20000, reference_points=gt,
                                   z_range=tuple(cfg.facade_band_m), rng=int(run_id))
        out.update({"facade_element_ips_within_2m": chk["facade_within_fraction"],
                    "ground_ips_in_ground_elements": chk["ground_in_ground_fraction"],
                    "ground_ips_true": chk["ground_ips_true"], "elements_spanning": chk["n_elements_spanning"],
                    "element_area_precision": area["precision"], "element_area_recall": area["recall"],
                    "facade_line_iou": facade_line_iou(res.elements, setup.footprints), "n_elements": res.n_elements})
    return out


def run_once(setup: Setup, cfg: PilotBasedConfig, run_id: int, keep_arrays: bool | None = None) -> dict:
    """One Monte Carlo run; returns flat metrics, stage times and (for run 0) the arrays for figures."""
    rng = np.random.default_rng(int(cfg.seed) + int(run_id))
    times: dict[str, float] = {}
    t0 = time.perf_counter()
    if cfg.measurements == "true-noisy":
        m = _true_noisy(setup, cfg, rng)
        times["synthesis"] = time.perf_counter() - t0
        times["estimation"] = 0.0
    else:
        m = _estimated(setup, cfg, rng, times)
    t0 = time.perf_counter()
    lid, los, loc = _locate(setup, cfg, m)
    has = los >= 0
    err = position_errors(loc.position[:, :2], setup.ue_true[:, :2])
    los_is_los = np.zeros(len(setup.links), dtype=bool)
    los_is_los[has] = m["order"][los[has]] == 0
    times["positioning"] = time.perf_counter() - t0
    cloud, ips = _radio_cloud(setup, m, lid, los, loc.position, times)
    res = Mapper(cfg.map)(cloud)
    for name, s in res.timings_s.items():
        times[name] = s
    t0 = time.perf_counter()
    scores = _map_scores(setup, cfg, cloud, res, run_id)
    times["metrics"] = time.perf_counter() - t0
    pts = cloud.points
    order = cloud.attr("order")[:, 0]
    out = {
        "run": int(run_id),
        "n_links": int(len(setup.links)),
        "n_measured_paths": int(len(m["delay_s"])),
        "errors_m": err,
        "los_is_true_los": los_is_los,
        "ips_total": int(len(cloud)),
        "ips_dropped": int(ips.n_dropped),
        "ips_single_bounce": int(np.sum(order == 1)),
        "ips_within_2m_before": scores["ips_within_2m_before"],
        "ips_within_2m_after": scores["ips_within_2m_after"],
        "ips_kept": int(res.kept.sum()),
        "discard_rate": float(res.discard_rate) if len(cloud) else float("nan"),
        "discard_dbscan_noise": int(np.sum(res.labels < 0)),
        "discard_occluded": scores["discard_occluded"],
        "outlier_precision": scores["outlier_precision"], "outlier_recall": scores["outlier_recall"],
        "occlusion_precision": scores["occlusion_precision"], "occlusion_recall": scores["occlusion_recall"],
        "chamfer_before_m": scores["chamfer_before_m"], "chamfer_m": scores["chamfer_m"],
        "facade_coverage": scores["facade_coverage"], "hull_iou": scores["hull_iou"],
        "n_clusters": res.n_clusters, "dbscan_backend": res.backend,
        **{k: v for k, v in scores.items() if k.startswith(("kept_", "facade_element", "ground_ips", "elements_",
                                                            "element_area", "facade_line", "n_elements", "ips_true_geo",
                                                            "ips_single_off", "ips_unmatched_on", "true_discarded_"))},
        "times_s": times,
    }
    if keep_arrays if keep_arrays is not None else run_id == 0:
        out["arrays"] = {"cloud": {"points": cloud.points, "attrs": {k: cloud.attr(k) for k in cloud.attributes}},
                         "points": pts.copy(), "order": order, "labels": res.labels, "kept": res.kept,
                         "ue_est": loc.position, "hulls": [None if h is None else (h.vertices, h.triangles)
                                                           for h in res.final_hulls]}
    return out


def _task(run_id: int, setup: Setup, cfg: PilotBasedConfig) -> dict:
    return run_once(setup, cfg, run_id)


def aggregate(results: list[dict]) -> dict:
    """Flat summary pooled over runs (errors pooled over links and runs; counts and rates averaged)."""
    err = np.concatenate([r["errors_m"] for r in results])
    los_ok = np.concatenate([r["los_is_true_los"] for r in results])

    def mean(k):
        v = np.array([r[k] for r in results], dtype=float)
        return float(np.nanmean(v)) if np.isfinite(v).any() else float("nan")

    def std(k):
        v = np.array([r[k] for r in results], dtype=float)
        return float(np.nanstd(v)) if np.isfinite(v).sum() > 1 else float("nan")

    stages = sorted({k for r in results for k in r["times_s"]})
    out = {
        "runs": len(results),
        "links_per_run": int(results[0]["n_links"]),
        "submeter_rate": submeter_rate(err),
        "ue_mae_m": mae(err),
        "ue_rmse_m": rmse(err),
        "ue_median_error_m": float(np.nanmedian(err)) if err.size else float("nan"),
        "ue_mae_true_los_m": mae(err[los_ok]),
        "los_selected_is_true_los": float(los_ok.mean()) if los_ok.size else float("nan"),
        "measured_paths_per_run": mean("n_measured_paths"),
    }
    for k in ("ips_total", "ips_dropped", "ips_single_bounce", "ips_within_2m_before", "ips_within_2m_after",
              "ips_kept", "discard_rate", "discard_dbscan_noise", "discard_occluded", "outlier_precision",
              "outlier_recall", "occlusion_precision", "occlusion_recall", "chamfer_before_m", "chamfer_m",
              "facade_coverage", "hull_iou", "n_clusters", "kept_precision", "kept_recall",
              "facade_element_ips_within_2m", "ground_ips_in_ground_elements", "ground_ips_true", "elements_spanning",
              "element_area_precision", "element_area_recall", "facade_line_iou", "n_elements",
              "kept_precision_geometric", "kept_recall_geometric", "ips_true_geometric", "ips_single_off_surface",
              "ips_unmatched_on_surface", *[f"true_discarded_{n}" for n in DISCARD_REASONS[1:]]):
        if not all(k in r for r in results):
            continue
        out[k] = mean(k)
        out[f"{k}_std"] = std(k)
    for s in stages:
        out[f"seconds_{s}"] = float(np.mean([r["times_s"].get(s, 0.0) for r in results]))
    out["seconds_per_run"] = float(np.mean([sum(r["times_s"].values()) for r in results]))
    return out


# ------------------------------------------------------------------------------------------- outputs
def _markdown(agg: dict, cfg: PilotBasedConfig, extra: dict) -> str:
    def f(v, fmt="{:.3f}"):
        return "n/a" if v is None or (isinstance(v, float) and not np.isfinite(v)) else fmt.format(v)

    pct = lambda v: f(100 * v if v is not None else None, "{:.1f} %")
    rows = [
        ("sub-metre rate (LoS ML)", "95.9 %", pct(agg["submeter_rate"])),
        ("UE MAE", "0.21 m", f(agg["ue_mae_m"], "{:.3f} m")),
        ("UE median error / MAE where the path taken for the LoS is the true LoS", "n/a",
         f"{f(agg['ue_median_error_m'], '{:.3f} m')} / {f(agg['ue_mae_true_los_m'], '{:.3f} m')} "
         f"({pct(agg['los_selected_is_true_los'])} of links)"),
        ("IPs (per run)", "870", f(agg["ips_total"], "{:.1f}")),
        ("IPs within 2 m of facades, before", "379 of 870 (43.6 %)",
         f"{f(agg['ips_within_2m_before'], '{:.1f}')} of {f(agg['ips_total'], '{:.1f}')} "
         f"({pct(agg['ips_within_2m_before'] / agg['ips_total'] if agg['ips_total'] else None)})"),
        ("IPs within 2 m of facades, after", "n/a",
         f"{f(agg['ips_within_2m_after'], '{:.1f}')} of {f(agg['ips_kept'], '{:.1f}')} kept "
         f"({pct(agg['ips_within_2m_after'] / agg['ips_kept'] if agg['ips_kept'] else None)})"),
        ("IPs discarded by post-processing", "43.1 %", pct(agg["discard_rate"])),
        ("  of which DBSCAN noise / occluded (per run)", "n/a",
         f"{f(agg['discard_dbscan_noise'], '{:.1f}')} / {f(agg['discard_occluded'], '{:.1f}')}"),
        ("outlier removal precision (removed that are multi-bounce)", "n/a", pct(agg["outlier_precision"])),
        ("outlier removal recall (multi-bounce that are removed)", "n/a", pct(agg["outlier_recall"])),
        ("occlusion step alone: precision / recall", "n/a",
         f"{pct(agg['occlusion_precision'])} / {pct(agg['occlusion_recall'])}"),
        ("Chamfer to true single-bounce IPs, before -> after", "n/a",
         f"{f(agg['chamfer_before_m'], '{:.2f}')} m -> {f(agg['chamfer_m'], '{:.2f}')} m"),
        (f"facade coverage (facade z in {list(cfg.facade_band_m)} m within 1 m of a hull)", "n/a",
         pct(agg["facade_coverage"])),
        ("hull footprint IoU with buildings", "n/a", f(agg["hull_iou"])),
        ("kept IPs vs single-bounce surface points (matched order): precision / recall", "n/a",
         f"{pct(agg.get('kept_precision'))} / {pct(agg.get('kept_recall'))}"),
        ("kept IPs vs single-bounce surface points (geometric: on a surface, near a single bounce of the link): "
         "precision / recall", "n/a",
         f"{pct(agg.get('kept_precision_geometric'))} / {pct(agg.get('kept_recall_geometric'))}"),
        ("  matched single bounces off every surface / unmatched IPs on a surface (per run)", "n/a",
         f"{f(agg.get('ips_single_off_surface'), '{:.1f}')} / {f(agg.get('ips_unmatched_on_surface'), '{:.1f}')}"),
    ]
    lost = [(n, agg.get(f"true_discarded_{n}")) for n in DISCARD_REASONS[1:]]
    lost = [(n, v) for n, v in lost if v is not None and np.isfinite(v) and v > 0]
    if lost:
        rows.append(("  true surface points (geometric) discarded, by step (per run)", "n/a",
                     ", ".join(f"{n.replace('_', ' ')} {v:.1f}" for n, v in lost)))
    if "n_elements" in agg:
        rows += [
            ("map elements (per run); elements spanning two surfaces", "n/a",
             f"{f(agg['n_elements'], '{:.1f}')}; {f(agg['elements_spanning'], '{:.1f}')}"),
            ("IPs kept in facade elements within 2 m of a facade", "n/a", pct(agg["facade_element_ips_within_2m"])),
            ("true ground IPs kept in ground elements", "n/a",
             f"{pct(agg['ground_ips_in_ground_elements'])} (of {f(agg['ground_ips_true'], '{:.1f}')})"),
            ("element area precision / recall (observed surface, 1 m)", "n/a",
             f"{pct(agg['element_area_precision'])} / {pct(agg['element_area_recall'])}"),
            ("facade-line IoU (facade elements vs building outlines, 1 m bands)", "n/a", f(agg["facade_line_iou"])),
        ]
    lines = ["# Pilot-based positioning and mapping (t_junction): radiomap vs paper", "",
             f"{agg['runs']} Monte Carlo runs, measurements `{cfg.measurements}`, {agg['links_per_run']} BS-UE links "
             f"per run (within {cfg.coverage_m:g} m), {f(agg['measured_paths_per_run'], '{:.0f}')} measured paths "
             f"per run. Means over runs (positioning pooled over links and runs).", "",
             "| metric | paper | radiomap |", "| --- | --- | --- |"]
    lines += [f"| {a} | {b} | {c} |" for a, b, c in rows]
    lines += ["", "Seconds per run and stage (mean):", "", "| stage | s |", "| --- | --- |"]
    lines += [f"| {k[8:]} | {agg[k]:.3f} |" for k in sorted(agg) if k.startswith("seconds_") and k != "seconds_per_run"]
    lines += [f"| **total per run** | {agg['seconds_per_run']:.3f} |", "",
              f"Trace (once): {extra['trace_seconds']:.2f} s; wall time of the sweep: {extra['seconds']:.1f} s.", ""]
    if cfg.measurements == "true-noisy":
        lines.append(f"true-noisy: sigma_delay = {cfg.sigma_delay_s * 1e9:g} ns, sigma_angle = "
                     f"{np.rad2deg(cfg.sigma_angle_rad):g} deg on the traced paths.")
    else:
        lines.append(f"estimated: OFDM (every {cfg.subcarrier_stride}-th of 3333 subcarriers, paper link budget) + "
                     f"SA-CPD, max {cfg.max_paths} paths, multi-panel={cfg.multi_panel} ({cfg.n_panels if cfg.multi_panel else 1} panels per BS).")
    dropped = [o for o in cfg.drop_objects]
    scene_note = (f"objects left out: {', '.join(dropped)}" + (" (the ground plane, as in the paper's scene)"
                                                               if "ground" in dropped else "")
                  if dropped else "the ground plane is kept (every scene object traced)")
    m = cfg.map
    method = (f"planar map elements (RANSAC planes within {m.plane_inlier_m:g} m, connected pieces, kinds "
              f"facade / ground / other, {m.polygon} polygons, front-envelope ghost test "
              f"{'off' if m.surface_depth_m is None else f'{m.surface_depth_m:g} m'}, obstruction test against the "
              "other elements)" if m.method == "planar" else "the paper's convex hull per DBSCAN cluster")
    source = (f"paths from `{cfg.paths}` (not traced; the scene gives the truth)" if cfg.paths else
              f"tracing order <= {cfg.max_order}, {_multipath_note(cfg, extra)}")
    lines += ["", f"What was run: scene `{cfg.scene}`, {scene_note}; {source}; DBSCAN eps {m.eps_m:g} m, min {m.min_points}; mapping: {method}.", "",
              _differences(cfg), ""]
    return "\n".join(lines)


def _multipath_note(cfg: PilotBasedConfig, extra: dict) -> str:
    """What results.md says of the traced multipath (``--multipath``)."""
    if cfg.multipath != "diffuse":
        return "specular only"
    cap = f"the strongest {cfg.trace_max_paths} paths per link" if cfg.trace_max_paths else "every path"
    return (f"specular + diffuse scattering (S = {cfg.diffuse_scattering:g} on {', '.join(cfg.diffuse_materials)}, "
            f"{cfg.diffuse_pattern} pattern, {cfg.diffuse_tile_m:g} m tiles, {cap}; "
            f"{extra.get('paths_per_link', float('nan')):.1f} traced paths per served link)")


def _differences(cfg: PilotBasedConfig) -> str:
    if cfg.multipath == "diffuse":
        return ("Differences from the paper: radiomap's exact image-method tracer with diffuse scattering on tiles "
                "(no diffraction, no transmission) stands in for Wireless InSite.")
    return ("Differences from the paper: radiomap's exact image-method tracer (specular LoS + 1 + 2 bounces, no "
            "diffraction; `--multipath diffuse` adds diffuse scattering) gives fewer paths per link than Wireless "
            "InSite's 50, so fewer IPs.")


def _figures(out: Path, setup: Setup, run0: dict, cfg: PilotBasedConfig) -> list[Path]:
    """The 2D figures of run 0 (Fig. 3 and Fig. 4); :func:`_render_3d` draws them in 3D."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from shapely.geometry import MultiPoint

    a = run0["arrays"]
    pts, kept, labels = a["points"], a["kept"], a["labels"]
    files = []

    def base(ax):
        for i, fp in enumerate(setup.footprints):
            x, y = fp.exterior.xy
            ax.plot(x, y, color="gold", lw=2.5, label="facades (GT)" if i == 0 else None, zorder=1)
        ax.scatter(setup.bs_positions[:, 0], setup.bs_positions[:, 1], marker="^", s=80, c="k", label="BS", zorder=5)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_aspect("equal")
        ax.set_xlim(-110, 110)
        ax.set_ylim(-110, 110)
        ax.grid(alpha=0.3)

    fig, ax = plt.subplots(figsize=(8, 8))
    base(ax)
    ax.scatter(pts[:, 0], pts[:, 1], s=6, c="tab:blue", alpha=0.6, label=f"estimated IPs ({len(pts)})", zorder=3)
    ax.scatter(setup.true_ips[:, 0], setup.true_ips[:, 1], s=14, marker="x", c="tab:red",
               label=f"true single-bounce IPs ({len(setup.true_ips)})", zorder=4)
    ax.set_title(f"Fig. 3 (radiomap): all estimated IPs, run 0, {cfg.measurements}")
    ax.legend(loc="upper left", fontsize=8)
    f = out / "fig3_ips_2d.png"
    save_figure(fig, f, dpi=120, bbox_inches="tight")
    plt.close(fig)
    files.append(f)

    fig, ax = plt.subplots(figsize=(8, 8))
    base(ax)
    ax.scatter(pts[~kept, 0], pts[~kept, 1], s=4, c="0.7", alpha=0.5, label=f"discarded ({int((~kept).sum())})",
               zorder=2)
    cmap = plt.get_cmap("tab20")
    ax.scatter(pts[kept, 0], pts[kept, 1], s=7, c=[cmap(int(v) % 20) for v in labels[kept]],
               label=f"kept IPs ({int(kept.sum())})", zorder=3)
    first = True
    for h in a["hulls"]:
        if h is None:
            continue
        poly = MultiPoint(h[0][:, :2]).convex_hull
        if poly.geom_type == "Polygon":
            x, y = poly.exterior.xy
        else:
            x, y = np.asarray(poly.coords).T if hasattr(poly, "coords") else ([], [])
        ax.plot(x, y, color="tab:green", lw=1.5, label="convex hulls" if first else None, zorder=4)
        first = False
    ax.set_title(f"Fig. 4 (radiomap): after post-processing, run 0, {cfg.measurements}")
    ax.legend(loc="upper left", fontsize=8)
    f = out / "fig4_map_2d.png"
    save_figure(fig, f, dpi=120, bbox_inches="tight")
    plt.close(fig)
    files.append(f)
    return files


def _render_3d(out: Path, setup: Setup, run0: dict) -> list[Path]:
    """3D off-screen renders (Open3D, through :mod:`radiomap.render`) of run 0: Fig. 3 and Fig. 4 in 3D.

    Each render runs in radiomap.render's child process (``isolate=True``, whatever
    ``RADIOMAP_RENDER_IN_PROCESS`` says): an off-screen renderer that aborts cannot take the
    reproduction down with it, and a hung one is stopped after ``RADIOMAP_RENDER_TIMEOUT`` seconds.
    A failure is logged and skips the remaining 3D figures.
    """
    try:
        from .. import render
    except ImportError as e:
        log.warning("radiomap.render not importable (%s): 3D figures skipped", e)
        return []
    a = run0["arrays"]
    pts, kept = a["points"], a["kept"]
    hulls = [h for h in a["hulls"] if h is not None and len(h[1])]
    files = []
    cases = (("fig3_ips_3d.png", "Fig. 3 in 3D: all estimated IPs (blue) and true single-bounce IPs (red)",
              {"estimated IPs": (pts, "#1f77b4"), "true single-bounce IPs": (setup.true_ips, "#d62728")}, None),
             ("fig4_map_3d.png", "Fig. 4 in 3D: kept IPs and convex hulls after post-processing",
              {"kept IPs": (pts[kept], "#1f77b4"), "discarded IPs": (pts[~kept], "#bbbbbb")}, hulls))
    # buildings drawn as 0.5 m tall footprints: full-height blocks would hide the facade IPs and the ghosts behind
    flat = render.flattened_scene(setup.scene, 0.5)
    for name, title, clouds, hl in cases:
        try:
            fig = render.figure_3d(flat, clouds=clouds, hulls=hl, title=title,
                                   subtitle="buildings drawn as 0.5 m footprints so that the IPs stay visible",
                                   point_size=5.0, isolate=True)
            render.save_figure(fig, out / name)
            files.append(out / name)
        except Exception as e:  # no off-screen renderer, a crash or stall of it (RendererUnavailable), or a bug
            log.warning("3D render %s failed: %s", name, e)
            break
    return files


def reproduce(cfg: PilotBasedConfig, out: str | os.PathLike, scheduler: str | None = None, n_workers: int = 2,
              progress: bool = True, figures: bool = True, render_3d: bool = False) -> dict:
    """Run the whole reproduction and write results.json, results.md and the figures into ``out``.

    The 2D figures are always drawn (unless ``figures`` is False); the 3D off-screen renders only with
    ``render_3d`` (seconds to minutes each through a software renderer, more than the science of a run).
    ``seconds_figures`` / ``seconds_figures_3d`` go with the other wall times to ``timings.json``.
    """
    from ..sweep import run_sweep

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    setup = prepare(cfg)
    # per-run files are only valid for the same configuration: keep the config beside them
    stamp_cfg = {k: v for k, v in asdict(cfg).items() if k != "runs" and not (k == "paths" and not v)}
    if cfg.paths:  # the runs belong to the file's content, not its name
        import hashlib

        stamp_cfg["paths_sha256"] = hashlib.sha256(Path(cfg.paths).read_bytes()).hexdigest()
    cfg_json = json.dumps(stamp_cfg, sort_keys=True, default=list)
    runs_dir = out / "runs"
    stamp = runs_dir / "config.json"
    if stamp.exists() and stamp.read_text() != cfg_json:
        raise ValueError(f"{runs_dir} holds runs of another configuration; use another --out or delete {runs_dir}")
    runs_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(stamp, cfg_json.encode())
    results = run_sweep(functools.partial(_task, setup=setup, cfg=cfg), list(range(int(cfg.runs))), runs_dir,
                        scheduler=scheduler, n_workers=n_workers, progress=progress, desc="pilot-based runs")
    seconds = time.perf_counter() - t0
    agg = aggregate(results)
    agg["seconds"] = seconds
    agg["trace_seconds"] = setup.trace_seconds
    agg["paths_per_link"] = len(setup.paths) / max(len(setup.links), 1)
    agg["measurements"] = cfg.measurements
    agg["n_los_blocked_links"] = setup.n_los_blocked
    agg["paper"] = PAPER
    atomic_write_bytes(out / "results.json", strict_json_bytes(agg))
    atomic_write_bytes(out / "results.md", _markdown(agg, cfg, agg).encode())
    if figures:
        run0 = results[0] if "arrays" in results[0] else run_once(setup, cfg, 0, keep_arrays=True)
        RadioCloud(run0["arrays"]["cloud"]["points"], **run0["arrays"]["cloud"]["attrs"]).save(out / "cloud_run0.ply")  # input for `radiomap map`
        t_fig = time.perf_counter()
        files = _figures(out, setup, run0, cfg)
        agg["seconds_figures"] = time.perf_counter() - t_fig
        if render_3d:
            t_fig = time.perf_counter()
            files += _render_3d(out, setup, run0)
            agg["seconds_figures_3d"] = time.perf_counter() - t_fig
        agg["figures"] = [str(p) for p in files]
        atomic_write_bytes(out / "results.json", strict_json_bytes(agg))
    return agg


# ------------------------------------------------------------------------------------------- CLI
def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("-o", "--output", "--out", dest="out", metavar="DIR", required=True, help="output folder (results.json, results.md, figures, runs/)")
    p.add_argument("--runs", type=int, default=100, help="Monte Carlo runs")
    p.add_argument("--scheduler", default=None, help="Dask scheduler address (default: a local cluster; "
                                                     "'sync' runs in-process)")
    p.add_argument("--workers", type=int, default=2, help="workers of the local Dask cluster")
    p.add_argument("--measurements", choices=("estimated", "true-noisy"), default="estimated",
                   help="OFDM + SA-CPD estimates, or the traced paths with Gaussian noise")
    p.add_argument("--config", default=None, help="TOML file with a [pilot_based] table (command-line flags win)")
    p.add_argument("--seed", type=int, default=None, help="seed of run 0 (run r uses seed + r)")
    p.add_argument("--ue-stride", type=int, default=None, help="use every k-th UE sample")
    p.add_argument("--panels", type=int, default=None,
                   help="estimated: panels per BS, evenly spaced in yaw (default 2, back to back; 4 = one per side)")
    p.add_argument("--residual-oversample", type=int, default=None, metavar="K",
                   help="estimated: spatial oversampling of ESPRIT's order-update grid (default 4; 2 is about "
                        "1.5x faster and less accurate, see README)")
    p.add_argument("--scene", default=None, help="scene folder, Mitsuba XML or shipped name (default t_junction)")
    p.add_argument("--ground", choices=("drop", "keep"), default=None,
                   help="trace the scene's ground object (default) or leave it out (the paper's scene)")
    p.add_argument("--paths", default=None, metavar="FILE",
                   help="use these paths instead of tracing: a path file (.csv / .npz, e.g. from Sionna RT, see "
                        "`pydoc radiomap.tracing.pathfile`) or a radiomap paths npz, on the scene's devices")
    p.add_argument("--multipath", choices=("specular", "diffuse"), default=None,
                   help="specular paths only (default) or with diffuse scattering (S = 0.3 on brick and concrete, "
                        "Lambertian, strongest 50 paths per link; see the [pilot_based] diffuse_* settings)")
    p.add_argument("--map-method", choices=("planar", "hulls"), default=None,
                   help="planar map elements (default) or the paper's convex hull per DBSCAN cluster")
    p.add_argument("--no-figures", action="store_true", help="skip the figures")
    p.add_argument("--3d", dest="render_3d", action="store_true",
                   help="also the 3D off-screen renders of run 0 (slow through a software renderer)")
    p.add_argument("--no-3d", dest="render_3d", action="store_false", help="no 3D renders (the default)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run_cli(args: argparse.Namespace) -> int:
    from ..config import load_config

    cfg = load_config(PilotBasedConfig, args.config)
    over = {"runs": args.runs, "measurements": args.measurements}
    if args.seed is not None:
        over["seed"] = args.seed
    if args.ue_stride is not None:
        over["ue_stride"] = args.ue_stride
    if args.scene is not None:
        over["scene"] = args.scene
    if args.panels is not None:
        over["n_panels"] = args.panels
    if args.residual_oversample is not None:
        over["residual_oversample_space"] = args.residual_oversample
    if args.ground is not None:
        over["drop_objects"] = ("ground",) if args.ground == "drop" else ()
    if args.map_method is not None:
        over["map"] = replace(cfg.map, method=args.map_method)
    if args.multipath is not None:
        over["multipath"] = args.multipath
    if args.paths is not None:
        over["paths"] = args.paths
    cfg = replace(cfg, **over)
    from ..sweep import SweepError

    try:
        agg = reproduce(cfg, args.out, scheduler=args.scheduler, n_workers=args.workers,
                        progress=not args.no_progress, figures=not args.no_figures, render_3d=args.render_3d)
    except SweepError as e:
        print(f"radiomap reproduce pilot-based: error: {e}", file=sys.stderr)
        return 1
    print((Path(args.out) / "results.md").read_text())
    figs = "" if "seconds_figures" not in agg else (
        f"; figures {agg['seconds_figures']:.1f} s" + (f", 3D renders {agg['seconds_figures_3d']:.1f} s"
                                                       if "seconds_figures_3d" in agg else " (3D renders: --3d)"))
    print(f"wrote {Path(args.out) / 'results.json'} ({agg['runs']} runs, {agg['seconds']:.1f} s{figs})")
    return 0
