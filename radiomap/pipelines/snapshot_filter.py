"""Reproduction of Kaltiokallio et al., "Integrated snapshot and filtering-based bistatic radio SLAM in
mmWave networks" (SPAWC 2024): ``radiomap reproduce snapshot-filter``.

On the Kampusareena 60 GHz measurements (:func:`radiomap.datasets.load_kampusareena`): Table I (the
snapshot benchmark BM1 and the proposed NN + GM-PHD filter, RW and RW+C, beside radiomap's extension
with LoS detection and joint refinement), the spread over clock-bias seeds, the LoS-detecting snapshot
of the original repository's README, the beta sweep (Fig. 2) and the map (Fig. 3). With
``--simulated``: the same pipeline on a traced indoor hall with known landmarks (:func:`build_indoor_scene`;
measurements by :func:`radiomap.datasets.simulate_measurements`); the map accuracy is measured per step
against the true single-bounce reflection points of that step: GOSPA (c = 1 m, p = 2) and the fraction
recovered within 0.5 m.

The method is :class:`radiomap.slam.SnapshotFilterSLAM`; the errors are :mod:`radiomap.metrics.slam`.
"""
from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

from ..constants import SPEED_OF_LIGHT
from ..datasets.simulated import simulate_measurements
from ..datasets.kampusareena import load_kampusareena, load_kampusareena_floorplan
from ..datasets.measurements import SlamMeasurements
from ..io import atomic_write_bytes, strict_json_bytes
from ..metrics.position import rmse
from ..metrics.slam import landmark_map_metrics, ue_state_errors, ue_state_rmse_summary
from ..render import save_figure
from ..scene import Scene
from ..scene.builders import waypoints_trajectory
from ..slam import (DetectorConfig, GMPHDConfig, MultiHypothesisDetector, NNFilterConfig, SlamRun, SnapshotConfig,
                    SnapshotFilterConfig, SnapshotFilterSLAM, SnapshotSLAM, beta_sweep, blas_threads,
                    controls_from_track, filter_hypotheses)
from ..tracing import trace

__all__ = ["run_kampusareena", "run_simulated", "build_indoor_scene", "CLI_NAME", "CLI_HELP", "add_arguments",
           "run_cli"]

CLI_NAME = "snapshot-filter"
CLI_HELP = ("Snapshot + NN/GM-PHD filtering bistatic radio SLAM (SPAWC 2024) on the Kampusareena 60 GHz "
            "measurements: Table I, the beta sweep (Fig. 2) and the map (Fig. 3)")
CLI_EPILOG = ("examples:\n  radiomap reproduce snapshot-filter -o out/slam\n"
              "  radiomap reproduce snapshot-filter -o out/slam --seed 3 --seeds 20\n"
              "  radiomap reproduce snapshot-filter -o out/slam_sim --simulated")
# Published figures (paper Table I; the original repository's README for the LoS-detecting snapshot)
PAPER = {"BM1": (1.47, 4.62, 4.95, 6.00), "BM2 RW": (0.48, 2.45, 1.30, 165.13), "BM2 RW+C": (0.46, 2.23, 1.50, 152.02),
         "Proposed RW": (0.40, 2.28, 1.34, 6.44), "Proposed RW+C": (0.28, 2.09, 0.94, 6.40)}
README_SNAPSHOT = {"LoS": (32, 0.2882, 1.9456, 1.0554), "NLoS": (13, 0.4886, 2.2702, 2.1263),
                   "all": (45, 0.3578, 2.0447, 1.4485, 1.74 + 0.11)}


def _los_steps(meas: SlamMeasurements) -> np.ndarray:
    """(K,) bool: steps with a path labelled LoS."""
    return np.array([meas.is_los[meas.indices(k)].any() for k in range(meas.n_steps)])


