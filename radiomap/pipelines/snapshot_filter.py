"""Integrated snapshot and filtering-based bistatic radio SLAM (Kaltiokallio et al., SPAWC 2024).

Per time step: robust snapshot SLAM over the UE-heading grid (:mod:`radiomap.positioning.snapshot`),
the multi-hypothesis detector (every local minimum of the cost over heading with cost <= (1 + beta)
times the global minimum) with FIM covariances, the nearest-neighbour UE filter, and the GM-PHD map
filter fed with the landmark measurements of the hypothesis the NN filter kept
(:mod:`radiomap.filters`).

``SnapshotFilterSLAM(cfg)(measurements, controls)`` runs it on any
:class:`~radiomap.datasets.measurements.SlamMeasurements`; ``radiomap reproduce snapshot-filter``
reproduces the paper's experiment on the Kampusareena 60 GHz data (Table I, Figs. 2 and 3), and with
``--simulated`` runs the same pipeline on a traced indoor scene with known landmarks.
"""
from __future__ import annotations

import argparse
import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..config import register_config
from ..datasets.measurements import SlamMeasurements
from ..filters.gmphd import GMPHDConfig, GMPHDFilter
from ..filters.nearest_neighbour import (DetectorConfig, MultiHypothesisDetector, NearestNeighbourFilter,
                                         NNFilterConfig, UEMeasurement, rts_smooth)
from ..io import atomic_write_bytes, save_npz
from ..render import save_figure
from ..metrics.gospa import gospa
from ..positioning.snapshot import SPEED_OF_LIGHT, SnapshotConfig, SnapshotSLAM, blas_threads

__all__ = ["SnapshotFilterConfig", "SnapshotFilterSLAM", "SlamRun", "run_kampusareena", "CLI_NAME", "CLI_HELP",
           "add_arguments", "run_cli"]

log = logging.getLogger(__name__)
CLI_NAME = "snapshot-filter"
CLI_HELP = ("Snapshot + NN/GM-PHD filtering bistatic radio SLAM (SPAWC 2024) on the Kampusareena 60 GHz "
            "measurements: Table I, the beta sweep (Fig. 2) and the map (Fig. 3)")
CLI_EPILOG = ("examples:\n  radiomap reproduce snapshot-filter --out out/slam\n"
              "  radiomap reproduce snapshot-filter --out out/slam --seed 3 --seeds 20\n"
              "  radiomap reproduce snapshot-filter --out out/slam_sim --simulated")
_NS_M = SPEED_OF_LIGHT * 1e-9
# Published figures (paper Table I; the original repository's README for the LoS-detecting snapshot)
PAPER = {"BM1": (1.47, 4.62, 4.95, 6.00), "BM2 RW": (0.48, 2.45, 1.30, 165.13), "BM2 RW+C": (0.46, 2.23, 1.50, 152.02),
         "Proposed RW": (0.40, 2.28, 1.34, 6.44), "Proposed RW+C": (0.28, 2.09, 0.94, 6.40)}
README_SNAPSHOT = {"LoS": (32, 0.2882, 1.9456, 1.0554), "NLoS": (13, 0.4886, 2.2702, 2.1263),
                   "all": (45, 0.3578, 2.0447, 1.4485, 1.74 + 0.11)}


@register_config("snapshot_filter")
@dataclass
class SnapshotFilterConfig:
    """The whole pipeline: snapshot solver, detector, NN UE filter, GM-PHD map filter.

    Defaults are the paper's: snapshot in NLoS mode at every step, beta = 0.1, RW+C NN filter (use
    ``nn = NNFilterConfig.random_walk()`` without a control input), GM-PHD with P_D 0.9, clutter 1e-6.

    ``map_on_filtered_state`` (not in the paper): recompute the kept hypothesis's landmarks given the NN
    filter's posterior UE mean, with covariances ``J_ii^-1 + k_i^T P k_i`` that propagate the posterior
    covariance P (:func:`radiomap.bounds.bistatic.conditional_landmark_covariances`) instead of the
    snapshot's R_i (eq. 5), so the map inherits the filter's accuracy rather than the snapshot's.
    """

    snapshot: SnapshotConfig = field(default_factory=lambda: SnapshotConfig(mode="nlos"))
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    nn: NNFilterConfig = field(default_factory=NNFilterConfig.random_walk_control)
    phd: GMPHDConfig = field(default_factory=GMPHDConfig)
    map_on_filtered_state: bool = False


