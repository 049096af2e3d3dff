"""Multi-hypothesis snapshot detector and the nearest-neighbour (NN) UE filter (Kaltiokallio et al.,
"Integrated snapshot and filtering-based bistatic radio SLAM in mmWave networks", SPAWC 2024,
section III-A, III-B, eqs. 6-17).

Detector (eq. 6): the snapshot SLAM cost, minimised over path subsets for each UE heading on the grid,
is a function of the heading; every local minimum (on the circular grid, against both neighbours) whose
cost is at most ``(1 + beta)`` times the global minimum gives one UE measurement ``y = (x, y, heading,
clock)`` with its landmark measurements (incidence points of the inlier paths). Covariances from the
geometric FIM (eqs. 3-5, :mod:`radiomap.bounds.bistatic`) evaluated at the measurement.

NN filter: linear Gaussian single-object tracking in clutter with ``F = H = I_4``; per step the
most probable data association among misdetection (weight ``1 - P_D``) and each measurement (weight
``P_D / lambda_c * N(y; m, P + R)``) is kept (eq. 17), the rest pruned. Two dynamic models (section IV):
random walk (RW, ``Q = diag(10 m^2, 10 m^2, 0.01 rad^2, 33 ns^2)``) and random walk with a known
deterministic control input added to the predicted position (RW+C, ``Q = diag(0.1 m^2, 0.1 m^2,
0.01 rad^2, 33 ns^2)``, the control being the true 2D translation in the paper's evaluation).

Units inside the filter: metres, radians, and the clock bias as a range [m] (``c * 1 ns = 0.2998 m``);
the clock process noise is given in ns^2 and converted. The heading innovation is wrapped to [-pi, pi).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from ..bounds.bistatic import SPEED_OF_LIGHT, bistatic_covariances, default_channel_cov
from ..config import register_config

__all__ = ["DetectorConfig", "UEMeasurement", "MultiHypothesisDetector", "NNFilterConfig", "NearestNeighbourFilter",
           "NNStep", "local_minima_circular", "rts_smooth"]

log = logging.getLogger(__name__)
_NS_M = SPEED_OF_LIGHT * 1e-9


def _wrap(a):
    return np.mod(a + np.pi, 2 * np.pi) - np.pi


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
        (:func:`radiomap.positioning.snapshot.refine_joint`) before the FIM: removes the heading-grid
        quantisation. Not in the paper (False reproduces it).
    """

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
    """Turn a :class:`~radiomap.positioning.snapshot.SnapshotResult` into UE measurements (eq. 6).

    ``hyps = MultiHypothesisDetector(cfg)(res, z, bs_pose, slam)`` where ``slam`` is the
    :class:`~radiomap.positioning.snapshot.SnapshotSLAM` that produced ``res`` (its landmark
    estimator is reused for every hypothesis).
    """

    def __init__(self, cfg: DetectorConfig | None = None):
        self.cfg = cfg or DetectorConfig()

    def minima(self, res, beta: float | None = None) -> np.ndarray:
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

    def hypothesis(self, res, g: int, z: np.ndarray, bs_pose: np.ndarray, slam) -> UEMeasurement:
        """The measurement of heading-grid index ``g`` (landmarks by Gauss-Newton, covariances by FIM)."""
        state = res.theta_state[g].copy()
        inl = res.theta_inliers[g]
        lm, paths = slam.map(z, bs_pose, state, inl, res.los_index)
        if self.cfg.refine:
            from ..positioning.snapshot import refine_joint

            state, lm, _ = refine_joint(z, bs_pose, state, lm, paths, self.cfg.channel_cov, res.los_index)
        use_los = bool(res.los and self.cfg.los_in_fim)
        w = self.cfg.channel_cov
        try:
            r_ue, r_map = bistatic_covariances(bs_pose, state, lm, w, los=use_los)
        except (ValueError, np.linalg.LinAlgError) as e:  # landmark on a device: no finite FIM
            log.warning("FIM failed at heading index %d: %s; using a large covariance", g, e)
            r_ue, r_map = np.diag([100.0, 100.0, 1.0, 100.0]), np.tile(np.eye(2) * 100.0, (len(lm), 1, 1))
        return UEMeasurement(state, float(res.theta_cost[g]), r_ue, lm, r_map, paths, int(g), bool(res.los))

    def __call__(self, res, z: np.ndarray, bs_pose: np.ndarray, slam, beta: float | None = None
                 ) -> list[UEMeasurement]:
        """Every detected hypothesis of one step (empty when the snapshot found no solution)."""
        return [self.hypothesis(res, int(g), np.asarray(z, float), np.asarray(bs_pose, float), slam)
                for g in self.minima(res, beta)]


