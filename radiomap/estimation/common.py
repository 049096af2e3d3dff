"""Shared pieces of the channel-parameter estimators: the result type, input checks, 1-D tone searches,
least-squares gains with Kronecker structure, noise-floor estimate and the detection threshold.

Model (pilot-based paper, eq. (2)), the tensor laid out (N_z, N_x, S):
``Y[n_z, n_x, s] = sum_t rho_t exp(j 2 pi nu_z,t n_z) exp(j 2 pi nu_x,t n_x) exp(-j 2 pi s df tau_t) + N``
with the spatial frequencies ``nu_z = d_z sin(el)``, ``nu_x = d_x cos(el) sin(az)`` (spacings in
wavelengths, angles in the array frame, see :mod:`radiomap.channel.arrays`) and ``df`` the spacing of the
subcarriers in Y. Delays are returned in ``[0, 1/df)``, azimuths in [-pi/2, pi/2] (a y-z array
cannot tell front from back), elevations in [-pi/2, pi/2].

Detection rule (both estimators): a path is kept when its Wald statistic
``|rho_t|^2 / (sigma^2 [(B^H B)^-1]_tt)`` (B the matrix of the paths' noiseless responses) exceeds
``eta = ln(N_z N_x S / pfa)``: under noise only the statistic of the best of about ``N_z N_x S``
resolution cells exceeds eta with probability about ``pfa``. ``sigma^2`` is the known noise variance
or, when not given, ``median |F|^2 / ln 2`` over the cells of the unitary 3-D DFT F of Y (paths
occupy few cells, noise cells are exponential with median ``sigma^2 ln 2``).
"""
from __future__ import annotations

import os
import math
from functools import lru_cache
from dataclasses import dataclass, field

import numpy as np

from ..channel.arrays import Array, array_from_dict
from ..constants import SPEED_OF_LIGHT
from ..io import load_npz, save_npz
from ..jit import jit_enabled, njit

__all__ = ["PathEstimates", "check_tensor", "prepare_link", "tone_refine", "tone_grid", "gains_ls", "response_matrix",
           "steering_factors", "synthesize", "noise_floor", "detection_threshold", "nu_to_angles", "angles_to_nu",
           "smoothing_for", "max_identifiable_paths", "SPEED_OF_LIGHT"]

FORMAT = "radiomap.path_estimates"


@dataclass
class PathEstimates:
    """Estimated paths, sorted by decreasing power (within each link when several are concatenated).

    Attributes
    ----------
    delay_s : (K,) float64
        Delay [s] in [0, 1/df).
    azimuth, elevation : (K,) float64
        Angles [rad] in the ARRAY frame of the receiving array (the device frame when the array is not
        turned inside its device).
    gain : (K,) complex128
        Path amplitude (least squares).
    bs, ue : (K,) int64
        Link of each path (-1 when unknown).
    noise_var : float
        Noise variance used for the detection (per tensor entry).
    """

    delay_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    azimuth: np.ndarray = field(default_factory=lambda: np.zeros(0))
    elevation: np.ndarray = field(default_factory=lambda: np.zeros(0))
    gain: np.ndarray = field(default_factory=lambda: np.zeros(0, complex))
    bs: np.ndarray | None = None
    ue: np.ndarray | None = None
    noise_var: float = float("nan")

    def __post_init__(self) -> None:
        self.delay_s = np.asarray(self.delay_s, dtype=np.float64).reshape(-1)
        n = len(self.delay_s)
        self.azimuth = np.asarray(self.azimuth, dtype=np.float64).reshape(-1)
        self.elevation = np.asarray(self.elevation, dtype=np.float64).reshape(-1)
        self.gain = np.asarray(self.gain, dtype=np.complex128).reshape(-1)
        self.bs = np.full(n, -1, np.int64) if self.bs is None else np.asarray(self.bs, dtype=np.int64).reshape(-1)
        self.ue = np.full(n, -1, np.int64) if self.ue is None else np.asarray(self.ue, dtype=np.int64).reshape(-1)
        for name in ("azimuth", "elevation", "gain", "bs", "ue"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"PathEstimates.{name} must have {n} entries like delay_s; got {len(getattr(self, name))}")
        self.noise_var = float(self.noise_var)

    def __len__(self) -> int:
        return int(len(self.delay_s))

    @property
    def power_db(self) -> np.ndarray:
        """(K,) 20 log10 |gain| [dB]."""
        with np.errstate(divide="ignore"):
            return 20.0 * np.log10(np.abs(self.gain))

    @property
    def range_m(self) -> np.ndarray:
        """(K,) c * delay [m]."""
        return self.delay_s * SPEED_OF_LIGHT

    def select(self, idx) -> "PathEstimates":
        return PathEstimates(self.delay_s[idx], self.azimuth[idx], self.elevation[idx], self.gain[idx], self.bs[idx],
                             self.ue[idx], self.noise_var)

    def sorted(self) -> "PathEstimates":
        """Sorted by (bs, ue, decreasing power)."""
        return self.select(np.lexsort((-np.abs(self.gain), self.ue, self.bs)))

    def link(self, bs: int, ue: int) -> "PathEstimates":
        """The paths of one link."""
        return self.select(np.flatnonzero((self.bs == bs) & (self.ue == ue)))

    def with_link(self, bs: int, ue: int) -> "PathEstimates":
        n = len(self)
        return PathEstimates(self.delay_s, self.azimuth, self.elevation, self.gain, np.full(n, bs), np.full(n, ue),
                             self.noise_var)

    @classmethod
    def concatenate(cls, items: list["PathEstimates"]) -> "PathEstimates":
        if not items:
            return cls()
        return cls(*(np.concatenate([getattr(p, k) for p in items]) for k in
                     ("delay_s", "azimuth", "elevation", "gain", "bs", "ue")),
                   noise_var=float(np.nanmedian([p.noise_var for p in items])) if items else np.nan)

    def save(self, path: str | os.PathLike):
        """Atomic ``.npz`` (format tag ``radiomap.path_estimates``): delay_s, azimuth, elevation, gain, bs, ue
        (K,) and noise_var ()."""
        return save_npz(path, FORMAT, {"delay_s": self.delay_s, "azimuth": self.azimuth, "elevation": self.elevation,
                                       "gain": self.gain, "bs": self.bs, "ue": self.ue, "noise_var": self.noise_var})

    @classmethod
    def load(cls, path: str | os.PathLike) -> "PathEstimates":
        d = load_npz(path, FORMAT, required=("delay_s", "azimuth", "elevation", "gain", "bs", "ue"))
        return cls(d["delay_s"], d["azimuth"], d["elevation"], d["gain"], d["bs"], d["ue"],
                   float(d.get("noise_var", np.nan)))


