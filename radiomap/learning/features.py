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

Imports numpy only (the configuration under ``TYPE_CHECKING``).
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .config import LearnModelConfig

__all__ = ["INPUT_MODES", "features_per_sample", "direction_grid", "cir_features"]

INPUT_MODES = ("reim", "real", "abs", "cov")
"""How a complex CIR becomes real network input (see the module docstring)."""


def features_per_sample(input_mode: str, n_antennas: int) -> int:
    """Real input values per delay sample: ``2 A`` (``reim``), ``A`` (``real``, ``abs``), ``A^2`` (``cov``)."""
    a = n_antennas
    return {"reim": 2 * a, "real": a, "abs": a, "cov": a * a}[input_mode]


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
        A for ``real`` and ``abs``, A^2 for ``cov`` (powers, then re and im of the cross products).
    """
    c = _check_cirs(cirs, cfg.n_samples, cfg.n_antennas)[:, :cfg.used_samples]
    scale = np.abs(c).reshape(len(c), -1).max(axis=1)
    scale[scale == 0] = 1.0
    c = c / scale[:, None, None]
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
    return x.reshape(len(c), cfg.n_tokens, cfg.patch * x.shape[-1])