@register_config("nn_filter")
@dataclass
class NNFilterConfig:
    """Nearest-neighbour UE filter (section III-B, parameters of section IV).

    Attributes
    ----------
    control : bool
        RW+C: add the control input (2D translation [m]) to the predicted position.
    process_noise : tuple of 4 float
        Diagonal of Q: x [m^2], y [m^2], heading [rad^2], clock [ns^2]. RW: (10, 10, 0.01, 33);
        RW+C: (0.1, 0.1, 0.01, 33).
    detection_probability : float
        P_D of the UE measurement (0.9).
    clutter_intensity : float
        lambda_c, constant over the 4-D measurement space in units of 1 / (m^2 rad m) (1e-6).
    """

    control: bool = True
    process_noise: tuple = (0.1, 0.1, 0.01, 33.0)
    detection_probability: float = 0.9
    clutter_intensity: float = 1e-6

    def __post_init__(self) -> None:
        if len(self.process_noise) != 4 or min(self.process_noise) < 0:
            raise ValueError(f"process_noise must be 4 non-negative variances; got {self.process_noise}")
        if not 0 < self.detection_probability <= 1:
            raise ValueError(f"detection_probability must be in (0, 1]; got {self.detection_probability}")
        if not self.clutter_intensity > 0:
            raise ValueError(f"clutter_intensity must be > 0; got {self.clutter_intensity}")

    @classmethod
    def random_walk(cls) -> "NNFilterConfig":
        """The paper's RW model."""
        return cls(control=False, process_noise=(10.0, 10.0, 0.01, 33.0))

    @classmethod
    def random_walk_control(cls) -> "NNFilterConfig":
        """The paper's RW+C model."""
        return cls(control=True, process_noise=(0.1, 0.1, 0.01, 33.0))

    @property
    def q(self) -> np.ndarray:
        """(4, 4) Q in filter units (m^2, m^2, rad^2, m^2)."""
        q = np.asarray(self.process_noise, dtype=np.float64).copy()
        q[3] *= _NS_M ** 2
        return np.diag(q)


@dataclass
class NNStep:
    """Posterior of one NN filter step: ``mean`` (4,), ``cov`` (4, 4), ``association`` (index of the
    measurement kept, -1 for misdetection / no measurement), ``weights`` (m_k + 1,) normalised DA
    probabilities (misdetection first), ``pred_mean`` (4,) / ``pred_cov`` (4, 4) the prediction (NaN
    before initialisation; the initialising step's own measurement otherwise), for smoothing."""

    mean: np.ndarray
    cov: np.ndarray
    association: int
    weights: np.ndarray = field(default_factory=lambda: np.ones(1))
    pred_mean: np.ndarray = field(default_factory=lambda: np.full(4, np.nan))
    pred_cov: np.ndarray = field(default_factory=lambda: np.full((4, 4), np.nan))


