"""Channel synthesis from :class:`radiomap.Paths`: multi-antenna CIRs and OFDM pilot tensors, with noise.

Both synthesise every link (BS x UE-sample pair) of a Paths set at once, vectorised over paths and
chunked over links (a tqdm bar counts the links).

CIR (radio point cloud paper, eq. (2)-(3))
    ``h_m(z) = sum_n alpha_n a_m(theta_n) sinc(B (z T_s - tau_n - delta)) + w_m(z)``, ``z = 0..Z-1``,
    with ``alpha_n = Paths.gain``, ``a_m`` the array phase of element m, ``sinc(x) = sin(pi x)/(pi x)``,
    ``T_s = 1 / sampling_rate_hz``, ``B = bandwidth_hz`` and an optional clock offset ``delta``.
    Output per link: (n_elements, Z) complex. By default the UE array receives (downlink, as in that
    paper: angles ``Paths.aoa`` in the UE frame); ``side="bs"`` uses the BS array and ``Paths.aod``.

OFDM (pilot-based paper, eq. (1)-(2))
    After pilot removal (conjugate multiplication by the constant-modulus pilots, normalised to the
    pilot amplitude) and averaging over the ``G`` OFDM symbols, the uplink tensor is
    ``Y[n_z, n_x, s] = sum_t rho_t [a_z]_{n_z} [a_x]_{n_x} exp(-j 2 pi kappa_s df (tau_t + delta)) + N``
    laid out (N_z, N_x, S), ``kappa_s`` the used subcarrier indices (``0, k, 2k, ...`` for a stride
    ``k``), ``rho_t = Paths.gain``. The BS array receives; by reciprocity the BS-side angle of a path
    is ``Paths.aod`` (BS frame).

Subcarrier subsets (``OFDMConfig.subcarrier_stride = k``): every k-th of the ``S = floor(B / df)``
subcarriers (``ceil(S / k)`` kept). Uniform decimation keeps the aperture (delay resolution ~ 1/B)
and the shift invariance the estimators use (effective spacing ``k df``), but shrinks the
unambiguous delay range from ``1 / df`` to ``1 / (k df)`` (8.33 us -> 1.04 us, 312 m, at k = 8 and
120 kHz) and lowers the coherent integration gain by k (the delay / angle CRLB grows by about k in
variance). Delays beyond the range alias (a warning is logged).

Noise (complex circular white Gaussian, variance ``noise_var`` per entry)
    ``noise = "snr"``: ``noise_var = sum_n |alpha_n|^2 / 10^(snr_db/10)``: the SNR is the total received
    path power at one element over the noise power of one CIR sample (one subcarrier), per link.
    ``noise = "link_budget"``: CIR ``noise_var = N0 F B / P_t``; OFDM ``noise_var = N0 F S df / (P_t G)``
    (the pilot power ``P_t / S`` per subcarrier, noise ``N0 F df`` per subcarrier, averaged over G
    symbols), with ``N0`` the noise spectral density, ``F`` the noise figure and ``P_t`` the transmit
    power; path gains are amplitudes relative to the transmitted one. CIR noise samples are white
    (the correlation of band-limited noise sampled above the Nyquist rate is neglected).
    ``noise = "none"``: noise-free (``noise_var = 0``).
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from .arrays import Array, array_from_dict
from .config import register_config
from .paths import SPEED_OF_LIGHT, Paths

__all__ = ["CIRConfig", "OFDMConfig", "CIRObservations", "OFDMObservations", "synthesise_cir", "synthesise_ofdm",
           "ofdm_link", "cir_link", "ofdm_tensor", "cir_response", "link_budget_noise_var", "dbm_to_w", "links_of"]

log = logging.getLogger(__name__)

NOISE_MODES = ("none", "snr", "link_budget")


def dbm_to_w(p_dbm: float) -> float:
    """Power in dBm -> watts."""
    return 10.0 ** ((float(p_dbm) - 30.0) / 10.0)


def link_budget_noise_var(tx_power_dbm: float, noise_psd_dbm_hz: float, noise_figure_db: float,
                          bandwidth_hz: float, n_symbols: int = 1) -> float:
    """Noise variance relative to unit transmit amplitude: ``N0 F B / (P_t G)`` (dimensionless).

    Parameters
    ----------
    tx_power_dbm : float
        Transmit power [dBm].
    noise_psd_dbm_hz : float
        Noise spectral density N0 [dBm/Hz] (thermal: -174).
    noise_figure_db : float
        Receiver noise figure F [dB].
    bandwidth_hz : float
        Noise bandwidth [Hz] (> 0).
    n_symbols : int
        Number of averaged symbols G (>= 1).
    """
    if not (np.isfinite(bandwidth_hz) and bandwidth_hz > 0):
        raise ValueError(f"bandwidth_hz must be > 0; got {bandwidth_hz}")
    if int(n_symbols) < 1:
        raise ValueError(f"n_symbols must be >= 1; got {n_symbols}")
    n0 = dbm_to_w(noise_psd_dbm_hz) * 10.0 ** (noise_figure_db / 10.0)
    return float(n0 * bandwidth_hz / (dbm_to_w(tx_power_dbm) * int(n_symbols)))


def _check_noise(mode: str, snr_db: float | None) -> None:
    if mode not in NOISE_MODES:
        raise ValueError(f"noise must be one of {NOISE_MODES}; got {mode!r}")
    if mode == "snr" and (snr_db is None or not np.isfinite(snr_db)):
        raise ValueError(f"noise='snr' needs a finite snr_db; got {snr_db}")


@register_config("cir")
@dataclass
class CIRConfig:
    """CIR synthesis (defaults: radio point cloud paper, 28 GHz scene carrier).

    Attributes
    ----------
    sampling_rate_hz : float
        Sampling rate 1/T_s [Hz].
    bandwidth_hz : float
        Bandwidth B of the sinc pulse [Hz].
    n_samples : int
        Z, samples per CIR.
    side : str
        ``"ue"`` (the UE array receives, angles ``Paths.aoa``) or ``"bs"`` (``Paths.aod``).
    clock_offset_s : float
        Added to every delay [s].
    noise : str
        ``"none"``, ``"snr"`` or ``"link_budget"`` (see the module docstring).
    snr_db : float
        SNR [dB] for ``noise = "snr"``.
    tx_power_dbm, noise_psd_dbm_hz, noise_figure_db : float
        Link budget [dBm], [dBm/Hz], [dB].
    """

    sampling_rate_hz: float = 245.76e6
    bandwidth_hz: float = 100e6
    n_samples: int = 400
    side: str = "ue"
    clock_offset_s: float = 0.0
    noise: str = "link_budget"
    snr_db: float = 20.0
    tx_power_dbm: float = 10.0
    noise_psd_dbm_hz: float = -174.0
    noise_figure_db: float = 8.0

    def __post_init__(self) -> None:
        for name in ("sampling_rate_hz", "bandwidth_hz"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"cir {name} must be > 0; got {v}")
        if int(self.n_samples) < 1 or int(self.n_samples) != self.n_samples:
            raise ValueError(f"cir n_samples must be an integer >= 1; got {self.n_samples}")
        if self.side not in ("ue", "bs"):
            raise ValueError(f"cir side must be 'ue' or 'bs'; got {self.side!r}")
        if not np.isfinite(self.clock_offset_s):
            raise ValueError(f"cir clock_offset_s must be finite; got {self.clock_offset_s}")
        _check_noise(self.noise, self.snr_db)

    def link_budget_noise_var(self) -> float:
        return link_budget_noise_var(self.tx_power_dbm, self.noise_psd_dbm_hz, self.noise_figure_db, self.bandwidth_hz)


@register_config("ofdm")
@dataclass
class OFDMConfig:
    """OFDM pilot synthesis (defaults: the pilot-based paper's t_junction, 27.2 GHz scene carrier).

    Attributes
    ----------
    bandwidth_hz : float
        Active bandwidth B [Hz]; ``S = floor(B / df)`` subcarriers (3333 at the defaults).
    subcarrier_spacing_hz : float
        df [Hz].
    subcarrier_stride : int
        Keep every k-th subcarrier (see the module docstring for what this costs).
    n_symbols : int
        G, pilot OFDM symbols averaged.
    side : str
        ``"bs"`` (uplink: the BS array receives, angles ``Paths.aod``) or ``"ue"`` (``Paths.aoa``).
    clock_offset_s : float
        Added to every delay [s].
    noise, snr_db, tx_power_dbm, noise_psd_dbm_hz, noise_figure_db
        As :class:`CIRConfig`.
    """

    bandwidth_hz: float = 400e6
    subcarrier_spacing_hz: float = 120e3
    subcarrier_stride: int = 1
    n_symbols: int = 12
    side: str = "bs"
    clock_offset_s: float = 0.0
    noise: str = "link_budget"
    snr_db: float = 20.0
    tx_power_dbm: float = 10.0
    noise_psd_dbm_hz: float = -174.0
    noise_figure_db: float = 8.0

    def __post_init__(self) -> None:
        for name in ("bandwidth_hz", "subcarrier_spacing_hz"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"ofdm {name} must be > 0; got {v}")
        if self.bandwidth_hz < self.subcarrier_spacing_hz:
            raise ValueError(f"ofdm bandwidth_hz must hold at least one subcarrier; got {self.bandwidth_hz} Hz "
                             f"< {self.subcarrier_spacing_hz} Hz")
        for name in ("subcarrier_stride", "n_symbols"):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or int(v) < 1:
                raise ValueError(f"ofdm {name} must be an integer >= 1; got {v}")
        if self.side not in ("ue", "bs"):
            raise ValueError(f"ofdm side must be 'ue' or 'bs'; got {self.side!r}")
        if not np.isfinite(self.clock_offset_s):
            raise ValueError(f"ofdm clock_offset_s must be finite; got {self.clock_offset_s}")
        _check_noise(self.noise, self.snr_db)

    @property
    def n_subcarriers_total(self) -> int:
        """S = floor(B / df) (with a small tolerance for float rounding)."""
        return int(math.floor(self.bandwidth_hz / self.subcarrier_spacing_hz + 1e-9))

    @property
    def subcarrier_indices(self) -> np.ndarray:
        """(S',) int64 used subcarrier indices ``0, k, 2k, ... < S``."""
        return np.arange(0, self.n_subcarriers_total, int(self.subcarrier_stride), dtype=np.int64)

    @property
    def effective_spacing_hz(self) -> float:
        """Spacing of the used subcarriers, ``k df`` [Hz] (what the estimators take)."""
        return float(self.subcarrier_stride * self.subcarrier_spacing_hz)

    @property
    def unambiguous_delay_s(self) -> float:
        """1 / (k df) [s]."""
        return 1.0 / self.effective_spacing_hz

    def link_budget_noise_var(self) -> float:
        return link_budget_noise_var(self.tx_power_dbm, self.noise_psd_dbm_hz, self.noise_figure_db,
                                     self.n_subcarriers_total * self.subcarrier_spacing_hz, self.n_symbols)


# ---------------------------------------------------------------------------------------------- kernels
def _check_path_arrays(delay_s, gain, steering) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    tau = np.asarray(delay_s, dtype=np.float64).reshape(-1)
    g = np.asarray(gain, dtype=np.complex128).reshape(-1)
    a = np.asarray(steering, dtype=np.complex128)
    if a.ndim != 2 or len(a) != len(tau) or len(g) != len(tau):
        raise ValueError(f"need delay_s (P,), gain (P,), steering (P, M) with the same P; got {tau.shape}, {g.shape}, "
                         f"{a.shape}")
    for name, v in (("delay_s", tau), ("gain", g), ("steering", a)):
        if not np.all(np.isfinite(v)):
            raise ValueError(f"{name} must be finite; got non-finite values")
    return tau, g, a


def cir_response(delay_s: np.ndarray, gain: np.ndarray, steering: np.ndarray, sampling_rate_hz: float,
                 bandwidth_hz: float, n_samples: int) -> np.ndarray:
    """Noise-free multi-antenna CIR of one link.

    Parameters
    ----------
    delay_s : (P,) float
        Path delays [s] (clock offset included).
    gain : (P,) complex
        Path amplitudes.
    steering : (P, M) complex
        Array phase of each path at each element.
    sampling_rate_hz, bandwidth_hz : float
        1/T_s and B [Hz].
    n_samples : int
        Z.

    Returns
    -------
    (M, Z) complex128
        ``h[m, z] = sum_p gain_p steering[p, m] sinc(B (z T_s - tau_p))``.
    """
    tau, g, a = _check_path_arrays(delay_s, gain, steering)
    t = np.arange(int(n_samples)) / float(sampling_rate_hz)
    s = np.sinc(float(bandwidth_hz) * (t[None, :] - tau[:, None]))  # (P, Z)
    return (a * g[:, None]).T @ s.astype(np.complex128)


def ofdm_tensor(delay_s: np.ndarray, gain: np.ndarray, steering: np.ndarray, subcarrier_spacing_hz: float,
                subcarrier_indices: np.ndarray) -> np.ndarray:
    """Noise-free OFDM pilot response of one link, (M, S) complex: ``sum_p g_p a_p[m] exp(-j 2 pi kappa_s df tau_p)``."""
    tau, g, a = _check_path_arrays(delay_s, gain, steering)
    k = np.asarray(subcarrier_indices, dtype=np.float64).reshape(-1)
    d = np.exp(-2j * np.pi * float(subcarrier_spacing_hz) * tau[:, None] * k[None, :])
    return (a * g[:, None]).T @ d


def _complex_noise(rng: np.random.Generator, shape: tuple, var: np.ndarray) -> np.ndarray:
    w = rng.standard_normal((*shape, 2))
    std = np.sqrt(np.asarray(var, dtype=np.float64) / 2.0).reshape(-1, *([1] * (len(shape) - 1)))
    return (w[..., 0] + 1j * w[..., 1]) * std


# ---------------------------------------------------------------------------------------------- links
def links_of(paths: Paths) -> np.ndarray:
    """(L, 2) int64 unique (bs, ue) pairs of a Paths set, sorted by (bs, ue)."""
    if len(paths) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    return np.unique(np.stack([paths.bs, paths.ue], axis=1), axis=0)


def _resolve_arrays(array, n_devices: int) -> tuple[list[Array], np.ndarray]:
    """Unique arrays and, per device index, which of them it uses."""
    if isinstance(array, (Array, dict)) or array is None:
        return [array_from_dict(array)], np.zeros(max(n_devices, 1), dtype=np.int64)
    items = [array_from_dict(a) for a in array]
    if len(items) < n_devices:
        raise ValueError(f"need one array per device ({n_devices}); got {len(items)}")
    uniq: list[Array] = []
    which = np.zeros(len(items), dtype=np.int64)
    for i, a in enumerate(items):
        for j, u in enumerate(uniq):
            if u.positions_wl.shape == a.positions_wl.shape and np.array_equal(u.positions_wl, a.positions_wl) \
                    and u.orientation == a.orientation:
                which[i] = j
                break
        else:
            uniq.append(a)
            which[i] = len(uniq) - 1
    if len({u.n_elements for u in uniq}) > 1 or len({(u.nx, u.nz) for u in uniq}) > 1:
        raise ValueError(f"all devices must have arrays of the same size; got "
                         f"{sorted({(u.kind, u.n_elements) for u in uniq})}")
    return uniq, which


def _path_steering(paths: Paths, side: str, array) -> tuple[np.ndarray, Array]:
    """(P, M) steering of each path at the receiving array (device-frame angles -> array frame)."""
    dev = paths.bs if side == "bs" else paths.ue
    ang = paths.aod if side == "bs" else paths.aoa
    n_dev = int(dev.max()) + 1 if len(dev) else 0
    uniq, which = _resolve_arrays(array, n_dev)
    m = uniq[0].n_elements
    out = np.zeros((len(paths), m), dtype=np.complex128)
    if len(paths):
        if not np.all(np.isfinite(ang)):
            raise ValueError(f"Paths.{'aod' if side == 'bs' else 'aoa'} must be finite; got non-finite angles")
        idx = which[dev] if len(which) > 1 else np.zeros(len(dev), dtype=np.int64)
        for j, arr in enumerate(uniq):
            sel = idx == j
            az, el = arr.device_to_array_angles(ang[sel, 0], ang[sel, 1])
            out[sel] = arr.steering(az, el)
    return out, uniq[0]


def _padded(paths: Paths, links: np.ndarray, steering: np.ndarray, clock_offset_s: float):
    """Per-link zero-padded (L, Pmax) delays, gains and (L, Pmax, M) steering."""
    L = len(links)
    n_ue = int(max(paths.ue.max() if len(paths) else 0, links[:, 1].max() if L else 0)) + 1
    lkey = links[:, 0] * n_ue + links[:, 1]
    order = np.argsort(lkey, kind="stable")
    pkey = paths.bs * n_ue + paths.ue
    pos = np.searchsorted(lkey[order], pkey)
    pos = np.clip(pos, 0, max(L - 1, 0))
    member = (L > 0) & (lkey[order][pos] == pkey) if L else np.zeros(len(paths), bool)
    li = order[pos[member]]
    pidx = np.flatnonzero(member)
    srt = np.argsort(li, kind="stable")
    li, pidx = li[srt], pidx[srt]
    counts = np.bincount(li, minlength=L)
    pmax = int(counts.max()) if L and len(li) else 0
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    slot = np.arange(len(li)) - starts[li]
    tau = np.zeros((L, max(pmax, 1)))
    g = np.zeros((L, max(pmax, 1)), dtype=np.complex128)
    a = np.zeros((L, max(pmax, 1), steering.shape[1]), dtype=np.complex128)
    tau[li, slot] = paths.delay_s[pidx] + clock_offset_s
    g[li, slot] = paths.gain[pidx]
    a[li, slot] = steering[pidx]
    if not np.all(np.isfinite(tau)) or not np.all(np.isfinite(g)):
        raise ValueError("Paths.delay_s and Paths.gain must be finite; got non-finite values")
    return tau, g, a, counts


def _resolve_links(paths: Paths, links) -> np.ndarray:
    if links is None:
        return links_of(paths)
    lk = np.asarray(links, dtype=np.int64)
    if lk.ndim == 1 and lk.shape == (2,):
        lk = lk[None]
    if lk.ndim != 2 or lk.shape[1] != 2:
        raise ValueError(f"links must be (L, 2) (bs, ue) pairs; got {lk.shape}")
    if np.any(lk < 0):
        raise ValueError("links must hold non-negative (bs, ue) indices; got negative ones")
    return lk


def _noise_vars(mode: str, snr_db: float, link_power: np.ndarray, budget_var: float) -> np.ndarray:
    if mode == "none":
        return np.zeros(len(link_power))
    if mode == "link_budget":
        return np.full(len(link_power), budget_var)
    if np.any(link_power == 0):
        log.warning("%d links carry no path: their noise variance for noise='snr' is set to 0",
                    int(np.sum(link_power == 0)))
    return link_power / 10.0 ** (snr_db / 10.0)


def _rng(rng) -> np.random.Generator:
    return rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)


def _chunks(L: int, per_link: int, budget: int = 1 << 22):
    step = max(1, budget // max(per_link, 1))
    return range(0, L, step), step


# ---------------------------------------------------------------------------------------------- results
@dataclass
class CIRObservations:
    """Multi-antenna CIRs of a set of links.

    Attributes
    ----------
    h : (L, M, Z) complex
        CIR per link, element, sample.
    links : (L, 2) int64
        (bs, ue) of each link.
    noise_var : (L,) float
        Noise variance per entry.
    n_paths : (L,) int64
        Number of paths synthesised per link.
    sampling_rate_hz, bandwidth_hz : float
        [Hz].
    array : Array
        The receiving array (of the first device when several).
    """

    h: np.ndarray
    links: np.ndarray
    noise_var: np.ndarray
    n_paths: np.ndarray
    sampling_rate_hz: float
    bandwidth_hz: float
    array: Array

    def __len__(self) -> int:
        return int(len(self.links))


@dataclass
class OFDMObservations:
    """OFDM pilot tensors of a set of links.

    Attributes
    ----------
    Y : (L, N_z, N_x, S') complex
        Pilot tensor per link (grid arrays), or (L, M, S') for other arrays.
    links : (L, 2) int64
        (bs, ue) of each link.
    noise_var : (L,) float
        Noise variance per tensor entry.
    n_paths : (L,) int64
        Number of paths synthesised per link.
    subcarrier_spacing_hz : float
        Effective spacing of the used subcarriers ``k df`` [Hz] (pass this to the estimators).
    subcarrier_indices : (S',) int64
        Used subcarrier indices (multiples of the stride).
    base_spacing_hz : float
        df [Hz].
    array : Array
        The receiving array.
    """

    Y: np.ndarray
    links: np.ndarray
    noise_var: np.ndarray
    n_paths: np.ndarray
    subcarrier_spacing_hz: float
    subcarrier_indices: np.ndarray
    base_spacing_hz: float
    array: Array = field(default_factory=lambda: array_from_dict(None))

    def __len__(self) -> int:
        return int(len(self.links))


# ---------------------------------------------------------------------------------------------- synthesis
def synthesise_cir(paths: Paths, array, cfg: CIRConfig | None = None, rng=0, links=None,
                   progress: bool = False, dtype=np.complex128) -> CIRObservations:
    """Multi-antenna CIRs of every link (or of ``links``), vectorised over paths.

    Parameters
    ----------
    paths : Paths
        Traced paths; the receiving side's angles (``cfg.side``) are used in the device frame.
    array : Array, dict or sequence of them
        The receiving array, or one per device index on that side (same size).
    cfg : CIRConfig
        Sampling, bandwidth, noise.
    rng : numpy Generator or int seed
        Noise source (same seed, same numbers).
    links : (L, 2) int, optional
        (bs, ue) pairs to synthesise (links without paths give noise only); default every link in ``paths``.
    progress : bool
        Show a tqdm bar over links.
    dtype : numpy complex dtype
        Output dtype.

    Returns
    -------
    CIRObservations
        ``h`` (L, M, Z).
    """
    cfg = cfg or CIRConfig()
    gen = _rng(rng)
    lk = _resolve_links(paths, links)
    steer, arr = _path_steering(paths, cfg.side, array)
    tau, g, a, counts = _padded(paths, lk, steer, cfg.clock_offset_s)
    L, M, Z = len(lk), arr.n_elements, int(cfg.n_samples)
    power = np.sum(np.abs(g) ** 2, axis=1)
    nv = _noise_vars(cfg.noise, cfg.snr_db, power, cfg.link_budget_noise_var() if cfg.noise == "link_budget" else 0.0)
    out = np.zeros((L, M, Z), dtype=dtype)
    t = np.arange(Z) / cfg.sampling_rate_hz
    starts, step = _chunks(L, tau.shape[1] * (Z + M))
    bar = _bar(progress, L, "CIR links")
    for s0 in starts:
        sl = slice(s0, min(s0 + step, L))
        sinc = np.sinc(cfg.bandwidth_hz * (t[None, None, :] - tau[sl, :, None]))  # (l, P, Z)
        w = a[sl] * g[sl, :, None]  # (l, P, M)
        h = np.swapaxes(w, 1, 2) @ sinc.astype(np.complex128)
        if cfg.noise != "none":
            h = h + _complex_noise(gen, h.shape, nv[sl])
        out[sl] = h
        bar.update(sl.stop - sl.start)
    bar.close()
    return CIRObservations(out, lk, nv, counts.astype(np.int64), float(cfg.sampling_rate_hz), float(cfg.bandwidth_hz), arr)


def synthesise_ofdm(paths: Paths, array, cfg: OFDMConfig | None = None, rng=0, links=None,
                    progress: bool = False, dtype=np.complex128) -> OFDMObservations:
    """OFDM pilot tensors of every link (or of ``links``), vectorised over paths.

    Parameters
    ----------
    paths : Paths
        Traced paths (``cfg.side = "bs"``: uplink, BS-side angles ``Paths.aod`` by reciprocity).
    array : Array, dict or sequence of them
        The receiving array (URA/ULA for the (N_z, N_x, S) layout), or one per device index.
    cfg : OFDMConfig
        Numerology, subcarrier subset, link budget / SNR.
    rng : numpy Generator or int seed
        Noise source.
    links : (L, 2) int, optional
        (bs, ue) pairs; default every link in ``paths``.
    progress : bool
        tqdm bar over links.
    dtype : numpy complex dtype
        Output dtype (complex64 halves the memory).

    Returns
    -------
    OFDMObservations
        ``Y`` (L, N_z, N_x, S'), ``noise_var`` (L,), ``subcarrier_spacing_hz = k df``.
    """
    cfg = cfg or OFDMConfig()
    gen = _rng(rng)
    lk = _resolve_links(paths, links)
    steer, arr = _path_steering(paths, cfg.side, array)
    tau, g, a, counts = _padded(paths, lk, steer, cfg.clock_offset_s)
    kappa = cfg.subcarrier_indices.astype(np.float64)
    df = cfg.subcarrier_spacing_hz
    if len(paths) and np.nanmax(tau) >= cfg.unambiguous_delay_s:
        log.warning("delays up to %.3g s exceed the unambiguous range 1/(k df) = %.3g s: they alias",
                    float(np.nanmax(tau)), cfg.unambiguous_delay_s)
    L, M, S = len(lk), arr.n_elements, len(kappa)
    power = np.sum(np.abs(g) ** 2, axis=1)
    nv = _noise_vars(cfg.noise, cfg.snr_db, power, cfg.link_budget_noise_var() if cfg.noise == "link_budget" else 0.0)
    out = np.zeros((L, M, S), dtype=dtype)
    starts, step = _chunks(L, tau.shape[1] * (S + M))
    bar = _bar(progress, L, "OFDM links")
    for s0 in starts:
        sl = slice(s0, min(s0 + step, L))
        d = np.exp(-2j * np.pi * df * tau[sl, :, None] * kappa[None, None, :])  # (l, P, S)
        w = a[sl] * g[sl, :, None]
        y = np.swapaxes(w, 1, 2) @ d
        if cfg.noise != "none":
            y = y + _complex_noise(gen, y.shape, nv[sl])
        out[sl] = y
        bar.update(sl.stop - sl.start)
    bar.close()
    if arr.is_grid:
        out = np.swapaxes(out.reshape(L, arr.nx, arr.nz, S), 1, 2)
    return OFDMObservations(out, lk, nv, counts.astype(np.int64), cfg.effective_spacing_hz, cfg.subcarrier_indices,
                            float(df), arr)


def ofdm_link(paths: Paths, bs: int, ue: int, array, cfg: OFDMConfig | None = None, rng=0) -> tuple[np.ndarray, float]:
    """Pilot tensor of one link: ``(Y (N_z, N_x, S'), noise_var)``; see :func:`synthesise_ofdm`."""
    obs = synthesise_ofdm(paths, array, cfg, rng, links=[[bs, ue]])
    return obs.Y[0], float(obs.noise_var[0])


def cir_link(paths: Paths, bs: int, ue: int, array, cfg: CIRConfig | None = None, rng=0) -> tuple[np.ndarray, float]:
    """CIR of one link: ``(h (M, Z), noise_var)``; see :func:`synthesise_cir`."""
    obs = synthesise_cir(paths, array, cfg, rng, links=[[bs, ue]])
    return obs.h[0], float(obs.noise_var[0])


class _NoBar:
    def update(self, n: int) -> None:
        pass

    def close(self) -> None:
        pass


def _bar(progress: bool, total: int, desc: str):
    if not progress:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="link")


def paths_from_parameters(delay_s: Sequence[float], azimuth: Sequence[float], elevation: Sequence[float],
                          gain: Sequence[complex], frequency_hz: float = 27.2e9) -> Paths:
    """A single-link Paths set (bs 0, ue 0) from hand-made path parameters (tests, benchmarks).

    Angles [rad] go into both ``aod`` and ``aoa`` (device frames).
    """
    tau = np.asarray(delay_s, dtype=np.float64).reshape(-1)
    ang = np.stack([np.asarray(azimuth, dtype=np.float64).reshape(-1),
                    np.asarray(elevation, dtype=np.float64).reshape(-1)], axis=1)
    g = np.asarray(gain, dtype=np.complex128).reshape(-1)
    if not (len(tau) == len(ang) == len(g)):
        raise ValueError(f"delay_s, azimuth, elevation, gain must have the same length; got {len(tau)}, {len(ang)}, {len(g)}")
    P = len(tau)
    return Paths(bs=np.zeros(P, np.int64), ue=np.zeros(P, np.int64), order=np.zeros(P, np.int64), delay_s=tau,
                 length_m=tau * SPEED_OF_LIGHT, aod=ang, aoa=ang, gain=g, frequency_hz=frequency_hz,
                 points=np.full((P, 2, 3), np.nan), facets=np.full((P, 2), -1), objects=np.full((P, 2), -1),
                 scatterer=np.full(P, -1), image=np.full((P, 3), np.nan))


__all__.append("paths_from_parameters")
