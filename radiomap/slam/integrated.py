"""Integrated snapshot and filtering-based bistatic radio SLAM (Kaltiokallio et al., SPAWC 2024).

Per time step: robust snapshot SLAM over the UE-heading grid (:mod:`radiomap.slam.snapshot`), the
multi-hypothesis detector (every local minimum of the cost over heading with cost <= (1 + beta) times
the global minimum) with FIM covariances (:mod:`radiomap.slam.detector`), the nearest-neighbour UE
filter (:mod:`radiomap.slam.nearest_neighbour`), and the GM-PHD map filter fed with the landmark
measurements of the hypothesis the NN filter kept (:mod:`radiomap.slam.gmphd`).

``SnapshotFilterSLAM(cfg)(measurements, controls)`` runs it on any
:class:`~radiomap.datasets.measurements.SlamMeasurements` and returns a :class:`SlamRun`; ``radiomap
slam`` runs it on a user's file, ``radiomap reproduce snapshot-filter`` on the Kampusareena data.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..bounds.bistatic import conditional_landmark_covariances
from ..config import register_config
from ..datasets.measurements import SlamMeasurements
from ..io import save_npz
from ..blas import blas_threads
from .detector import DetectorConfig, MultiHypothesisDetector, UEMeasurement
from .gmphd import GMPHDConfig, GMPHDFilter
from .nearest_neighbour import NearestNeighbourFilter, NNFilterConfig, NNStep
from .snapshot import SnapshotConfig, SnapshotResult, SnapshotSLAM

__all__ = ["SnapshotFilterConfig", "SnapshotFilterSLAM", "SlamRun"]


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

    STAGES = ("snapshot", "detector", "nn_filter", "gmphd")
    """The timed stages of a step, in order (the keys of ``SlamRun.ms_per_step`` besides ``total``)."""

    def __init__(self, cfg: SnapshotFilterConfig | None = None):
        self.cfg = cfg or SnapshotFilterConfig()
        self.slam = SnapshotSLAM(self.cfg.snapshot)
        self.detector = MultiHypothesisDetector(self.cfg.detector)

    def __call__(self, meas: SlamMeasurements, controls: np.ndarray | None = None, progress: bool = False) -> SlamRun:
        """Run the K steps of ``meas`` (a progress bar with ``progress``); returns a :class:`SlamRun`."""
        k_n = meas.n_steps
        controls = self._checked_controls(controls, k_n)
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
                res, hyps, post, est, wall, cpu = self._step(nn, phd, z, p, meas.bs_pose[k],
                                                             controls[k] if controls is not None else None)
                t += wall
                tc += cpu
                snap[k], los[k] = res.state, res.los
                snap_lm.append(res.landmarks)
                fs[k], fc[k], assoc[k] = post.mean, post.cov, post.association
                hyps_all.append(hyps)
                maps.append(est)
        ms = dict(zip(self.STAGES, (1e3 * t / max(k_n, 1)).tolist()))
        ms["total"] = float(sum(ms.values()))
        cpu = dict(zip(self.STAGES, (1e3 * tc / max(k_n, 1)).tolist()))
        cpu["total"] = float(sum(cpu.values()))
        return SlamRun(snap, los, hyps_all, fs, fc, assoc, maps, snap_lm, ms, cpu)

    def _checked_controls(self, controls: np.ndarray | None, k_n: int) -> np.ndarray | None:
        """The controls as a (K, 2) float64 array when the NN model uses them (ValueError when missing)."""
        if self.cfg.nn.control:
            if controls is None:
                raise ValueError("the RW+C filter needs controls (K, 2) of 2D translations [m]; got None "
                                 "(use a random-walk NN config without control instead)")
            controls = np.asarray(controls, dtype=np.float64)
            if controls.shape != (k_n, 2):
                raise ValueError(f"controls must be ({k_n}, 2); got {controls.shape}")
        return controls

    def _step(self, nn: NearestNeighbourFilter, phd: GMPHDFilter, z: np.ndarray, p: np.ndarray, bs: np.ndarray,
              control: np.ndarray | None):
        """One time step: snapshot, detector, NN filter, GM-PHD.

        Returns ``(snapshot result, hypotheses, NN posterior, map estimate (L, 2), wall (4,), cpu (4,))``
        with the seconds spent in each of :attr:`STAGES`.
        """
        t0, c0 = time.perf_counter(), time.process_time()
        res = self.slam(z, p, bs, map=False)  # the detector maps every hypothesis, the global minimum first
        t1, c1 = time.perf_counter(), time.process_time()
        hyps = self.detector(res, z, bs, self.slam)
        self._snapshot_landmarks(res, hyps, z, bs)
        t2, c2 = time.perf_counter(), time.process_time()
        post = nn.step(hyps, control)
        t3, c3 = time.perf_counter(), time.process_time()
        est = self._update_map(phd, z, bs, post, hyps)
        t4, c4 = time.perf_counter(), time.process_time()
        return res, hyps, post, est, np.diff([t0, t1, t2, t3, t4]), np.diff([c0, c1, c2, c3, c4])

    def _snapshot_landmarks(self, res: SnapshotResult, hyps: list[UEMeasurement], z: np.ndarray,
                            bs: np.ndarray) -> None:
        """Fill the global-minimum solution's landmarks: the first hypothesis's when it is that minimum
        (already mapped by the detector), else mapped here."""
        if hyps and res.ok and hyps[0].theta_index == int(np.argmin(res.theta_cost)):
            res.landmarks, res.landmark_paths = hyps[0].landmarks, hyps[0].landmark_paths
        elif res.ok:
            res.landmarks, res.landmark_paths = self.slam.map(z, bs, res.state, res.inliers, res.los_index)

    def _update_map(self, phd: GMPHDFilter, z: np.ndarray, bs: np.ndarray, post: NNStep,
                    hyps: list[UEMeasurement]) -> np.ndarray:
        """GM-PHD predict and update with the kept hypothesis's landmarks (none on a misdetection);
        returns the landmark estimates (L, 2)."""
        phd.predict()
        if post.association >= 0:
            h = hyps[post.association]
            lm, rm = h.landmarks, h.r_map
            if self.cfg.map_on_filtered_state and len(lm):
                lm, rm = self._remap(z, bs, post, h)
            phd.update(lm, rm)
        else:
            phd.update(np.zeros((0, 2)), np.zeros((0, 2, 2)))
        return phd.estimate()

    def _remap(self, z: np.ndarray, bs: np.ndarray, post: NNStep, h: UEMeasurement) -> tuple[np.ndarray, np.ndarray]:
        """The landmarks of ``h``'s paths given the filtered UE mean, with covariances propagating the
        posterior covariance (``map_on_filtered_state``); ``h``'s own where the FIM fails."""
        paths = h.landmark_paths
        inl = np.zeros(len(z), bool)
        inl[paths] = True
        lm, paths2 = self.slam.map(z, bs, post.mean, inl, -1)
        try:
            rm = conditional_landmark_covariances(bs, post.mean, lm, post.cov, self.cfg.detector.channel_cov)
        except (ValueError, np.linalg.LinAlgError):
            return h.landmarks, h.r_map
        return lm, rm

