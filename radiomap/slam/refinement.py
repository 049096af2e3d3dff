"""Refinement of a snapshot SLAM solution: the landmarks given the UE state, and the joint maximum
likelihood refinement of the UE state and the landmarks together.

:func:`estimate_landmarks` maps the inlier NLoS paths of a solution: closed-form initial incidence point
(the mean of the two ray points at ``gamma``), then Gauss-Newton per landmark on the (range, AoD, AoA)
likelihood with covariance ``W``. :func:`refine_joint` removes the heading-grid quantisation of the
grid search: Gauss-Newton over ``(x_UE, p_1..p_L)`` with the block-arrow normal equations solved by a
Schur complement on the UE block, and step halving.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..bounds.bistatic import bistatic_model, los_model
from ..jit import jit_enabled, njit

__all__ = ["estimate_landmarks", "refine_joint"]


def estimate_landmarks(z: np.ndarray, bs_pose: np.ndarray, state: np.ndarray, paths: np.ndarray,
                       channel_cov: np.ndarray, eta2_threshold: float = 0.1, max_iterations: int = 10,
                       convergence_threshold: float = 0.1) -> np.ndarray:
    """Incidence points of single-bounce paths given the UE state: closed form, then Gauss-Newton.

    Parameters
    ----------
    z : (N, 3) float
        All paths of the step ``(range_m, aod_rad, aoa_rad)`` (BS / UE frames).
    bs_pose : (3,) float
        BS x, y [m], heading [rad].
    state : (4,) float
        UE x, y [m], heading [rad], clock bias [m].
    paths : (L,) int
        Paths to map.
    channel_cov : (3, 3) float
        Covariance of (range [m], AoD [rad], AoA [rad]).
    eta2_threshold, max_iterations, convergence_threshold : see :class:`~radiomap.slam.snapshot.SnapshotConfig`.

    Returns
    -------
    (L, 2) float64
        Incidence points [m] (world frame).
    """
    paths = np.asarray(paths, dtype=np.int64)
    if paths.size == 0:
        return np.zeros((0, 2))
    bs = np.asarray(bs_pose, dtype=np.float64)
    x = np.asarray(state, dtype=np.float64)
    zz = z[paths]
    tau = zz[:, 0] - x[3]
    u = np.column_stack([np.cos(zz[:, 1] + bs[2]), np.sin(zz[:, 1] + bs[2])])
    v = np.column_stack([np.cos(zz[:, 2] + x[2]), np.sin(zz[:, 2] + x[2])])
    eta = u + v
    eta2 = np.einsum("ij,ij->i", eta, eta)
    hx_mu = x[:2] - bs[:2] + tau[:, None] * v                           # H x - mu
    with np.errstate(divide="ignore", invalid="ignore"):
        gam = np.einsum("ij,ij->i", eta, hx_mu) / (tau * eta2)
    short = (paths == int(np.argmin(z[:, 0]))) & (eta2 < eta2_threshold)
    gam = np.where(short | ~np.isfinite(gam), 0.5, gam)
    p = 0.5 * ((bs[:2] + (tau * gam)[:, None] * u) + (x[:2] + (tau * (1 - gam))[:, None] * v))
    winv = np.linalg.inv(channel_cov)
    if jit_enabled():
        return _landmarks_kernel(np.ascontiguousarray(zz), np.ascontiguousarray(p), winv, x, bs, int(max_iterations),
                                 float(convergence_threshold))

    def model(p):
        d1 = bs[:2] - p
        d2 = p - x[:2]
        r1s = np.einsum("ij,ij->i", d1, d1)
        r2s = np.einsum("ij,ij->i", d2, d2)
        r1, r2 = np.sqrt(r1s), np.sqrt(r2s)
        mu = np.column_stack([r1 + r2 + x[3], np.arctan2(-d1[:, 1], -d1[:, 0]) - bs[2],
                              np.arctan2(d2[:, 1], d2[:, 0]) - x[2]])
        nu = zz - mu
        nu[:, 1:] = np.mod(nu[:, 1:] + np.pi, 2 * np.pi) - np.pi
        jac = np.empty((p.shape[0], 3, 2))
        jac[:, 0, 0] = d2[:, 0] / r2 - d1[:, 0] / r1
        jac[:, 0, 1] = d2[:, 1] / r2 - d1[:, 1] / r1
        jac[:, 1, 0] = d1[:, 1] / r1s
        jac[:, 1, 1] = -d1[:, 0] / r1s
        jac[:, 2, 0] = -d2[:, 1] / r2s
        jac[:, 2, 1] = d2[:, 0] / r2s
        cost = 0.5 * np.einsum("ij,jk,ik->i", nu, winv, nu)
        return nu, jac, cost

    nu, jac, cost = model(p)
    active = np.isfinite(cost)
    for _ in range(max(0, max_iterations - 1)):
        if not active.any():
            break
        jw = np.einsum("nki,kl->nil", jac, winv)                         # J^T W
        a = jw @ jac
        rhs = np.einsum("nil,nl->ni", jw, nu)
        det = a[:, 0, 0] * a[:, 1, 1] - a[:, 0, 1] * a[:, 1, 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            dx = (a[:, 1, 1] * rhs[:, 0] - a[:, 0, 1] * rhs[:, 1]) / det
            dy = (a[:, 0, 0] * rhs[:, 1] - a[:, 1, 0] * rhs[:, 0]) / det
        step = np.where(active[:, None], np.column_stack([dx, dy]), 0.0)
        step = np.where(np.isfinite(step), step, 0.0)
        nu_n, jac_n, cost_n = model(p + step)
        better = active & np.isfinite(cost_n) & (cost_n <= cost)
        with np.errstate(divide="ignore", invalid="ignore"):
            rel = np.abs(cost - cost_n) / np.maximum(cost_n, 1e-300)
        p = np.where(better[:, None], p + step, p)
        nu = np.where(better[:, None], nu_n, nu)
        jac = np.where(better[:, None, None], jac_n, jac)
        cost = np.where(better, cost_n, cost)
        active = better & (rel >= convergence_threshold)
    return p



@njit
def _landmark_model(z, p0, p1, winv, x, bs, jac):
    """One landmark's residual (3,) and cost at (p0, p1), its Jacobian written into ``jac`` (3, 2)."""
    d1x, d1y = bs[0] - p0, bs[1] - p1
    d2x, d2y = p0 - x[0], p1 - x[1]
    r1s, r2s = d1x * d1x + d1y * d1y, d2x * d2x + d2y * d2y
    r1, r2 = np.sqrt(r1s), np.sqrt(r2s)
    nu = np.empty(3)
    nu[0] = z[0] - (r1 + r2 + x[3])
    nu[1] = np.mod(z[1] - (np.arctan2(-d1y, -d1x) - bs[2]) + np.pi, 2 * np.pi) - np.pi
    nu[2] = np.mod(z[2] - (np.arctan2(d2y, d2x) - x[2]) + np.pi, 2 * np.pi) - np.pi
    jac[0, 0] = d2x / r2 - d1x / r1
    jac[0, 1] = d2y / r2 - d1y / r1
    jac[1, 0] = d1y / r1s
    jac[1, 1] = -d1x / r1s
    jac[2, 0] = -d2y / r2s
    jac[2, 1] = d2x / r2s
    cost = 0.0
    for j in range(3):
        for k in range(3):
            cost += nu[j] * winv[j, k] * nu[k]
    return nu, 0.5 * cost


