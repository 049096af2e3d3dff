"""Nearest-neighbour (NN) UE filter (Kaltiokallio et al., "Integrated snapshot and filtering-based
bistatic radio SLAM in mmWave networks", SPAWC 2024, section III-B, eqs. 7-17) and an offline RTS
smoother over its steps.

Linear Gaussian single-object tracking in clutter with ``F = H = I_4``; per step the most probable data
association among misdetection (weight ``1 - P_D``) and each measurement of the multi-hypothesis
detector (:mod:`radiomap.slam.detector`; weight ``P_D / lambda_c * N(y; m, P + R)``) is kept (eq. 17),
the rest pruned. Two dynamic models (section IV): random walk (RW, ``Q = diag(10 m^2, 10 m^2, 0.01
rad^2, 33 ns^2)``) and random walk with a known deterministic control input added to the predicted
position (RW+C, ``Q = diag(0.1 m^2, 0.1 m^2, 0.01 rad^2, 33 ns^2)``, the control being the true 2D
translation in the paper's evaluation).

Units inside the filter: metres, radians, and the clock bias as a range [m] (``c * 1 ns = 0.2998 m``);
the clock process noise is given in ns^2 and converted. The heading innovation is wrapped to [-pi, pi).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..config import register_config
from ..constants import SPEED_OF_LIGHT
from .detector import UEMeasurement

__all__ = ["NNFilterConfig", "NearestNeighbourFilter", "NNStep", "rts_smooth", "filter_hypotheses",
           "controls_from_track"]

_NS_M = SPEED_OF_LIGHT * 1e-9


def _wrap(a):
    """Angles [rad] wrapped to [-pi, pi)."""
    return np.mod(a + np.pi, 2 * np.pi) - np.pi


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
        if len(self.process_noise) != 4 or not all(0 <= float(q) < float("inf") for q in self.process_noise):
            raise ValueError(f"process_noise must be 4 finite non-negative variances; got {self.process_noise}")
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


def filter_hypotheses(hypotheses: list, cfg: NNFilterConfig, controls: np.ndarray | None = None,
                      smooth: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Run a fresh NN filter over the per-step hypotheses of a whole run (offline re-filtering).

    Parameters
    ----------
    hypotheses : list of list of UEMeasurement
        The detector's output per step (K entries).
    cfg : NNFilterConfig
        The filter (RW or RW+C).
    controls : (K, 2) float, optional
        Per-step 2D translations [m] (row k: step k-1 to k); required when ``cfg.control``.
    smooth : bool
        Return the RTS-smoothed means (:func:`rts_smooth`) instead of the filtered ones.

    Returns
    -------
    means : (K, 4) float64
        Posterior (or smoothed) UE states (x, y [m], heading [rad], clock [m]); NaN before the first
        measurement.
    associations : (K,) int
        Hypothesis kept per step (-1: misdetection / none).
    """
    if cfg.control and controls is None:
        raise ValueError("the RW+C filter needs controls (K, 2) of 2D translations [m]; got None")
    nn = NearestNeighbourFilter(cfg)
    out, assoc = np.full((len(hypotheses), 4), np.nan), np.full(len(hypotheses), -1)
    steps = []
    for k, h in enumerate(hypotheses):
        post = nn.step(h, controls[k] if cfg.control else None)
        out[k], assoc[k] = post.mean, post.association
        steps.append(post)
    if smooth:
        out = rts_smooth(steps)[0]
    return out, assoc


def controls_from_track(track: np.ndarray) -> np.ndarray:
    """The RW+C control input of a UE track: its per-step 2D translations (the paper's evaluation uses
    the true track's).

    Parameters
    ----------
    track : (K, D) float
        UE positions or states per step, x and y [m] in the first two columns (D >= 2).

    Returns
    -------
    (K, 2) float64
        Row k: the translation from step k-1 to k [m]; row 0 zero (unused by the filter).
    """
    track = np.asarray(track, dtype=np.float64)
    return np.vstack([np.zeros((1, 2)), np.diff(track[:, :2], axis=0)])