def check_tensor(Y, subcarrier_spacing_hz: float, array) -> tuple[np.ndarray, float, Array]:
    """Validate ``Y`` (N_z, N_x, S) against the array and the spacing; returns complex128 Y."""
    arr = array_from_dict(array)
    if not arr.is_grid:
        raise ValueError(f"the estimators need a URA or ULA; got array kind {arr.kind!r}")
    y = np.asarray(Y)
    if y.ndim != 3 or y.shape[:2] != (arr.nz, arr.nx) or y.shape[2] < 1:
        raise ValueError(f"Y must be (N_z, N_x, S) = ({arr.nz}, {arr.nx}, S >= 1) for this array; got {y.shape}")
    if not np.iscomplexobj(y) and not np.issubdtype(y.dtype, np.number):
        raise ValueError(f"Y must be numeric; got dtype {y.dtype}")
    y = y.astype(np.complex128, copy=False)
    if not np.all(np.isfinite(y)):
        raise ValueError(f"Y must be finite; got {int(np.sum(~np.isfinite(y)))} non-finite entries")
    df = float(subcarrier_spacing_hz)
    if not (np.isfinite(df) and df > 0):
        raise ValueError(f"subcarrier_spacing_hz must be > 0; got {subcarrier_spacing_hz}")
    return y, df, arr


# ---------------------------------------------------------------------------------------------- tones
def tone_grid(x: np.ndarray, oversample: int = 8) -> np.ndarray:
    """Grid maximiser of ``|sum_n x[r, n] exp(-j 2 pi nu n)|^2`` over nu in [-0.5, 0.5), per row of (R, N) x."""
    n = x.shape[-1]
    L = int(max(16, oversample * n))
    f = np.fft.fft(x, n=L, axis=-1)
    k = np.argmax(np.abs(f) ** 2, axis=-1)
    nu = k / L
    return np.where(nu >= 0.5, nu - 1.0, nu)


def _tone_power(x: np.ndarray, nu: np.ndarray) -> np.ndarray:
    n = np.arange(x.shape[-1])
    return np.abs(np.sum(x * np.exp(-2j * np.pi * nu[:, None] * n), axis=-1)) ** 2


