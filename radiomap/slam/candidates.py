"""Candidate generation of robust snapshot SLAM: the closed-form solve, RANSAC consensus and cost of
every (UE heading, minimal path subset) pair, vectorised (see :mod:`radiomap.slam.snapshot` for the
method and the SnapshotSLAM class that uses this).

Given the UE heading, every single-bounce path gives one linear equation on ``x = (p_UE, b)`` (two for
the LoS path); the normal equations of a subset are sums of per-(heading, path) terms, so the solve of
every candidate is one matrix product with a subset-selection matrix followed by a 3x3 adjugate solve.
The steps of :func:`snapshot_candidates`, each on the candidates that survived the previous one:

1. :func:`_path_terms`: per (heading, path) geometry and normal-equation terms;
2. :func:`_solve_minimal_subsets`: solve on each minimal subset, clock test ``b <= min tau`` first;
3. :func:`_subset_gamma_test`: ``gamma`` of the subset's own paths in [0, 1];
4. :func:`_consensus`: inliers (squared residual <= epsilon) of all paths, at least the subset size;
5. :func:`_refit_and_cost`: re-solve on the inliers, feasibility again, cost.

Where numba is installed (:mod:`radiomap.jit`) step 1 and steps 2-5 run as compiled kernels that take
each candidate through the same formulas and tests one at a time (stopping at its first failed test);
the numpy steps above are the fallback, and the tests compare the two (same survivors, inliers and
order; costs and states equal to rounding).
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ..jit import jit_enabled, njit

__all__ = ["snapshot_candidates", "check_snapshot_inputs", "path_subsets", "MAX_SNAPSHOT_CANDIDATES",
           "SnapshotLimitError"]

MAX_SNAPSHOT_CANDIDATES = 2_000_000
"""Largest number of (heading, minimal subset) candidates one step may give (``n_orientations x C(N, 4)``
for N NLoS paths: 360 headings allow up to 20 paths per step, about 0.3 GB and 1.3 s). Past it
:class:`SnapshotLimitError` says so; keep the strongest paths of each step or use fewer headings."""


class SnapshotLimitError(ValueError):
    """A step would give more snapshot candidates than :data:`MAX_SNAPSHOT_CANDIDATES`."""


@lru_cache(maxsize=64)
def path_subsets(n: int, k: int) -> np.ndarray:
    """All ``k``-subsets of ``range(n)`` in lexicographic order (MATLAB ``nchoosek`` order).

    Returns
    -------
    (M, k) int64
        Read-only (cached); ``M = 0`` when ``n < k``.
    """
    if n < k:
        return np.zeros((0, k), dtype=np.int64)
    if math.comb(n, k) > MAX_SNAPSHOT_CANDIDATES:
        raise SnapshotLimitError(f"{n} paths give C({n}, {k}) = {math.comb(n, k):.3g} path subsets; the limit is "
                                 f"{MAX_SNAPSHOT_CANDIDATES:.3g} candidates per step (MAX_SNAPSHOT_CANDIDATES): keep "
                                 "the strongest paths of each step")
    c = np.array(list(itertools.combinations(range(n), k)), dtype=np.int64)
    c.setflags(write=False)
    return c


def check_snapshot_inputs(z, power_db, bs_pose) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validate one step's paths: ``z`` (N, 3), ``power_db`` (N,), ``bs_pose`` (3,), all finite.

    Returns
    -------
    z : (N, 3) float64
        Rows ``(range_m, aod_rad, aoa_rad)``.
    power_db : (N,) float64
    bs_pose : (3,) float64
        BS x, y [m], heading [rad].

    Raises
    ------
    ValueError
        On a wrong shape or a non-finite value.
    """
    z = np.asarray(z, dtype=np.float64)
    if z.ndim != 2 or z.shape[1] != 3:
        raise ValueError(f"z must be (N, 3) rows (range_m, aod_rad, aoa_rad); got {z.shape}")
    p = np.asarray(power_db, dtype=np.float64)
    if p.shape != (z.shape[0],):
        raise ValueError(f"power_db must be ({z.shape[0]},); got {p.shape}")
    bs = np.asarray(bs_pose, dtype=np.float64)
    if bs.shape != (3,):
        raise ValueError(f"bs_pose must be (3,) (x, y, heading); got {bs.shape}")
    if not (np.all(np.isfinite(z)) and np.all(np.isfinite(p)) and np.all(np.isfinite(bs))):
        raise ValueError("z, power_db and bs_pose must be finite; got NaN/inf")
    return z, p, bs


