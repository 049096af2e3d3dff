"""Multi-antenna channel impulse responses (radio point cloud paper, eq. (2)-(3)); see :mod:`radiomap.channel`."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..blas import blas_threads
from ..config import register_config
from ..tracing.paths import Paths
from .arrays import Array
from .link_budget import LinkBudgetConfig, complex_noise
from .links import as_generator, check_path_arrays, link_chunks, padded_links, path_steering, progress_bar, resolve_links

__all__ = ["CIRConfig", "CIRObservations", "synthesise_cir", "cir_link", "cir_response"]


@register_config("cir")
@dataclass
class CIRConfig(LinkBudgetConfig):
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

    __config_bounds__ = {"n_samples": (1, 1_000_000)}

    sampling_rate_hz: float = 245.76e6
    bandwidth_hz: float = 100e6
    n_samples: int = 400
    side: str = "ue"

    def __post_init__(self) -> None:
        for name in ("sampling_rate_hz", "bandwidth_hz"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"cir {name} must be > 0; got {v}")
        if int(self.n_samples) < 1 or int(self.n_samples) != self.n_samples:
            raise ValueError(f"cir n_samples must be an integer >= 1; got {self.n_samples}")
        if self.side not in ("ue", "bs"):
            raise ValueError(f"cir side must be 'ue' or 'bs'; got {self.side!r}")
        self.check_link_budget("cir")

    @property
    def noise_bandwidth_hz(self) -> float:
        """The pulse bandwidth B [Hz]."""
        return self.bandwidth_hz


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
    tau, g, a = check_path_arrays(delay_s, gain, steering)
    t = np.arange(int(n_samples)) / float(sampling_rate_hz)
    s = np.sinc(float(bandwidth_hz) * (t[None, :] - tau[:, None]))  # (P, Z)
    return (a * g[:, None]).T @ s.astype(np.complex128)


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
    with blas_threads(1):  # per-link products are small: threads cost more than they give
        return _synthesise_cir(paths, array, cfg, rng, links, progress, dtype)


def _synthesise_cir(paths: Paths, array, cfg: CIRConfig | None = None, rng=0, links=None,
                   progress: bool = False, dtype=np.complex128) -> CIRObservations:
    cfg = cfg or CIRConfig()
    gen = as_generator(rng)
    lk = resolve_links(paths, links)
    steer, arr = path_steering(paths, cfg.side, array)
    tau, g, a, counts = padded_links(paths, lk, steer, cfg.clock_offset_s)
    L, M, Z = len(lk), arr.n_elements, int(cfg.n_samples)
    power = np.sum(np.abs(g) ** 2, axis=1)
    nv = cfg.noise_variances(power)
    out = np.zeros((L, M, Z), dtype=dtype)
    t = np.arange(Z) / cfg.sampling_rate_hz
    starts, step = link_chunks(L, tau.shape[1] * (Z + M))
    bar = progress_bar(progress, L, "CIR links")
    for s0 in starts:
        sl = slice(s0, min(s0 + step, L))
        sinc = np.sinc(cfg.bandwidth_hz * (t[None, None, :] - tau[sl, :, None]))  # (l, P, Z)
        w = a[sl] * g[sl, :, None]  # (l, P, M)
        h = np.swapaxes(w, 1, 2) @ sinc.astype(np.complex128)
        if cfg.noise != "none":
            h = h + complex_noise(gen, h.shape, nv[sl])
        out[sl] = h
        bar.update(sl.stop - sl.start)
    bar.close()
    return CIRObservations(out, lk, nv, counts.astype(np.int64), float(cfg.sampling_rate_hz), float(cfg.bandwidth_hz), arr)


def cir_link(paths: Paths, bs: int, ue: int, array, cfg: CIRConfig | None = None, rng=0) -> tuple[np.ndarray, float]:
    """CIR of one link: ``(h (M, Z), noise_var)``; see :func:`synthesise_cir`."""
    obs = synthesise_cir(paths, array, cfg, rng, links=[[bs, ue]])
    return obs.h[0], float(obs.noise_var[0])