class NearestNeighbourFilter:
    """Single-object NN filter with linear Gaussian models (eqs. 7-17).

    ``f = NearestNeighbourFilter(cfg); post = f.step(measurements, control)`` per time step, where
    ``measurements`` is a list of :class:`UEMeasurement` (or ``(y, R, cost)`` tuples). The first step
    with measurements initialises the filter with the lowest-cost one (``P = R``).
    """

    def __init__(self, cfg: NNFilterConfig | None = None):
        self.cfg = cfg or NNFilterConfig()
        self.mean: np.ndarray | None = None
        self.cov: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the state (the next step initialises again)."""
        self.mean = self.cov = None

    @staticmethod
    def _unpack(measurements) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if len(measurements) == 0:
            return np.zeros((0, 4)), np.zeros((0, 4, 4)), np.zeros(0)
        if isinstance(measurements[0], UEMeasurement):
            y = np.array([m.state for m in measurements], dtype=np.float64)
            r = np.array([m.r_ue for m in measurements], dtype=np.float64)
            c = np.array([m.cost for m in measurements], dtype=np.float64)
        else:
            y = np.array([m[0] for m in measurements], dtype=np.float64)
            r = np.array([m[1] for m in measurements], dtype=np.float64)
            c = np.array([m[2] if len(m) > 2 else 0.0 for m in measurements], dtype=np.float64)
        if y.ndim != 2 or y.shape[1] != 4 or r.shape != (len(y), 4, 4):
            raise ValueError(f"measurements must be (m, 4) states with (m, 4, 4) covariances; got {y.shape}, "
                             f"{r.shape}")
        return y, r, c

    def predict(self, control: np.ndarray | None = None) -> None:
        """Prediction (eq. 10): ``m = F m (+ control on x, y)``, ``P = F P F^T + Q`` with ``F = I``."""
        if self.mean is None:
            return
        if self.cfg.control:
            if control is None:
                raise ValueError("the RW+C model needs a control input (2D translation [m]) every step; got None")
            u = np.asarray(control, dtype=np.float64)
            if u.shape != (2,):
                raise ValueError(f"control must be (2,) (dx, dy) [m]; got {u.shape}")
            self.mean = self.mean.copy()
            self.mean[:2] += u
        self.cov = self.cov + self.cfg.q

    def update(self, measurements) -> NNStep:
        """NN update (eqs. 11-17): keep the most probable association."""
        y, r, c = self._unpack(measurements)
        if self.mean is None:
            if len(y) == 0:
                return NNStep(np.full(4, np.nan), np.full((4, 4), np.nan), -1)
            i = int(np.argmin(c))
            self.mean, self.cov = y[i].copy(), r[i].copy()
            return NNStep(self.mean.copy(), self.cov.copy(), i, np.r_[0.0, np.eye(len(y))[i]])
        if len(y) == 0:
            return NNStep(self.mean.copy(), self.cov.copy(), -1)
        pd, lam = self.cfg.detection_probability, self.cfg.clutter_intensity
        s = self.cov[None] + r                                         # (m, 4, 4), H = I
        nu = y - self.mean[None]
        nu[:, 2] = _wrap(nu[:, 2])
        sinv = np.linalg.inv(s)
        maha = np.einsum("mi,mij,mj->m", nu, sinv, nu)
        _, logdet = np.linalg.slogdet(s)
        logw = np.log(pd / lam) - 0.5 * (maha + logdet + 4 * np.log(2 * np.pi))
        logw = np.r_[np.log(1 - pd) if pd < 1 else -np.inf, logw]
        w = np.exp(logw - logw.max())
        w /= w.sum()
        best = int(np.argmax(logw)) - 1
        if best >= 0:
            k = self.cov @ sinv[best]                                  # K = P S^-1
            self.mean = self.mean + k @ nu[best]
            self.mean[2] = _wrap(self.mean[2])
            self.cov = self.cov - k @ s[best] @ k.T
            self.cov = 0.5 * (self.cov + self.cov.T)
        return NNStep(self.mean.copy(), self.cov.copy(), best, w)

    def step(self, measurements, control: np.ndarray | None = None) -> NNStep:
        """Predict (with the control input for RW+C), then update."""
        self.predict(control)
        pm = self.mean.copy() if self.mean is not None else None
        pc = self.cov.copy() if self.cov is not None else None
        post = self.update(measurements)
        if pm is not None:
            post.pred_mean, post.pred_cov = pm, pc
        elif np.all(np.isfinite(post.mean)):
            post.pred_mean, post.pred_cov = post.mean.copy(), post.cov.copy()
        return post


def rts_smooth(steps: list[NNStep]) -> tuple[np.ndarray, np.ndarray]:
    """Rauch-Tung-Striebel smoother over a run of NN filter steps (offline; not part of the paper).

    With ``F = I`` the backward pass is ``C_k = P_k P_{k+1|k}^-1``, ``m^s_k = m_k + C_k (m^s_{k+1} -
    m_{k+1|k})``, ``P^s_k = P_k + C_k (P^s_{k+1} - P_{k+1|k}) C_k^T`` (heading differences wrapped). The
    control input of RW+C is already inside ``m_{k+1|k}``. Steps before the initialisation stay NaN.

    Returns
    -------
    means : (K, 4) float64
    covs : (K, 4, 4) float64
    """
    k_n = len(steps)
    ms = np.array([s.mean for s in steps], dtype=np.float64).reshape(k_n, 4)
    ps = np.array([s.cov for s in steps], dtype=np.float64).reshape(k_n, 4, 4)
    for k in range(k_n - 2, -1, -1):
        nxt = steps[k + 1]
        if not (np.all(np.isfinite(ms[k])) and np.all(np.isfinite(nxt.pred_mean))):
            continue
        c = ps[k] @ np.linalg.inv(nxt.pred_cov)
        d = ms[k + 1] - nxt.pred_mean
        d[2] = _wrap(d[2])
        ms[k] = ms[k] + c @ d
        ms[k, 2] = _wrap(ms[k, 2])
        ps[k] = ps[k] + c @ (ps[k + 1] - nxt.pred_cov) @ c.T
    return ms, ps
