"""Geometric Fisher information of bistatic 2D radio SLAM (Kaltiokallio et al., SPAWC 2024, eqs. 2-5).

State: UE ``x_UE = (x, y, heading, b)`` with positions [m], heading [rad] and clock bias ``b``
expressed as a range [m] (``b = c * clock offset``), and landmarks ``p_i = (x_i, y_i)`` [m], the
incidence points (IPs) of single-bounce paths. The measurement of path ``i`` (eq. 2, ToA as a range)::

    g_i = [ |p_BS - p_i| + |p_i - p_UE| + b,
            atan2(y_i - y_BS, x_i - x_BS) - heading_BS,      (AoD, BS frame)
            atan2(y_i - y_UE, x_i - x_UE) - heading_UE ]     (AoA, UE frame)

and optionally a LoS path ``[|p_UE - p_BS| + b, atan2(p_UE - p_BS) - heading_BS,
atan2(p_BS - p_UE) - heading_UE]`` that informs the UE state only.

With Gaussian channel-parameter errors of covariance ``W_i`` the FIM of ``x = (x_UE, p_1..p_N)`` is
``J = G^T blkdiag(W_i^-1) G`` (eq. 3); the UE and landmark measurement covariances of the snapshot
solution are the blocks of ``J^-1`` (eqs. 4, 5). :func:`bistatic_covariances` computes those blocks
through the Schur complement of the block-arrow FIM in O(N) instead of inverting J.
"""
from __future__ import annotations

import logging

import numpy as np

from ..constants import SPEED_OF_LIGHT

__all__ = ["SPEED_OF_LIGHT", "default_channel_cov", "bistatic_model", "los_model", "bistatic_fim",
           "bistatic_covariances", "conditional_landmark_covariances"]

log = logging.getLogger(__name__)


def default_channel_cov(toa_std_s: float = 1e-9, aod_std_rad: float = 3 * np.pi / 180,
                        aoa_std_rad: float = 3 * np.pi / 180) -> np.ndarray:
    """(3, 3) channel-parameter covariance ``diag(c * toa_std, aod_std, aoa_std)^2`` in (m^2, rad^2, rad^2).

    The default is the paper's ``W = diag(1 ns, 3 deg, 3 deg)^2`` with the ToA as a range.
    """
    return np.diag([(SPEED_OF_LIGHT * toa_std_s) ** 2, aod_std_rad ** 2, aoa_std_rad ** 2])


def _check(bs_pose, ue_state, landmarks=None):
    bs = np.asarray(bs_pose, dtype=np.float64)
    ue = np.asarray(ue_state, dtype=np.float64)
    if bs.shape != (3,):
        raise ValueError(f"bs_pose must be (3,) (x, y, heading); got {bs.shape}")
    if ue.shape != (4,):
        raise ValueError(f"ue_state must be (4,) (x, y, heading, clock_m); got {ue.shape}")
    if landmarks is None:
        return bs, ue, None
    lm = np.asarray(landmarks, dtype=np.float64)
    if lm.ndim != 2 or lm.shape[1] != 2:
        raise ValueError(f"landmarks must be (N, 2); got {lm.shape}")
    return bs, ue, lm