@njit
def _tone_refine_kernel(x, nu, iters):
    """numba twin of :func:`tone_refine`'s numpy iterations (the same steps, rows in a loop)."""
    R, N = x.shape
    s = np.zeros((R, 3), np.complex128)
    for r in range(R):
        s[r, 0], s[r, 1], s[r, 2] = _tone_sums(x[r], nu[r])
    p_old = np.empty(R)
    for r in range(R):
        p_old[r] = abs(s[r, 0]) ** 2
    step = np.zeros(R)
    live = np.ones(R, np.bool_)
    for _ in range(iters):
        n_live = 0
        for r in range(R):
            if not live[r]:
                continue
            c, c1, c2 = s[r, 0], s[r, 1], s[r, 2]
            g = 2 * (np.conj(c) * c1).real
            h = 2 * (abs(c1) ** 2 + (np.conj(c) * c2).real)
            st = -g / h if h < 0 else np.sign(g) * 0.05 / N
            st = min(max(st, -0.25 / N), 0.25 / N)
            step[r] = st
            cand = nu[r] + st
            a, b, d = _tone_sums(x[r], cand)
            p_new = abs(a) ** 2
            if p_new >= p_old[r]:
                nu[r], p_old[r] = cand, p_new
                s[r, 0], s[r, 1], s[r, 2] = a, b, d
                n_live += 1
            else:
                live[r] = False
        if n_live == 0 or np.all(np.abs(step) < 1e-13):
            break
    return nu


@njit
def _tone_sums(x, nu):
    """``sum_n x[n] e_n``, ``sum_n x[n] e_n (-j 2 pi n)`` and ``sum_n x[n] e_n (-(2 pi n)^2)`` with
    ``e_n = exp(-j 2 pi nu n)``."""
    a = 0j
    b = 0j
    d = 0j
    w = -2.0 * np.pi * nu
    for n in range(x.shape[0]):
        v = x[n] * np.exp(1j * (w * n))
        a += v
        b += v * (-2j * np.pi * n)
        d += v * (-((2 * np.pi * n) ** 2))
    return a, b, d


def tone_refine(x: np.ndarray, nu0: np.ndarray, iters: int = 10) -> np.ndarray:
    """Newton ascent of ``P(nu) = |sum_n x[r, n] exp(-j 2 pi nu n)|^2`` from ``nu0`` (R,), vectorised over rows.

    Steps are limited to a quarter of the Rayleigh resolution ``1/N`` and only taken when they raise P. A
    row whose step was refused is final (its state, hence its next step, would be the same): only the
    others go on. Compiled where numba is available (:mod:`radiomap.jit`: a call refines a handful of rows,
    where numpy spends its time in call overhead), else numpy; the two agree to rounding.
    """
    x = np.atleast_2d(np.asarray(x, dtype=np.complex128))
    nu = np.asarray(nu0, dtype=np.float64).reshape(-1).copy()
    N = x.shape[-1]
    if N < 2:
        return nu
    if jit_enabled():
        return _tone_refine_kernel(np.ascontiguousarray(x), nu, int(iters))
    n = np.arange(N)
    w = np.stack([np.ones(N), -2j * np.pi * n, -(2 * np.pi * n) ** 2], axis=1)  # sum, d/dnu, d2/dnu2
    s = (x * np.exp(-2j * np.pi * nu[:, None] * n)) @ w  # (R, 3): the sums at the current nu (kept across steps)
    p_old = np.abs(s[:, 0]) ** 2
    step = np.zeros(len(nu))
    live = np.arange(len(nu))  # rows whose last step was taken
    for _ in range(iters):
        c, c1, c2 = s[live].T
        g = 2 * np.real(np.conj(c) * c1)
        h = 2 * (np.abs(c1) ** 2 + np.real(np.conj(c) * c2))
        st = np.where(h < 0, -g / np.where(h < 0, h, -1.0), np.sign(g) * 0.05 / N)
        step[live] = st = np.clip(st, -0.25 / N, 0.25 / N)
        cand = nu[live] + st
        s_new = (x[live] * np.exp(-2j * np.pi * cand[:, None] * n)) @ w
        p_new = np.abs(s_new[:, 0]) ** 2
        ok = p_new >= p_old[live]
        took = live[ok]
        nu[took], p_old[took], s[took] = cand[ok], p_new[ok], s_new[ok]
        live = took
        if not len(live) or np.all(np.abs(step) < 1e-13):
            break
    return nu


def tone_estimate(x: np.ndarray, nu_init: np.ndarray | None = None, oversample: int = 8, iters: int = 12) -> np.ndarray:
    """1-D search: grid (and optional initial guesses) then Newton; the best of the candidates per row."""
    x = np.atleast_2d(x)
    best = tone_refine(x, tone_grid(x, oversample), iters)
    if nu_init is not None:
        alt = tone_refine(x, nu_init, iters)
        use = _tone_power(x, alt) > _tone_power(x, best) * (1 + 1e-12)
        best = np.where(use, alt, best)
    return best


# ---------------------------------------------------------------------------------------------- angles
def nu_to_angles(nu_z: np.ndarray, nu_x: np.ndarray, arr: Array) -> tuple[np.ndarray, np.ndarray]:
    """Spatial frequencies -> (azimuth, elevation) [rad], array frame (front half-space)."""
    if arr.nz > 1:
        el = np.arcsin(np.clip(nu_z / arr.spacing_z_wl, -1.0, 1.0))
    else:
        el = np.zeros_like(nu_x)
    if arr.nx > 1:
        az = np.arcsin(np.clip(nu_x / (arr.spacing_x_wl * np.maximum(np.cos(el), 1e-12)), -1.0, 1.0))
    else:
        az = np.zeros_like(nu_z)
    return az, el