@dataclass
class SlamRun:
    """Results of a run over K steps (world frame, metres, radians; clock as a range [m]).

    Attributes
    ----------
    snapshot_state : (K, 4) float64
        Global-minimum snapshot estimate per step (NaN where none).
    snapshot_los : (K,) bool
        Step solved as LoS.
    hypotheses : list of list of UEMeasurement
        Detector output per step.
    filter_state : (K, 4) float64
        NN filter posterior mean; ``filter_cov`` (K, 4, 4) its covariance.
    association : (K,) int64
        Hypothesis kept by the NN filter (-1: misdetection / none).
    map_estimates : list of (L_k, 2) float64
        GM-PHD landmark estimates after each step.
    snapshot_landmarks : list of (L_k, 2) float64
        Landmarks of the global-minimum snapshot solution per step.
    ms_per_step : dict
        Mean wall-clock time per step [ms] of each stage and ``total``.
    cpu_ms_per_step : dict
        The same in process CPU time (``time.process_time``; robust to other processes on the machine).
    """

    snapshot_state: np.ndarray
    snapshot_los: np.ndarray
    hypotheses: list
    filter_state: np.ndarray
    filter_cov: np.ndarray
    association: np.ndarray
    map_estimates: list
    snapshot_landmarks: list
    ms_per_step: dict
    cpu_ms_per_step: dict = field(default_factory=dict)

    def save(self, path: str | Path) -> Path:
        """Write an npz (format ``slam_run``): states, associations, and the ragged landmark lists as
        flat (L, 2) arrays with a step index."""
        def flat(lst):
            pts = np.concatenate([np.asarray(p).reshape(-1, 2) for p in lst]) if lst else np.zeros((0, 2))
            idx = np.concatenate([np.full(len(p), k) for k, p in enumerate(lst)]) if lst else np.zeros(0, int)
            return pts, idx.astype(np.int64)

        mp, mi = flat(self.map_estimates)
        sp, si = flat(self.snapshot_landmarks)
        nh = np.array([len(h) for h in self.hypotheses], dtype=np.int64)
        return save_npz(path, "slam_run", {"snapshot_state": self.snapshot_state, "snapshot_los": self.snapshot_los,
                                           "filter_state": self.filter_state, "filter_cov": self.filter_cov,
                                           "association": self.association, "n_hypotheses": nh,
                                           "map_points": mp, "map_step": mi, "snapshot_landmarks": sp,
                                           "snapshot_landmark_step": si})