def _solve3(a, rhs):
    """Solve symmetric 3x3 systems given as 6 unique entries (a00, a01, a02, a11, a12, a22) by adjugate.

    ``a``: (6, ...) and ``rhs``: (3, ...) arrays; returns (3, ...) (NaN/inf where singular).
    """
    c00, c01, c02, c11, c12, c22, det = _cofactors.py(a)  # the compiled kernels' formulas, on arrays
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / det
        b0, b1, b2 = rhs
        return np.stack([(c00 * b0 + c01 * b1 + c02 * b2) * inv, (c01 * b0 + c11 * b1 + c12 * b2) * inv,
                         (c02 * b0 + c12 * b1 + c22 * b2) * inv])


@dataclass(frozen=True)
class _PathTerms:
    """Per (heading, path) terms shared by the steps (G headings, N paths; world frame, metres).

    ``bs`` (3,) BS pose; ``tau`` (N,) ranges [m]; ``gain`` (N,) path weights scaled to max 1; ``vx, vy``
    (G, N) AoA unit vectors; ``ex, ey, e2`` (G, N) ``eta = u + v`` and ``|eta|^2`` (0 for the LoS path);
    ``ebx, eby`` (G, N) ``eta / |eta|``; ``ebv`` (G, N) ``eta_bar . v``; ``coef`` (9, G, N) the normal
    equation terms ``g H^T P H`` (6 unique entries) and ``g H^T P mu`` (3); ``gamma_free`` (G, N)
    paths exempt from the gamma test; ``tau_min`` the least range.
    """

    bs: np.ndarray
    tau: np.ndarray
    gain: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    ex: np.ndarray
    ey: np.ndarray
    e2: np.ndarray
    ebx: np.ndarray
    eby: np.ndarray
    ebv: np.ndarray
    coef: np.ndarray
    gamma_free: np.ndarray
    tau_min: float


def _path_terms(z, power_db, bs, theta, los_index, eta2_threshold) -> _PathTerms:
    """Step 1: geometry and normal-equation terms of every (heading, path) pair."""
    n = z.shape[0]
    tau, aod, aoa = z[:, 0], z[:, 1], z[:, 2]
    gain = 10.0 ** (power_db / 10.0)
    gain = gain / gain.max()  # scale-free cost (argmin unchanged); keeps the normal matrices well scaled
    if jit_enabled():
        arrays = _path_terms_kernel(tau, aod, aoa, gain, bs, theta, int(los_index), float(eta2_threshold))
        coef, ex, ey, e2, vx, vy, ebx, eby, ebv, gamma_free = arrays
        return _PathTerms(bs, tau, gain, vx, vy, ex, ey, e2, ebx, eby, ebv, coef.transpose(2, 0, 1), gamma_free,
                          tau.min())
    ux, uy = np.cos(aod + bs[2]), np.sin(aod + bs[2])                   # (N,)
    ang = aoa[None, :] + theta[:, None]
    vx, vy = np.cos(ang), np.sin(ang)                                   # (G, N)
    ex, ey = ux + vx, uy + vy
    e2 = ex * ex + ey * ey
    with np.errstate(divide="ignore", invalid="ignore"):
        en = np.sqrt(e2)
        ebx, eby = ex / en, ey / en
    if los_index >= 0:
        ebx[:, los_index] = 0.0
        eby[:, los_index] = 0.0
        ex[:, los_index] = 0.0
        ey[:, los_index] = 0.0
        e2[:, los_index] = 0.0
    ebv = ebx * vx + eby * vy
    mux, muy = bs[0] - tau * vx, bs[1] - tau * vy
    ebmu = ebx * mux + eby * muy
    pmx, pmy = mux - ebx * ebmu, muy - eby * ebmu                       # P mu
    pvx, pvy = vx - ebx * ebv, vy - eby * ebv                           # P v
    # normal-equation terms per heading and path: A = g H^T P H (6 unique), b = g H^T P mu
    coef = np.stack([1.0 - ebx * ebx, -ebx * eby, -pvx, 1.0 - eby * eby, -pvy, 1.0 - ebv * ebv,
                     pmx, pmy, -(vx * pmx + vy * pmy)]) * gain           # (9, G, N)
    # LoS-like exception of the feasibility test (shortest path with small |eta|^2) and the LoS path
    i_short = int(np.argmin(tau))
    gamma_free = np.zeros((theta.size, n), bool)
    gamma_free[:, i_short] = e2[:, i_short] < eta2_threshold
    if los_index >= 0:
        gamma_free[:, los_index] = True
    tau_min = tau.min()
    return _PathTerms(bs, tau, gain, vx, vy, ex, ey, e2, ebx, eby, ebv, coef, gamma_free, tau_min)


