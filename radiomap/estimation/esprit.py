"""The pilot-based paper's channel-parameter estimator (section III-A): spatial augmentation, CPD,
shift-invariance delays, 1-D angle searches, least-squares gains.

Steps for a tensor ``Y`` (N_z, N_x, S) (see :mod:`radiomap.estimation.common` for the model):

1. Spatial augmentation (SA, paper eq. (3)-(4)): ``T[(n_z, k_z), (n_x, k_x), v] = Y[n_z, n_x, v + k_z + k_x]``
   with ``k_z = 0..m_z``, ``k_x = 0..m_x``, ``v = 0..V-1``, ``V = S - m_z - m_x``: a tensor
   ``N_z (m_z+1) x N_x (m_x+1) x V`` whose factors are ``a_z kron d[0:m_z+1]``, ``a_x kron d[0:m_x+1]``
   and ``d[0:V]``. The smoothing ``(m_z, m_x)`` is the smallest that makes both spatial modes at least
   ``max_paths`` long (``N (m+1) >= max_paths``), unless given. T itself is never formed: its mode
   covariances (:func:`mode_covariance`) and its Tucker projection (:func:`project_augmented`) are
   computed from ``Y`` shift by shift (the same sums, m + 1 times less work and memory).
2. Model order: eigenvalues ``lambda`` of the mode-1 and mode-2 sample covariances of T (each column a
   window of white noise, so the noise part has covariance ``sigma^2 I``); rule ``"noise"`` counts
   ``lambda > sigma^2 (1 + sqrt(p / n))^2 (1 + margin)`` (the Marchenko-Pastur edge for dimension p and
   n distinct columns, plus a margin), rule ``"mdl"`` uses Wax-Kailath MDL on the same eigenvalues;
   the order is the larger of the two modes' counts, capped at ``max_paths``.
3. CPD: Tucker compression of T to an ``R x R x R`` core (HOSVD bases of modes 1 and 2, a seeded
   randomised range finder for mode 3), then complex CP-ALS on the core (CANDELINC), initialised by a
   generalised eigenvalue decomposition (GEVD) of two seeded random slice mixtures along each mode
   (the best of the three after a few sweeps is iterated to convergence).
4. Parameters: delay from the shift invariance of the frequency factor (paper eq. (6a):
   ``tau = -angle((J1 d)^H (J2 d)) / (2 pi df)``) refined by a 1-D search of ``|d^H d(tau)|^2``
   (grid + Newton); elevation by the 1-D search of eq. (6b) on the mode-1 factor demodulated by the
   delay, then azimuth by eq. (6c) on the mode-2 factor given the elevation.
5. Gains by least squares on the original tensor (paper eq. (7)), then detection: paths whose Wald
   statistic is below ``ln(N_z N_x S / pfa)`` are dropped (weakest first) and the gains recomputed.
6. Order update (beyond the paper; ``order_passes = 2``): the eigenvalue rule is about 6 dB less
   sensitive than the coherent matched filter, so the residual ``Y - Y_hat`` is searched for paths
   by the beamspace SIC with the same test; the paths it finds join the CPD's, all are refined
   jointly (step 7) and pruned (step 5), and the larger model is kept when its penalised cost
   ``||Y - Y_hat||^2 / sigma^2 + eta K`` (K paths, eta the detection threshold) is lower.
7. Joint ML refinement (beyond the paper; ``ml_refine = True``): Levenberg-Marquardt on
   ``||Y - sum_t rho_t a_z o a_x o d||^2`` over all paths' (nu_z, nu_x, nu_d, rho) from the CPD
   estimates; a step is taken only when it lowers the cost. It brings multipath estimates to the CRLB
   where the per-factor 1-D searches of eq. (6) are not efficient (paths leak into each other's factors
   when the CPD is fitted to a noisy tensor).
8. Merge moves (beyond the paper; ``merge_tries``): a local optimum can split one path in two while a
   weaker neighbour goes unmodelled; dropping one of two estimates closer than a resolution cell and
   refining is kept when the penalised cost drops.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ..blas import blas_threads
from ..config import register_config
from ..jit import jit_enabled, njit
from .cpd import cp_als
from .common import (PathEstimates, angles_to_nu, detection_threshold, gains_ls, max_identifiable_paths, nu_to_angles,
                     nu_to_delay, prepare_link, smoothing_for, synthesize, tone_estimate)
from .ml_refine import refine_ml

__all__ = ["EspritConfig", "EspritEstimator", "augment", "cp_als", "max_identifiable_paths", "smoothing_for",
           "mode_covariance", "project_augmented"]

log = logging.getLogger(__name__)


@register_config("esprit")
@dataclass
class EspritConfig:
    """Configuration of the SA-CPD (tensor ESPRIT) estimator.

    Attributes
    ----------
    max_paths : int
        Upper bound on the model order (50: the paper keeps 50 traced paths per link).
    order_rule : str
        ``"noise"`` (threshold from the known / estimated noise variance) or ``"mdl"``.
    eig_margin : float
        Relative margin above the Marchenko-Pastur edge for ``order_rule = "noise"``.
    pfa : float
        False-alarm probability of the final detection test (see :mod:`radiomap.estimation.common`).
    smoothing_z, smoothing_x : int
        SA smoothing ``m_z``, ``m_x``; -1 = smallest for ``max_paths``.
    als_iters : int
        Maximum CP-ALS sweeps on the core.
    als_tol : float
        Stop when the relative change of the core residual falls below this.
    seed : int
        Seed of the GEVD slice mixtures and of the randomised range finder.
    order_passes : int
        Passes: after the CPD, the paths the residual still holds by the matched-filter test (a beamspace
        SIC on the residual) are added and refined jointly, while the penalised cost drops (1 = the
        eigenvalue rule only).
    ml_refine : bool
        Refine all paths jointly by maximum likelihood (Levenberg-Marquardt on the original tensor, from
        the CPD estimates) before the final gains; False = the paper's estimator as published.
    ml_iters : int
        Levenberg-Marquardt iterations.
    merge_tries : int
        Backward moves after the order update: drop one of two paths closer than a resolution cell and
        refine, kept when the penalised cost drops (0 = off; needs ``ml_refine``).
    merge_candidates : int
        Close paths tried per merge round (weakest first).
    residual_oversample_space : int
        Spatial zero-padding factor of the order update's beamspace grid (default 4, the beamspace
        estimator's). 2 is a quarter of the grid and about 1.5x less estimation CPU in the pilot-based
        run, with up to 1.4 dB more scalloping loss on the grid's test: the same recovery within 0.1 % on
        the pilot-based tensors and fewer false alarms, but on 8 runs of the paper's scene its map keeps
        about 10 more wrong IPs per run (kept precision 91.5 % against 94.1 %, Chamfer after 0.48 m
        against 0.31 m), so it is not the default.
    """

    max_paths: int = 50
    order_rule: str = "noise"
    eig_margin: float = 0.3
    pfa: float = 1e-2
    smoothing_z: int = -1
    smoothing_x: int = -1
    als_iters: int = 200
    als_tol: float = 1e-10
    seed: int = 0
    order_passes: int = 2
    ml_refine: bool = True
    ml_iters: int = 8
    merge_tries: int = 5
    merge_candidates: int = 8
    residual_oversample_space: int = 4

    def __post_init__(self) -> None:
        if isinstance(self.max_paths, bool) or int(self.max_paths) != self.max_paths or self.max_paths < 1:
            raise ValueError(f"esprit max_paths must be an integer >= 1; got {self.max_paths}")
        if self.order_rule not in ("noise", "mdl"):
            raise ValueError(f"esprit order_rule must be 'noise' or 'mdl'; got {self.order_rule!r}")
        if not (0 < self.pfa < 1):
            raise ValueError(f"esprit pfa must be in (0, 1); got {self.pfa}")
        if self.eig_margin < 0:
            raise ValueError(f"esprit eig_margin must be >= 0; got {self.eig_margin}")
        if self.smoothing_z < -1 or self.smoothing_x < -1:
            raise ValueError(f"esprit smoothing must be -1 (auto) or >= 0; got {self.smoothing_z}, {self.smoothing_x}")
        if self.order_passes < 1:
            raise ValueError(f"esprit order_passes must be >= 1; got {self.order_passes}")
        if self.als_iters < 1:
            raise ValueError(f"esprit als_iters must be >= 1; got {self.als_iters}")
        if isinstance(self.residual_oversample_space, bool) or int(self.residual_oversample_space) < 1:
            raise ValueError(f"esprit residual_oversample_space must be an integer >= 1; got "
                             f"{self.residual_oversample_space}")


# ---------------------------------------------------------------------------------------------- SA
def augment(Y: np.ndarray, mz: int, mx: int) -> np.ndarray:
    """Spatially augmented tensor (N_z (m_z+1), N_x (m_x+1), V), paper eq. (3)-(4)."""
    nz, nx, S = Y.shape
    V = S - mz - mx
    if V < 1:
        raise ValueError(f"smoothing ({mz}, {mx}) leaves no subcarrier (S = {S}); got V = {V}")
    idx = np.arange(mz + 1)[:, None, None] + np.arange(mx + 1)[None, :, None] + np.arange(V)[None, None, :]
    t = Y[:, :, idx]  # (nz, nx, mz+1, mx+1, V)
    return t.transpose(0, 2, 1, 3, 4).reshape(nz * (mz + 1), nx * (mx + 1), V)


def _window_counts(V: int, m: int) -> np.ndarray:
    """(V + m,) number of ways ``u = v + k`` with ``0 <= v < V`` and ``0 <= k <= m``."""
    u = np.arange(V + m)
    return (np.minimum(m, u) - np.maximum(0, u - V + 1) + 1).astype(np.float64)


@lru_cache(maxsize=32)
def _edge_weights(S: int, m_own: int, m_other: int) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray], ...]:
    """Per lag d of :func:`mode_covariance`: the edge subcarriers E (where some block's trapezoid weight is
    below its top ``m_other + 1``), the block shifts ``k = 0..m_own - d`` and the weight deficits (k, E)."""
    V = S - m_own - m_other
    c = _window_counts(V, m_other)  # weight of subcarrier u = s - k, for u in [0, V + m_other)
    L = V + m_other
    edge = m_own + m_other
    out = []
    for d in range(m_own + 1):
        span = S - d
        lo = np.arange(min(edge, span))
        E = np.concatenate([lo, np.arange(max(len(lo), S - edge), span)])
        ks = np.arange(m_own + 1 - d)
        u = E[None, :] - ks[:, None]
        deficit = (m_other + 1) - np.where((u >= 0) & (u < L), c[np.clip(u, 0, L - 1)], 0.0)
        for a in (E, ks, deficit):
            a.setflags(write=False)
        out.append((E, ks, deficit))
    return tuple(out)


def mode_covariance(Y: np.ndarray, mz: int, mx: int, mode: int) -> tuple[np.ndarray, int]:
    """Mode-``mode`` (0: z, 1: x) sample covariance of the augmented tensor ``augment(Y, mz, mx)``, and its
    column count, computed from ``Y`` without forming the augmented tensor.

    Block ``(k, l)`` of the covariance (own-mode shifts ``k <= l``, lag ``d = l - k``) is
    ``sum_s c(s - k) P_d[:, :, s]`` with ``P_d[i, j, s] = sum_n Y[i, n, s] conj(Y[j, n, s + d])`` (``n`` over
    the other mode) and ``c(u)`` the number of (other-mode shift, subcarrier window) pairs that reach
    subcarrier ``u``: a trapezoid, equal to its top ``M = m_other + 1`` except on the first and last
    ``m_own + m_other`` subcarriers. So each block is ``M`` times one lagged product of Y summed over all
    subcarriers (one matrix product per lag) minus the weighted ``P_d`` of those few edge subcarriers: the
    same sum as the product of the ``N (m+1) x N' (m'+1) V`` unfolding, regrouped.

    Returns
    -------
    R : (p, p) complex
        ``p = N_mode (m_mode + 1)``, rows ordered ``(n, k)`` as the augmented tensor's.
    n : int
        Columns of the unfolding (the normalisation).
    """
    nz, nx, S = Y.shape
    V = S - mz - mx
    m_own, m_other = (mz, mx) if mode == 0 else (mx, mz)
    n_own = nz if mode == 0 else nx
    n_oth = nx if mode == 0 else nz
    Ym = np.ascontiguousarray(Y if mode == 0 else Y.transpose(1, 0, 2), dtype=np.result_type(Y, np.complex128))
    # rows (n, s) flattened with m_own zeros after each: one flat lag d pairs s with s + d of the same n (or a zero)
    pad = np.zeros((n_own, n_oth, S + m_own), dtype=Ym.dtype)
    pad[:, :, :S] = Ym
    flat = pad.reshape(n_own, -1)
    flat_c = flat.conj()
    nf = flat.shape[1]
    top = float(m_other + 1)
    R = np.zeros((n_own, m_own + 1, n_own, m_own + 1), dtype=Ym.dtype)
    fast = jit_enabled()
    Yc = None if fast else Ym.conj()
    for d, (E, ks, deficit) in enumerate(_edge_weights(S, m_own, m_other)):
        full = flat[:, :nf - d] @ flat_c[:, d:].T  # sum over every s < span of P_d
        if fast:  # the edge subcarriers' weighted P_d, compiled (numpy's einsum and gathers are its twin)
            edge = _edge_deficit_kernel(Ym, E, d, deficit)
        else:
            P = np.einsum("ins,jns->sij", Ym[:, :, E], Yc[:, :, E + d])  # (|E|, own, own)
            edge = (deficit @ P.reshape(len(E), n_own * n_own)).reshape(len(ks), n_own, n_own)
        B = top * full[None] - edge
        R[:, ks, :, ks + d] = B  # block (k, k + d) for each k
        if d:
            R[:, ks + d, :, ks] = B.conj().transpose(0, 2, 1)
    n = (nx if mode == 0 else nz) * (m_other + 1) * V
    return R.reshape(n_own * (m_own + 1), n_own * (m_own + 1)) / n, n


@njit
def _edge_deficit_kernel(Ym, E, d, deficit):
    """``sum_e deficit[k, e] P_d[:, :, E[e]]`` (k, own, own) with ``P_d[i, j, s] = sum_n Ym[i, n, s] conj(Ym[j, n,
    s + d])``: :func:`mode_covariance`'s edge correction for lag d, compiled."""
    own, oth, _ = Ym.shape
    K, nE = deficit.shape
    P = np.empty((own, own), np.complex128)
    out = np.zeros((K, own, own), np.complex128)
    for e in range(nE):
        s = E[e]
        for i in range(own):
            for j in range(own):
                acc = 0j
                for n in range(oth):
                    acc += Ym[i, n, s] * np.conj(Ym[j, n, s + d])
                P[i, j] = acc
        for k in range(K):
            w = deficit[k, e]
            if w != 0.0:
                for i in range(own):
                    for j in range(own):
                        out[k, i, j] += w * P[i, j]
    return out


