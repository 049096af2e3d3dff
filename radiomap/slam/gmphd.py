"""Gaussian-mixture PHD map filter with linear measurements (Kaltiokallio et al., SPAWC 2024, section
III-C, eqs. 18-21; recursion of Vo & Ma, "The Gaussian mixture probability hypothesis density filter",
IEEE TSP 2006, Tables I-II).

The map is the PHD ``v(p) = sum_j eta_j N(p; mu_j, Sigma_j)`` over 2D landmark positions [m]. The
measurements are the landmark estimates (incidence points) of the snapshot hypothesis kept by the NN
filter, so the models are linear: ``p_k = p_{k-1} + w`` with ``w ~ N(0, Q)`` (eq. 18, ``F = I_2``) and
``y = p + v`` with ``v ~ N(0, R)`` (eq. 19, ``H = I_2``). ``R`` is the average of the step's landmark
covariances from the FIM (eq. 5), because the association is unknown (set ``average_covariance=False``
to use each measurement's own).

Per step: prediction (eq. 20: survival, ``Sigma + Q``); gating (Mahalanobis distance of every
component-measurement pair against the chi-square quantile of ``gate_probability``); update (eq. 21:
missed-detection terms ``(1 - P_D) v`` plus one Kalman-updated term per gated pair with weight
``P_D eta q / (lambda_c + sum P_D eta q)``); birth from the measurements that fall in no gate (mean the
measurement, covariance its own FIM covariance ``R_i``, weight the PHD posterior weight of an
informative birth of intensity ``birth_weight`` at it: ``P_D b q0 / (lambda_c + P_D b q0)`` with
``q0 = N(0; 0, R_i)``); then pruning (weights below ``prune_threshold``), merging (Mahalanobis
distance below ``merge_threshold``) and capping at ``max_components``. Landmark estimates: the means of
components with weight above ``extract_threshold``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import register_config
from ..jit import jit_enabled, njit

__all__ = ["GMPHDConfig", "GMPHDFilter", "GaussianMixture", "gmphd_update", "reduce_mixture"]


@register_config("gmphd")
@dataclass
class GMPHDConfig:
    """GM-PHD map filter parameters (paper section IV where it states them).

    Attributes
    ----------
    process_noise_m2 : tuple of 2 float
        Diagonal of Q [m^2] (paper: 0.1, 0.1).
    survival_probability : float
        P_S of a landmark between steps (1: landmarks persist; not stated in the paper).
    detection_probability : float
        P_D (paper: 0.9).
    clutter_intensity : float
        lambda_c [1 / m^2] (paper: 1e-6).
    gate_probability : float
        Gate: pairs with Mahalanobis distance^2 above the chi-square(2) quantile of this probability
        are not associated (0.99 -> 9.21).
    birth_weight : float
        Intensity weight of the informative birth at an unassociated measurement (0.1).
    prune_threshold : float
        Components lighter than this are dropped (Vo & Ma's T; 1e-3).
    merge_threshold : float
        Components closer than this Mahalanobis distance^2 are merged (Vo & Ma's U; 4).
    max_components : int
        At most this many components are kept (heaviest first; 200).
    extract_threshold : float
        Landmark estimates: components heavier than this (0.5).
    average_covariance : bool
        Use the mean of the step's landmark covariances for the update (the paper; True).
    """

    process_noise_m2: tuple = (0.1, 0.1)
    __config_bounds__ = {"max_components": (1, 100_000)}

    survival_probability: float = 1.0
    detection_probability: float = 0.9
    clutter_intensity: float = 1e-6
    gate_probability: float = 0.99
    birth_weight: float = 0.1
    prune_threshold: float = 1e-3
    merge_threshold: float = 4.0
    max_components: int = 200
    extract_threshold: float = 0.5
    average_covariance: bool = True

    def __post_init__(self) -> None:
        if len(self.process_noise_m2) != 2 or not all(0 <= float(q) < float("inf") for q in self.process_noise_m2):
            raise ValueError(f"process_noise_m2 must be 2 finite non-negative variances; got {self.process_noise_m2}")
        for name in ("survival_probability", "detection_probability", "gate_probability"):
            v = getattr(self, name)
            if not 0 < v <= 1:
                raise ValueError(f"{name} must be in (0, 1]; got {v}")
        if not self.clutter_intensity > 0:
            raise ValueError(f"clutter_intensity must be > 0; got {self.clutter_intensity}")
        if self.max_components < 1:
            raise ValueError(f"max_components must be >= 1; got {self.max_components}")

    @property
    def gate_threshold(self) -> float:
        """Chi-square(2 dof) quantile of ``gate_probability``: ``-2 ln(1 - P)`` (inf for P = 1)."""
        return float(-2.0 * np.log1p(-self.gate_probability)) if self.gate_probability < 1 else np.inf


@dataclass
class GaussianMixture:
    """A 2D Gaussian mixture: ``weights`` (J,), ``means`` (J, 2) [m], ``covs`` (J, 2, 2) [m^2]."""

    weights: np.ndarray
    means: np.ndarray
    covs: np.ndarray

    @classmethod
    def empty(cls) -> "GaussianMixture":
        return cls(np.zeros(0), np.zeros((0, 2)), np.zeros((0, 2, 2)))

    def __len__(self) -> int:
        return int(self.weights.shape[0])

    @property
    def expected_count(self) -> float:
        """Expected number of landmarks (sum of the weights)."""
        return float(self.weights.sum())


def _gauss(d: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Density N(d; 0, s) and Mahalanobis^2 for (..., 2) d and (..., 2, 2) s."""
    a, b, c = s[..., 0, 0], s[..., 0, 1], s[..., 1, 1]
    det = a * c - b * b
    maha = (c * d[..., 0] ** 2 - 2 * b * d[..., 0] * d[..., 1] + a * d[..., 1] ** 2) / det
    return np.exp(-0.5 * maha) / (2 * np.pi * np.sqrt(det)), maha


def gmphd_update(mix: GaussianMixture, z: np.ndarray, r: np.ndarray, cfg: GMPHDConfig
                 ) -> tuple[GaussianMixture, np.ndarray]:
    """PHD update (eq. 21) with gating and birth from unassociated measurements, vectorised.

    Parameters
    ----------
    mix : GaussianMixture
        Predicted PHD (J components).
    z : (Z, 2) float
        Landmark measurements [m].
    r : (Z, 2, 2) float
        Their covariances; the update uses their mean when ``cfg.average_covariance``, births use each
        measurement's own.
    cfg : GMPHDConfig

    Returns
    -------
    GaussianMixture
        Updated PHD: J missed-detection terms, then one term per gated pair (component-major), then the
        births (not yet reduced).
    associated : (Z,) bool
        Measurements inside at least one gate.
    """
    z = np.asarray(z, dtype=np.float64).reshape(-1, 2)
    r = np.asarray(r, dtype=np.float64).reshape(-1, 2, 2)
    if r.shape[0] != z.shape[0]:
        raise ValueError(f"need one (2, 2) covariance per measurement; got {r.shape} for {z.shape[0]} measurements")
    pd, lam = cfg.detection_probability, cfg.clutter_intensity
    nz, nj = z.shape[0], len(mix)
    missed = GaussianMixture((1.0 - pd) * mix.weights, mix.means, mix.covs)
    if nz == 0:
        return missed, np.zeros(0, bool)
    r_upd = np.broadcast_to(r.mean(axis=0), (nz, 2, 2)) if cfg.average_covariance else r
    if nj:
        s = mix.covs[:, None] + r_upd[None]                            # (J, Z, 2, 2)
        d = z[None] - mix.means[:, None]                               # (J, Z, 2)
        q, maha = _gauss(d, s)
        gate = maha <= cfg.gate_threshold
        q = np.where(gate, q, 0.0)
        num = pd * mix.weights[:, None] * q                            # (J, Z)
        den = lam + num.sum(axis=0)                                    # (Z,)
        jj, zz = np.nonzero(gate)
        sinv = np.linalg.inv(s[jj, zz])
        k = mix.covs[jj] @ sinv                                        # (G, 2, 2)
        means = mix.means[jj] + np.einsum("gij,gj->gi", k, d[jj, zz])
        covs = mix.covs[jj] - k @ mix.covs[jj]
        covs = 0.5 * (covs + np.swapaxes(covs, 1, 2))
        weights = num[jj, zz] / den[zz]
        associated = gate.any(axis=0)
    else:
        means, covs, weights = np.zeros((0, 2)), np.zeros((0, 2, 2)), np.zeros(0)
        associated = np.zeros(nz, bool)
    nb = ~associated
    q0 = 1.0 / (2 * np.pi * np.sqrt(np.linalg.det(r[nb])))
    wb = pd * cfg.birth_weight * q0 / (lam + pd * cfg.birth_weight * q0)
    out = GaussianMixture(np.concatenate([missed.weights, weights, wb]),
                          np.concatenate([missed.means, means, z[nb]]),
                          np.concatenate([missed.covs, covs, r[nb]]))
    return out, associated


@njit
def _merge_kernel(w, m, p, merge_threshold):
    """numba twin of :func:`reduce_mixture`'s merging (same greedy rule, the 2 x 2 inverses in closed form):
    the merged (weights, means, covariances), groups in the order they were formed."""
    n = w.size
    inv = np.empty((n, 3))  # (a, b, c) of each component's inverse covariance [[a, b], [b, c]]
    for i in range(n):
        det = p[i, 0, 0] * p[i, 1, 1] - p[i, 0, 1] * p[i, 1, 0]
        inv[i, 0], inv[i, 1], inv[i, 2] = p[i, 1, 1] / det, -p[i, 0, 1] / det, p[i, 0, 0] / det
    label = np.full(n, -1, np.int64)
    order = np.argsort(-w, kind="mergesort")
    n_groups = 0
    for j in order:  # the heaviest unassigned component absorbs every unassigned one close to it
        if label[j] >= 0:
            continue
        for i in range(n):
            if label[i] < 0:
                dx, dy = m[i, 0] - m[j, 0], m[i, 1] - m[j, 1]
                if i == j or inv[i, 0] * dx * dx + 2.0 * inv[i, 1] * dx * dy + inv[i, 2] * dy * dy <= merge_threshold:
                    label[i] = n_groups
        n_groups += 1
    wt = np.zeros(n_groups)
    mu = np.zeros((n_groups, 2))
    for i in range(n):
        wt[label[i]] += w[i]
        mu[label[i], 0] += w[i] * m[i, 0]
        mu[label[i], 1] += w[i] * m[i, 1]
    for k in range(n_groups):
        mu[k] /= wt[k]
    cov = np.zeros((n_groups, 2, 2))
    for i in range(n):
        k = label[i]
        dx, dy = m[i, 0] - mu[k, 0], m[i, 1] - mu[k, 1]
        cov[k, 0, 0] += w[i] * (p[i, 0, 0] + dx * dx)
        cov[k, 0, 1] += w[i] * (p[i, 0, 1] + dx * dy)
        cov[k, 1, 0] += w[i] * (p[i, 1, 0] + dy * dx)
        cov[k, 1, 1] += w[i] * (p[i, 1, 1] + dy * dy)
    for k in range(n_groups):
        cov[k] /= wt[k]
    return wt, mu, cov


def reduce_mixture(mix: GaussianMixture, prune_threshold: float, merge_threshold: float,
                   max_components: int) -> GaussianMixture:
    """Pruning and merging (Vo & Ma Table II): drop light components; repeatedly merge every component
    within Mahalanobis^2 ``merge_threshold`` (in its own covariance) of the heaviest remaining one;
    keep the ``max_components`` heaviest."""
    keep = mix.weights > prune_threshold
    w, m, p = mix.weights[keep], mix.means[keep], mix.covs[keep]
    if w.size == 0:
        return GaussianMixture.empty()
    if jit_enabled():
        w, m, p = _merge_kernel(np.ascontiguousarray(w), np.ascontiguousarray(m), np.ascontiguousarray(p),
                                float(merge_threshold))
        if w.size > max_components:
            top = np.argsort(-w, kind="stable")[:max_components]
            w, m, p = w[top], m[top], p[top]
        return GaussianMixture(w, m, p)
    pinv = np.linalg.inv(p)
    d = m[None, :, :] - m[:, None, :]                                  # d[j, i] = m_i - m_j
    maha = np.einsum("jia,iab,jib->ji", d, pinv, d)                    # in component i's covariance
    close = maha <= merge_threshold
    label = np.full(w.size, -1)
    order = np.argsort(-w, kind="stable")
    n_groups = 0
    for j in order:  # greedy: heaviest unassigned component absorbs every unassigned one close to it
        if label[j] >= 0:
            continue
        grp = close[j] & (label < 0)
        grp[j] = True
        label[grp] = n_groups
        n_groups += 1
    wt = np.bincount(label, weights=w, minlength=n_groups)
    mu = np.stack([np.bincount(label, weights=w * m[:, a], minlength=n_groups) for a in range(2)], axis=1) / wt[:, None]
    dm = m - mu[label]
    spread = w[:, None, None] * (p + dm[:, :, None] * dm[:, None, :])
    cov = np.zeros((n_groups, 2, 2))
    np.add.at(cov, label, spread)
    w, m, p = wt, mu, cov / wt[:, None, None]
    if w.size > max_components:
        top = np.argsort(-w, kind="stable")[:max_components]
        w, m, p = w[top], m[top], p[top]
    return GaussianMixture(w, m, p)


class GMPHDFilter:
    """GM-PHD map filter: ``f = GMPHDFilter(cfg); f.step(z, r); f.estimate()``.

    ``z`` (Z, 2) landmark measurements [m] with covariances ``r`` (Z, 2, 2) [m^2] in the world frame.
    """

    def __init__(self, cfg: GMPHDConfig | None = None):
        self.cfg = cfg or GMPHDConfig()
        self.mixture = GaussianMixture.empty()

    def predict(self) -> None:
        """Eq. 20 without the birth term (births come from unassociated measurements in the update)."""
        cfg = self.cfg
        mix = self.mixture
        self.mixture = GaussianMixture(cfg.survival_probability * mix.weights, mix.means,
                                       mix.covs + np.diag(np.asarray(cfg.process_noise_m2, dtype=np.float64)))

    def update(self, z: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Eq. 21, birth, reduction; returns the (Z,) mask of measurements associated to a landmark."""
        cfg = self.cfg
        mix, assoc = gmphd_update(self.mixture, z, r, cfg)
        self.mixture = reduce_mixture(mix, cfg.prune_threshold, cfg.merge_threshold, cfg.max_components)
        return assoc

    def step(self, z: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Predict then update."""
        self.predict()
        return self.update(z, r)

    def estimate(self) -> np.ndarray:
        """(L, 2) landmark estimates [m]: means of the components heavier than ``extract_threshold``."""
        mix = self.mixture
        return mix.means[mix.weights > self.cfg.extract_threshold].copy()