# ---------------------------------------------------------------------------------------------- model
def smoothing_for(n_paths: int, nz: int, nx: int) -> tuple[int, int]:
    """Smallest (m_z, m_x) with ``N_z (m_z+1) >= n_paths`` and ``N_x (m_x+1) >= n_paths``."""
    return max(math.ceil(n_paths / nz) - 1, 0), max(math.ceil(n_paths / nx) - 1, 0)


def max_identifiable_paths(shape: tuple[int, int, int]) -> int:
    """Largest R for which the minimal SA keeps every CPD mode at least R long (``V = S - m_z - m_x >= R``)."""
    nz, nx, S = (int(n) for n in shape)
    return _max_identifiable(nz, nx, S)


@lru_cache(maxsize=64)
def _max_identifiable(nz: int, nx: int, S: int) -> int:
    r = np.arange(1, S + 1)  # V = S - m_z - m_x >= R caps R at S
    mz = np.maximum(np.ceil(r / nz) - 1, 0)
    mx = np.maximum(np.ceil(r / nx) - 1, 0)
    ok = S - mz - mx >= r
    return int(r[ok].max()) if np.any(ok) else 0


def angles_to_nu(az: np.ndarray, el: np.ndarray, arr: Array) -> tuple[np.ndarray, np.ndarray]:
    return arr.spacing_z_wl * np.sin(el), arr.spacing_x_wl * np.cos(el) * np.sin(az)


def phasors(n: int, nu) -> np.ndarray:
    """(n, R) complex ``exp(j 2 pi k nu_r)`` for ``k = 0..n-1``: a steering / delay factor.

    For long factors (n > 32) the products of two tables, ``exp(j 2 pi (B h) nu) exp(j 2 pi l nu)`` with
    ``k = B h + l`` and ``B = ceil(sqrt(n))``: 2 sqrt(n) complex exponentials per column instead of n, a
    quarter of the time at n = 417, equal to ``np.exp`` within its own argument rounding (~1e-13).
    """
    nu = np.asarray(nu, dtype=np.float64).reshape(-1)
    if n <= 32:
        return np.exp(2j * np.pi * np.outer(np.arange(n), nu))
    B = math.isqrt(n - 1) + 1
    lo = np.exp(2j * np.pi * np.outer(np.arange(B), nu))
    hi = np.exp(2j * np.pi * np.outer(np.arange(0, n, B), nu))
    return (hi[:, None, :] * lo[None, :, :]).reshape(len(hi) * B, len(nu))[:n]