@njit
def _landmarks_kernel(zz, p, winv, x, bs, max_iterations, convergence_threshold):
    """numba twin of :func:`estimate_landmarks`' Gauss-Newton (the same steps, landmark by landmark)."""
    out = p.copy()
    jac, jac_n = np.empty((3, 2)), np.empty((3, 2))
    for i in range(p.shape[0]):
        p0, p1 = p[i, 0], p[i, 1]
        nu, cost = _landmark_model(zz[i], p0, p1, winv, x, bs, jac)
        active = np.isfinite(cost)
        for _ in range(max(0, max_iterations - 1)):
            if not active:
                break
            jw = np.zeros((2, 3))
            for a_ in range(2):
                for l_ in range(3):
                    for k in range(3):
                        jw[a_, l_] += jac[k, a_] * winv[k, l_]
            a = jw @ jac
            rhs = jw @ nu
            det = a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]
            dx = (a[1, 1] * rhs[0] - a[0, 1] * rhs[1]) / det
            dy = (a[0, 0] * rhs[1] - a[1, 0] * rhs[0]) / det
            dx = dx if np.isfinite(dx) else 0.0
            dy = dy if np.isfinite(dy) else 0.0
            nu_n, cost_n = _landmark_model(zz[i], p0 + dx, p1 + dy, winv, x, bs, jac_n)
            better = np.isfinite(cost_n) and cost_n <= cost
            rel = abs(cost - cost_n) / max(cost_n, 1e-300)
            if better:
                p0, p1, nu, cost = p0 + dx, p1 + dy, nu_n, cost_n
                jac[:, :] = jac_n
            active = better and rel >= convergence_threshold
        out[i, 0], out[i, 1] = p0, p1
    return out