def run_kampusareena(seed: int = 0, beta: float = 0.1, n_seeds: int = 10, repeats: int = 3,
                     betas: np.ndarray | None = None, progress: bool = False) -> dict:
    """The paper's experiment on the Kampusareena data; returns the flat results and the arrays for figures.

    Parameters
    ----------
    seed : int
        Seed of the clock-bias random walk added to the data.
    beta : float
        Detection threshold of the multi-hypothesis detector.
    n_seeds : int
        Also report the spread over the clock-bias seeds ``0..n_seeds - 1`` (when > 1).
    repeats : int
        Timing repeats of each pipeline variant (median).
    betas : (B,) float, optional
        Thresholds of the beta sweep (default 0 and 19 values log-spaced in [1e-5, 10]).
    progress : bool
        Progress bars.

    Returns
    -------
    dict
        ``results``: flat JSON-ready metrics; ``arrays``: the measurements, truth, runs and sweep.
    """
    meas = load_kampusareena(seed=seed)
    truth = meas.ue_state
    los_truth = _los_steps(meas)
    ctrl = controls_from_track(truth)
    res: dict = {"seed": seed, "beta": beta, "n_steps": meas.n_steps, "n_paths": meas.n_paths,
                 "los_steps_labelled": int(los_truth.sum())}
    runs, timing = _timed_variants(meas, ctrl, beta, repeats, progress)
    res.update(timing)
    res["ms_per_step"] = res["paper_ms_per_step"]
    res["cpu_ms_per_step"] = res["paper_cpu_ms_per_step"]
    try:
        res["load_average_1min"] = float(os.getloadavg()[0])
        res["cpu_count"] = int(os.cpu_count() or 0)
    except OSError:
        pass
    paper, ext = runs["paper"], runs["auto_refine"]
    res.update(ue_state_rmse_summary("snapshot", paper.snapshot_state, truth, los_truth))
    res["snapshot_ms_per_step"] = res["paper_ms_per_step_snapshot"]
    res["snapshot_cpu_ms_per_step"] = res["paper_cpu_ms_per_step_snapshot"]
    auto, auto_res = _snapshot_with_los_detection(meas, truth, los_truth)
    res.update(auto_res)
    res.update(_filter_summaries(paper, ext, truth, los_truth))
    # maps against the labelled incidence points
    for tag, maps in (("phd", paper.map_estimates), ("snapshot_landmarks", paper.snapshot_landmarks),
                      ("ext_phd", ext.map_estimates)):
        for k, v in landmark_map_metrics(meas, maps).items():
            res[f"{tag}_{k}"] = v
    if n_seeds > 1:
        res.update(_seed_spread(beta, n_seeds, progress))
    # beta sweep: every local minimum once, then thresholds
    betas = np.r_[0.0, np.logspace(-5, 1, 19)] if betas is None else np.asarray(betas, float)
    sweep = beta_sweep(_every_local_minimum(meas), truth, betas)
    arrays = {"meas": meas, "truth": truth, "paper": paper, "ext": ext, "auto": auto, "sweep": sweep,
              "filter_rw_state": filter_hypotheses(paper.hypotheses, NNFilterConfig.random_walk(), ctrl)[0]}
    return {"results": res, "arrays": arrays}


def _timed_variants(meas: SlamMeasurements, ctrl: np.ndarray, beta: float, repeats: int, progress: bool
                    ) -> tuple[dict[str, SlamRun], dict[str, float]]:
    """The paper's pipeline (NLoS snapshot at every step) and the extension, each run ``repeats`` times.

    Returns the last run of each (``paper``, ``auto_refine``) and the median times per step: ``{name}_ms_per_step``
    and ``{name}_cpu_ms_per_step`` (totals) with ``_{stage}`` keys per stage.
    """
    variants = {"paper": SnapshotFilterConfig(snapshot=SnapshotConfig(mode="nlos"), detector=DetectorConfig(beta=beta)),
                "auto_refine": SnapshotFilterConfig(snapshot=SnapshotConfig(mode="auto"),
                                                    detector=DetectorConfig(beta=beta, refine=True),
                                                    map_on_filtered_state=True,
                                                    phd=GMPHDConfig(average_covariance=False))}
    runs, out = {}, {}
    for name, cfg in variants.items():
        times, cpus = [], []
        for _ in range(max(1, repeats)):
            run = SnapshotFilterSLAM(cfg)(meas, ctrl, progress=progress and name == "paper" and not times)
            times.append(run.ms_per_step)
            cpus.append(run.cpu_ms_per_step)
        runs[name] = run
        for tag, tt in (("ms_per_step", times), ("cpu_ms_per_step", cpus)):
            med = {k: float(np.median([t[k] for t in tt])) for k in tt[0]}
            out[f"{name}_{tag}"] = med["total"]
            for k, v in med.items():
                if k != "total":
                    out[f"{name}_{tag}_{k}"] = v
    return runs, out


def _snapshot_with_los_detection(meas: SlamMeasurements, truth: np.ndarray, los_truth: np.ndarray
                                 ) -> tuple[list, dict]:
    """Snapshot SLAM with LoS detection at every step (the original repository's ``main.m``).

    Returns the per-step results and the ``snapshot_auto_*`` metrics (overall, on the steps detected
    as LoS / NLoS, and the time per step).
    """
    slam_auto = SnapshotSLAM(SnapshotConfig(mode="auto"))
    with blas_threads(1):
        t0, c0 = time.perf_counter(), time.process_time()
        auto = [slam_auto(*meas.step_paths(k), meas.bs_pose[k]) for k in range(meas.n_steps)]
        t_auto = (time.perf_counter() - t0) * 1e3 / meas.n_steps
        c_auto = (time.process_time() - c0) * 1e3 / meas.n_steps
    a_state = np.array([r.state for r in auto])
    a_los = np.array([r.los for r in auto])
    res = ue_state_rmse_summary("snapshot_auto", a_state, truth, los_truth)
    e = ue_state_errors(a_state, truth)
    res["snapshot_auto_los_detected"] = int(a_los.sum())
    for tag, mk in (("detected_los", a_los), ("detected_nlos", ~a_los)):
        res[f"snapshot_auto_{tag}_position_rmse_m"] = rmse(e["position"][mk])
        res[f"snapshot_auto_{tag}_heading_rmse_deg"] = rmse(e["heading"][mk])
        res[f"snapshot_auto_{tag}_clock_rmse_ns"] = rmse(e["clock"][mk])
    res["snapshot_auto_ms_per_step"] = t_auto
    res["snapshot_auto_cpu_ms_per_step"] = c_auto
    return auto, res


