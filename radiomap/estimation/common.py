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
           "phasors", "phasors_kernel", "steering_factors", "synthesize", "noise_floor", "detection_threshold",
           "nu_to_angles", "angles_to_nu", "smoothing_for", "max_identifiable_paths", "SPEED_OF_LIGHT"]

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
    az = phasors_kernel(nz, nu_z)
    ax = phasors_kernel(nx, nu_x)
    d = phasors_kernel(S, nu_d)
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


@njit
def phasors_kernel(n, nu):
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