def steering_factors(nu_z, nu_x, nu_d, nz: int, nx: int, S: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The three CPD factor matrices of unit-gain paths: (N_z, R), (N_x, R), (S, R) complex.

    ``[a_z]_n = exp(j 2 pi n nu_z)``, likewise for ``nu_x`` and the delay phase ``nu_d = -df tau``.
    """
    return phasors(nz, nu_z), phasors(nx, nu_x), phasors(S, nu_d)


def response_matrix(nu_z, nu_x, nu_d, shape) -> np.ndarray:
    """(N_z N_x S, R) noiseless unit-gain responses, C-order over (N_z, N_x, S)."""
    az_, ax_, d_ = steering_factors(nu_z, nu_x, nu_d, *shape)
    return np.einsum("ir,jr,kr->ijkr", az_, ax_, d_).reshape(-1, len(np.atleast_1d(nu_z)))


@njit
def _gains_ls_kernel(y2, nz, nx, nu_z, nu_x, nu_d, ridge):
    """:func:`gains_ls` compiled (the same sums; the (nz nx, S) x (S, R) product a BLAS call): (gain, inverse
    Gram) for y2 = Y (nz nx, S) complex."""
    S = y2.shape[1]
    R = nu_z.shape[0]
    az = _phasors_kernel(nz, nu_z)
    ax = _phasors_kernel(nx, nu_x)
    d = _phasors_kernel(S, nu_d)
    gram = (np.conj(az.T) @ az) * (np.conj(ax.T) @ ax) * (np.conj(d.T) @ d)
    t = y2 @ np.conj(d)  # (nz nx, R)
    rhs = np.zeros(R, np.complex128)
    for i in range(nz):
        for j in range(nx):
            for r in range(R):
                rhs[r] += t[i * nx + j, r] * np.conj(az[i, r]) * np.conj(ax[j, r])
    tr = 0.0
    for r in range(R):
        tr += gram[r, r].real
    for r in range(R):
        gram[r, r] += ridge * tr / R
    inv = np.linalg.inv(gram)
    return inv @ rhs, inv


def gains_ls(Y: np.ndarray, nu_z, nu_x, nu_d, ridge: float = 1e-12) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares gains ``rho = B^+ vec(Y)`` using the Kronecker structure of B's columns.

    ``nu_d = -df tau``. Returns (gain (R,), inverse Gram (R, R)). Cost O(N_z N_x S R) instead of forming B.
    Compiled where numba is available (:func:`_gains_ls_kernel`), else numpy; the two agree to rounding.
    """
    nz, nx, S = Y.shape
    if jit_enabled():
        nus = [np.ascontiguousarray(np.atleast_1d(n), dtype=np.float64) for n in (nu_z, nu_x, nu_d)]
        if not len(nus[0]):
            return np.zeros(0, complex), np.zeros((0, 0), complex)
        return _gains_ls_kernel(np.ascontiguousarray(Y.reshape(nz * nx, S), dtype=np.complex128), nz, nx, *nus,
                                float(ridge))
    az_, ax_, d_ = steering_factors(np.atleast_1d(nu_z), np.atleast_1d(nu_x), np.atleast_1d(nu_d), nz, nx, S)
    R = az_.shape[1]
    if R == 0:
        return np.zeros(0, complex), np.zeros((0, 0), complex)
    gram = (az_.conj().T @ az_) * (ax_.conj().T @ ax_) * (d_.conj().T @ d_)
    t = Y.reshape(nz * nx, S) @ d_.conj()  # (nz*nx, R)
    t = t.reshape(nz, nx, R)
    rhs = np.einsum("ijr,ir,jr->r", t, az_.conj(), ax_.conj())
    gram = gram + ridge * np.real(np.trace(gram)) / R * np.eye(R)
    inv = np.linalg.inv(gram)
    return inv @ rhs, inv


def synthesize(nu_z, nu_x, nu_d, gain, shape) -> np.ndarray:
    """Noiseless tensor (N_z, N_x, S) of the given paths."""
    az_, ax_, d_ = steering_factors(np.atleast_1d(nu_z), np.atleast_1d(nu_x), np.atleast_1d(nu_d), *shape)
    nz, nx, S = shape
    spatial = (az_[:, None, :] * ax_[None, :, :]).reshape(nz * nx, -1) * np.atleast_1d(gain)  # (nz nx, R)
    return (spatial @ d_.T).reshape(nz, nx, S)


def noise_floor(Y: np.ndarray) -> float:
    """Robust noise variance per entry: ``median |F|^2 / ln 2`` of the unitary 3-D DFT ``F`` of Y."""
    f = np.fft.fftn(Y, norm="ortho")
    return float(np.median(np.abs(f) ** 2) / np.log(2.0))


def detection_threshold(shape, pfa: float) -> float:
    """``eta = ln(N_z N_x S / pfa)`` (see the module docstring)."""
    if not (0 < pfa < 1):
        raise ValueError(f"pfa must be in (0, 1); got {pfa}")
    return float(np.log(np.prod(shape) / pfa))


def nu_to_delay(nu_d: np.ndarray, df: float) -> np.ndarray:
    """``nu_d = -df tau`` -> tau in [0, 1/df)."""
    return np.mod(-np.asarray(nu_d), 1.0) / df


class _LMLayout:
    """Index tables of :func:`refine_ml`'s normal equations for R paths: the Jacobian's column blocks are one
    per free frequency (its mode's factor is df, the coefficient g), then Re rho and Im rho (all factors f,
    coefficients 1 and j); ``sel[k]`` indexes mode k's [f, df] columns per block, ``flat[k]`` the (KR, KR)
    entries in its (2R, 2R) Gram."""

    def __init__(self, dims: tuple[int, int, int], R: int, fix_z: bool, fix_x: bool) -> None:
        self.free = [k for k, fixed in enumerate((fix_z, fix_x, False)) if not fixed]
        blocks = [*self.free, -1, -1]
        r_ = np.arange(R)
        self.R = R
        self.sel = [np.concatenate([r_ + R * (b == k) for b in blocks]) for k in range(3)]
        self.flat = [(self.sel[k][:, None] * (2 * R) + self.sel[k][None, :]).ravel() for k in range(3)]
        self.KR = len(blocks) * R
        self.ramp = [2j * np.pi * np.arange(n)[:, None] for n in dims]


def _ml_cost(y2, y_energy, dims, nu_, g_):
    """``||Y - mu||^2 = ||Y||^2 - 2 Re g^H B^H y + g^H (B^H B) g`` from the Kronecker factors (mu never formed),
    and the state the next normal equations reuse: (steering factors, (nz nx, R) spatial products, y2 f_d^*)."""
    nz, nx, _ = dims
    f_ = [phasors(dims[k], nu_[k]) for k in range(3)]  # (n_k, R) steering factors
    sp = (f_[0][:, None, :] * f_[1][None, :, :]).reshape(nz * nx, len(g_))
    yd = y2 @ f_[2].conj()  # (nz nx, R), kept for the next gradient
    proj = np.einsum("nr,nr->r", sp.conj(), yd)
    gram = (f_[0].conj().T @ f_[0]) * (f_[1].conj().T @ f_[1]) * (f_[2].conj().T @ f_[2])
    c_ = y_energy - 2 * float(np.vdot(g_, proj).real) + float(np.real(g_.conj() @ gram @ g_))
    return c_, (f_, sp, yd)


def _lm_system(y2, dims, state, g, lm: _LMLayout):
    """Gauss-Newton normal equations ``(H, grad)`` (real (KR, KR), (KR,)) at the point of ``state``
    (:func:`_ml_cost`) with gains g: ``H = Re D^H D`` and ``grad = Re D^H r`` of the Jacobian D (see
    :func:`refine_ml`)."""
    nz, nx, _ = dims
    f, sp, yd = state
    R, KR, sel, flat, ramp = lm.R, lm.KR, lm.sel, lm.flat, lm.ramp
    D = [np.concatenate([f[k], f[k] * ramp[k]], axis=1) for k in range(3)]  # (n_k, 2R): [f, df]
    G = [D[k].conj().T @ D[k] for k in range(3)]  # (2R, 2R)
    coef = np.concatenate([g] * len(lm.free) + [np.ones(R), np.full(R, 1j)])  # (K R,)
    H = (np.outer(coef.conj(), coef) * (G[0].take(flat[0]) * G[1].take(flat[1]) * G[2].take(flat[2])
                                         ).reshape(KR, KR)).real
    # r @ conj([f_d, df_d]) = y2 conj(D_d) - (sp g) (f_d^T conj(D_d)), and f_d^T conj(D_d) = conj(G_d[:R])
    t = (np.concatenate([yd, y2 @ D[2][:, R:].conj()], axis=1) - (sp * g) @ G[2][:R].conj()).reshape(nz, nx, 2 * R)
    grad = np.real(coef.conj() * np.einsum("ijc,ic,jc->c", t[:, :, sel[2]], D[0][:, sel[0]].conj(),
                                           D[1][:, sel[1]].conj()))
    return H, grad


@njit
def _phasors_kernel(n, nu):
    """:func:`phasors` compiled: (n, R) ``exp(j 2 pi k nu_r)``, from two tables of about sqrt(n) exponentials
    per column when n > 32."""
    R = nu.shape[0]
    out = np.empty((n, R), np.complex128)
    if n <= 32:
        for k in range(n):
            for r in range(R):
                out[k, r] = np.exp(2j * np.pi * k * nu[r])
        return out
    B = int(np.sqrt(n - 1))
    while B * B < n:
        B += 1
    lo = np.empty((B, R), np.complex128)
    for k in range(B):
        for r in range(R):
            lo[k, r] = np.exp(2j * np.pi * k * nu[r])
    for h0 in range(0, n, B):
        for r in range(R):
            hv = np.exp(2j * np.pi * h0 * nu[r])
            for k in range(min(B, n - h0)):
                out[h0 + k, r] = hv * lo[k, r]
    return out


@njit
def _ml_cost_kernel(y2, y2c, y_energy, nz, nx, nu, g):
    """:func:`_ml_cost` compiled: the cost and its state (f_z, f_x, f_d, sp, yd)."""
    S = y2.shape[1]
    R = g.shape[0]
    f0 = _phasors_kernel(nz, nu[0])
    f1 = _phasors_kernel(nx, nu[1])
    f2 = _phasors_kernel(S, nu[2])
    sp = np.empty((nz * nx, R), np.complex128)
    for i in range(nz):
        for j in range(nx):
            for r in range(R):
                sp[i * nx + j, r] = f0[i, r] * f1[j, r]
    yd = np.conj(y2c @ f2)  # y2 conj(f2)
    proj = np.zeros(R, np.complex128)
    for n in range(nz * nx):
        for r in range(R):
            proj[r] += np.conj(sp[n, r]) * yd[n, r]
    gram = (np.conj(f0.T) @ f0) * (np.conj(f1.T) @ f1) * (np.conj(f2.T) @ f2)
    gp = 0.0
    quad = 0.0
    for r in range(R):
        gp += (np.conj(g[r]) * proj[r]).real
        acc = 0j
        for q in range(R):
            acc += gram[r, q] * g[q]
        quad += (np.conj(g[r]) * acc).real
    return y_energy - 2 * gp + quad, f0, f1, f2, sp, yd


@njit
def _refine_ml_kernel(y2, nz, nx, nu, g, iters, free, sel, flat):
    """:func:`refine_ml`'s iterations compiled (the same steps and tests; numpy's are its twin): y2 (nz nx, S)
    complex, nu (3, R), g (R,), free (the free frequencies' modes), sel (3, KR) and flat (3, KR KR) the
    :class:`_LMLayout` tables. Returns (nu (3, R), g)."""
    S = y2.shape[1]
    R = g.shape[0]
    KR = sel.shape[1]
    nf = free.shape[0]
    y2c = np.ascontiguousarray(np.conj(y2))
    y_energy = 0.0
    for n in range(y2.shape[0]):
        for s in range(S):
            y_energy += y2[n, s].real ** 2 + y2[n, s].imag ** 2
    nu = nu.copy()
    g = g.copy()
    c, f0, f1, f2, sp, yd = _ml_cost_kernel(y2, y2c, y_energy, nz, nx, nu, g)
    lam = 1e-3
    dims = (nz, nx, S)
    for _ in range(iters):
        fs = (f0, f1, f2)
        G = []
        Ds = []
        for k in range(3):
            f = fs[k]
            D = np.empty((dims[k], 2 * R), np.complex128)
            for i in range(dims[k]):
                for r in range(R):
                    D[i, r] = f[i, r]
                    D[i, R + r] = f[i, r] * (2j * np.pi * i)
            Ds.append(D)
            G.append(np.conj(D.T) @ D)
        coef = np.empty(KR, np.complex128)
        for b in range(nf):
            coef[b * R:(b + 1) * R] = g
        coef[nf * R:(nf + 1) * R] = 1.0
        coef[(nf + 1) * R:] = 1j
        G0 = G[0].ravel()
        G1 = G[1].ravel()
        G2 = G[2].ravel()
        H = np.empty((KR, KR))
        for a in range(KR):
            for b in range(KR):
                e = a * KR + b
                H[a, b] = (np.conj(coef[a]) * coef[b] * (G0[flat[0, e]] * G1[flat[1, e]] * G2[flat[2, e]])).real
        # t = [yd, y2 conj(df_d)] - (sp g) conj(G_d[:R]): (nz nx, 2R)
        t = np.empty((nz * nx, 2 * R), np.complex128)
        t[:, :R] = yd
        t[:, R:] = np.conj(y2c @ np.ascontiguousarray(Ds[2][:, R:]))
        spg = sp * g
        t -= spg @ np.conj(G[2][:R])
        grad = np.empty(KR)
        D0 = Ds[0]
        D1 = Ds[1]
        for cc in range(KR):
            acc = 0j
            c0 = sel[0, cc]
            c1 = sel[1, cc]
            c2 = sel[2, cc]
            for i in range(nz):
                for j in range(nx):
                    acc += t[i * nx + j, c2] * np.conj(D0[i, c0]) * np.conj(D1[j, c1])
            grad[cc] = (np.conj(coef[cc]) * acc).real
        dH = np.empty(KR)
        for a in range(KR):
            dH[a] = max(H[a, a], 1e-300)
        tol = 1e-10 * c + 1e-14 * y_energy
        improved = False
        maxst = 0.0
        gain_ = 0.0
        for _t in range(6):
            A = H.copy()
            for a in range(KR):
                A[a, a] += lam * dH[a]
            try:
                step = np.linalg.solve(A, grad)
            except Exception:  # noqa: BLE001 - singular: numpy's path raises LinAlgError there
                lam *= 10
                continue
            if 2 * (grad @ step) - step @ (H @ step) <= tol:
                return nu, g
            nu_new = nu.copy()
            maxst = 0.0
            for b in range(nf):
                for r in range(R):
                    nu_new[free[b], r] = nu[free[b], r] + step[b * R + r]
                    maxst = max(maxst, abs(step[b * R + r]))
            g_new = g + step[nf * R:(nf + 1) * R] + 1j * step[(nf + 1) * R:]
            c_new, f0n, f1n, f2n, spn, ydn = _ml_cost_kernel(y2, y2c, y_energy, nz, nx, nu_new, g_new)
            if c_new < c:
                gain_ = c - c_new
                nu, g, c = nu_new, g_new, c_new
                f0, f1, f2, sp, yd = f0n, f1n, f2n, spn, ydn
                lam = max(lam / 10, 1e-9)
                improved = True
                break
            lam *= 10
        if not improved or maxst < 1e-12 or gain_ <= tol:
            break
    return nu, g


def refine_ml(Y: np.ndarray, nu_z, nu_x, nu_d, gain, iters: int = 8, fix_z: bool = False, fix_x: bool = False):
    """Joint maximum-likelihood refinement (Levenberg-Marquardt on ``||Y - mu||^2``) of all paths at once.

    Parameters per path: (nu_z, nu_x, nu_d, Re rho, Im rho); ``fix_z`` / ``fix_x`` keep a spatial frequency
    (a dimension of length 1). Each column of the Jacobian is a Kronecker product of three factors, each
    factor a path's steering vector ``f`` or its derivative ``df``, so ``D^H D`` is a Hadamard product of
    three Grams of ``[f, df]`` (2R columns per mode, indexed out to the K R columns of the Jacobian) and
    ``D^H r`` a contraction of ``Y [f_d, df_d]^*``: O(N R) per iteration, the residual never formed. A step
    is taken only when it lowers the cost, so the result is never worse than the start. Compiled where numba
    is available (:func:`_refine_ml_kernel`: the same steps without numpy's per-call overhead, about 1.7x
    faster at 10 paths; the products stay BLAS calls), else numpy; the two agree to rounding (~1e-13 here; on
    the pilot-based tensors the estimates agree to 1e-7 m / rad with the same path counts).

    Returns
    -------
    nu_z, nu_x, nu_d : (R,) float
    gain : (R,) complex
    """
    nz, nx, S = Y.shape
    dims = (nz, nx, S)
    nu = [np.array(nu_z, dtype=float), np.array(nu_x, dtype=float), np.array(nu_d, dtype=float)]
    g = np.array(gain, dtype=complex)
    R = len(g)
    if R == 0 or iters <= 0:
        return (*nu, g)
    lm = _LMLayout(dims, R, fix_z, fix_x)
    free = lm.free
    y2 = Y.reshape(nz * nx, S)
    if jit_enabled():
        nu_o, g_o = _refine_ml_kernel(np.ascontiguousarray(y2, dtype=np.complex128), nz, nx, np.stack(nu), g,
                                      int(iters), np.array(free, np.int64), np.stack(lm.sel), np.stack(lm.flat))
        return nu_o[0], nu_o[1], nu_o[2], g_o
    y_energy = float(np.vdot(y2, y2).real)
    c, state = _ml_cost(y2, y_energy, dims, nu, g)
    lam = 1e-3
    for _ in range(iters):
        H, grad = _lm_system(y2, dims, state, g, lm)
        dH = np.diag(H).copy()
        tol = 1e-10 * c + 1e-14 * y_energy
        improved = False
        for _ in range(6):
            try:
                step = np.linalg.solve(H + lam * np.diag(np.maximum(dH, 1e-300)), grad)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            st = step.reshape(-1, R)
            # the Gauss-Newton model's decrease of the cost for this step: below the stopping tolerance
            # (see below) the step, taken or not, would end the iterations; stop without trying it
            if 2 * float(grad @ step) - float(step @ H @ step) <= tol:
                return (*nu, g)
            j = 0
            nu_new = [n.copy() for n in nu]
            for k in free:
                nu_new[k] = nu[k] + st[j]
                j += 1
            g_new = g + st[j] + 1j * st[j + 1]
            c_new, state_new = _ml_cost(y2, y_energy, dims, nu_new, g_new)
            if c_new < c:
                gain_ = c - c_new
                nu, g, c, state = nu_new, g_new, c_new, state_new
                lam = max(lam / 10, 1e-9)
                improved = True
                break
            lam *= 10
        # converged: the last step lowered the cost by under 1e-10 of itself (about 1e-6 noise units per
        # entry: parameters within ~1e-3 of their CRLB of the optimum) or by its rounding (the structured
        # cost is a difference of terms as large as the data energy); further iterations would only
        # fail their trials
        if not improved or np.max(np.abs(st[:j])) < 1e-12 or gain_ <= tol:
            break
    return (*nu, g)


def prepare_link(Y, subcarrier_spacing_hz: float, array, default_max_paths: int, max_paths: int | None,
                 noise_var: float | None, strict: bool):
    """Validate one link's tensor and the shared estimator arguments.

    Returns
    -------
    y : (N_z, N_x, S) complex
        The checked tensor.
    df : float
        Subcarrier spacing [Hz].
    array
        The receiving array.
    rmax : int
        Number of paths to look for at most (capped at what the tensor identifies unless ``strict``).
    sigma2 : float
        Noise variance per entry (estimated from the data when ``noise_var`` is None).
    """

    y, df, arr = check_tensor(Y, subcarrier_spacing_hz, array)
    nz, nx, S = y.shape
    rmax = int(default_max_paths if max_paths is None else max_paths)
    if rmax < 1:
        raise ValueError(f"max_paths must be >= 1; got {rmax}")
    ident = max_identifiable_paths(y.shape)
    if rmax > ident:
        if strict:
            raise ValueError(f"max_paths = {rmax} exceeds the {ident} paths a ({nz}, {nx}, {S}) tensor identifies "
                             f"after spatial augmentation; got max_paths = {rmax}")
        rmax = ident
    sigma2 = noise_floor(y) if noise_var is None else float(noise_var)
    if not (np.isfinite(sigma2) and sigma2 >= 0):
        raise ValueError(f"noise_var must be finite and >= 0; got {noise_var}")
    return y, df, arr, rmax, sigma2