def _filter_summaries(paper: SlamRun, ext: SlamRun, truth: np.ndarray, los_truth: np.ndarray) -> dict:
    """RMSE summaries of the RW / RW+C filters and the offline RTS smoother on the hypotheses of the
    paper's pipeline and of the extension, and the mean hypothesis count of the paper's."""
    res = {}
    ctrl = controls_from_track(truth)
    for tag, cfg in (("filter_rw", NNFilterConfig.random_walk()), ("filter_rwc", NNFilterConfig.random_walk_control())):
        est, _ = filter_hypotheses(paper.hypotheses, cfg, ctrl)
        res.update(ue_state_rmse_summary(tag, est, truth, los_truth))
    res.update(ue_state_rmse_summary("ext_filter_rwc", ext.filter_state, truth, los_truth))
    est, _ = filter_hypotheses(ext.hypotheses, NNFilterConfig.random_walk(), ctrl)
    res.update(ue_state_rmse_summary("ext_filter_rw", est, truth, los_truth))
    # offline RTS smoothing of the NN filter (not online; beyond the paper)
    for tag, hy in (("smoother_rwc", paper.hypotheses), ("ext_smoother_rwc", ext.hypotheses)):
        est, _ = filter_hypotheses(hy, NNFilterConfig.random_walk_control(), ctrl, smooth=True)
        res.update(ue_state_rmse_summary(tag, est, truth, los_truth))
    res["mean_hypotheses_per_step"] = float(np.mean([len(h) for h in paper.hypotheses]))
    return res


def _seed_spread(beta: float, n_seeds: int, progress: bool) -> dict:
    """Mean, min and max over clock-bias seeds ``0..n_seeds - 1`` of the RW and RW+C filter RMSEs (the
    original used an unseeded MATLAB randn)."""
    rows = []
    det = MultiHypothesisDetector(DetectorConfig(beta=beta))
    slam = SnapshotSLAM(SnapshotConfig(mode="nlos"))
    it = range(n_seeds)
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="seeds", unit="seed")
    with blas_threads(1):
        for s in it:
            m = load_kampusareena(seed=s)
            hy = []
            for k in range(m.n_steps):
                z, p = m.step_paths(k)
                r = slam(z, p, m.bs_pose[k])
                hy.append(det(r, z, m.bs_pose[k], slam))
            row = []
            ctrl = controls_from_track(m.ue_state)
            for cfg in (NNFilterConfig.random_walk(), NNFilterConfig.random_walk_control()):
                e = ue_state_errors(filter_hypotheses(hy, cfg, ctrl)[0], m.ue_state)
                row += [rmse(e["position"]), rmse(e["heading"]), rmse(e["clock"])]
            rows.append(row)
    rows = np.array(rows)
    names = ["filter_rw_position_rmse_m", "filter_rw_heading_rmse_deg", "filter_rw_clock_rmse_ns",
             "filter_rwc_position_rmse_m", "filter_rwc_heading_rmse_deg", "filter_rwc_clock_rmse_ns"]
    res = {"seed_spread_n": int(n_seeds)}
    for j, nme in enumerate(names):
        res[f"{nme}_seeds_mean"] = float(rows[:, j].mean())
        res[f"{nme}_seeds_min"] = float(rows[:, j].min())
        res[f"{nme}_seeds_max"] = float(rows[:, j].max())
    return res


def _every_local_minimum(meas: SlamMeasurements) -> list:
    """Per step, the hypotheses of every local minimum of the NLoS snapshot cost (beta = inf)."""
    det_all = MultiHypothesisDetector(DetectorConfig(beta=np.inf))
    slam = SnapshotSLAM(SnapshotConfig(mode="nlos"))
    with blas_threads(1):
        all_h = []
        for k in range(meas.n_steps):
            z, p = meas.step_paths(k)
            r = slam(z, p, meas.bs_pose[k])
            all_h.append(det_all(r, z, meas.bs_pose[k], slam))
    return all_h


# --------------------------------------------------------------------------------------------------
# the simulated counterpart (--simulated)

HEIGHT_M = 2.0
"""Height [m] of the BS and of the UE walk in the indoor hall (the walls are 4 m tall)."""


def _segments_of_polyline(pts):
    """(S, 2, 2) segments between consecutive points of a (P, 2) polyline."""
    pts = np.asarray(pts, dtype=np.float64)
    return np.stack([pts[:-1], pts[1:]], axis=1)