def project_augmented(Y: np.ndarray, mz: int, mx: int, U1: np.ndarray, U2: np.ndarray) -> np.ndarray:
    """``W[a, b, v] = sum U1*[(n_z, k_z), a] U2*[(n_x, k_x), b] T[(n_z, k_z), (n_x, k_x), v]`` for the augmented
    tensor ``T = augment(Y, mz, mx)``, computed shift by shift from ``Y``: (r1, r2, V) complex."""
    nz, nx, S = Y.shape
    V = S - mz - mx
    r1, r2 = U1.shape[1], U2.shape[1]
    u1 = U1.conj().reshape(nz, mz + 1, r1)
    u2 = U2.conj().reshape(nx, mx + 1, r2)
    P = np.zeros((r1, nx, V + mx), dtype=np.result_type(Y, U1))
    for kz in range(mz + 1):  # P[a, n_x, u] = sum_{n_z, k_z} U1*[(n_z, k_z), a] Y[n_z, n_x, u + k_z]
        P += np.tensordot(u1[:, kz, :], Y[:, :, kz:kz + V + mx], axes=(0, 0))
    W = np.zeros((r1, r2, V), dtype=P.dtype)
    for kx in range(mx + 1):  # W[a, b, v] = sum_{n_x, k_x} U2*[(n_x, k_x), b] P[a, n_x, v + k_x]
        W += np.matmul(u2[:, kx, :].T, P[:, :, kx:kx + V])  # batched over a (einsum's path search cost more)
    return W