class SnapshotFilterSLAM:
    """``run = SnapshotFilterSLAM(cfg)(measurements, controls=None)``.

    ``controls`` (K, 2) [m] are the per-step 2D translations for the RW+C model (row k moves the UE
    from step k-1 to k; row 0 unused); required when ``cfg.nn.control``.
    """

    def __init__(self, cfg: SnapshotFilterConfig | None = None):
        self.cfg = cfg or SnapshotFilterConfig()
        self.slam = SnapshotSLAM(self.cfg.snapshot)
        self.detector = MultiHypothesisDetector(self.cfg.detector)

    def __call__(self, meas: SlamMeasurements, controls: np.ndarray | None = None, progress: bool = False) -> SlamRun:
        k_n = meas.n_steps
        if self.cfg.nn.control:
            if controls is None:
                raise ValueError("the RW+C filter needs controls (K, 2) of 2D translations [m]; got None "
                                 "(use a random-walk NN config without control instead)")
            controls = np.asarray(controls, dtype=np.float64)
            if controls.shape != (k_n, 2):
                raise ValueError(f"controls must be ({k_n}, 2); got {controls.shape}")
        nn = NearestNeighbourFilter(self.cfg.nn)
        phd = GMPHDFilter(self.cfg.phd)
        snap = np.full((k_n, 4), np.nan)
        los = np.zeros(k_n, bool)
        fs, fc = np.full((k_n, 4), np.nan), np.full((k_n, 4, 4), np.nan)
        assoc = np.full(k_n, -1, np.int64)
        hyps_all, maps, snap_lm = [], [], []
        t = np.zeros(4)
        tc = np.zeros(4)
        it = range(k_n)
        if progress:
            from tqdm import tqdm

            it = tqdm(it, desc="snapshot-filter", unit="step")
        with blas_threads(1):
            for k in it:
                z, p = meas.step_paths(k)
                bs = meas.bs_pose[k]
                t0, c0 = time.perf_counter(), time.process_time()
                res = self.slam(z, p, bs, map=False)  # the detector maps every hypothesis, the global minimum first
                t1, c1 = time.perf_counter(), time.process_time()
                hyps = self.detector(res, z, bs, self.slam)
                if hyps and res.ok and hyps[0].theta_index == int(np.argmin(res.theta_cost)):
                    res.landmarks, res.landmark_paths = hyps[0].landmarks, hyps[0].landmark_paths
                elif res.ok:
                    res.landmarks, res.landmark_paths = self.slam.map(z, bs, res.state, res.inliers, res.los_index)
                t2, c2 = time.perf_counter(), time.process_time()
                post = nn.step(hyps, controls[k] if controls is not None else None)
                t3, c3 = time.perf_counter(), time.process_time()
                phd.predict()
                if post.association >= 0:
                    h = hyps[post.association]
                    lm, rm = h.landmarks, h.r_map
                    if self.cfg.map_on_filtered_state and len(lm):
                        lm, rm = self._remap(z, bs, post, h)
                    phd.update(lm, rm)
                else:
                    phd.update(np.zeros((0, 2)), np.zeros((0, 2, 2)))
                est = phd.estimate()
                t4, c4 = time.perf_counter(), time.process_time()
                t += np.diff([t0, t1, t2, t3, t4])
                tc += np.diff([c0, c1, c2, c3, c4])
                snap[k], los[k] = res.state, res.los
                snap_lm.append(res.landmarks)
                fs[k], fc[k], assoc[k] = post.mean, post.cov, post.association
                hyps_all.append(hyps)
                maps.append(est)
        names = ("snapshot", "detector", "nn_filter", "gmphd")
        ms = dict(zip(names, (1e3 * t / max(k_n, 1)).tolist()))
        ms["total"] = float(sum(ms.values()))
        cpu = dict(zip(names, (1e3 * tc / max(k_n, 1)).tolist()))
        cpu["total"] = float(sum(cpu.values()))
        return SlamRun(snap, los, hyps_all, fs, fc, assoc, maps, snap_lm, ms, cpu)


    def _remap(self, z, bs, post, h: UEMeasurement):
        from ..bounds.bistatic import conditional_landmark_covariances

        paths = h.landmark_paths
        inl = np.zeros(len(z), bool)
        inl[paths] = True
        lm, paths2 = self.slam.map(z, bs, post.mean, inl, -1)
        try:
            rm = conditional_landmark_covariances(bs, post.mean, lm, post.cov, self.cfg.detector.channel_cov)
        except (ValueError, np.linalg.LinAlgError):
            return h.landmarks, h.r_map
        return lm, rm


# --------------------------------------------------------------------------------------------------
# evaluation helpers

def _errors(est: np.ndarray, truth: np.ndarray) -> dict[str, np.ndarray]:
    pos = np.linalg.norm(est[:, :2] - truth[:, :2], axis=1)
    head = np.rad2deg(np.mod(est[:, 2] - truth[:, 2] + np.pi, 2 * np.pi) - np.pi)
    clk = (est[:, 3] - truth[:, 3]) / _NS_M
    return {"position": pos, "heading": head, "clock": clk}


def _rmse(e: np.ndarray, mask: np.ndarray | None = None) -> float:
    e = np.asarray(e, float) if mask is None else np.asarray(e, float)[mask]
    e = e[np.isfinite(e)]
    return float(np.sqrt(np.mean(e ** 2))) if e.size else float("nan")