@njit
def _path_terms_kernel(tau, aod, aoa, gain, bs, theta, los_index, eta2_threshold):
    """numba twin of :func:`_path_terms`' (G, N) arrays, same formulas:
    ``(coef, ex, ey, e2, vx, vy, ebx, eby, ebv, gamma_free)`` with ``coef`` laid out (G, N, 9)."""
    g_n, n = theta.size, tau.size
    coef = np.empty((g_n, n, 9))  # heading, path, term: the kernel reads a path's 9 terms together
    ex, ey, e2 = np.empty((g_n, n)), np.empty((g_n, n)), np.empty((g_n, n))
    vx, vy = np.empty((g_n, n)), np.empty((g_n, n))
    ebx, eby, ebv = np.empty((g_n, n)), np.empty((g_n, n)), np.empty((g_n, n))
    free = np.zeros((g_n, n), np.bool_)
    i_short = np.argmin(tau)
    for i in range(n):
        ux, uy = np.cos(aod[i] + bs[2]), np.sin(aod[i] + bs[2])
        for g in range(g_n):
            ang = aoa[i] + theta[g]
            cx, cy = np.cos(ang), np.sin(ang)
            x, y = ux + cx, uy + cy
            q = x * x + y * y
            en = np.sqrt(q)
            bx, by = x / en, y / en
            if i == los_index:
                bx = by = x = y = q = 0.0
            bv = bx * cx + by * cy
            mux, muy = bs[0] - tau[i] * cx, bs[1] - tau[i] * cy
            bmu = bx * mux + by * muy
            pmx, pmy = mux - bx * bmu, muy - by * bmu
            w = gain[i]
            coef[g, i, 0] = (1.0 - bx * bx) * w
            coef[g, i, 1] = (-bx * by) * w
            coef[g, i, 2] = -(cx - bx * bv) * w
            coef[g, i, 3] = (1.0 - by * by) * w
            coef[g, i, 4] = -(cy - by * bv) * w
            coef[g, i, 5] = (1.0 - bv * bv) * w
            coef[g, i, 6] = pmx * w
            coef[g, i, 7] = pmy * w
            coef[g, i, 8] = -(cx * pmx + cy * pmy) * w
            ex[g, i], ey[g, i], e2[g, i], vx[g, i], vy[g, i] = x, y, q, cx, cy
            ebx[g, i], eby[g, i], ebv[g, i] = bx, by, bv
            free[g, i] = (i == i_short and q < eta2_threshold) or i == los_index
    return coef, ex, ey, e2, vx, vy, ebx, eby, ebv, free


def _solve_minimal_subsets(t: _PathTerms, subsets):
    """Step 2: solve every (heading, subset); keep ``b <= min tau`` (tested on b alone first) and finite.

    Returns ``(gg, mm, px, py, b)``, each (F,): heading index, subset index, UE x, y [m] and clock [m]
    of the survivors; None when no candidate passes the clock test.
    """
    n = t.tau.size
    g_n, m_n = t.coef.shape[1], subsets.shape[0]
    sel = np.zeros((n, m_n))
    sel[subsets, np.arange(m_n)[:, None]] = 1.0
    sums = (t.coef.reshape(9 * g_n, n) @ sel).reshape(9, g_n * m_n)    # (9, G*M)
    a00, a01, a02, a11, a12, a22, r0, r1, r2 = sums
    c02 = a01 * a12 - a02 * a11
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    det = a00 * c00 + a01 * c01 + a02 * c02
    with np.errstate(divide="ignore", invalid="ignore"):
        b = (c02 * r0 + c12 * r1 + c22 * r2) / det
    idx = np.flatnonzero(b <= t.tau_min)                                # NaN compares False
    if idx.size == 0:
        return None
    b = b[idx]
    c00, c01, c02, c11, c12, detf = c00[idx], c01[idx], c02[idx], (a00 * a22 - a02 * a02)[idx], c12[idx], det[idx]
    r0, r1, r2 = r0[idx], r1[idx], r2[idx]
    with np.errstate(divide="ignore", invalid="ignore"):
        px = (c00 * r0 + c01 * r1 + c02 * r2) / detf
        py = (c01 * r0 + c11 * r1 + c12 * r2) / detf
    gg, mm = np.divmod(idx, m_n)
    ok = np.isfinite(px) & np.isfinite(py)
    return gg[ok], mm[ok], px[ok], py[ok], b[ok]