def bistatic_model(bs_pose: np.ndarray, ue_state: np.ndarray, landmarks: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Single-bounce measurement model (eq. 2) and its Jacobians.

    Parameters
    ----------
    bs_pose : (3,) float
        BS x, y [m], heading [rad] (world frame).
    ue_state : (4,) float
        UE x, y [m], heading [rad], clock bias [m].
    landmarks : (N, 2) float
        Incidence points [m] (world frame).

    Returns
    -------
    g : (N, 3) float64
        ``(range_m, aod_rad, aoa_rad)`` per path (angles not wrapped).
    jac_ue : (N, 3, 4) float64
        d g_i / d x_UE.
    jac_lm : (N, 3, 2) float64
        d g_i / d p_i.
    """
    bs, ue, lm = _check(bs_pose, ue_state, landmarks)
    d1 = lm - bs[:2]
    d2 = lm - ue[:2]
    r1 = np.linalg.norm(d1, axis=1)
    r2 = np.linalg.norm(d2, axis=1)
    if np.any(r1 == 0) or np.any(r2 == 0):
        raise ValueError("a landmark coincides with the BS or the UE; the model is not differentiable there")
    n = lm.shape[0]
    g = np.column_stack([r1 + r2 + ue[3], np.arctan2(d1[:, 1], d1[:, 0]) - bs[2],
                         np.arctan2(d2[:, 1], d2[:, 0]) - ue[2]])
    ju = np.zeros((n, 3, 4))
    ju[:, 0, 0:2] = -d2 / r2[:, None]
    ju[:, 0, 3] = 1.0
    ju[:, 2, 0] = d2[:, 1] / r2 ** 2
    ju[:, 2, 1] = -d2[:, 0] / r2 ** 2
    ju[:, 2, 2] = -1.0
    jl = np.empty((n, 3, 2))
    jl[:, 0] = d1 / r1[:, None] + d2 / r2[:, None]
    jl[:, 1, 0] = -d1[:, 1] / r1 ** 2
    jl[:, 1, 1] = d1[:, 0] / r1 ** 2
    jl[:, 2, 0] = -d2[:, 1] / r2 ** 2
    jl[:, 2, 1] = d2[:, 0] / r2 ** 2
    return g, ju, jl


def los_model(bs_pose: np.ndarray, ue_state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """LoS-path measurement ``(range_m, aod_rad, aoa_rad)`` (3,) and its Jacobian (3, 4) on x_UE."""
    bs, ue, _ = _check(bs_pose, ue_state)
    d = ue[:2] - bs[:2]
    r = float(np.hypot(*d))
    if r == 0:
        raise ValueError("UE and BS coincide; the LoS model is not differentiable there")
    g = np.array([r + ue[3], np.arctan2(d[1], d[0]) - bs[2], np.arctan2(-d[1], -d[0]) - ue[2]])
    j = np.zeros((3, 4))
    j[0, :2] = d / r
    j[0, 3] = 1.0
    j[1, :2] = [-d[1] / r ** 2, d[0] / r ** 2]
    j[2, :2] = [-d[1] / r ** 2, d[0] / r ** 2]
    j[2, 2] = -1.0
    return g, j


def _info(channel_cov, n: int) -> tuple[np.ndarray, np.ndarray]:
    w = np.asarray(channel_cov if channel_cov is not None else default_channel_cov(), dtype=np.float64)
    if w.shape == (3, 3):
        w = np.broadcast_to(w, (n + 1, 3, 3))
    elif w.shape != (n + 1, 3, 3) and w.shape != (n, 3, 3):
        raise ValueError(f"channel_cov must be (3, 3), ({n}, 3, 3) or ({n + 1}, 3, 3) (LoS last); got {w.shape}")
    try:
        winv = np.linalg.inv(w)
    except np.linalg.LinAlgError:
        raise ValueError("channel_cov must be positive definite; got a singular matrix") from None
    return winv[:n], winv[n] if winv.shape[0] > n else winv[-1]


def bistatic_fim(bs_pose: np.ndarray, ue_state: np.ndarray, landmarks: np.ndarray,
                 channel_cov: np.ndarray | None = None, los: bool = False) -> np.ndarray:
    """Dense FIM of ``(x_UE, p_1, ..., p_N)`` (eq. 3).

    Parameters
    ----------
    bs_pose : (3,) float
        BS x, y [m], heading [rad].
    ue_state : (4,) float
        UE x, y [m], heading [rad], clock bias [m].
    landmarks : (N, 2) float
        Incidence points [m] of the single-bounce paths.
    channel_cov : (3, 3) or (N, 3, 3) or (N + 1, 3, 3) float, optional
        Covariance of ``(range_m, aod_rad, aoa_rad)`` per path (LoS path last when ``los``); default
        :func:`default_channel_cov`.
    los : bool
        Include a LoS path (informs the UE block only).

    Returns
    -------
    (4 + 2N, 4 + 2N) float64
        Order: x, y, heading, clock, then x_1, y_1, x_2, y_2, ...
    """
    bs, ue, lm = _check(bs_pose, ue_state, landmarks)
    n = lm.shape[0]
    _, ju, jl = bistatic_model(bs, ue, lm)
    winv, winv_los = _info(channel_cov, n)
    g = np.zeros((3 * n + 3 * los, 4 + 2 * n))
    for i in range(n):  # dense reference construction (small N); the fast path is bistatic_covariances
        g[3 * i:3 * i + 3, :4] = ju[i]
        g[3 * i:3 * i + 3, 4 + 2 * i:6 + 2 * i] = jl[i]
    blocks = [winv[i] for i in range(n)]
    if los:
        g[3 * n:, :4] = los_model(bs, ue)[1]
        blocks.append(winv_los)
    jz = np.zeros((g.shape[0], g.shape[0]))
    for i, b in enumerate(blocks):
        jz[3 * i:3 * i + 3, 3 * i:3 * i + 3] = b
    return g.T @ jz @ g


def bistatic_covariances(bs_pose: np.ndarray, ue_state: np.ndarray, landmarks: np.ndarray,
                         channel_cov: np.ndarray | None = None, los: bool = False
                         ) -> tuple[np.ndarray, np.ndarray]:
    """UE and landmark measurement covariances ``R_UE`` (eq. 4) and ``R_i^MAP`` (eq. 5).

    The FIM has a block-arrow structure (UE block coupled to every landmark, landmarks not coupled to
    each other), so ``R_UE = (J_uu - sum_i J_ui J_ii^-1 J_iu)^-1`` and ``R_i = J_ii^-1 + J_ii^-1 J_iu
    R_UE J_ui J_ii^-1``, all vectorised over the landmarks.

    The parameters are those of :func:`bistatic_fim`.

    Returns
    -------
    r_ue : (4, 4) float64
        Covariance of (x, y [m], heading [rad], clock [m]).
    r_map : (N, 2, 2) float64
        Covariance of each landmark [m^2].

    Notes
    -----
    With fewer than four single-bounce paths and no LoS the UE block is not identifiable; the
    pseudo-inverse is used then (infinite directions get variance 0 from it), with a warning logged,
    so callers should not rely on covariances of unidentifiable configurations.
    """
    bs, ue, lm = _check(bs_pose, ue_state, landmarks)
    n = lm.shape[0]
    _, ju, jl = bistatic_model(bs, ue, lm)
    winv, winv_los = _info(channel_cov, n)
    wju = winv @ ju                                   # (N, 3, 4)
    wjl = winv @ jl                                   # (N, 3, 2)
    juu = np.einsum("nki,nkj->ij", ju, wju)           # (4, 4)
    jul = np.einsum("nki,nkj->nij", ju, wjl)          # (N, 4, 2)
    jll = np.einsum("nki,nkj->nij", jl, wjl)          # (N, 2, 2)
    if los:
        jlos = los_model(bs, ue)[1]
        juu = juu + jlos.T @ winv_los @ jlos
    jll_inv = np.linalg.inv(jll)                      # (N, 2, 2)
    k = jul @ jll_inv                                 # (N, 4, 2) = J_ui J_ii^-1
    schur = juu - np.einsum("nij,nkj->ik", k, jul)
    schur = 0.5 * (schur + schur.T)
    if np.linalg.cond(schur) > 1e12:
        log.warning("bistatic FIM: UE block not identifiable (%d single-bounce paths, los=%s); using pinv", n, los)
        r_ue = np.linalg.pinv(schur)
    else:
        r_ue = np.linalg.inv(schur)
    r_ue = 0.5 * (r_ue + r_ue.T)
    r_map = jll_inv + np.einsum("nia,ij,njb->nab", k, r_ue, k)
    return r_ue, 0.5 * (r_map + np.swapaxes(r_map, 1, 2))


def conditional_landmark_covariances(bs_pose: np.ndarray, ue_state: np.ndarray, landmarks: np.ndarray,
                                     ue_cov: np.ndarray, channel_cov: np.ndarray | None = None) -> np.ndarray:
    """Landmark covariances when the UE state comes from elsewhere (e.g. a filter) with covariance ``ue_cov``.

    A landmark estimated from its own path given the UE state has covariance ``J_ii^-1`` (the
    path's information on it) plus the propagated UE uncertainty: ``R_i = J_ii^-1 + k_i^T P k_i`` with
    ``k_i = J_ui J_ii^-1``. With ``P = R_UE`` of eq. 4 this is eq. 5 exactly.

    Parameters
    ----------
    bs_pose : (3,) float
        BS x, y [m], heading [rad].
    ue_state : (4,) float
        UE x, y [m], heading [rad], clock [m] the landmarks were computed with.
    landmarks : (N, 2) float
        Incidence points [m].
    ue_cov : (4, 4) float
        Covariance of ``ue_state`` (m, rad, m units).
    channel_cov : (3, 3) or (N, 3, 3) float, optional
        W (default :func:`default_channel_cov`).

    Returns
    -------
    (N, 2, 2) float64
    """
    bs, ue, lm = _check(bs_pose, ue_state, landmarks)
    p = np.asarray(ue_cov, dtype=np.float64)
    if p.shape != (4, 4):
        raise ValueError(f"ue_cov must be (4, 4); got {p.shape}")
    n = lm.shape[0]
    if n == 0:
        return np.zeros((0, 2, 2))
    _, ju, jl = bistatic_model(bs, ue, lm)
    winv, _ = _info(channel_cov, n)
    wjl = winv @ jl
    jul = np.einsum("nki,nkj->nij", ju, wjl)
    jll_inv = np.linalg.inv(np.einsum("nki,nkj->nij", jl, wjl))
    k = jul @ jll_inv
    r = jll_inv + np.einsum("nia,ij,njb->nab", k, p, k)
    return 0.5 * (r + np.swapaxes(r, 1, 2))
