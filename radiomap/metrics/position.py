"""Positioning errors."""
from __future__ import annotations

import numpy as np

__all__ = ["position_errors", "rmse", "mae", "submeter_rate", "heading_error"]


def _pair(est: np.ndarray, true: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    e = np.asarray(est, dtype=float)
    t = np.asarray(true, dtype=float)
    if e.shape != t.shape:
        raise ValueError(f"estimate and truth must have the same shape; got {e.shape} and {t.shape}")
    return e, t


def position_errors(est: np.ndarray, true: np.ndarray) -> np.ndarray:
    """Euclidean errors.

    Parameters
    ----------
    est, true : (N, D) float
        Estimated and true positions [m] (D = 2 or 3).

    Returns
    -------
    (N,) float
        ``|est - true|`` [m]; NaN where the estimate is missing (NaN).
    """
    e, t = _pair(est, true)
    if e.ndim != 2:
        raise ValueError(f"positions must be (N, D); got {e.shape}")
    return np.linalg.norm(e - t, axis=1)


def rmse(errors: np.ndarray) -> float:
    """Root-mean-square of the finite errors (NaN for none)."""
    e = np.asarray(errors, dtype=float)
    e = e[np.isfinite(e)]
    return float(np.sqrt(np.mean(e ** 2))) if e.size else float("nan")


def mae(errors: np.ndarray) -> float:
    """Mean absolute value of the finite errors (NaN for none)."""
    e = np.asarray(errors, dtype=float)
    e = e[np.isfinite(e)]
    return float(np.mean(np.abs(e))) if e.size else float("nan")


def submeter_rate(errors: np.ndarray, threshold_m: float = 1.0, count_missing: bool = True) -> float:
    """Fraction of errors below ``threshold_m``; missing (NaN) estimates count as failures by default."""
    e = np.asarray(errors, dtype=float)
    if not count_missing:
        e = e[np.isfinite(e)]
    if e.size == 0:
        return float("nan")
    return float(np.mean(np.nan_to_num(e, nan=np.inf) < threshold_m))


def heading_error(est: np.ndarray, true: np.ndarray) -> np.ndarray:
    """Wrapped angle differences ``est - true`` in [-pi, pi) [rad]."""
    e, t = _pair(est, true)
    return (e - t + np.pi) % (2 * np.pi) - np.pi