def _subset_gamma_test(t: _PathTerms, subsets, n_min, gg, mm, px, py, b):
    """Step 3: keep the candidates whose subset paths all have ``gamma`` in [0, 1] (or are exempt).

    ``gamma = eta . (q + s v) / (s |eta|^2)`` with ``s = tau - b >= 0``, tested one subset position at a
    time on the surviving candidates (no division: ``0 <= num <= s |eta|^2``), for the ``n_min`` subset
    positions. Returns the survivors' ``(gg, mm, px, py, b)``.
    """
    n = t.tau.size
    ex, ey, e2 = t.ex, t.ey, t.e2
    exf, eyf, evf, e2f = ex.ravel(), ey.ravel(), (ex * t.vx + ey * t.vy).ravel(), e2.ravel()
    freef = t.gamma_free.ravel()
    bs, tau = t.bs, t.tau
    for j in range(n_min):
        col = subsets[mm, j]
        fi = gg * n + col
        s = tau[col] - b
        num = exf[fi] * (px - bs[0]) + eyf[fi] * (py - bs[1]) + s * evf[fi]
        ok = ((num >= 0.0) & (num <= s * e2f[fi])) | freef[fi]
        gg, mm, px, py, b = gg[ok], mm[ok], px[ok], py[ok], b[ok]
    return gg, mm, px, py, b


def _residuals(t: _PathTerms, px, py, b, g):
    """Squared residuals ``nu^2`` (F, N) of all paths for candidates (F,) at headings ``g``; also
    ``s = tau - b`` (F, N) and ``q = p_UE - p_BS`` as ``qx, qy`` (F,)."""
    bs, tau = t.bs, t.tau
    qx, qy = px - bs[0], py - bs[1]
    s = tau[None, :] - b[:, None]                                       # (F, N)
    vxg, vyg, ebxg, ebyg = t.vx[g], t.vy[g], t.ebx[g], t.eby[g]
    qv = qx[:, None] * vxg + qy[:, None] * vyg
    ebr = ebxg * qx[:, None] + ebyg * qy[:, None] + s * t.ebv[g]
    r2 = (qx * qx + qy * qy)[:, None] + 2.0 * s * qv + s * s
    return np.maximum(r2 - ebr * ebr, 0.0), s, qx, qy  # a squared norm (no rounding below 0)


def _consensus(t: _PathTerms, gg, mm, px, py, b, epsilon, n_min):
    """Step 4: inliers (F, N) of every candidate; keep those with at least ``n_min``.

    Returns the survivors' ``(gg, mm, inliers)``.
    """
    nu2, _, _, _ = _residuals(t, px, py, b, gg)
    inl = ~(nu2 > epsilon)
    keep = inl.sum(axis=1) >= n_min
    return gg[keep], mm[keep], inl[keep]


def _refit_and_cost(t: _PathTerms, gg, mm, inl, epsilon) -> dict[str, np.ndarray]:
    """Step 5: re-solve on the consensus sets, test feasibility again, cost; keep the finite costs."""
    coef, ex, ey, e2, vx, vy = t.coef, t.ex, t.ey, t.e2, t.vx, t.vy
    sums2 = np.einsum("kfn,fn->kf", coef[:, gg, :], inl.astype(np.float64))
    px2, py2, b2 = _solve3(sums2[:6], sums2[6:])
    nu2, s, qx, qy = _residuals(t, px2, py2, b2, gg)
    with np.errstate(divide="ignore", invalid="ignore"):
        gam = (ex[gg] * (qx[:, None] + s * vx[gg]) + ey[gg] * (qy[:, None] + s * vy[gg])) / (s * e2[gg])
    ok_g = ((gam >= 0.0) & (gam <= 1.0)) | t.gamma_free[gg] | ~inl
    feas = (b2 <= t.tau_min) & np.all(ok_g, axis=1) & np.isfinite(b2)
    cost = np.where(inl, nu2, epsilon) @ t.gain
    cost = np.where(feas & np.isfinite(cost), cost, np.inf)
    keep = np.isfinite(cost)
    return {"g": gg[keep], "m": mm[keep], "cost": cost[keep],
            "x": np.column_stack([px2, py2, b2])[keep], "inliers": inl[keep]}