def build_indoor_scene(frequency_hz: float = 60e9) -> tuple[Scene, np.ndarray]:
    """The indoor hall (20 m x 14 m) with BS and a 0.5-m-spaced UE walk; returns (scene, wall_segments).

    Outer walls (concrete); a short interior wall (y = 7.5, x in [5, 8]) that blocks the BS's LoS for
    UE positions x < 6.2 of the last leg; 1 m square pillars at (17.5, 11.5) and (2, 12), a round
    pillar (radius 0.5 m, 16 facets) at (18, 6.5); a concave curved glass wall cutting the corner at
    (20, 0) (quarter circle of radius 3 m about (17, 3), 12 segments). BS at (10, 12.5), heading -pi/2;
    UE walk (11, 9.5) -> (16, 9) -> (16, 3) -> (2, 3) at 2 m height with a constant heading of 0.3 rad
    (the array held in one orientation, as in the Kampusareena measurements).

    Returns
    -------
    scene : Scene
        The hall at ``frequency_hz`` [Hz] with its BS and UE trajectory.
    wall_segments : (S, 2, 2) float64
        The outer (with the curved) and interior walls as 2D segments [m] (for figures; the pillars
        are not included).
    """
    sc = Scene("indoor_slam", frequency_hz=frequency_hz,
               description="indoor hall for snapshot + filtering SLAM: walls, pillars, curved wall")
    arc_t = np.linspace(-0.5 * np.pi, 0.0, 13)
    arc_pts = np.column_stack([17.0 + 3.0 * np.cos(arc_t), 3.0 + 3.0 * np.sin(arc_t)])   # (17, 0) .. (20, 3)
    outer = _segments_of_polyline(np.vstack([[[0, 0], [17, 0]], arc_pts[1:-1], [[20, 3], [20, 14], [0, 14], [0, 0]]]))
    outer = outer[np.linalg.norm(outer[:, 1] - outer[:, 0], axis=1) > 0]
    is_arc = np.zeros(len(outer), bool)
    is_arc[1:1 + 12] = True
    interior = np.array([[[5.0, 7.5], [8.0, 7.5]]])
    sc.add_walls("outer_walls", outer[~is_arc], 4.0, material="concrete")
    sc.add_walls("curved_wall", outer[is_arc], 4.0, material="glass")
    sc.add_walls("interior_wall", interior, 4.0, material="concrete")
    sc.add_box("pillar_a", (17.5, 11.5, 2.0), (1.0, 1.0, 4.0), material="concrete")
    sc.add_box("pillar_b", (2.0, 12.0, 2.0), (1.0, 1.0, 4.0), material="concrete")
    sc.add_cylinder("round_pillar", (18.0, 6.5), 0.5, 4.0, material="concrete", segments=16)
    sc.add_base_station((10.0, 12.5, HEIGHT_M), orientation=(-0.5 * np.pi, 0.0, 0.0))
    way = np.array([[11.0, 9.5, HEIGHT_M], [16.0, 9.0, HEIGHT_M], [16.0, 3.0, HEIGHT_M], [2.0, 3.0, HEIGHT_M]])
    pos = waypoints_trajectory(way, spacing_m=0.5)
    sc.add_trajectory(pos, headings=np.full(len(pos), 0.3))
    segs = np.concatenate([outer, interior])
    return sc, segs


def run_simulated(out: Path, seed: int = 0, beta: float = 0.1, progress: bool = True) -> tuple[dict, str]:
    """Trace, simulate, run the paper's and the extended pipeline; write ``map_simulated.png``.

    Returns the flat results and the Markdown report.
    """
    scene, segs = build_indoor_scene()
    paths = trace(scene, max_order=2)
    rng = np.random.default_rng(seed)
    meas = simulate_measurements(paths, rng)
    truth = meas.ue_state
    ctrl = controls_from_track(truth)
    los_truth = _los_steps(meas)
    lam = SPEED_OF_LIGHT / scene.frequency_hz
    # LoS test calibrated to free space at the carrier: power = 20 log10(lambda / 4 pi) - 20 log10(d)
    pl = (20 * np.log10(lam / (4 * np.pi)), -2.0, 1.8 ** 2)
    variants = {
        "paper": SnapshotFilterConfig(snapshot=SnapshotConfig(mode="nlos"), detector=DetectorConfig(beta=beta)),
        "extension": SnapshotFilterConfig(snapshot=SnapshotConfig(mode="auto", pathloss_theta=pl),
                                          detector=DetectorConfig(beta=beta, refine=True),
                                          phd=GMPHDConfig(average_covariance=False), map_on_filtered_state=True)}
    res = {"seed": seed, "beta": beta, "n_steps": meas.n_steps, "n_paths": meas.n_paths,
           "los_steps": int(los_truth.sum()), "single_bounce_paths": int(meas.is_single_bounce.sum()),
           "multi_bounce_paths": int(np.sum(paths.order == 2)),
           "false_paths": int(meas.n_paths - np.sum(paths.order >= 0))}
    runs = {}
    for name, cfg in variants.items():
        run = SnapshotFilterSLAM(cfg)(meas, ctrl, progress=progress)
        runs[name] = run
        res.update(ue_state_rmse_summary(f"{name}_snapshot", run.snapshot_state, truth, los_truth))
        res.update(ue_state_rmse_summary(f"{name}_filter_rwc", run.filter_state, truth, los_truth))
        cfg_rw = SnapshotFilterConfig(snapshot=cfg.snapshot, detector=cfg.detector, nn=NNFilterConfig.random_walk(),
                                      phd=cfg.phd, map_on_filtered_state=cfg.map_on_filtered_state)
        run_rw = SnapshotFilterSLAM(cfg_rw)(meas, None)
        res.update(ue_state_rmse_summary(f"{name}_filter_rw", run_rw.filter_state, truth, los_truth))
        for tag, maps in (("phd", run.map_estimates), ("snapshot_landmarks", run.snapshot_landmarks)):
            for k, v in landmark_map_metrics(meas, maps).items():
                res[f"{name}_{tag}_{k}"] = v
        res[f"{name}_cpu_ms_per_step"] = run.cpu_ms_per_step["total"]
    _fig_simulated(Path(out) / "map_simulated.png", segs, meas, {"paper configuration": runs["paper"],
                                                                 "radiomap extension": runs["extension"]})
    return res, _markdown_simulated(res, list(variants), seed)