def _wrap_angles(nu: np.ndarray) -> np.ndarray:
    """Wrap the AoD and AoA columns (``[..., 1:]``) of residuals to [-pi, pi), in place."""
    nu[..., 1:] = np.mod(nu[..., 1:] + np.pi, 2 * np.pi) - np.pi
    return nu


@dataclass(frozen=True)
class _JointProblem:
    """The likelihood refined by :func:`refine_joint`: BS pose ``bs`` (3,), the landmark paths'
    measurements ``zl`` (L, 3), the LoS path's ``zlos`` (3,) or None, and ``winv`` (3, 3) = W^-1."""

    bs: np.ndarray
    zl: np.ndarray
    zlos: np.ndarray | None
    winv: np.ndarray

    def evaluate(self, x: np.ndarray, lm: np.ndarray):
        """``(cost, [nu, ju, jl, nu0, j0])`` at UE state ``x`` (4,) and landmarks ``lm`` (L, 2): cost
        ``0.5 * sum nu^T W^-1 nu``, residuals ``nu`` (L, 3), Jacobians ``ju`` (L, 3, 4) / ``jl``
        (L, 3, 2), and the LoS path's ``nu0`` (3,) / ``j0`` (3, 4) (None without it); None where the
        model is undefined (a landmark on a device)."""
        winv = self.winv
        try:
            g, ju, jl = bistatic_model(self.bs, x, lm)
        except ValueError:
            return None
        nu = _wrap_angles(self.zl - g)
        cost = 0.5 * np.einsum("ni,ij,nj->", nu, winv, nu)
        out = [nu, ju, jl, None, None]
        if self.zlos is not None:
            try:
                g0, j0 = los_model(self.bs, x)
            except ValueError:
                return None
            nu0 = _wrap_angles(self.zlos - g0)
            cost += 0.5 * nu0 @ winv @ nu0
            out[3], out[4] = nu0, j0
        return float(cost), out


def _gauss_newton_direction(nu, ju, jl, nu0, j0, winv):
    """Gauss-Newton step ``(du (4,), dl (L, 2))`` of the block-arrow normal equations (Schur complement
    on the UE block; O(L)); None where a block is singular."""
    wju, wjl = winv @ ju, winv @ jl
    auu = np.einsum("nki,nkj->ij", ju, wju)
    bu = np.einsum("nki,nk->i", wju, nu)
    if j0 is not None:
        auu = auu + j0.T @ winv @ j0
        bu = bu + j0.T @ winv @ nu0
    aul = np.einsum("nki,nkj->nij", ju, wjl)              # (L, 4, 2)
    all_ = np.einsum("nki,nkj->nij", jl, wjl)             # (L, 2, 2)
    bl = np.einsum("nki,nk->ni", wjl, nu)                 # (L, 2)
    try:
        lin = np.linalg.inv(all_)
        k = aul @ lin                                     # (L, 4, 2)
        schur = auu - np.einsum("nij,nkj->ik", k, aul)
        du = np.linalg.solve(schur, bu - np.einsum("nij,nj->i", k, bl))
    except np.linalg.LinAlgError:
        return None
    dl = np.einsum("nij,nj->ni", lin, bl - np.einsum("nji,j->ni", aul, du))
    return du, dl