@njit
def _cofactors(a):
    """Cofactors ``(c00, c01, c02, c11, c12, c22)`` and determinant of the symmetric 3 x 3 matrix held as
    ``a[:6] = (a00, a01, a02, a11, a12, a22)`` (as :func:`_solve3`)."""
    a00, a01, a02, a11, a12, a22 = a[0], a[1], a[2], a[3], a[4], a[5]
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    return c00, c01, c02, c11, c12, c22, a00 * c00 + a01 * c01 + a02 * c02


@njit
def _residual2(qx, qy, s, vx, vy, ebx, eby, ebv):
    """One path's squared residual ``nu^2`` (as :func:`_residuals`) for ``q = (qx, qy)`` and ``s = tau - b``."""
    qv = qx * vx + qy * vy
    ebr = ebx * qx + eby * qy + s * ebv
    return max((qx * qx + qy * qy) + 2.0 * s * qv + s * s - ebr * ebr, 0.0)


@njit
def _candidates_kernel(coef, ex, ey, e2, vx, vy, ebx, eby, ebv, free, tau, gain, bs, tau_min, subsets, epsilon):
    """numba twin of steps 2-5 (:func:`_solve_minimal_subsets` to :func:`_refit_and_cost`) candidate by
    candidate, with the same formulas and tests; survivors in (heading, subset) order as numpy's. ``coef``
    is laid out (G, N, 9).

    Returns ``(count, g, m, cost, x, inliers)``: the first ``count`` rows hold the survivors.
    """
    g_n, n = ex.shape
    m_n, k_n = subsets.shape
    cap = g_n * m_n
    out_g = np.empty(cap, np.int64)
    out_m = np.empty(cap, np.int64)
    out_c = np.empty(cap)
    out_x = np.empty((cap, 3))
    out_i = np.zeros((cap, n), np.bool_)
    inl = np.zeros(n, np.bool_)
    a = np.empty(9)
    f = 0
    for g in range(g_n):
        for m in range(m_n):
            a[:] = 0.0
            for j in range(k_n):  # step 2: the minimal subset's normal equations
                p = subsets[m, j]
                for q in range(9):
                    a[q] += coef[g, p, q]
            c00, c01, c02, c11, c12, c22, det = _cofactors(a)
            b = (c02 * a[6] + c12 * a[7] + c22 * a[8]) / det
            if not b <= tau_min:
                continue
            px = (c00 * a[6] + c01 * a[7] + c02 * a[8]) / det
            py = (c01 * a[6] + c11 * a[7] + c12 * a[8]) / det
            if not (np.isfinite(px) and np.isfinite(py)):
                continue
            ok = True
            for j in range(k_n):  # step 3: gamma of the subset's paths
                p = subsets[m, j]
                sp = tau[p] - b
                num = ex[g, p] * (px - bs[0]) + ey[g, p] * (py - bs[1]) + sp * (ex[g, p] * vx[g, p] + ey[g, p] * vy[g, p])
                if not (((num >= 0.0) and (num <= sp * e2[g, p])) or free[g, p]):
                    ok = False
                    break
            if not ok:
                continue
            qx, qy = px - bs[0], py - bs[1]
            count = 0
            for i in range(n):  # step 4: consensus
                inl[i] = not (_residual2(qx, qy, tau[i] - b, vx[g, i], vy[g, i], ebx[g, i], eby[g, i], ebv[g, i]) > epsilon)
                count += inl[i]
            if count < k_n:
                continue
            a[:] = 0.0
            for i in range(n):  # step 5: refit on the inliers, feasibility, cost
                if inl[i]:
                    for q in range(9):
                        a[q] += coef[g, i, q]
            c00, c01, c02, c11, c12, c22, det = _cofactors(a)
            inv = 1.0 / det
            px2 = (c00 * a[6] + c01 * a[7] + c02 * a[8]) * inv
            py2 = (c01 * a[6] + c11 * a[7] + c12 * a[8]) * inv
            b2 = (c02 * a[6] + c12 * a[7] + c22 * a[8]) * inv
            if not (b2 <= tau_min and np.isfinite(b2)):
                continue
            qx, qy = px2 - bs[0], py2 - bs[1]
            cost = 0.0
            for i in range(n):
                sp = tau[i] - b2
                if inl[i]:
                    nu2 = _residual2(qx, qy, sp, vx[g, i], vy[g, i], ebx[g, i], eby[g, i], ebv[g, i])
                    gam = (ex[g, i] * (qx + sp * vx[g, i]) + ey[g, i] * (qy + sp * vy[g, i])) / (sp * e2[g, i])
                    if not (((gam >= 0.0) and (gam <= 1.0)) or free[g, i]):
                        ok = False
                        break
                    cost += nu2 * gain[i]
                else:
                    cost += epsilon * gain[i]
            if not (ok and np.isfinite(cost)):
                continue
            out_g[f], out_m[f], out_c[f] = g, m, cost
            out_x[f, 0], out_x[f, 1], out_x[f, 2] = px2, py2, b2
            out_i[f] = inl
            f += 1
    return f, out_g, out_m, out_c, out_x, out_i


