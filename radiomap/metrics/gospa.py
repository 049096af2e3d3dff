"""Generalized optimal sub-pattern assignment (GOSPA) metric for sets of points (landmark maps).

Rahmathullah, Garcia-Fernandez, Svensson, "Generalized optimal sub-pattern assignment metric", FUSION
2017, with ``alpha = 2``::

    d = ( min_assignment sum_assigned d(x, y)^p + c^p / 2 (|X| + |Y| - 2 * #assigned) )^(1/p)

where only pairs closer than the cut-off ``c`` are assigned (others are missed / false points, each
costing ``c^p / 2``). Solved exactly by the Hungarian algorithm on ``min(d, c)^p``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["GOSPA", "gospa"]


@dataclass
class GOSPA:
    """GOSPA value and its decomposition.

    Attributes
    ----------
    distance : float
        The metric [m].
    localization : float
        ``sum of d^p`` over assigned pairs (before the 1/p root) [m^p].
    missed, false : int
        Number of true points left unassigned, and of estimated points left unassigned.
    assigned : int
        Number of assigned pairs.
    """

    distance: float
    localization: float
    missed: int
    false: int
    assigned: int


def gospa(estimated: np.ndarray, truth: np.ndarray, c: float = 1.0, p: float = 2.0) -> GOSPA:
    """GOSPA between an estimated and a true point set (alpha = 2).

    Parameters
    ----------
    estimated : (N, D) float
        Estimated points [m] (N may be 0).
    truth : (M, D) float
        True points [m] (M may be 0).
    c : float
        Cut-off distance [m] (> 0).
    p : float
        Order (>= 1).

    Returns
    -------
    GOSPA
    """
    from scipy.optimize import linear_sum_assignment

    if not c > 0:
        raise ValueError(f"c must be > 0; got {c}")
    if not p >= 1:
        raise ValueError(f"p must be >= 1; got {p}")
    x = np.asarray(estimated, dtype=np.float64)
    y = np.asarray(truth, dtype=np.float64)
    if x.size == 0:
        x = x.reshape(0, y.shape[1] if y.ndim == 2 else 2)
    if y.size == 0:
        y = y.reshape(0, x.shape[1])
    if x.ndim != 2 or y.ndim != 2 or x.shape[1] != y.shape[1]:
        raise ValueError(f"estimated and truth must be (N, D) and (M, D); got {x.shape} and {y.shape}")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise ValueError("points must be finite; got NaN/inf")
    n, m = len(x), len(y)
    if n == 0 or m == 0:
        total = 0.5 * c ** p * (n + m)
        return GOSPA(float(total ** (1 / p)), 0.0, m, n, 0)
    d = np.linalg.norm(x[:, None, :] - y[None, :, :], axis=2)
    cost = np.minimum(d, c) ** p
    ri, ci = linear_sum_assignment(cost)
    real = d[ri, ci] < c
    loc = float(np.sum(d[ri, ci][real] ** p))
    k = int(real.sum())
    total = loc + 0.5 * c ** p * (n + m - 2 * k)
    return GOSPA(float(total ** (1 / p)), loc, m - k, n - k, k)
