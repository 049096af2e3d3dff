"""Noise and link budget: dBm conversions, the link-budget noise variance, complex white noise.

See :mod:`radiomap.channel` for the noise model of each observation kind.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

__all__ = ["NOISE_MODES", "dbm_to_w", "link_budget_noise_var", "check_noise_mode", "noise_variances", "complex_noise",
           "LinkBudgetConfig"]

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


def check_noise_mode(mode: str, snr_db: float | None) -> None:
    """Raise ValueError for an unknown noise mode or a missing / non-finite SNR."""
    if mode not in NOISE_MODES:
        raise ValueError(f"noise must be one of {NOISE_MODES}; got {mode!r}")
    if mode == "snr" and (snr_db is None or not np.isfinite(snr_db)):
        raise ValueError(f"noise='snr' needs a finite snr_db; got {snr_db}")


def noise_variances(mode: str, snr_db: float, link_power: np.ndarray, budget_var: float) -> np.ndarray:
    """(L,) noise variance per link: 0, the link-budget value, or the link's path power over the SNR."""
    if mode == "none":
        return np.zeros(len(link_power))
    if mode == "link_budget":
        return np.full(len(link_power), budget_var)
    if np.any(link_power == 0):
        log.warning("%d links carry no path: their noise variance for noise='snr' is set to 0",
                    int(np.sum(link_power == 0)))
    return link_power / 10.0 ** (snr_db / 10.0)


def complex_noise(rng: np.random.Generator, shape: tuple, var: np.ndarray) -> np.ndarray:
    """Circular complex Gaussian noise of ``shape`` with variance ``var[i]`` along the first axis."""
    w = rng.standard_normal((*shape, 2))  # (..., re / im), scaled in place and viewed as complex: no temporaries
    w *= np.sqrt(np.asarray(var, dtype=np.float64) / 2.0).reshape(-1, *([1] * len(shape)))
    return w.view(np.complex128)[..., 0]


@dataclass
class LinkBudgetConfig:
    """The noise and link-budget fields shared by :class:`~radiomap.channel.cir.CIRConfig` and
    :class:`~radiomap.channel.ofdm.OFDMConfig` (not a TOML section of its own).

    Attributes
    ----------
    clock_offset_s : float
        Added to every delay [s].
    noise : str
        ``"none"``, ``"snr"`` or ``"link_budget"`` (see :mod:`radiomap.channel`).
    snr_db : float
        SNR [dB] for ``noise = "snr"``.
    tx_power_dbm, noise_psd_dbm_hz, noise_figure_db : float
        Link budget: transmit power [dBm], noise spectral density [dBm/Hz], receiver noise figure [dB].
    """

    clock_offset_s: float = 0.0
    noise: str = "link_budget"
    snr_db: float = 20.0
    tx_power_dbm: float = 10.0
    noise_psd_dbm_hz: float = -174.0
    noise_figure_db: float = 8.0

    def check_link_budget(self, section: str) -> None:
        """Raise ValueError naming ``section`` when a shared field is invalid."""
        if not np.isfinite(self.clock_offset_s):
            raise ValueError(f"{section} clock_offset_s must be finite; got {self.clock_offset_s}")
        check_noise_mode(self.noise, self.snr_db)

    @property
    def noise_bandwidth_hz(self) -> float:
        """Bandwidth [Hz] over which the receiver integrates noise (per configuration kind)."""
        raise NotImplementedError

    @property
    def n_averaged_symbols(self) -> int:
        """Symbols G averaged before estimation (1 for a CIR)."""
        return 1

    def link_budget_noise_var(self) -> float:
        """Noise variance per entry for ``noise = "link_budget"`` (see :func:`link_budget_noise_var`)."""
        return link_budget_noise_var(self.tx_power_dbm, self.noise_psd_dbm_hz, self.noise_figure_db,
                                     self.noise_bandwidth_hz, self.n_averaged_symbols)

    def noise_variances(self, link_power: np.ndarray) -> np.ndarray:
        """(L,) noise variance of each link of total path power ``link_power`` (L,)."""
        return noise_variances(self.noise, self.snr_db, link_power,
                               self.link_budget_noise_var() if self.noise == "link_budget" else 0.0)
