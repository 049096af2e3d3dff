"""Errors of a bistatic SLAM run against ground truth: UE state errors (position, heading, clock), their
RMSE summary, and landmark-map metrics (GOSPA and recovered incidence points) per step.

Built on :mod:`radiomap.metrics.position` (``position_errors``, ``heading_error``, ``rmse``) and
:mod:`radiomap.metrics.gospa`. States are ``(x [m], y [m], heading [rad], clock bias [m])`` rows in the
world frame, the clock as a range (``c * 1 ns = 0.2998 m``).
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..constants import SPEED_OF_LIGHT
from .gospa import gospa
from .position import heading_error, position_errors, rmse

if TYPE_CHECKING:
    from ..datasets.measurements import SlamMeasurements

__all__ = ["ue_state_errors", "ue_state_rmse_summary", "landmark_map_metrics"]

_NS_M = SPEED_OF_LIGHT * 1e-9


def ue_state_errors(est: np.ndarray, truth: np.ndarray) -> dict[str, np.ndarray]:
    """Per-step errors of UE state estimates.

    Parameters
    ----------
    est, truth : (K, 4) float
        Estimated and true UE states (x, y [m], heading [rad], clock [m]); NaN rows for missing estimates.

    Returns
    -------
    dict
        ``position`` (K,) Euclidean error [m], ``heading`` (K,) wrapped heading error in [-180, 180)
        [deg], ``clock`` (K,) signed clock error [ns]; NaN where the estimate is missing.
    """
    est = np.asarray(est, dtype=np.float64)
    truth = np.asarray(truth, dtype=np.float64)
    pos = position_errors(est[:, :2], truth[:, :2])
    head = np.rad2deg(heading_error(est[:, 2], truth[:, 2]))
    clk = (est[:, 3] - truth[:, 3]) / _NS_M
    return {"position": pos, "heading": head, "clock": clk}


def ue_state_rmse_summary(prefix: str, est: np.ndarray, truth: np.ndarray, los_truth: np.ndarray) -> dict[str, float]:
    """RMSE of UE state estimates, overall and on the LoS / NLoS steps, as flat ``prefix_...`` keys.

    Parameters
    ----------
    prefix : str
        Key prefix (e.g. ``"filter_rwc"``).
    est, truth : (K, 4) float
        Estimated and true UE states (see :func:`ue_state_errors`).
    los_truth : (K,) bool
        Steps with a (true) LoS path.

    Returns
    -------
    dict
        ``{prefix}_position_rmse_m``, ``_heading_rmse_deg``, ``_clock_rmse_ns`` (all steps),
        ``_los_position_rmse_m`` / ``_nlos_position_rmse_m`` (LoS / other steps) and
        ``_missing_steps`` (int, steps without an estimate). RMSEs over the finite errors (NaN for none).
    """
    e = ue_state_errors(est, truth)
    los_truth = np.asarray(los_truth, dtype=bool)
    return {f"{prefix}_position_rmse_m": rmse(e["position"]), f"{prefix}_heading_rmse_deg": rmse(e["heading"]),
            f"{prefix}_clock_rmse_ns": rmse(e["clock"]),
            f"{prefix}_los_position_rmse_m": rmse(e["position"][los_truth]),
            f"{prefix}_nlos_position_rmse_m": rmse(e["position"][~los_truth]),
            f"{prefix}_missing_steps": int(np.sum(~np.isfinite(e["position"])))}


def landmark_map_metrics(meas: SlamMeasurements, maps: list, c: float = 1.0, radius_m: float = 0.5
                         ) -> dict[str, float]:
    """Accuracy of per-step landmark estimates against each step's labelled true incidence points.

    Parameters
    ----------
    meas : SlamMeasurements
        The run's measurements; ``meas.incidence_points`` (P, 2) [m] holds the truth (NaN rows for
        paths without one), ``meas.indices(k)`` the paths of step k.
    maps : list of (L_k, 2) float
        Landmark estimates [m] after each step (K entries).
    c : float
        GOSPA cut-off [m] (p = 2).
    radius_m : float
        A true incidence point counts as recovered when an estimate of its step lies within this [m].

    Returns
    -------
    dict
        ``gospa_mean_m`` (mean over the steps of the per-step GOSPA distance), ``ip_recovered_fraction``
        (recovered true incidence points over all of them) and ``landmarks_per_step`` (mean count).
    """
    g, rec, n_true = [], 0, 0
    for k, est in enumerate(maps):
        i = meas.indices(k)
        ip = meas.incidence_points[i]
        ip = ip[np.all(np.isfinite(ip), axis=1)]
        est = np.asarray(est).reshape(-1, 2)
        g.append(gospa(est, ip, c=c).distance)
        if len(ip) and len(est):
            d = np.linalg.norm(ip[:, None] - est[None], axis=2).min(axis=1)
            rec += int(np.sum(d <= radius_m))
        n_true += len(ip)
    return {"gospa_mean_m": float(np.mean(g)), "ip_recovered_fraction": rec / max(n_true, 1),
            "landmarks_per_step": float(np.mean([len(m) for m in maps]))}
