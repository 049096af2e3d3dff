"""Direction-wise range estimates, the output of every range estimator (network, CLEAN, refine, snap).

:class:`RangeEstimates` holds per CIR and direction bin (UE frame, :func:`~radiomap.learning.features.direction_grid`)
the ranges towards the BS and a reflection point and which bins are detected; it is what the alignment and
mapping (:mod:`radiomap.positioning.alignment`) read. Files: an npz tagged ``radiomap.range_estimates``.

The detection rule (:meth:`RangeEstimates.from_ranges`; not specified by the paper, which reconstructs
"only directions with valid paths"): the BS is the single direction with the largest BS range (eq. 11's
single-BS case); an RP direction is valid where its range exceeds a threshold (for the network, chosen after
training on the validation split: largest F1 score of detection against the masks).
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..io import load_npz, save_npz
from .features import direction_grid

__all__ = ["RangeEstimates", "ESTIMATES_FORMAT"]

ESTIMATES_FORMAT = "radiomap.range_estimates"
"""The format tag of a saved :class:`RangeEstimates`."""


@dataclass
class RangeEstimates:
    """Direction-wise range estimates (eq. 10) for N CIRs.

    Attributes
    ----------
    bs_range_m, rp_range_m : (N, M) float64
        Predicted ranges [m] towards the BS and a reflection point for each direction bin.
    bs_valid, rp_valid : (N, M) bool
        Detected directions: for the BS the single direction with the largest range (the paper's
        single-BS case, eq. 11); for RPs every direction whose range exceeds ``threshold_m``.
    directions_rad : (M,) float64
        Bin centres in the UE frame (azimuth from the heading, counter-clockwise).
    threshold_m : float
    """

    bs_range_m: np.ndarray
    rp_range_m: np.ndarray
    bs_valid: np.ndarray
    rp_valid: np.ndarray
    directions_rad: np.ndarray
    threshold_m: float

    def __len__(self) -> int:
        return int(len(self.bs_range_m))

    def save(self, path: str | os.PathLike) -> Path:
        """Write the estimates (npz tagged ``radiomap.range_estimates``, atomically)."""
        return save_npz(path, ESTIMATES_FORMAT,
                        {k: getattr(self, k) for k in ("bs_range_m", "rp_range_m", "bs_valid", "rp_valid",
                                                       "directions_rad")} | {"threshold_m": self.threshold_m})

    @classmethod
    def load(cls, path: str | os.PathLike) -> "RangeEstimates":
        """Read estimates written by :meth:`save`."""
        d = load_npz(path, ESTIMATES_FORMAT,
                     ("bs_range_m", "rp_range_m", "bs_valid", "rp_valid", "directions_rad", "threshold_m"))
        return cls(d["bs_range_m"], d["rp_range_m"], d["bs_valid"].astype(bool), d["rp_valid"].astype(bool),
                   d["directions_rad"], float(d["threshold_m"]))

    @classmethod
    def from_ranges(cls, bs_range_m: np.ndarray, rp_range_m: np.ndarray, threshold_m: float) -> "RangeEstimates":
        """Apply the detection rule to raw (N, M) range predictions."""
        bs = np.asarray(bs_range_m, dtype=np.float64)
        rp = np.asarray(rp_range_m, dtype=np.float64)
        if bs.ndim != 2 or bs.shape != rp.shape:
            raise ValueError(f"bs_range_m and rp_range_m must be the same (N, M); got {bs.shape} and {rp.shape}")
        bs_valid = np.zeros(bs.shape, dtype=bool)
        if bs.size:
            bs_valid[np.arange(len(bs)), np.argmax(bs, axis=1)] = True
        return cls(bs, rp, bs_valid, rp > threshold_m, direction_grid(bs.shape[1]), float(threshold_m))

