"""Robust snapshot radio SLAM in 2D with one BS (Kaltiokallio et al., "Robust snapshot radio SLAM",
IEEE TVT, arXiv 2404.10291; the closed form and RANSAC of the public MATLAB implementation
``okaltiok/Robust-snapshot-radio-SLAM``, re-derived and vectorised here).

Geometry. For a single-bounce path with ToA range ``tau`` (containing the clock bias ``b`` [m]), AoD
unit vector ``u = R(heading_BS) [cos aod, sin aod]`` and AoA unit vector ``v = R(heading_UE)
[cos aoa, sin aoa]`` (both pointing from the device to the incidence point), the incidence point is
``p_BS + d1 u = p_UE + d2 v`` with ``d1 + d2 = tau - b``. Hence

    p_UE - b v - (p_BS - tau v) = d1 (u + v) = d1 eta,

i.e. given the UE heading, every path gives one linear equation on ``x = (p_UE, b)``: the component
of ``H x - mu`` (``H = [I, -v]``, ``mu = p_BS - tau v``) orthogonal to ``eta`` vanishes. A LoS path
(``v = -u``) gives two equations (``H x - mu = 0``). For a heading on a grid and a minimal subset of
paths (four NLoS paths, or the LoS path and one more), the weighted least-squares solution is closed
form: ``x = (sum_i g_i H_i^T P_i H_i)^-1 sum_i g_i H_i^T P_i mu_i`` with ``P_i = I - eta_bar eta_bar^T``
(``I`` for LoS) and path power weights ``g_i = 10^(power_dB / 10)``.

RANSAC per (heading, subset): solve on the subset; feasible if ``b <= min tau`` and every used path's
``gamma = d1 / (tau - b)`` lies in [0, 1]; paths with squared residual ``nu_i^2 = |P_i (H_i x -
mu_i)|^2 <= epsilon`` are inliers; with at least as many inliers as the subset size, re-solve on the
inliers, check feasibility again and score ``C = sum_i g_i min-like(nu_i^2 if inlier else epsilon)``.
The estimate minimises ``C`` over headings and subsets (eq. 1 of the SPAWC 2024 paper).

LoS detection (``mode="auto"``, as the original ``main.m``): the shortest path is first taken as LoS,
which fixes the UE heading in closed form (``heading = aod + heading_BS + pi - aoa``); the result is
rejected (NLoS solve over the heading grid instead) when no subset is feasible, when only the minimal
pair are inliers, or when the LoS power fails a log-distance path-loss test. ``mode="nlos"`` solves
every step as NLoS (the SPAWC 2024 paper's more challenging setting).

Landmarks (incidence points) of the inlier NLoS paths: closed-form initial point (the mean of the two
ray points at ``gamma``), then Gauss-Newton on the (range, AoD, AoA) likelihood with covariance
``W = diag(c * 1 ns, 3 deg, 3 deg)^2``.

Everything is vectorised over headings, subsets and paths with numpy (no Python loop over candidates),
or compiled by numba where it is installed (:mod:`radiomap.jit`; the candidate search, the per-heading
choice and the landmark Gauss-Newton; the numpy code is the fallback and the tests' reference).

Modules: :mod:`radiomap.slam.candidates` (the vectorised closed form, RANSAC and cost of every
(heading, subset) candidate), :mod:`radiomap.slam.refinement` (landmarks given the UE state; joint
refinement); this module holds the configuration, the per-step result, the LoS path-loss test and
:class:`SnapshotSLAM`, which puts them together.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..bounds.bistatic import default_channel_cov
from ..config import register_config
from ..io import save_npz
from ..jit import jit_enabled, njit
from .candidates import check_snapshot_inputs, path_subsets, snapshot_candidates
from .refinement import estimate_landmarks

__all__ = ["SnapshotConfig", "SnapshotSLAM", "SnapshotResult", "los_pathloss_test"]


@register_config("snapshot")
@dataclass
class SnapshotConfig:
    """Robust snapshot SLAM parameters (defaults: the original implementation's ``simulation_setup.m``).

    Attributes
    ----------
    mode : str
        ``"auto"``: try LoS first (shortest path) with the path-loss LoS test, else NLoS;
        ``"nlos"``: NLoS at every step (four-path subsets over the heading grid).
    n_orientations : int
        Number of UE headings on the grid ``-pi + 2 pi k / n`` (360: the original's 1-degree grid
        ``linspace(-pi, pi, 361)`` without its duplicate end point).
    inlier_threshold_m2 : float
        ``epsilon``: squared residual [m^2] below which a path is an inlier; also the cost of an outlier.
    eta2_threshold : float
        ``|u + v|^2`` below which the shortest path is treated as LoS-like in the feasibility test.
    pathloss_theta : tuple of float
        Log-distance model of the LoS power: ``power_dB ~ N(theta0 + theta1 * 10 log10(d), theta2)``.
    pathloss_threshold : float
        LoS accepted when the log-likelihood of the LoS power is at least this.
    max_iterations : int
        Gauss-Newton iterations for the landmarks.
    convergence_threshold : float
        Relative cost change that stops Gauss-Newton.
    toa_std_s, aod_std_deg, aoa_std_deg : float
        Channel-parameter standard deviations (landmark refinement; also the FIM's W).
    """

    __config_bounds__ = {"n_orientations": (1, 36_000), "max_iterations": (0, 100_000)}

    mode: str = "auto"
    n_orientations: int = 360
    inlier_threshold_m2: float = 0.1
    eta2_threshold: float = 0.1
    pathloss_theta: tuple = (-13.0, -1.7, 1.8 ** 2)
    pathloss_threshold: float = -10.8
    max_iterations: int = 10
    convergence_threshold: float = 0.1
    toa_std_s: float = 1e-9
    aod_std_deg: float = 3.0
    aoa_std_deg: float = 3.0

    def __post_init__(self) -> None:
        if self.mode not in ("auto", "nlos"):
            raise ValueError(f"mode must be 'auto' or 'nlos'; got {self.mode!r}")
        if self.n_orientations < 3:
            raise ValueError(f"n_orientations must be >= 3; got {self.n_orientations}")
        if self.inlier_threshold_m2 <= 0:
            raise ValueError(f"inlier_threshold_m2 must be > 0; got {self.inlier_threshold_m2}")
        if len(self.pathloss_theta) != 3 or self.pathloss_theta[2] <= 0:
            raise ValueError(f"pathloss_theta must be (theta0, theta1, variance > 0); got {self.pathloss_theta}")

    @property
    def channel_cov(self) -> np.ndarray:
        """(3, 3) covariance of (range [m], AoD [rad], AoA [rad])."""
        return default_channel_cov(self.toa_std_s, np.deg2rad(self.aod_std_deg), np.deg2rad(self.aoa_std_deg))


@dataclass
class SnapshotResult:
    """Snapshot SLAM solution of one step.

    Attributes
    ----------
    state : (4,) float64
        UE x, y [m], heading [rad], clock bias [m] (world frame); NaN when no feasible solution.
    cost : float
        Cost of the solution (``inf`` when none).
    inliers : (N,) bool
        Inlier paths of the solution (input order).
    los : bool
        True when solved as LoS (the shortest path taken as LoS and accepted).
    landmarks : (L, 2) float64
        Incidence points [m] of the inlier NLoS paths.
    landmark_paths : (L,) int64
        Index of the path of each landmark.
    theta : (G,) float64
        UE headings searched [rad] (one for LoS).
    theta_cost : (G,) float64
        Least cost over subsets per heading (``inf`` where none is feasible): the curve whose local
        minima the multi-hypothesis detector uses.
    theta_state : (G, 4) float64
        State of that least-cost solution per heading.
    theta_inliers : (G, N) bool
        Its inliers.
    los_index : int
        Index of the path used as LoS (-1 for NLoS).
    """

    state: np.ndarray
    cost: float
    inliers: np.ndarray
    los: bool
    landmarks: np.ndarray
    landmark_paths: np.ndarray
    theta: np.ndarray
    theta_cost: np.ndarray
    theta_state: np.ndarray
    theta_inliers: np.ndarray
    los_index: int = -1
    timings_s: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """Whether a feasible solution was found."""
        return bool(np.isfinite(self.cost))

    def save(self, path) -> Path:
        """Write the result atomically as an npz (format ``snapshot_result``)."""
        return save_npz(path, "snapshot_result", {
            "state": self.state, "cost": np.float64(self.cost), "inliers": self.inliers, "los": np.bool_(self.los),
            "landmarks": self.landmarks, "landmark_paths": self.landmark_paths, "theta": self.theta,
            "theta_cost": self.theta_cost, "theta_state": self.theta_state, "theta_inliers": self.theta_inliers,
            "los_index": np.int64(self.los_index)})


def los_pathloss_test(distance_m: float, power_db: float, theta=(-13.0, -1.7, 1.8 ** 2),
                      threshold: float = -10.8) -> bool:
    """Whether a LoS power agrees with the log-distance path-loss model (the original ``los_detection.m``).

    Log-likelihood ``-0.5 (log 2 pi + log theta2 + nu^2 / theta2)`` with ``nu = theta0 + theta1 * 10
    log10(d) - power``; LoS accepted when it is at least ``threshold``.
    """
    if not np.isfinite(distance_m) or distance_m <= 0:
        return False
    nu = theta[0] + theta[1] * 10.0 * np.log10(distance_m) - power_db
    ll = -0.5 * (np.log(2 * np.pi) + np.log(theta[2]) + nu * nu / theta[2])
    return bool(ll >= threshold)


@njit
def _first_least_cost(g, cost, g_n):
    """Per heading, the index of its least-cost candidate, the first of equal costs (-1 where none); the
    candidates come in (heading, subset) order, so this is the lexsort rule of :func:`_best_per_heading`."""
    best = np.full(g_n, -1, np.int64)
    for i in range(g.size):
        j = best[g[i]]
        if j < 0 or cost[i] < cost[j]:
            best[g[i]] = i
    return best


def _best_per_heading(cand: dict, theta: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The least-cost candidate per heading: ``theta_cost`` (G,) (inf where none), ``theta_state`` (G, 4)
    (x, y, heading, clock; NaN where none), ``theta_inliers`` (G, N) bool.

    Ties are resolved to the first subset (lexicographic), as the original implementation.
    """
    g_n = theta.size
    theta_cost = np.full(g_n, np.inf)
    theta_state = np.full((g_n, 4), np.nan)
    theta_inl = np.zeros((g_n, n), bool)
    if cand["g"].size and jit_enabled():
        first = _first_least_cost(cand["g"], cand["cost"], g_n)
        gs = np.flatnonzero(first >= 0)
        first = first[gs]
        theta_cost[gs] = cand["cost"][first]
        theta_state[gs] = np.column_stack([cand["x"][first, :2], theta[gs], cand["x"][first, 2]])
        theta_inl[gs] = cand["inliers"][first]
    elif cand["g"].size:
        order = np.lexsort((cand["m"], cand["cost"], cand["g"]))
        g_sorted = cand["g"][order]
        first = order[np.r_[True, g_sorted[1:] != g_sorted[:-1]]]
        gs = cand["g"][first]
        theta_cost[gs] = cand["cost"][first]
        theta_state[gs] = np.column_stack([cand["x"][first, :2], theta[gs], cand["x"][first, 2]])
        theta_inl[gs] = cand["inliers"][first]
    return theta_cost, theta_state, theta_inl


class SnapshotSLAM:
    """Robust snapshot SLAM for one step: ``res = SnapshotSLAM(cfg)(z, power_db, bs_pose)``.

    See the module docstring for the method. Inputs: ``z`` (N, 3) rows ``(range_m, aod_rad,
    aoa_rad)`` (range with clock bias; AoD in the BS frame, AoA in the UE frame), ``power_db`` (N,),
    ``bs_pose`` (3,) BS x, y [m], heading [rad]. Steps with too few paths (fewer than four for NLoS,
    two for LoS) give a result with ``ok == False``.
    """

    def __init__(self, cfg: SnapshotConfig | None = None):
        self.cfg = cfg or SnapshotConfig()
        n = self.cfg.n_orientations
        self.theta_grid = -np.pi + 2 * np.pi * np.arange(n) / n

    def solve(self, z: np.ndarray, power_db: np.ndarray, bs_pose: np.ndarray, los: bool,
              _checked: bool = False) -> SnapshotResult:
        """Solve with the shortest path as LoS (``los=True``) or as NLoS over the heading grid."""
        cfg = self.cfg
        z, power_db, bs = (z, power_db, bs_pose) if _checked else check_snapshot_inputs(z, power_db, bs_pose)
        n = z.shape[0]
        t0 = time.perf_counter()
        li, theta, subsets = self._search_space(z, bs, los)
        cand = snapshot_candidates(z, power_db, bs, theta, subsets, li, cfg.inlier_threshold_m2,
                                   cfg.eta2_threshold, _checked=True)
        theta_cost, theta_state, theta_inl = _best_per_heading(cand, theta, n)
        t1 = time.perf_counter()
        if np.isfinite(theta_cost).any():
            gbest = int(np.argmin(theta_cost))
            state, cost, inl = theta_state[gbest].copy(), float(theta_cost[gbest]), theta_inl[gbest].copy()
        else:
            state, cost, inl = np.full(4, np.nan), np.inf, np.zeros(n, bool)
        res = SnapshotResult(state, cost, inl, los, np.zeros((0, 2)), np.zeros(0, np.int64), theta, theta_cost,
                             theta_state, theta_inl, li)
        res.timings_s["localization"] = t1 - t0
        return res

    def _search_space(self, z: np.ndarray, bs: np.ndarray, los: bool) -> tuple[int, np.ndarray, np.ndarray]:
        """``(los_index, theta (G,), subsets (M, n))`` of one solve.

        LoS: the shortest path, the one heading it implies (``aod + heading_BS + pi - aoa``, wrapped)
        and the pairs (LoS path, other path); NLoS: no LoS path, the heading grid and every 4-subset.
        """
        n = z.shape[0]
        if los:
            li = int(np.argmin(z[:, 0])) if n else -1
            theta = np.array([np.mod(z[li, 1] + bs[2] + np.pi - z[li, 2] + np.pi, 2 * np.pi) - np.pi]) if n else \
                np.zeros(1)
            others = np.array([j for j in range(n) if j != li], dtype=np.int64)
            subsets = np.column_stack([np.full(others.size, li), others]) if n >= 2 else np.zeros((0, 2), np.int64)
        else:
            li = -1
            theta = self.theta_grid
            subsets = path_subsets(n, 4)
        return li, theta, subsets

    def map(self, z: np.ndarray, bs_pose: np.ndarray, state: np.ndarray, inliers: np.ndarray,
            los_index: int = -1) -> tuple[np.ndarray, np.ndarray]:
        """Landmarks of the inlier paths except the LoS one: ((L, 2) points [m], (L,) path indices)."""
        paths = np.flatnonzero(inliers)
        if los_index >= 0:
            paths = paths[paths != los_index]
        if not np.all(np.isfinite(state)):
            return np.zeros((0, 2)), np.zeros(0, np.int64)
        cfg = self.cfg
        pts = estimate_landmarks(np.asarray(z, float), bs_pose, state, paths, cfg.channel_cov, cfg.eta2_threshold,
                                 cfg.max_iterations, cfg.convergence_threshold)
        return pts, paths

    def __call__(self, z: np.ndarray, power_db: np.ndarray, bs_pose: np.ndarray, map: bool = True) -> SnapshotResult:
        """LoS attempt (``mode="auto"``) then NLoS, then mapping (skipped with ``map=False``: the landmarks
        stay empty); returns the step's :class:`SnapshotResult`."""
        z, power_db, bs = check_snapshot_inputs(z, power_db, bs_pose)
        res = None
        t_los = 0.0
        if self.cfg.mode == "auto" and z.shape[0] >= 2:
            res = self.solve(z, power_db, bs, los=True, _checked=True)
            t_los = res.timings_s["localization"]
            accept = res.ok and int(res.inliers.sum()) != 2 and los_pathloss_test(
                float(np.hypot(*(res.state[:2] - bs[:2]))), float(power_db[res.los_index]),
                self.cfg.pathloss_theta, self.cfg.pathloss_threshold)
            if not accept:
                res = None
        if res is None:
            res = self.solve(z, power_db, bs, los=False, _checked=True)
        res.timings_s["localization"] += t_los
        t0 = time.perf_counter()
        if map:
            res.landmarks, res.landmark_paths = self.map(z, bs, res.state, res.inliers, res.los_index)
        res.timings_s["mapping"] = time.perf_counter() - t0
        return res
