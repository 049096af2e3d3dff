"""Network inputs: the direction bins and the CIR features (radio point cloud paper, eqs. 4-6).

* :func:`direction_grid`: the M azimuth bin centres ``2 pi i / M`` in the UE frame, shared by the
  labels, the network's queries, every range estimator and the alignment.
* :data:`INPUT_MODES` and :func:`cir_features`: one token per delay sample (``patch`` consecutive
  samples per token when ``patch > 1``); a token holds the 4 antennas' values. The paper's Table I
  gives a real 400 x 4 input; its text does not say how the complex CIR becomes real.
  ``input_mode = "reim"`` (the default) keeps phase: a token holds real and imaginary parts, 8 values;
  ``"real"`` is the paper's literal 4 values, the real part; ``"abs"`` uses magnitudes only (no
  angle information across antennas, for ablations); ``"cov"`` holds the per-sample antenna products
  ``h_m h_n^*`` (4 powers and the real and imaginary parts of the 6 cross terms, 16 values): they
  do not depend on the common carrier phase of a path and carry its direction directly. Every CIR
  is scaled by its largest magnitude first (per example), so the network never sees the absolute
  path loss, then optionally compressed in amplitude, ``h |h|^(gamma - 1)`` (``input_gamma``; phase
  kept), so that RP paths 15-30 dB below the LoS are not lost next to it.
* :func:`cir_peaks`: the CIR's peak structure at sub-sample precision (``LearnModelConfig.peak_features``):
  per delay sample the antenna-summed power in dB relative to the strongest sample, a local-maximum
  flag and the local maximum's fractional delay offset, from the band-limited pulse itself: for one path
  the summed power is ``|g|^2 sinc^2(B (z T_s - tau))``, so the ratio of the two neighbours of a
  maximum fixes ``tau`` exactly (:func:`sinc_peak_offset`; a parabola through the three powers is off by
  up to 0.045 samples at 100 MHz and 245.76 MHz, one through their logarithms by 0.012). Deterministic, computed from the CIR alone.

Imports numpy only (the configuration under ``TYPE_CHECKING``).
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .config import LearnModelConfig

__all__ = ["INPUT_MODES", "PEAK_FEATURES", "PEAK_FLOOR_DB", "features_per_sample", "direction_grid", "cir_features",
           "cir_peaks", "sinc_peak_offset"]

INPUT_MODES = ("reim", "real", "abs", "cov")
"""How a complex CIR becomes real network input (see the module docstring)."""

PEAK_FEATURES = 3
"""Values per delay sample that ``peak_features`` appends: power [dB re the strongest] / 40, peak flag,
fractional offset [samples] of the peak (0 off peaks); the last three of each sample's values."""
PEAK_FLOOR_DB = -40.0
"""Power floor of :func:`cir_peaks` [dB re the strongest sample]: weaker samples are never peaks."""


def features_per_sample(input_mode: str, n_antennas: int, peak_features: bool = False) -> int:
    """Real input values per delay sample: ``2 A`` (``reim``), ``A`` (``real``, ``abs``), ``A^2`` (``cov``),
    plus :data:`PEAK_FEATURES` with ``peak_features``."""
    a = n_antennas
    return {"reim": 2 * a, "real": a, "abs": a, "cov": a * a}[input_mode] + (PEAK_FEATURES if peak_features else 0)


def sinc_peak_offset(p_before: np.ndarray, p_after: np.ndarray, beta: float, n_table: int = 2001) -> np.ndarray:
    """Fractional delay offset [samples] of a peak of ``sinc^2(beta (z - tau))`` from its two neighbours.

    For a single band-limited path the power at the samples ``n - 1`` and ``n + 1`` around the maximum
    ``n`` is ``sinc^2(beta (1 + d))`` and ``sinc^2(beta (1 - d))`` with ``tau = n + d``: their amplitude ratio is
    monotonic in ``d`` over [-0.5, 0.5] (while ``1.5 beta < 1``: the neighbours lie in the main lobe) and is
    inverted through a table.

    Parameters
    ----------
    p_before, p_after : ndarray, float
        Powers (any common scale, >= 0) at the samples before and after the peak.
    beta : float
        Pulse bandwidth over the sampling rate, ``B T_s``, in (0, 2/3).

    Returns
    -------
    ndarray, float64, shape of the inputs
        ``d`` in [-0.5, 0.5]; 0 where both neighbours are 0.
    """
    if not 0.0 < beta < 2.0 / 3.0:
        raise ValueError(f"beta = bandwidth / sampling rate must be in (0, 2/3) for the peak offset; got {beta}")
    d = np.linspace(-0.5, 0.5, n_table)
    lr = np.log(np.abs(np.sinc(beta * (1.0 - d))) + 1e-300) - np.log(np.abs(np.sinc(beta * (1.0 + d))) + 1e-300)
    with np.errstate(divide="ignore", invalid="ignore"):
        x = 0.5 * (np.log(np.maximum(p_after, 1e-300)) - np.log(np.maximum(p_before, 1e-300)))
    x = np.where(np.isfinite(x), x, 0.0)
    return np.interp(x, lr, d)