def snapshot_candidates(z: np.ndarray, power_db: np.ndarray, bs_pose: np.ndarray, theta: np.ndarray,
                        subsets: np.ndarray, los_index: int = -1, epsilon: float = 0.1,
                        eta2_threshold: float = 0.1, _checked: bool = False) -> dict[str, np.ndarray]:
    """Consensus, refit and cost of every (heading, subset) candidate, vectorised.

    Parameters
    ----------
    z : (N, 3) float
        Paths ``(range_m, aod_rad, aoa_rad)``: range includes the clock bias, AoD in the BS frame,
        AoA in the UE frame.
    power_db : (N,) float
        Path powers [dB] (weights ``10^(power / 10)``).
    bs_pose : (3,) float
        BS x, y [m], heading [rad].
    theta : (G,) float
        UE headings [rad] to try.
    subsets : (M, n) int
        Minimal path subsets (n = 4 NLoS; n = 2 with ``los_index`` in every subset for LoS).
    los_index : int
        Path treated as LoS (two equations, no gamma test), -1 for none.
    epsilon, eta2_threshold : float
        See :class:`~radiomap.slam.snapshot.SnapshotConfig`.
    _checked : bool
        Inputs already validated by :func:`check_snapshot_inputs` (skips it).

    Returns
    -------
    dict
        ``g`` (F,) heading index and ``m`` (F,) subset index of the candidates that survived to a
        cost, ``cost`` (F,), ``x`` (F, 3) (x, y, clock [m]) and ``inliers`` (F, N) bool.
    """
    z, power_db, bs = (z, power_db, bs_pose) if _checked else check_snapshot_inputs(z, power_db, bs_pose)
    theta = np.atleast_1d(np.asarray(theta, dtype=np.float64))
    subsets = np.asarray(subsets, dtype=np.int64)
    n = z.shape[0]
    n_min = subsets.shape[1] if subsets.ndim == 2 else 0
    empty = {"g": np.zeros(0, np.int64), "m": np.zeros(0, np.int64), "cost": np.zeros(0),
             "x": np.zeros((0, 3)), "inliers": np.zeros((0, n), bool)}
    if n == 0 or subsets.size == 0 or theta.size == 0:
        return empty
    if theta.size * len(subsets) > MAX_SNAPSHOT_CANDIDATES:
        raise SnapshotLimitError(f"{n} paths and {theta.size} headings give {theta.size} x {len(subsets)} = "
                                 f"{theta.size * len(subsets):.3g} candidates; the limit is "
                                 f"{MAX_SNAPSHOT_CANDIDATES:.3g} per step (MAX_SNAPSHOT_CANDIDATES): keep the "
                                 "strongest paths of each step or use fewer headings (n_orientations)")
    terms = _path_terms(z, power_db, bs, theta, los_index, eta2_threshold)
    if jit_enabled():
        t = terms
        f, g, m, cost, x, inl = _candidates_kernel(np.ascontiguousarray(t.coef.transpose(1, 2, 0)), t.ex, t.ey, t.e2, t.vx, t.vy, t.ebx, t.eby, t.ebv,
                                                   t.gamma_free, t.tau, t.gain, t.bs, float(t.tau_min), subsets,
                                                   float(epsilon))
        return {"g": g[:f].copy(), "m": m[:f].copy(), "cost": cost[:f].copy(), "x": x[:f].copy(),
                "inliers": inl[:f].copy()}
    solved = _solve_minimal_subsets(terms, subsets)
    if solved is None:
        return empty
    gg, mm, px, py, b = _subset_gamma_test(terms, subsets, n_min, *solved)
    if gg.size == 0:
        return empty
    gg, mm, inl = _consensus(terms, gg, mm, px, py, b, epsilon, n_min)
    if gg.size == 0:
        return empty
    return _refit_and_cost(terms, gg, mm, inl, epsilon)
