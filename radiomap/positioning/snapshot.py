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

Everything is vectorised over headings, subsets and paths with numpy (no Python loop over candidates).
"""
from __future__ import annotations

import contextlib
import itertools
import logging
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..bounds.bistatic import default_channel_cov
from ..config import register_config
from ..paths import SPEED_OF_LIGHT

__all__ = ["SnapshotConfig", "SnapshotSLAM", "SnapshotResult", "snapshot_candidates", "estimate_landmarks",
           "los_pathloss_test", "refine_joint", "blas_threads", "SPEED_OF_LIGHT"]

log = logging.getLogger(__name__)


@contextlib.contextmanager
def blas_threads(n: int = 1):
    """Temporarily set the thread count of numpy's bundled OpenBLAS (best effort; no-op if not found).

    The per-step matrix products of snapshot SLAM are small; on a loaded machine a multi-threaded
    OpenBLAS spends more time waking its threads than computing (10x slower measured on 2 shared
    cores). Pipelines and benchmarks wrap their loops in ``with blas_threads(1):``.
    """
    lib = _openblas()
    if lib is None:
        yield
        return
    old = int(lib[0]())
    lib[1](int(n))
    try:
        yield
    finally:
        lib[1](old)


@lru_cache(maxsize=1)
def _openblas():
    import ctypes
    import glob
    import os

    libdir = os.path.join(os.path.dirname(np.__file__), os.pardir, "numpy.libs")
    for path in glob.glob(os.path.join(libdir, "*openblas*.so*")):
        try:
            so = ctypes.CDLL(path)
        except OSError:
            continue
        for suffix in ("64_", "_64_", ""):
            get = getattr(so, f"scipy_openblas_get_num_threads{suffix}", None) or \
                getattr(so, f"openblas_get_num_threads{suffix}", None)
            put = getattr(so, f"scipy_openblas_set_num_threads{suffix}", None) or \
                getattr(so, f"openblas_set_num_threads{suffix}", None)
            if get is not None and put is not None:
                get.restype = ctypes.c_int
                put.argtypes = [ctypes.c_int]
                return get, put
    return None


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
        from ..io import save_npz

        return save_npz(path, "snapshot_result", {
            "state": self.state, "cost": np.float64(self.cost), "inliers": self.inliers, "los": np.bool_(self.los),
            "landmarks": self.landmarks, "landmark_paths": self.landmark_paths, "theta": self.theta,
            "theta_cost": self.theta_cost, "theta_state": self.theta_state, "theta_inliers": self.theta_inliers,
            "los_index": np.int64(self.los_index)})


@lru_cache(maxsize=64)
def _combos(n: int, k: int) -> np.ndarray:
    """(M, k) int64 subsets of range(n) in lexicographic order (MATLAB ``nchoosek`` order)."""
    if n < k:
        return np.zeros((0, k), dtype=np.int64)
    c = np.array(list(itertools.combinations(range(n), k)), dtype=np.int64)
    c.setflags(write=False)
    return c


def _check_inputs(z, power_db, bs_pose):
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
    a00, a01, a02, a11, a12, a22 = a
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    det = a00 * c00 + a01 * c01 + a02 * c02
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / det
        b0, b1, b2 = rhs
        return np.stack([(c00 * b0 + c01 * b1 + c02 * b2) * inv, (c01 * b0 + c11 * b1 + c12 * b2) * inv,
                         (c02 * b0 + c12 * b1 + c22 * b2) * inv])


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
        See :class:`SnapshotConfig`.

    Returns
    -------
    dict
        ``g`` (F,) heading index and ``m`` (F,) subset index of the candidates that survived to a
        cost, ``cost`` (F,), ``x`` (F, 3) (x, y, clock [m]) and ``inliers`` (F, N) bool.
    """
    z, power_db, bs = (z, power_db, bs_pose) if _checked else _check_inputs(z, power_db, bs_pose)
    theta = np.atleast_1d(np.asarray(theta, dtype=np.float64))
    subsets = np.asarray(subsets, dtype=np.int64)
    n = z.shape[0]
    n_min = subsets.shape[1] if subsets.ndim == 2 else 0
    empty = {"g": np.zeros(0, np.int64), "m": np.zeros(0, np.int64), "cost": np.zeros(0),
             "x": np.zeros((0, 3)), "inliers": np.zeros((0, n), bool)}
    if n == 0 or subsets.size == 0 or theta.size == 0:
        return empty
    tau, aod, aoa = z[:, 0], z[:, 1], z[:, 2]
    gain = 10.0 ** (power_db / 10.0)
    gain = gain / gain.max()  # scale-free cost (argmin unchanged); keeps the normal matrices well scaled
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

    # ---- stage 1: solve on each minimal subset; the clock test (b <= min tau) first, on b alone
    g_n, m_n = theta.size, subsets.shape[0]
    sel = np.zeros((n, m_n))
    sel[subsets, np.arange(m_n)[:, None]] = 1.0
    sums = (coef.reshape(9 * g_n, n) @ sel).reshape(9, g_n * m_n)      # (9, G*M)
    a00, a01, a02, a11, a12, a22, r0, r1, r2 = sums
    c02 = a01 * a12 - a02 * a11
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    det = a00 * c00 + a01 * c01 + a02 * c02
    with np.errstate(divide="ignore", invalid="ignore"):
        b = (c02 * r0 + c12 * r1 + c22 * r2) / det
    idx = np.flatnonzero(b <= tau_min)                                  # NaN compares False
    if idx.size == 0:
        return empty
    b = b[idx]
    c00, c01, c02, c11, c12, detf = c00[idx], c01[idx], c02[idx], (a00 * a22 - a02 * a02)[idx], c12[idx], det[idx]
    r0, r1, r2 = r0[idx], r1[idx], r2[idx]
    with np.errstate(divide="ignore", invalid="ignore"):
        px = (c00 * r0 + c01 * r1 + c02 * r2) / detf
        py = (c01 * r0 + c11 * r1 + c12 * r2) / detf
    gg, mm = np.divmod(idx, m_n)
    # gamma of the subset's paths, 0 <= eta . (q + s v) / (s |eta|^2) <= 1 with s = tau - b >= 0, tested
    # one subset position at a time on the surviving candidates (no division: 0 <= num <= s |eta|^2)
    ok = np.isfinite(px) & np.isfinite(py)
    gg, mm, px, py, b = gg[ok], mm[ok], px[ok], py[ok], b[ok]
    exf, eyf, evf, e2f, freef = ex.ravel(), ey.ravel(), (ex * vx + ey * vy).ravel(), e2.ravel(), gamma_free.ravel()
    for j in range(n_min):
        col = subsets[mm, j]
        fi = gg * n + col
        s = tau[col] - b
        num = exf[fi] * (px - bs[0]) + eyf[fi] * (py - bs[1]) + s * evf[fi]
        ok = ((num >= 0.0) & (num <= s * e2f[fi])) | freef[fi]
        gg, mm, px, py, b = gg[ok], mm[ok], px[ok], py[ok], b[ok]
    if gg.size == 0:
        return empty

    # ---- consensus: residuals of all paths for the feasible candidates
    def residuals(px, py, b, g):
        qx, qy = px - bs[0], py - bs[1]
        s = tau[None, :] - b[:, None]                                   # (F, N)
        vxg, vyg, ebxg, ebyg = vx[g], vy[g], ebx[g], eby[g]
        qv = qx[:, None] * vxg + qy[:, None] * vyg
        ebr = ebxg * qx[:, None] + ebyg * qy[:, None] + s * ebv[g]
        r2 = (qx * qx + qy * qy)[:, None] + 2.0 * s * qv + s * s
        return np.maximum(r2 - ebr * ebr, 0.0), s, qx, qy  # a squared norm (no rounding below 0)

    nu2, _, _, _ = residuals(px, py, b, gg)
    inl = ~(nu2 > epsilon)
    keep = inl.sum(axis=1) >= n_min
    gg, mm, inl = gg[keep], mm[keep], inl[keep]
    if gg.size == 0:
        return empty

    # ---- refit on the consensus set
    sums2 = np.einsum("kfn,fn->kf", coef[:, gg, :], inl.astype(np.float64))
    px2, py2, b2 = _solve3(sums2[:6], sums2[6:])
    nu2, s, qx, qy = residuals(px2, py2, b2, gg)
    with np.errstate(divide="ignore", invalid="ignore"):
        gam = (ex[gg] * (qx[:, None] + s * vx[gg]) + ey[gg] * (qy[:, None] + s * vy[gg])) / (s * e2[gg])
    ok_g = ((gam >= 0.0) & (gam <= 1.0)) | gamma_free[gg] | ~inl
    feas = (b2 <= tau_min) & np.all(ok_g, axis=1) & np.isfinite(b2)
    cost = np.where(inl, nu2, epsilon) @ gain
    cost = np.where(feas & np.isfinite(cost), cost, np.inf)
    keep = np.isfinite(cost)
    return {"g": gg[keep], "m": mm[keep], "cost": cost[keep],
            "x": np.column_stack([px2, py2, b2])[keep], "inliers": inl[keep]}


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
    eta2_threshold, max_iterations, convergence_threshold : see :class:`SnapshotConfig`.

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
    from ..bounds.bistatic import bistatic_model, los_model

    bs = np.asarray(bs_pose, dtype=np.float64)
    x = np.asarray(state, dtype=np.float64).copy()
    lm = np.asarray(landmarks, dtype=np.float64).reshape(-1, 2).copy()
    zl = np.asarray(z, dtype=np.float64)[np.asarray(landmark_paths, dtype=np.int64)]
    winv = np.linalg.inv(channel_cov)
    zlos = np.asarray(z, dtype=np.float64)[los_index] if los_index >= 0 else None

    def wrap(nu):
        nu[..., 1:] = np.mod(nu[..., 1:] + np.pi, 2 * np.pi) - np.pi
        return nu

    def evaluate(x, lm):
        try:
            g, ju, jl = bistatic_model(bs, x, lm)
        except ValueError:
            return None
        nu = wrap(zl - g)
        cost = 0.5 * np.einsum("ni,ij,nj->", nu, winv, nu)
        out = [nu, ju, jl, None, None]
        if zlos is not None:
            try:
                g0, j0 = los_model(bs, x)
            except ValueError:
                return None
            nu0 = wrap(zlos - g0)
            cost += 0.5 * nu0 @ winv @ nu0
            out[3], out[4] = nu0, j0
        return float(cost), out

    ev = evaluate(x, lm)
    if ev is None or (len(lm) == 0 and zlos is None):
        return x, lm, float("nan") if ev is None else ev[0]
    cost, (nu, ju, jl, nu0, j0) = ev
    for _ in range(max_iterations):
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
            break
        dl = np.einsum("nij,nj->ni", lin, bl - np.einsum("nji,j->ni", aul, du))
        step = 1.0
        for _ in range(7):
            ev = evaluate(x + step * du, lm + step * dl)
            if ev is not None and ev[0] < cost:
                break
            step *= 0.5
        else:
            break
        x, lm = x + step * du, lm + step * dl
        x[2] = np.mod(x[2] + np.pi, 2 * np.pi) - np.pi
        rel = (cost - ev[0]) / max(cost, 1e-300)
        cost, (nu, ju, jl, nu0, j0) = ev
        if rel < tol:
            break
    return x, lm, cost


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
        import time

        cfg = self.cfg
        z, power_db, bs = (z, power_db, bs_pose) if _checked else _check_inputs(z, power_db, bs_pose)
        n = z.shape[0]
        t0 = time.perf_counter()
        if los:
            li = int(np.argmin(z[:, 0])) if n else -1
            theta = np.array([np.mod(z[li, 1] + bs[2] + np.pi - z[li, 2] + np.pi, 2 * np.pi) - np.pi]) if n else \
                np.zeros(1)
            others = np.array([j for j in range(n) if j != li], dtype=np.int64)
            subsets = np.column_stack([np.full(others.size, li), others]) if n >= 2 else np.zeros((0, 2), np.int64)
        else:
            li = -1
            theta = self.theta_grid
            subsets = _combos(n, 4)
        cand = snapshot_candidates(z, power_db, bs, theta, subsets, li, cfg.inlier_threshold_m2,
                                   cfg.eta2_threshold, _checked=True)
        g_n = theta.size
        theta_cost = np.full(g_n, np.inf)
        theta_state = np.full((g_n, 4), np.nan)
        theta_inl = np.zeros((g_n, n), bool)
        if cand["g"].size:
            # least cost per heading; ties resolved to the first subset (lexicographic), as the original
            order = np.lexsort((cand["m"], cand["cost"], cand["g"]))
            g_sorted = cand["g"][order]
            first = order[np.r_[True, g_sorted[1:] != g_sorted[:-1]]]
            gs = cand["g"][first]
            theta_cost[gs] = cand["cost"][first]
            theta_state[gs] = np.column_stack([cand["x"][first, :2], theta[gs], cand["x"][first, 2]])
            theta_inl[gs] = cand["inliers"][first]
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
        import time

        z, power_db, bs = _check_inputs(z, power_db, bs_pose)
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