def cir_peaks(cirs: np.ndarray, beta: float, floor_db: float = PEAK_FLOOR_DB) -> np.ndarray:
    """Per-sample peak structure of multi-antenna CIRs (see the module docstring).

    Parameters
    ----------
    cirs : (N, Z, A) complex
    beta : float
        ``B T_s`` (:func:`sinc_peak_offset`).
    floor_db : float
        Samples below this [dB re each CIR's strongest] are no peaks and read ``floor_db``.

    Returns
    -------
    (N, Z, 3) float32
        ``[power_db / 40, is_peak, offset]``: the antenna-summed power ``sum_a |h_a|^2`` in dB re the CIR's
        strongest sample (clipped at ``floor_db``) over 40; 1 at strict local maxima (above the sample
        before, at least the one after; the first and last samples are never peaks) above the floor, else
        0; the peak's fractional delay offset in [-0.5, 0.5] samples (the path at sample ``z + offset``), 0
        elsewhere. All 0 for a CIR that is 0 everywhere.
    """
    c = np.asarray(cirs)
    p = np.sum(c.real ** 2 + c.imag ** 2, axis=-1, dtype=np.float64)            # (N, Z)
    top = p.max(axis=1, keepdims=True) if p.shape[1] else np.zeros((len(p), 1))
    top = np.where(top > 0, top, 1.0)
    with np.errstate(divide="ignore"):
        db = np.maximum(10.0 * np.log10(p / top), floor_db)
    db = np.where(p > 0, db, floor_db)
    peak = np.zeros(p.shape, dtype=bool)
    if p.shape[1] >= 3:
        mid = p[:, 1:-1]
        peak[:, 1:-1] = (mid > p[:, :-2]) & (mid >= p[:, 2:]) & (db[:, 1:-1] > floor_db)
    off = np.zeros(p.shape)
    n, z = np.nonzero(peak)
    off[n, z] = sinc_peak_offset(p[n, z - 1], p[n, z + 1], beta)
    out = np.stack([db / 40.0, peak.astype(np.float64), off], axis=-1)
    out[np.all(p == 0, axis=1)] = 0.0
    return out.astype(np.float32)


def direction_grid(n_directions: int = 36) -> np.ndarray:
    """Direction bin centres ``theta_i = 2 pi i / M`` [rad] in the UE frame (azimuth from the heading, CCW).

    Returns
    -------
    (M,) float64
    """
    if n_directions < 1:
        raise ValueError(f"n_directions must be >= 1; got {n_directions}")
    return 2.0 * np.pi * np.arange(n_directions) / n_directions


def _check_cirs(cirs: np.ndarray, n_samples: int, n_antennas: int) -> np.ndarray:
    """CIRs as (N, Z, A) complex (a single (Z, A) CIR gets N = 1); ValueError on a wrong shape, dtype or NaN."""
    c = np.asarray(cirs)
    if c.ndim == 2:
        c = c[None]
    if c.ndim != 3 or c.shape[1:] != (n_samples, n_antennas):
        raise ValueError(f"CIRs must be (N, {n_samples}, {n_antennas}) complex (N examples, Z delay samples, "
                         f"antennas); got {np.shape(cirs)}")
    if not np.iscomplexobj(c):
        raise ValueError(f"CIRs must be complex; got dtype {c.dtype}")
    if not np.all(np.isfinite(c)):
        raise ValueError("CIRs must be finite; got NaN or inf")
    return c


def cir_features(cirs: np.ndarray, cfg: LearnModelConfig) -> np.ndarray:
    """Network input tokens from complex CIRs.

    Parameters
    ----------
    cirs : (N, Z, A) complex
        Discrete-time CIRs (eq. 3) of the A UE antennas, columns as in eq. 4.
    cfg : LearnModelConfig

    Returns
    -------
    (N, Z' / patch, patch * F) float32
        ``Z' = cfg.used_samples`` (the first ``input_samples`` delay samples, or all Z).
        Per-example normalised (largest magnitude 1) features: F = 2A (re, im) for ``reim``,
        A for ``real`` and ``abs``, A^2 for ``cov`` (powers, then re and im of the cross products); with
        ``cfg.peak_features`` each sample's values end with the 3 of :func:`cir_peaks` (computed on the
        CIR before the amplitude compression).
    """
    c = _check_cirs(cirs, cfg.n_samples, cfg.n_antennas)[:, :cfg.used_samples]
    scale = np.abs(c).reshape(len(c), -1).max(axis=1)
    scale[scale == 0] = 1.0
    c = c / scale[:, None, None]
    peaks = cir_peaks(c, cfg.bandwidth_hz / cfg.sampling_rate_hz) if cfg.peak_features else None
    if cfg.input_gamma != 1.0:
        mag = np.abs(c)
        c = c * np.where(mag > 0, mag, 1.0) ** (cfg.input_gamma - 1.0)
    if cfg.input_mode == "cov":
        a = c.shape[-1]
        iu, ju = np.triu_indices(a, 1)
        cross = c[..., iu] * np.conj(c[..., ju])
        x = np.concatenate([np.abs(c) ** 2, cross.real, cross.imag], axis=-1)
    elif cfg.input_mode == "reim":
        x = np.concatenate([c.real, c.imag], axis=-1)
    elif cfg.input_mode == "real":
        x = c.real
    else:
        x = np.abs(c)
    x = x.astype(np.float32)
    if peaks is not None:
        x = np.concatenate([x, peaks], axis=-1)
    return x.reshape(len(c), cfg.n_tokens, cfg.patch * x.shape[-1])