def _halve_until_lower(problem: _JointProblem, x, lm, du, dl, cost):
    """The first of the steps 1, 1/2, ..., 1/64 along ``(du, dl)`` that lowers the cost:
    ``(step, evaluation)``, or None when none does."""
    step = 1.0
    for _ in range(7):
        ev = problem.evaluate(x + step * du, lm + step * dl)
        if ev is not None and ev[0] < cost:
            return step, ev
        step *= 0.5
    return None


def refine_joint(z: np.ndarray, bs_pose: np.ndarray, state: np.ndarray, landmarks: np.ndarray,
                 landmark_paths: np.ndarray, channel_cov: np.ndarray, los_index: int = -1,
                 max_iterations: int = 10, tol: float = 1e-6) -> tuple[np.ndarray, np.ndarray, float]:
    """Joint maximum-likelihood refinement of the UE state and the landmarks (Gauss-Newton).

    The grid search fixes the UE heading to the grid (1 degree) and solves the landmarks one by one;
    this refines ``(x_UE, p_1..p_L)`` together on the (range, AoD, AoA) likelihood of the inlier paths
    (and the LoS path when ``los_index >= 0``), using the block-arrow structure of the normal equations
    (Schur complement on the UE block; O(L)). Steps that do not lower the cost are halved (up to 6
    times); the input is returned unchanged if nothing improves.

    Parameters
    ----------
    z : (N, 3) float
        All paths ``(range_m, aod_rad, aoa_rad)`` of the step.
    bs_pose : (3,) float
        BS x, y [m], heading [rad].
    state : (4,) float
        Initial UE x, y [m], heading [rad], clock [m].
    landmarks : (L, 2) float
        Initial incidence points [m] of paths ``landmark_paths``.
    landmark_paths : (L,) int
        Path index of each landmark.
    channel_cov : (3, 3) float
        W, covariance of (range [m], AoD [rad], AoA [rad]).
    los_index : int
        LoS path (-1: none).
    max_iterations : int
        Gauss-Newton iterations.
    tol : float
        Stop when the relative cost decrease is below this.

    Returns
    -------
    state : (4,) float64
    landmarks : (L, 2) float64
    cost : float
        Final ``0.5 * sum nu^T W^-1 nu``.
    """
    bs = np.asarray(bs_pose, dtype=np.float64)
    x = np.asarray(state, dtype=np.float64).copy()
    lm = np.asarray(landmarks, dtype=np.float64).reshape(-1, 2).copy()
    zl = np.asarray(z, dtype=np.float64)[np.asarray(landmark_paths, dtype=np.int64)]
    winv = np.linalg.inv(channel_cov)
    zlos = np.asarray(z, dtype=np.float64)[los_index] if los_index >= 0 else None
    problem = _JointProblem(bs, zl, zlos, winv)

    ev = problem.evaluate(x, lm)
    if ev is None or (len(lm) == 0 and zlos is None):
        return x, lm, float("nan") if ev is None else ev[0]
    cost, (nu, ju, jl, nu0, j0) = ev
    for _ in range(max_iterations):
        direction = _gauss_newton_direction(nu, ju, jl, nu0, j0, winv)
        if direction is None:
            break
        du, dl = direction
        accepted = _halve_until_lower(problem, x, lm, du, dl, cost)
        if accepted is None:
            break
        step, ev = accepted
        x, lm = x + step * du, lm + step * dl
        x[2] = np.mod(x[2] + np.pi, 2 * np.pi) - np.pi
        rel = (cost - ev[0]) / max(cost, 1e-300)
        cost, (nu, ju, jl, nu0, j0) = ev
        if rel < tol:
            break
    return x, lm, cost