# ---------------------------------------------------------------------------------------------- order
def _mode_eigs(y: np.ndarray, mz: int, mx: int, mode: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Descending eigenvalues / eigenvectors of the augmented tensor's mode-``mode`` sample covariance, and
    the column count."""
    R, n = mode_covariance(y, mz, mx, mode)
    w, v = np.linalg.eigh(R)
    return w[::-1].clip(min=0), v[:, ::-1], n


def _count_noise(w: np.ndarray, sigma2: float, p: int, n_eff: int, margin: float) -> int:
    edge = sigma2 * (1 + math.sqrt(p / max(n_eff, 1))) ** 2 * (1 + margin)
    return int(np.sum(w > edge))


def _count_mdl(w: np.ndarray, n_eff: int) -> int:
    p = len(w)
    w = np.maximum(w, 1e-300)
    best, k_best = np.inf, 0
    for k in range(p):  # p <= a few hundred: cheap
        tail = w[k:]
        geo = np.exp(np.mean(np.log(tail)))
        ari = np.mean(tail)
        mdl = -n_eff * (p - k) * math.log(max(geo / ari, 1e-300)) + 0.5 * k * (2 * p - k) * math.log(n_eff)
        if mdl < best:
            best, k_best = mdl, k
    return k_best


def _range_finder(M: np.ndarray, k: int, rng: np.random.Generator, power: int = 1) -> np.ndarray:
    """Orthonormal (rows(M), k) basis of M's dominant column space (randomised, seeded)."""
    k = min(k, min(M.shape))
    om = rng.standard_normal((M.shape[1], k + 8)) + 1j * rng.standard_normal((M.shape[1], k + 8))
    q, _ = np.linalg.qr(M @ om)
    for _ in range(power):
        q, _ = np.linalg.qr(M @ (M.conj().T @ q))
    u, _, _ = np.linalg.svd(q.conj().T @ M, full_matrices=False)
    return q @ u[:, :k]


# ---------------------------------------------------------------------------------------------- estimator
class EspritEstimator:
    """SA-CPD estimator: ``est = EspritEstimator(cfg); res = est(Y, df, array)`` -> :class:`PathEstimates`."""

    def __init__(self, cfg: EspritConfig | None = None) -> None:
        self.cfg = cfg or EspritConfig()

    def __call__(self, Y, subcarrier_spacing_hz: float, array, noise_var: float | None = None,
                 max_paths: int | None = None, strict: bool = True) -> PathEstimates:
        """Estimate the paths of one link.

        Parameters
        ----------
        Y : (N_z, N_x, S) complex
            Pilot tensor.
        subcarrier_spacing_hz : float
            Spacing of the subcarriers of Y [Hz] (``k df`` for a stride k).
        array : Array or dict
            Receiving URA/ULA (angles are returned in its frame).
        noise_var : float, optional
            Noise variance per entry; estimated from the data when None.
        max_paths : int, optional
            Overrides ``cfg.max_paths``.
        strict : bool
            Raise when ``max_paths`` exceeds what the tensor identifies (else cap it).
        """
        with blas_threads(1):  # small products: threads cost more than they give (see radiomap.blas)
            return self._estimate(Y, subcarrier_spacing_hz, array, noise_var, max_paths, strict)

    def _estimate(self, Y, subcarrier_spacing_hz, array, noise_var, max_paths, strict) -> PathEstimates:
        cfg = self.cfg
        y, df, arr, rmax, sigma2 = prepare_link(Y, subcarrier_spacing_hz, array, cfg.max_paths, max_paths,
                                                noise_var, strict)
        nz, nx, S = y.shape
        if not np.any(y):
            return PathEstimates(noise_var=sigma2)
        mz, mx = smoothing_for(rmax, nz, nx)
        if cfg.smoothing_z >= 0:
            mz = cfg.smoothing_z
        if cfg.smoothing_x >= 0:
            mx = cfg.smoothing_x
        if S - mz - mx < rmax:
            raise ValueError(f"smoothing ({mz}, {mx}) leaves V = {S - mz - mx} < max_paths = {rmax}; got S = {S}")
        p1, p2, V = nz * (mz + 1), nx * (mx + 1), S - mz - mx
        w1, U1, n1 = _mode_eigs(y, mz, mx, 0)
        w2, U2, n2 = _mode_eigs(y, mz, mx, 1)
        ne1, ne2 = nx * (S - mz), nz * (S - mx)  # distinct columns of the unfoldings
        tiny = sigma2 <= 1e-30 * max(w1[0], 1e-300)
        if cfg.order_rule == "mdl" and not tiny:
            r = max(_count_mdl(w1, ne1), _count_mdl(w2, ne2))
        else:
            s2 = sigma2 if not tiny else max(w1[0], w2[0]) * 1e-10
            r = max(_count_noise(w1, s2, p1, ne1, cfg.eig_margin), _count_noise(w2, s2, p2, ne2, cfg.eig_margin))
        r = int(min(r, rmax, p1, p2, V))
        log.debug("SA (%d, %d): tensor (%d, %d, %d), order %d", mz, mx, p1, p2, V, r)
        eta = detection_threshold(y.shape, cfg.pfa)
        if r > 0:
            nus = self._cpd_params(y, U1, U2, r, mz, mx, arr)
            nus, g = self._polish(y, nus, arr, sigma2)
        else:  # the eigenvalue rule found nothing: the order update below may still find paths
            nus, g = (np.zeros(0), np.zeros(0), np.zeros(0)), np.zeros(0, complex)
        pen = _penalised_cost(y, nus, g, sigma2, eta)
        for _ in range(cfg.order_passes - 1):
            # order update: paths the residual still holds by the matched-filter test join the CPD's,
            # all are refined jointly, and the larger model is kept if its penalised cost is lower
            from .beamspace import BeamspaceConfig, BeamspaceEstimator

            room = min(rmax, p1, p2, V) - len(g)
            if room <= 0 or sigma2 <= 0:
                break
            resid = y - synthesize(*nus, g, y.shape)
            extra = BeamspaceEstimator(BeamspaceConfig(
                max_paths=room, pfa=cfg.pfa, refine_sweeps=1, oversample_space=int(cfg.residual_oversample_space)))(
                resid, df, arr, noise_var=sigma2, strict=False)
            if not len(extra):
                break
            ez, ex = angles_to_nu(extra.azimuth, extra.elevation, arr)
            ed = -extra.delay_s * df
            nus2 = tuple(np.concatenate([n, e]) for n, e in zip(nus, (ez, ex, ed)))
            nus2, g2 = self._polish(y, nus2, arr, sigma2)
            pen2 = _penalised_cost(y, nus2, g2, sigma2, eta)
            log.debug("order update: %d + %d from the residual -> %d (penalised cost %.4g -> %.4g)", len(g),
                      len(extra), len(g2), pen, pen2)
            if pen2 >= pen:
                break
            nus, g, pen = nus2, g2, pen2
        if cfg.merge_tries > 0 and cfg.ml_refine and len(g) > 1 and sigma2 > 0:
            nus, g, pen = self._merge(y, nus, g, pen, arr, sigma2, eta)
        return _result(df, arr, *nus, g, sigma2)

    def _polish(self, y, nus, arr, sigma2):
        """LS gains + Wald pruning, then (``ml_refine``) joint ML refinement and pruning again."""
        cfg = self.cfg
        keep, g = _prune(y, *nus, sigma2, cfg.pfa)
        nus = tuple(n[keep] for n in nus)
        if cfg.ml_refine and len(g):
            nz_, nx_, nd_, g = refine_ml(y, *nus, g, iters=cfg.ml_iters, fix_z=y.shape[0] == 1, fix_x=y.shape[1] == 1)
            az, el = nu_to_angles(nz_, nx_, arr)
            nus = (*angles_to_nu(az, el, arr), nd_)
            keep, g = _prune(y, *nus, sigma2, cfg.pfa)
            nus = tuple(n[keep] for n in nus)
        return nus, g

    def _merge(self, y, nus, g, pen, arr, sigma2, eta):
        """Backward moves: drop one of two paths closer than a resolution cell, refine, keep if the penalised
        cost drops (undoes a path split in two by a local optimum). Weakest candidates first."""
        nz, nx, S = y.shape
        for _ in range(self.cfg.merge_tries):
            scale = np.array([max(nz, 1) if nz > 1 else 0.0, max(nx, 1) if nx > 1 else 0.0, S])
            X = np.stack(nus, 1) * scale  # distances in resolution cells
            dist = np.linalg.norm(X[:, None, :] - X[None, :, :], axis=2)
            np.fill_diagonal(dist, np.inf)
            close = np.flatnonzero(dist.min(axis=1) < 1.0)
            if not len(close):
                break
            improved = False
            for j in close[np.argsort(np.abs(g[close]))][:self.cfg.merge_candidates]:
                keep = np.delete(np.arange(len(g)), j)
                nus2, g2 = self._polish(y, tuple(n[keep] for n in nus), arr, sigma2)
                pen2 = _penalised_cost(y, nus2, g2, sigma2, eta)
                if pen2 < pen:
                    log.debug("merge: dropped a path, penalised cost %.4g -> %.4g", pen, pen2)
                    nus, g, pen, improved = nus2, g2, pen2, True
                    break
            if not improved or len(g) < 2:
                break
        return nus, g, pen

    def _cpd_params(self, y, U1, U2, r, mz, mx, arr):
        """CPD of the augmented tensor at rank r -> (nu_z, nu_x, nu_d) per component."""
        cfg = self.cfg
        nz, nx, S = y.shape
        V = S - mz - mx
        rng = np.random.default_rng(cfg.seed)
        U1, U2 = U1[:, :r], U2[:, :r]
        W = project_augmented(y, mz, mx, U1, U2)  # (r, r, V): the Tucker projection of the augmented tensor
        U3 = _range_finder(W.reshape(r * r, V).T, r, rng)
        G = (W.reshape(r * r, V) @ U3.conj()).reshape(r, r, r)
        A, B, C = cp_als(G, r, cfg.als_iters, cfg.als_tol, cfg.seed)
        Af, Bf, Cf = U1 @ A, U2 @ B, U3 @ C
        # --- delay: shift invariance (6a), refined by a 1-D search on the frequency factor
        cols = Cf.T  # (r, V)
        nu_d0 = np.angle(np.sum(cols[:, :-1].conj() * cols[:, 1:], axis=1)) / (2 * np.pi) if V > 1 else np.zeros(r)
        nu_d = tone_estimate(cols, nu_d0, oversample=4)
        # --- elevation (6b): demodulate the mode-1 factor by d(tau) over k_z, 1-D search over nu_z
        dz = np.exp(2j * np.pi * np.outer(nu_d, np.arange(mz + 1)))  # (r, mz+1)
        fz = np.einsum("rik,rk->ri", Af.T.reshape(r, nz, mz + 1), dz.conj())
        nu_z = tone_estimate(fz, oversample=32) if nz > 1 else np.zeros(r)
        # --- azimuth (6c) on the mode-2 factor, given the elevation (through nu_x = d_x cos(el) sin(az))
        dx = np.exp(2j * np.pi * np.outer(nu_d, np.arange(mx + 1)))
        fx = np.einsum("rik,rk->ri", Bf.T.reshape(r, nx, mx + 1), dx.conj())
        nu_x = tone_estimate(fx, oversample=32) if nx > 1 else np.zeros(r)
        az, el = nu_to_angles(nu_z, nu_x, arr)
        nu_z, nu_x = angles_to_nu(az, el, arr)  # consistent with the clipped angles
        return nu_z, nu_x, nu_d


def _penalised_cost(y, nus, g, sigma2, eta) -> float:
    """``||Y - Y_hat||^2 / sigma^2 + eta * (number of paths)``: each path must explain eta noise units."""
    r = y - synthesize(*nus, g, y.shape) if len(g) else y
    return float(np.vdot(r, r).real) / max(sigma2, 1e-300) + eta * len(g)


def _prune(y, nu_z, nu_x, nu_d, sigma2, pfa) -> tuple[np.ndarray, np.ndarray]:
    """LS gains and Wald-test pruning (drop the weakest below the threshold, re-fit, repeat): (kept idx, gains)."""
    eta = detection_threshold(y.shape, pfa)
    keep = np.arange(len(nu_z))
    g = np.zeros(0, complex)
    while len(keep):
        g, inv = gains_ls(y, nu_z[keep], nu_x[keep], nu_d[keep])
        if sigma2 <= 0:
            break
        wald = np.abs(g) ** 2 / (sigma2 * np.maximum(np.real(np.diag(inv)), 1e-300))
        worst = int(np.argmin(wald))
        if wald[worst] >= eta:
            break
        keep = np.delete(keep, worst)
        g = np.zeros(0, complex)
    return keep, g


def _result(df, arr, nu_z, nu_x, nu_d, g, sigma2) -> PathEstimates:
    if not len(g):
        return PathEstimates(noise_var=sigma2)
    az, el = nu_to_angles(nu_z, nu_x, arr)
    est = PathEstimates(nu_to_delay(nu_d, df), az, el, g, noise_var=sigma2)
    return est.select(np.argsort(-np.abs(est.gain), kind="stable"))
