"""Matching estimated paths to true ones (for accuracy figures and benchmarks)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from ..geometry.frames import angles_to_directions
from ..constants import SPEED_OF_LIGHT
from .common import PathEstimates

__all__ = ["fold_front", "match_paths", "PathMatch", "match_true_orders"]


def fold_front(azimuth: np.ndarray) -> np.ndarray:
    """Map azimuths [rad] to the front half-space [-pi/2, pi/2] (``az -> pi - az`` behind the array): what a
    y-z URA measures (it cannot tell front from back)."""
    az = np.asarray(azimuth, dtype=np.float64)
    folded = np.where(az > np.pi / 2, np.pi - az, np.where(az < -np.pi / 2, -np.pi - az, az))
    return folded


@dataclass
class PathMatch:
    """One-to-one assignment of true paths to estimates.

    Attributes
    ----------
    est_index : (P,) int64
        Matched estimate of each true path, -1 when none within the gates.
    range_err_m, angle_err_rad, azimuth_err_rad, elevation_err_rad : (P,) float
        Errors of the matched pairs (NaN when unmatched); ``angle_err`` is the great-circle angle.
    """

    est_index: np.ndarray
    range_err_m: np.ndarray
    angle_err_rad: np.ndarray
    azimuth_err_rad: np.ndarray
    elevation_err_rad: np.ndarray

    @property
    def recovered(self) -> np.ndarray:
        return self.est_index >= 0


def match_paths(est: PathEstimates, delay_s, azimuth, elevation, range_tol_m: float = 0.3,
                angle_tol_rad: float = np.deg2rad(1.0), fold: bool = True) -> PathMatch:
    """Optimal one-to-one matching (Hungarian) of true paths to estimates within range and angle gates.

    Parameters
    ----------
    est : PathEstimates
        Estimates of one link (angles in the array frame).
    delay_s, azimuth, elevation : (P,) float
        True delays [s] and angles [rad] in the same frame.
    range_tol_m, angle_tol_rad : float
        Gates: ``|c d_tau| <= range_tol_m`` and great-circle angle ``<= angle_tol_rad``.
    fold : bool
        Fold the true azimuths into the front half-space first (:func:`fold_front`).
    """
    tau = np.asarray(delay_s, dtype=np.float64).reshape(-1)
    az = np.asarray(azimuth, dtype=np.float64).reshape(-1)
    el = np.asarray(elevation, dtype=np.float64).reshape(-1)
    if fold:
        az = fold_front(az)
    P, K = len(tau), len(est)
    idx = np.full(P, -1, dtype=np.int64)
    nan = np.full(P, np.nan)
    if P == 0 or K == 0:
        return PathMatch(idx, nan, nan.copy(), nan.copy(), nan.copy())
    dr = (est.delay_s[None, :] - tau[:, None]) * SPEED_OF_LIGHT
    u_t = angles_to_directions(az, el)
    u_e = angles_to_directions(est.azimuth, est.elevation)
    ang = np.arccos(np.clip(u_t @ u_e.T, -1.0, 1.0))
    ok = (np.abs(dr) <= range_tol_m) & (ang <= angle_tol_rad)
    cost = np.where(ok, (dr / range_tol_m) ** 2 + (ang / angle_tol_rad) ** 2, 1e6)
    r, c = linear_sum_assignment(cost)
    good = ok[r, c]
    idx[r[good]] = c[good]
    m = idx >= 0
    rng, an, ea, ee = nan.copy(), nan.copy(), nan.copy(), nan.copy()
    rng[m] = dr[m, idx[m]]
    an[m] = ang[m, idx[m]]
    ea[m] = est.azimuth[idx[m]] - az[m]
    ee[m] = est.elevation[idx[m]] - el[m]
    return PathMatch(idx, rng, an, ea, ee)


def match_true_orders(paths, m: dict, gate: float) -> np.ndarray:
    """True order of each estimated path: that of the nearest traced path of its link.

    Parameters
    ----------
    paths : radiomap.Paths
        The traced (true) paths.
    m : dict
        Estimated paths as arrays of one length: ``bs``, ``ue`` (int), ``delay_s`` [s], ``azimuth``,
        ``elevation`` [rad] (BS frame, as ``paths.aod``).
    gate : float
        Largest normalised distance ``sqrt((dt / 1 ns)^2 + (daz / 2 deg)^2 + (del / 2 deg)^2)`` of a match.

    Returns
    -------
    (N,) int64
        ``paths.order`` of the match, -2 when no traced path of the link is within ``gate``.
    """
    order = np.full(len(m["delay_s"]), -2, dtype=np.int64)
    if len(paths) == 0 or len(order) == 0:
        return order
    key_p = paths.bs * (paths.ue.max() + 1) + paths.ue
    key_m = m["bs"] * (paths.ue.max() + 1) + m["ue"]
    srt = np.argsort(key_p, kind="stable")
    lo = np.searchsorted(key_p[srt], key_m, "left")
    hi = np.searchsorted(key_p[srt], key_m, "right")
    width = int((hi - lo).max()) if len(lo) else 0
    if width == 0:
        return order
    cand = lo[:, None] + np.arange(width)[None]
    ok = cand < hi[:, None]
    idx = srt[np.minimum(cand, len(srt) - 1)]
    dt = (paths.delay_s[idx] - m["delay_s"][:, None]) / 1e-9
    da = ((paths.aod[idx, 0] - m["azimuth"][:, None] + np.pi) % (2 * np.pi) - np.pi) / np.deg2rad(2.0)
    de = (paths.aod[idx, 1] - m["elevation"][:, None]) / np.deg2rad(2.0)
    d = np.where(ok, np.sqrt(dt ** 2 + da ** 2 + de ** 2), np.inf)
    j = np.argmin(d, axis=1)
    best = d[np.arange(len(d)), j]
    hit = best < gate
    order[hit] = paths.order[idx[np.arange(len(d)), j]][hit]
    return order