def _summary(prefix: str, est: np.ndarray, truth: np.ndarray, los_truth: np.ndarray) -> dict[str, float]:
    e = _errors(est, truth)
    out = {f"{prefix}_position_rmse_m": _rmse(e["position"]), f"{prefix}_heading_rmse_deg": _rmse(e["heading"]),
           f"{prefix}_clock_rmse_ns": _rmse(e["clock"]),
           f"{prefix}_los_position_rmse_m": _rmse(e["position"], los_truth),
           f"{prefix}_nlos_position_rmse_m": _rmse(e["position"], ~los_truth),
           f"{prefix}_missing_steps": int(np.sum(~np.isfinite(e["position"])))}
    return out


def _filter_states(hyps: list, truth: np.ndarray, cfg: NNFilterConfig, smooth: bool = False
                   ) -> tuple[np.ndarray, np.ndarray]:
    nn = NearestNeighbourFilter(cfg)
    ctrl = np.vstack([np.zeros((1, 2)), np.diff(truth[:, :2], axis=0)])
    out, assoc = np.full((len(hyps), 4), np.nan), np.full(len(hyps), -1)
    steps = []
    for k, h in enumerate(hyps):
        post = nn.step(h, ctrl[k] if cfg.control else None)
        out[k], assoc[k] = post.mean, post.association
        steps.append(post)
    if smooth:
        out = rts_smooth(steps)[0]
    return out, assoc


def _beta_sweep(all_hyps: list, truth: np.ndarray, betas: np.ndarray) -> dict[str, list]:
    """Global minimum, oracle, weighted average and filter position RMSE per beta (paper Fig. 2, eq. 22)."""
    out = {k: [] for k in ("beta", "global_min", "oracle", "weighted_average", "filter_rw", "filter_rwc",
                           "mean_hypotheses")}
    for beta in betas:
        sel = []
        for h in all_hyps:
            if not h:
                sel.append([])
                continue
            c = np.array([x.cost for x in h])
            sel.append([x for x in h if x.cost <= (1 + beta) * c.min()])
        e_g, e_o, e_w = [], [], []
        for k, h in enumerate(sel):
            if not h:
                continue
            p = np.array([x.state[:2] for x in h])
            c = np.array([x.cost for x in h])
            e = np.sum((p - truth[k, :2]) ** 2, axis=1)
            e_g.append(e[np.argmin(c)])
            e_o.append(e.min())
            w = 1.0 / np.maximum(c, 1e-300)
            e_w.append(np.sum(w / w.sum() * e))
        out["beta"].append(float(beta))
        out["global_min"].append(float(np.sqrt(np.mean(e_g))))
        out["oracle"].append(float(np.sqrt(np.mean(e_o))))
        out["weighted_average"].append(float(np.sqrt(np.mean(e_w))))
        out["mean_hypotheses"].append(float(np.mean([len(h) for h in sel])))
        for name, cfg in (("filter_rw", NNFilterConfig.random_walk()), ("filter_rwc", NNFilterConfig.random_walk_control())):
            est, _ = _filter_states(sel, truth, cfg)
            out[name].append(_rmse(_errors(est, truth)["position"]))
    return out


def _map_metrics(meas: SlamMeasurements, maps: list, c: float = 1.0, radius_m: float = 0.5) -> dict[str, float]:
    """Per-step GOSPA (c, p = 2) of a landmark estimate against the step's labelled true incidence points,
    and the fraction of true IPs with an estimate within ``radius_m``."""
    g, rec, n_true = [], 0, 0
    for k, est in enumerate(maps):
        i = meas.indices(k)
        ip = meas.incidence_points[i]
        ip = ip[np.all(np.isfinite(ip), axis=1)]
        est = np.asarray(est).reshape(-1, 2)
        g.append(gospa(est, ip, c=c).distance)
        if len(ip) and len(est):
            d = np.linalg.norm(ip[:, None] - est[None], axis=2).min(axis=1)
            rec += int(np.sum(d <= radius_m))
        n_true += len(ip)
    return {"gospa_mean_m": float(np.mean(g)), "ip_recovered_fraction": rec / max(n_true, 1),
            "landmarks_per_step": float(np.mean([len(m) for m in maps]))}