def _markdown_simulated(res: dict, names: list[str], seed: int) -> str:
    """The Markdown report of the simulated run: one table row per configuration in ``names``."""
    f = lambda v: "n/a" if v is None or not np.isfinite(v) else f"{v:.2f}"  # noqa: E731
    md = ["# Snapshot + filtering SLAM on a simulated indoor hall (traced, known landmarks)", "",
          f"{res['n_steps']} steps ({res['los_steps']} with a LoS path), {res['n_paths']} paths: "
          f"{res['single_bounce_paths']} single-bounce, {res['multi_bounce_paths']} double-bounce (outliers), "
          f"{res['false_paths']} false; errors 0.05 m range, 0.5 deg angles; clock random walk; seed {seed}.", "",
          "| configuration | snapshot pos. [m] | RW pos. [m] | RW+C pos. / head. [deg] / clk [ns] | "
          "map GOSPA [m] | IPs recovered | snapshot-landmark GOSPA [m] / recovered | CPU ms/step |",
          "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for name in names:
        md.append(f"| {name} | {f(res[f'{name}_snapshot_position_rmse_m'])} | {f(res[f'{name}_filter_rw_position_rmse_m'])} | "
                  f"{f(res[f'{name}_filter_rwc_position_rmse_m'])} / {f(res[f'{name}_filter_rwc_heading_rmse_deg'])} / "
                  f"{f(res[f'{name}_filter_rwc_clock_rmse_ns'])} | {f(res[f'{name}_phd_gospa_mean_m'])} | "
                  f"{100 * res[f'{name}_phd_ip_recovered_fraction']:.1f} % | "
                  f"{f(res[f'{name}_snapshot_landmarks_gospa_mean_m'])} / "
                  f"{100 * res[f'{name}_snapshot_landmarks_ip_recovered_fraction']:.1f} % | "
                  f"{f(res[f'{name}_cpu_ms_per_step'])} |")
    md += ["", "Map metrics per step against that step's true single-bounce reflection points (GOSPA c = 1 m, "
           "p = 2; recovered: an estimate within 0.5 m), averaged over the steps. Figure: `map_simulated.png`.", ""]
    return "\n".join(md)


def _fig_simulated(path: Path, segs: np.ndarray, meas: SlamMeasurements, runs: dict) -> None:
    """Top view of the hall: walls ``segs`` (S, 2, 2), pillars, true IPs, the GM-PHD landmarks and the
    filtered track of each run in ``runs`` (title -> SlamRun), one panel each."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    truth = meas.ue_state
    ip = meas.incidence_points[np.all(np.isfinite(meas.incidence_points), axis=1)]
    fig, axes = plt.subplots(1, len(runs), figsize=(7.5 * len(runs), 6))
    for ax, (title, run) in zip(np.atleast_1d(axes), runs.items()):
        for s in segs:
            ax.plot(s[:, 0], s[:, 1], "k-", lw=2)
        for c, r in (((17.5, 11.5), 0.5), ((2.0, 12.0), 0.5)):
            ax.add_patch(plt.Rectangle((c[0] - r, c[1] - r), 2 * r, 2 * r, color="k"))
        ax.add_patch(plt.Circle((18.0, 6.5), 0.5, color="k"))
        ax.plot(ip[:, 0], ip[:, 1], ".", color="0.6", ms=4, label="true single-bounce IPs")
        lm = np.concatenate([np.asarray(x).reshape(-1, 2) for x in run.map_estimates])
        ax.plot(lm[:, 0], lm[:, 1], "r+", ms=6, label="GM-PHD landmarks (all steps)")
        ax.plot(truth[:, 0], truth[:, 1], "b-", lw=2, label="true UE track")
        ax.plot(run.filter_state[:, 0], run.filter_state[:, 1], "kx", ms=6, label="NN filter (RW+C)")
        ax.plot(*meas.bs_pose[0, :2], "bv", ms=11, label="BS")
        e = np.linalg.norm(run.filter_state[:, :2] - truth[:, :2], axis=1)
        ax.set_title(f"{title}: position RMSE {np.sqrt(np.nanmean(e ** 2)):.2f} m", fontsize=10)
        ax.set_xlim(-1, 21)
        ax.set_ylim(-1, 15)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    np.atleast_1d(axes)[0].legend(loc="upper right", fontsize=7)
    fig.suptitle("Simulated indoor hall (traced, max order 2): snapshot + NN + GM-PHD SLAM")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


# --------------------------------------------------------------------------------------------------
# figures and report of the Kampusareena experiment

def _fig_beta(sweep: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    b = np.asarray(sweep["beta"])
    x = np.where(b > 0, b, np.nan)
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for key, lab, st in (("global_min", "global minimum", "-"), ("oracle", "oracle", "-"),
                         ("weighted_average", "weighted average", "-"), ("filter_rw", "proposed filter, RW", "--"),
                         ("filter_rwc", "proposed filter, RW+C", "--")):
        ax.semilogx(x, sweep[key], st, marker="o", ms=3, label=lab)
    ax.axvline(0.1, color="0.6", lw=0.8, ls=":", label="beta = 0.1 (used)")
    ax.set_yscale("log")
    ax.set_xlabel("detection threshold beta")
    ax.set_ylabel("position RMSE [m]")
    ax.set_title("Kampusareena 60 GHz: position RMSE vs beta (paper Fig. 2)", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path, dpi=130)
    plt.close(fig)


def _fig_map(arr: dict, path: Path, floorplan: bool = True) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    meas, truth, paper = arr["meas"], arr["truth"], arr["paper"]
    panels = [("(a) snapshot SLAM (BM1): global minimum, NLoS", paper.snapshot_state, paper.snapshot_landmarks),
              ("(b) proposed, RW: NN filter + GM-PHD map", arr["filter_rw_state"], paper.map_estimates),
              ("(c) proposed, RW+C: NN filter + GM-PHD map", paper.filter_state, paper.map_estimates),
              ("(d) radiomap extension, RW+C: LoS detection, refinement,\nmap on the filtered UE state",
               arr["ext"].filter_state, arr["ext"].map_estimates)]
    fig, axes = plt.subplots(2, 2, figsize=(12.5, 11.5))
    axes = axes.ravel()
    img = ext = None
    if floorplan:
        img, ext = load_kampusareena_floorplan()
    ip = meas.incidence_points[np.all(np.isfinite(meas.incidence_points), axis=1)]
    for ax, (title, est, lms) in zip(axes, panels):
        if img is not None:
            ax.imshow(img, extent=ext, origin="upper", alpha=0.75, zorder=0)
        ax.plot(ip[:, 0], ip[:, 1], ".", color="0.55", ms=3, label="labelled true IPs", zorder=1)
        lm = np.concatenate([np.asarray(x).reshape(-1, 2) for x in lms]) if lms else np.zeros((0, 2))
        ax.plot(lm[:, 0], lm[:, 1], "r+", ms=6, mew=1, label="estimated IPs (all steps)", zorder=2)
        ax.plot(truth[:, 0], truth[:, 1], "b-", lw=2, label="true UE track", zorder=3)
        ax.plot(est[:, 0], est[:, 1], "kx", ms=6, mew=1.5, label="UE estimate", zorder=4)
        for k in range(len(truth)):
            ax.plot([truth[k, 0], est[k, 0]], [truth[k, 1], est[k, 1]], "k:", lw=0.8, zorder=4)
        ax.plot(*meas.bs_pose[0, :2], "bv", ms=11, mew=2, label="BS", zorder=5)
        ax.set_xlim(-7, 11)
        ax.set_ylim(-12, 4)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        e = np.linalg.norm(est[:, :2] - truth[:, :2], axis=1)
        ax.set_title(f"{title}\nposition RMSE {np.sqrt(np.nanmean(e ** 2)):.2f} m", fontsize=10)
    axes[0].legend(loc="lower left", fontsize=7)
    fig.suptitle("Kampusareena 60 GHz bistatic radio SLAM over the floor plan (paper Fig. 3)")
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)


def _fmt(v, nd=2):
    return "n/a" if v is None or (isinstance(v, float) and not np.isfinite(v)) else f"{v:.{nd}f}"


def _markdown(r: dict) -> str:
    L = ["# Snapshot + filtering bistatic radio SLAM on Kampusareena (60 GHz)", "",
         f"Seed {r['seed']} (clock-bias random walk), beta = {r['beta']}, {r['n_steps']} steps, {r['n_paths']} paths. "
         "Time per step: mean over the steps, median over repeats, single-threaded BLAS, this machine "
         f"({r.get('cpu_count', '?')} cores, 1-min load average {_fmt(r.get('load_average_1min'), 1)} during the run): "
         "process CPU time, with the wall-clock time in parentheses (the paper: MATLAB + MEX on a PC).", "",
         "## Table I (paper) beside radiomap", "",
         "| method | model | pos. [m] | head. [deg] | clk [ns] | time [ms] | paper pos. / head. / clk / time |",
         "| --- | --- | --- | --- | --- | --- | --- |"]
    p = PAPER
    L.append(f"| BM1 (snapshot, NLoS every step) | - | {_fmt(r['snapshot_position_rmse_m'])} | "
             f"{_fmt(r['snapshot_heading_rmse_deg'])} | {_fmt(r['snapshot_clock_rmse_ns'])} | "
             f"{_fmt(r['snapshot_cpu_ms_per_step'])} ({_fmt(r['snapshot_ms_per_step'])}) | {' / '.join(map(str, p['BM1']))} |")
    for tag, model, key in (("filter_rw", "RW", "Proposed RW"), ("filter_rwc", "RW+C", "Proposed RW+C")):
        L.append(f"| Proposed (NN + GM-PHD) | {model} | {_fmt(r[f'{tag}_position_rmse_m'])} | "
                 f"{_fmt(r[f'{tag}_heading_rmse_deg'])} | {_fmt(r[f'{tag}_clock_rmse_ns'])} | "
                 f"{_fmt(r['cpu_ms_per_step'])} ({_fmt(r['ms_per_step'])}) | {' / '.join(map(str, p[key]))} |")
    for tag, model in (("ext_filter_rw", "RW"), ("ext_filter_rwc", "RW+C")):
        L.append(f"| radiomap extension: LoS detection + joint ML refinement | {model} | "
                 f"{_fmt(r[f'{tag}_position_rmse_m'])} | {_fmt(r[f'{tag}_heading_rmse_deg'])} | "
                 f"{_fmt(r[f'{tag}_clock_rmse_ns'])} | {_fmt(r['auto_refine_cpu_ms_per_step'])} "
                 f"({_fmt(r['auto_refine_ms_per_step'])}) | - |")
    for tag, name in (("smoother_rwc", "offline RTS smoother on the proposed filter"),
                      ("ext_smoother_rwc", "offline RTS smoother on the extension")):
        L.append(f"| {name} (not online) | RW+C | {_fmt(r[f'{tag}_position_rmse_m'])} | "
                 f"{_fmt(r[f'{tag}_heading_rmse_deg'])} | {_fmt(r[f'{tag}_clock_rmse_ns'])} | - | - |")
    L += ["", "BM2 (RBPF PHD-SLAM, paper): RW 0.48 / 2.45 / 1.30 / 165 ms, RW+C 0.46 / 2.23 / 1.50 / 152 ms "
          "(not reimplemented).", ""]
    if "seed_spread_n" in r:
        L += [f"## Spread over {r['seed_spread_n']} clock-bias seeds (0..{r['seed_spread_n'] - 1})", "",
              "| filter | pos. mean [min, max] [m] | head. mean [deg] | clk mean [min, max] [ns] |", "| --- | --- | --- | --- |"]
        for tag, name in (("filter_rw", "RW"), ("filter_rwc", "RW+C")):
            L.append(f"| {name} | {_fmt(r[f'{tag}_position_rmse_m_seeds_mean'])} "
                     f"[{_fmt(r[f'{tag}_position_rmse_m_seeds_min'])}, {_fmt(r[f'{tag}_position_rmse_m_seeds_max'])}] | "
                     f"{_fmt(r[f'{tag}_heading_rmse_deg_seeds_mean'])} | {_fmt(r[f'{tag}_clock_rmse_ns_seeds_mean'])} "
                     f"[{_fmt(r[f'{tag}_clock_rmse_ns_seeds_min'])}, {_fmt(r[f'{tag}_clock_rmse_ns_seeds_max'])}] |")
        L.append("")
    rs = README_SNAPSHOT
    L += ["## Snapshot SLAM with LoS detection (the original repository's README)", "",
          "| steps | n | pos. [m] | head. [deg] | clk [ns] | README n / pos. / head. / clk |", "| --- | --- | --- | --- | --- | --- |",
          f"| detected LoS | {r['snapshot_auto_los_detected']} | {_fmt(r['snapshot_auto_detected_los_position_rmse_m'], 4)} | "
          f"{_fmt(r['snapshot_auto_detected_los_heading_rmse_deg'], 4)} | {_fmt(r['snapshot_auto_detected_los_clock_rmse_ns'], 4)} | "
          f"{' / '.join(map(str, rs['LoS']))} |",
          f"| detected NLoS | {r['n_steps'] - r['snapshot_auto_los_detected']} | "
          f"{_fmt(r['snapshot_auto_detected_nlos_position_rmse_m'], 4)} | {_fmt(r['snapshot_auto_detected_nlos_heading_rmse_deg'], 4)} | "
          f"{_fmt(r['snapshot_auto_detected_nlos_clock_rmse_ns'], 4)} | {' / '.join(map(str, rs['NLoS']))} |",
          f"| all | {r['n_steps']} | {_fmt(r['snapshot_auto_position_rmse_m'], 4)} | {_fmt(r['snapshot_auto_heading_rmse_deg'], 4)} | "
          f"{_fmt(r['snapshot_auto_clock_rmse_ns'], 4)} | {' / '.join(map(str, rs['all'][:4]))} |", "",
          f"Time: {_fmt(r['snapshot_auto_cpu_ms_per_step'])} ms CPU ({_fmt(r['snapshot_auto_ms_per_step'])} ms wall) per step with mapping (README: 1.74 ms localisation + 0.11 ms "
          "mapping, MATLAB + MEX).", "",
          "## LoS / NLoS split (by the data's LoS label) and maps", "",
          "| method | LoS-labelled steps pos. [m] | other steps pos. [m] |", "| --- | --- | --- |"]
    for tag, name in (("snapshot", "BM1"), ("filter_rw", "proposed RW"), ("filter_rwc", "proposed RW+C"),
                      ("ext_filter_rwc", "extension RW+C")):
        L.append(f"| {name} | {_fmt(r[f'{tag}_los_position_rmse_m'])} | {_fmt(r[f'{tag}_nlos_position_rmse_m'])} |")
    L += ["", "Map accuracy against the data's labelled single-bounce incidence points of each step "
          "(GOSPA, c = 1 m, p = 2, mean over steps; IPs recovered within 0.5 m):", "",
          "| map | GOSPA [m] | IPs recovered | landmarks per step |", "| --- | --- | --- | --- |"]
    for tag, name in (("snapshot_landmarks", "snapshot landmarks (BM1)"), ("phd", "GM-PHD (proposed)"),
                      ("ext_phd", "GM-PHD (extension)")):
        L.append(f"| {name} | {_fmt(r[f'{tag}_gospa_mean_m'])} | {100 * r[f'{tag}_ip_recovered_fraction']:.1f} % | "
                 f"{_fmt(r[f'{tag}_landmarks_per_step'], 1)} |")
    L += ["", "Figures: `beta_sweep.png` (Fig. 2), `map.png` (Fig. 3).", ""]
    return "\n".join(L)


def _write_json(path: Path, obj: dict) -> None:
    def conv(v):
        if isinstance(v, (list, tuple, np.ndarray)):
            return [conv(x) for x in v]
        if isinstance(v, (np.floating, np.integer, np.bool_)):
            v = v.item()
        if isinstance(v, float) and not np.isfinite(v):
            return None
        return v

    atomic_write_bytes(path, strict_json_bytes({k: conv(v) for k, v in obj.items()}))


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``radiomap reproduce snapshot-filter``."""
    p.add_argument("-o", "--output", "--out", dest="out", metavar="DIR", required=True, help="output folder (results.json, results.md, figures)")
    p.add_argument("--seed", type=int, default=0, help="seed of the clock-bias random walk")
    p.add_argument("--beta", type=float, default=0.1, help="detection threshold of the multi-hypothesis detector")
    p.add_argument("--seeds", type=int, default=10, help="also report the spread over this many clock-bias seeds")
    p.add_argument("--repeats", type=int, default=3, help="timing repeats (median)")
    p.add_argument("--simulated", action="store_true",
                   help="run the simulated counterpart (traced indoor scene, known landmarks) instead")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")


def run_cli(args: argparse.Namespace) -> int:
    """Entry point of ``radiomap reproduce snapshot-filter``."""
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.seeds < 0 or args.repeats < 1:
        raise ValueError(f"--seeds must be >= 0 and --repeats >= 1; got {args.seeds} and {args.repeats}")
    if args.simulated:
        res, md = run_simulated(out, seed=args.seed, beta=args.beta, progress=not args.no_progress)
        _write_json(out / "results.json", res)
        atomic_write_bytes(out / "results.md", md.encode())
        print(md)
        return 0
    r = run_kampusareena(seed=args.seed, beta=args.beta, n_seeds=args.seeds, repeats=args.repeats,
                         progress=not args.no_progress)
    res, arr = r["results"], r["arrays"]
    _fig_beta(arr["sweep"], out / "beta_sweep.png")
    _fig_map(arr, out / "map.png")
    arr["paper"].save(out / "run.npz")
    _write_json(out / "beta_sweep.json", arr["sweep"])
    _write_json(out / "results.json", res)
    md = _markdown(res)
    atomic_write_bytes(out / "results.md", md.encode())
    print(md)
    return 0
