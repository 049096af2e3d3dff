"""OFDM pilot tensors after pilot removal (pilot-based paper, eq. (1)-(2)); see :mod:`radiomap.channel`."""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from ..blas import blas_threads
from ..config import register_config
from ..tracing.paths import Paths
from .arrays import Array, array_from_dict
from .link_budget import LinkBudgetConfig, complex_noise
from .links import as_generator, check_path_arrays, link_chunks, padded_links, path_steering, progress_bar, resolve_links

__all__ = ["OFDMConfig", "OFDMObservations", "synthesise_ofdm", "ofdm_link", "ofdm_tensor"]

log = logging.getLogger(__name__)


@register_config("ofdm")
@dataclass
class OFDMConfig(LinkBudgetConfig):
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

    __config_bounds__ = {"subcarrier_stride": (1, 100_000), "n_symbols": (1, 100_000)}

    bandwidth_hz: float = 400e6
    subcarrier_spacing_hz: float = 120e3
    subcarrier_stride: int = 1
    n_symbols: int = 12
    side: str = "bs"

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
        self.check_link_budget("ofdm")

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

    @property
    def noise_bandwidth_hz(self) -> float:
        """``S df`` [Hz], the occupied bandwidth of all subcarriers."""
        return self.n_subcarriers_total * self.subcarrier_spacing_hz

    @property
    def n_averaged_symbols(self) -> int:
        """G, the pilot symbols averaged."""
        return self.n_symbols


def ofdm_tensor(delay_s: np.ndarray, gain: np.ndarray, steering: np.ndarray, subcarrier_spacing_hz: float,
                subcarrier_indices: np.ndarray) -> np.ndarray:
    """Noise-free OFDM pilot response of one link, (M, S) complex: ``sum_p g_p a_p[m] exp(-j 2 pi kappa_s df tau_p)``."""
    tau, g, a = check_path_arrays(delay_s, gain, steering)
    k = np.asarray(subcarrier_indices, dtype=np.float64).reshape(-1)
    d = np.exp(-2j * np.pi * float(subcarrier_spacing_hz) * tau[:, None] * k[None, :])
    return (a * g[:, None]).T @ d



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
    with blas_threads(1):  # per-link products are small: threads cost more than they give
        return _synthesise_ofdm(paths, array, cfg, rng, links, progress, dtype)


def _synthesise_ofdm(paths: Paths, array, cfg: OFDMConfig | None = None, rng=0, links=None,
                    progress: bool = False, dtype=np.complex128) -> OFDMObservations:
    cfg = cfg or OFDMConfig()
    gen = as_generator(rng)
    lk = resolve_links(paths, links)
    steer, arr = path_steering(paths, cfg.side, array)
    tau, g, a, counts = padded_links(paths, lk, steer, cfg.clock_offset_s)
    kappa = cfg.subcarrier_indices.astype(np.float64)
    df = cfg.subcarrier_spacing_hz
    if len(paths) and np.nanmax(tau) >= cfg.unambiguous_delay_s:
        log.warning("delays up to %.3g s exceed the unambiguous range 1/(k df) = %.3g s: they alias",
                    float(np.nanmax(tau)), cfg.unambiguous_delay_s)
    L, M, S = len(lk), arr.n_elements, len(kappa)
    power = np.sum(np.abs(g) ** 2, axis=1)
    nv = cfg.noise_variances(power)
    out = np.zeros((L, M, S), dtype=dtype)
    starts, step = link_chunks(L, tau.shape[1] * (S + M) + 3 * M * S, budget=1 << 21)  # ~32 MB of temporaries
    bar = progress_bar(progress, L, "OFDM links")
    for s0 in starts:
        sl = slice(s0, min(s0 + step, L))
        d = np.exp(-2j * np.pi * df * tau[sl, :, None] * kappa[None, None, :])  # (l, P, S)
        w = a[sl] * g[sl, :, None]
        y = np.swapaxes(w, 1, 2) @ d
        if cfg.noise != "none":
            y += complex_noise(gen, y.shape, nv[sl])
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