def run_kampusareena(seed: int = 0, beta: float = 0.1, n_seeds: int = 10, repeats: int = 3,
                     betas: np.ndarray | None = None, progress: bool = False) -> dict:
    """The paper's experiment on the Kampusareena data; returns the flat results and the arrays for figures."""
    from ..datasets.kampusareena import load_kampusareena

    meas = load_kampusareena(seed=seed)
    truth = meas.ue_state
    los_truth = np.array([meas.is_los[meas.indices(k)].any() for k in range(meas.n_steps)])
    ctrl = np.vstack([np.zeros((1, 2)), np.diff(truth[:, :2], axis=0)])
    res: dict = {"seed": seed, "beta": beta, "n_steps": meas.n_steps, "n_paths": meas.n_paths,
                 "los_steps_labelled": int(los_truth.sum())}
    runs = {}
    # --- the paper's pipeline (NLoS snapshot at every step), timed over repeats (median)
    variants = {"paper": SnapshotFilterConfig(snapshot=SnapshotConfig(mode="nlos"), detector=DetectorConfig(beta=beta)),
                "auto_refine": SnapshotFilterConfig(snapshot=SnapshotConfig(mode="auto"),
                                                    detector=DetectorConfig(beta=beta, refine=True),
                                                    map_on_filtered_state=True,
                                                    phd=GMPHDConfig(average_covariance=False))}
    for name, cfg in variants.items():
        times, cpus = [], []
        for _ in range(max(1, repeats)):
            run = SnapshotFilterSLAM(cfg)(meas, ctrl, progress=progress and name == "paper" and not times)
            times.append(run.ms_per_step)
            cpus.append(run.cpu_ms_per_step)
        runs[name] = run
        for tag, tt in (("ms_per_step", times), ("cpu_ms_per_step", cpus)):
            med = {k: float(np.median([t[k] for t in tt])) for k in tt[0]}
            res[f"{name}_{tag}"] = med["total"]
            for k, v in med.items():
                if k != "total":
                    res[f"{name}_{tag}_{k}"] = v
    res["ms_per_step"] = res["paper_ms_per_step"]
    res["cpu_ms_per_step"] = res["paper_cpu_ms_per_step"]
    try:
        import os

        res["load_average_1min"] = float(os.getloadavg()[0])
        res["cpu_count"] = int(os.cpu_count() or 0)
    except OSError:
        pass
    paper = runs["paper"]
    res.update(_summary("snapshot", paper.snapshot_state, truth, los_truth))
    res["snapshot_ms_per_step"] = res["paper_ms_per_step_snapshot"]
    res["snapshot_cpu_ms_per_step"] = res["paper_cpu_ms_per_step_snapshot"]
    # snapshot with LoS detection (the original repository's main.m)
    slam_auto = SnapshotSLAM(SnapshotConfig(mode="auto"))
    with blas_threads(1):
        t0, c0 = time.perf_counter(), time.process_time()
        auto = [slam_auto(*meas.step_paths(k), meas.bs_pose[k]) for k in range(meas.n_steps)]
        t_auto = (time.perf_counter() - t0) * 1e3 / meas.n_steps
        c_auto = (time.process_time() - c0) * 1e3 / meas.n_steps
    a_state = np.array([r.state for r in auto])
    a_los = np.array([r.los for r in auto])
    res.update(_summary("snapshot_auto", a_state, truth, los_truth))
    e = _errors(a_state, truth)
    res["snapshot_auto_los_detected"] = int(a_los.sum())
    for tag, mk in (("detected_los", a_los), ("detected_nlos", ~a_los)):
        res[f"snapshot_auto_{tag}_position_rmse_m"] = _rmse(e["position"], mk)
        res[f"snapshot_auto_{tag}_heading_rmse_deg"] = _rmse(e["heading"], mk)
        res[f"snapshot_auto_{tag}_clock_rmse_ns"] = _rmse(e["clock"], mk)
    res["snapshot_auto_ms_per_step"] = t_auto
    res["snapshot_auto_cpu_ms_per_step"] = c_auto
    # filters on the paper pipeline's hypotheses
    for tag, cfg in (("filter_rw", NNFilterConfig.random_walk()), ("filter_rwc", NNFilterConfig.random_walk_control())):
        est, _ = _filter_states(paper.hypotheses, truth, cfg)
        res.update(_summary(tag, est, truth, los_truth))
    ext = runs["auto_refine"]
    res.update(_summary("ext_filter_rwc", ext.filter_state, truth, los_truth))
    est, _ = _filter_states(ext.hypotheses, truth, NNFilterConfig.random_walk())
    res.update(_summary("ext_filter_rw", est, truth, los_truth))
    # offline RTS smoothing of the NN filter (not online; beyond the paper)
    for tag, hy in (("smoother_rwc", paper.hypotheses), ("ext_smoother_rwc", ext.hypotheses)):
        est, _ = _filter_states(hy, truth, NNFilterConfig.random_walk_control(), smooth=True)
        res.update(_summary(tag, est, truth, los_truth))
    res["mean_hypotheses_per_step"] = float(np.mean([len(h) for h in paper.hypotheses]))
    # maps against the labelled incidence points
    for tag, maps in (("phd", paper.map_estimates), ("snapshot_landmarks", paper.snapshot_landmarks),
                      ("ext_phd", ext.map_estimates)):
        for k, v in _map_metrics(meas, maps).items():
            res[f"{tag}_{k}"] = v
    # seed spread of the clock-bias random walk (the original used an unseeded MATLAB randn)
    if n_seeds > 1:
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
                for cfg in (NNFilterConfig.random_walk(), NNFilterConfig.random_walk_control()):
                    e = _errors(_filter_states(hy, m.ue_state, cfg)[0], m.ue_state)
                    row += [_rmse(e["position"]), _rmse(e["heading"]), _rmse(e["clock"])]
                rows.append(row)
        rows = np.array(rows)
        names = ["filter_rw_position_rmse_m", "filter_rw_heading_rmse_deg", "filter_rw_clock_rmse_ns",
                 "filter_rwc_position_rmse_m", "filter_rwc_heading_rmse_deg", "filter_rwc_clock_rmse_ns"]
        res["seed_spread_n"] = int(n_seeds)
        for j, nme in enumerate(names):
            res[f"{nme}_seeds_mean"] = float(rows[:, j].mean())
            res[f"{nme}_seeds_min"] = float(rows[:, j].min())
            res[f"{nme}_seeds_max"] = float(rows[:, j].max())
    # beta sweep: every local minimum once, then thresholds
    betas = np.r_[0.0, np.logspace(-5, 1, 19)] if betas is None else np.asarray(betas, float)
    det_all = MultiHypothesisDetector(DetectorConfig(beta=np.inf))
    slam = SnapshotSLAM(SnapshotConfig(mode="nlos"))
    with blas_threads(1):
        all_h = []
        for k in range(meas.n_steps):
            z, p = meas.step_paths(k)
            r = slam(z, p, meas.bs_pose[k])
            all_h.append(det_all(r, z, meas.bs_pose[k], slam))
    sweep = _beta_sweep(all_h, truth, betas)
    arrays = {"meas": meas, "truth": truth, "paper": paper, "ext": ext, "auto": auto, "sweep": sweep,
              "filter_rw_state": _filter_states(paper.hypotheses, truth, NNFilterConfig.random_walk())[0]}
    return {"results": res, "arrays": arrays}


# --------------------------------------------------------------------------------------------------
# figures and report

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
        from ..datasets.kampusareena import load_kampusareena_floorplan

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

    atomic_write_bytes(path, (json.dumps({k: conv(v) for k, v in obj.items()}, indent=2) + "\n").encode())


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``radiomap reproduce snapshot-filter``."""
    p.add_argument("--out", required=True, help="output folder (results.json, results.md, figures)")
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
        from .snapshot_filter_sim import run_simulated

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
