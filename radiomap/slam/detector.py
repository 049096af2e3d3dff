"""Multi-hypothesis snapshot detector (Kaltiokallio et al., "Integrated snapshot and filtering-based
bistatic radio SLAM in mmWave networks", SPAWC 2024, section III-A, eq. 6).

The snapshot SLAM cost, minimised over path subsets for each UE heading on the grid, is a function of
the heading; every local minimum (on the circular grid, against both neighbours) whose cost is at most
``(1 + beta)`` times the global minimum gives one UE measurement ``y = (x, y, heading, clock)`` with its
landmark measurements (incidence points of the inlier paths): a :class:`UEMeasurement`, the input of
the nearest-neighbour filter (:mod:`radiomap.slam.nearest_neighbour`). Covariances from the geometric
FIM (eqs. 3-5, :mod:`radiomap.bounds.bistatic`) evaluated at the measurement, optionally after the
joint refinement of :func:`radiomap.slam.refinement.refine_joint`.

Units: metres, radians, and the clock bias as a range [m].
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..bounds.bistatic import bistatic_covariances, default_channel_cov
from ..config import register_config
from .refinement import refine_joint

if TYPE_CHECKING:
    from .snapshot import SnapshotResult, SnapshotSLAM

__all__ = ["DetectorConfig", "UEMeasurement", "MultiHypothesisDetector", "local_minima_circular"]

log = logging.getLogger(__name__)


@register_config("hypotheses")
@dataclass
class DetectorConfig:
    """Multi-hypothesis detector.

    Attributes
    ----------
    beta : float
        Detection threshold: local minima with cost <= (1 + beta) * global minimum (0: global minimum
        only; inf: every local minimum). The paper fixes 0.1.
    toa_std_s, aod_std_deg, aoa_std_deg : float
        Channel-parameter standard deviations of the FIM's W (paper: 1 ns, 3 deg, 3 deg).
    los_in_fim : bool
        Include the LoS path in the FIM of steps solved as LoS.
    max_hypotheses : int
        Keep at most this many (lowest cost) per step (0: no limit).
    refine : bool
        Refine each hypothesis by joint Gauss-Newton over the UE state and its landmarks
        (:func:`radiomap.slam.refinement.refine_joint`) before the FIM: removes the heading-grid
        quantisation. Not in the paper (False reproduces it).
    """

    __config_bounds__ = {"max_hypotheses": (0, 100_000)}

    beta: float = 0.1
    toa_std_s: float = 1e-9
    aod_std_deg: float = 3.0
    aoa_std_deg: float = 3.0
    los_in_fim: bool = True
    max_hypotheses: int = 0
    refine: bool = False

    def __post_init__(self) -> None:
        if not self.beta >= 0:
            raise ValueError(f"beta must be >= 0; got {self.beta}")

    @property
    def channel_cov(self) -> np.ndarray:
        """(3, 3) W in (m^2, rad^2, rad^2)."""
        return default_channel_cov(self.toa_std_s, np.deg2rad(self.aod_std_deg), np.deg2rad(self.aoa_std_deg))


@dataclass
class UEMeasurement:
    """One snapshot hypothesis: a UE measurement and its landmark measurements.

    Attributes
    ----------
    state : (4,) float64
        UE x, y [m], heading [rad], clock bias [m].
    cost : float
        Snapshot cost of the hypothesis.
    r_ue : (4, 4) float64
        Its covariance (eq. 4).
    landmarks : (L, 2) float64
        Incidence points [m] of its inlier NLoS paths.
    r_map : (L, 2, 2) float64
        Their covariances (eq. 5).
    landmark_paths : (L,) int64
        Path index of each landmark.
    theta_index : int
        Heading-grid index of the local minimum (0 for LoS).
    los : bool
        Solved as LoS.
    """

    state: np.ndarray
    cost: float
    r_ue: np.ndarray
    landmarks: np.ndarray
    r_map: np.ndarray
    landmark_paths: np.ndarray
    theta_index: int = 0
    los: bool = False


def local_minima_circular(cost: np.ndarray) -> np.ndarray:
    """Indices of the local minima of a cost on a circular grid (``<=`` both neighbours; inf never).

    Parameters
    ----------
    cost : (G,) float
        Cost per grid point (``inf`` or NaN where undefined).

    Returns
    -------
    (K,) int64
        Indices in increasing order. A single-point grid returns it when finite.
    """
    c = np.asarray(cost, dtype=np.float64)
    c = np.where(np.isfinite(c), c, np.inf)
    if c.size <= 2:
        return np.flatnonzero(np.isfinite(c) & (c == c.min())) if c.size else np.zeros(0, np.int64)
    is_min = np.isfinite(c) & (c <= np.roll(c, 1)) & (c <= np.roll(c, -1))
    return np.flatnonzero(is_min)


class MultiHypothesisDetector:
    """Turn a :class:`~radiomap.slam.snapshot.SnapshotResult` into UE measurements (eq. 6).

    ``hyps = MultiHypothesisDetector(cfg)(res, z, bs_pose, slam)`` where ``slam`` is the
    :class:`~radiomap.slam.snapshot.SnapshotSLAM` that produced ``res`` (its landmark
    estimator is reused for every hypothesis).
    """

    def __init__(self, cfg: DetectorConfig | None = None):
        self.cfg = cfg or DetectorConfig()

    def minima(self, res: SnapshotResult, beta: float | None = None) -> np.ndarray:
        """Heading-grid indices of the detected local minima, lowest cost first."""
        beta = self.cfg.beta if beta is None else beta
        idx = local_minima_circular(res.theta_cost)
        if idx.size == 0:
            return idx
        c = res.theta_cost[idx]
        cmin = c.min()
        idx = idx[c <= cmin + beta * abs(cmin)] if np.isfinite(beta) else idx
        idx = idx[np.argsort(res.theta_cost[idx], kind="stable")]
        if self.cfg.max_hypotheses > 0:
            idx = idx[:self.cfg.max_hypotheses]
        return idx

    def hypothesis(self, res: SnapshotResult, g: int, z: np.ndarray, bs_pose: np.ndarray, slam: SnapshotSLAM
                   ) -> UEMeasurement:
        """The measurement of heading-grid index ``g`` (landmarks by Gauss-Newton, covariances by FIM)."""
        state = res.theta_state[g].copy()
        inl = res.theta_inliers[g]
        lm, paths = slam.map(z, bs_pose, state, inl, res.los_index)
        if self.cfg.refine:
            state, lm, _ = refine_joint(z, bs_pose, state, lm, paths, self.cfg.channel_cov, res.los_index)
        use_los = bool(res.los and self.cfg.los_in_fim)
        w = self.cfg.channel_cov
        try:
            r_ue, r_map = bistatic_covariances(bs_pose, state, lm, w, los=use_los)
        except (ValueError, np.linalg.LinAlgError) as e:  # landmark on a device: no finite FIM
            log.warning("FIM failed at heading index %d: %s; using a large covariance", g, e)
            r_ue, r_map = np.diag([100.0, 100.0, 1.0, 100.0]), np.tile(np.eye(2) * 100.0, (len(lm), 1, 1))
        return UEMeasurement(state, float(res.theta_cost[g]), r_ue, lm, r_map, paths, int(g), bool(res.los))

    def __call__(self, res: SnapshotResult, z: np.ndarray, bs_pose: np.ndarray, slam: SnapshotSLAM,
                 beta: float | None = None) -> list[UEMeasurement]:
        """Every detected hypothesis of one step (empty when the snapshot found no solution)."""
        return [self.hypothesis(res, int(g), np.asarray(z, float), np.asarray(bs_pose, float), slam)
                for g in self.minima(res, beta)]

