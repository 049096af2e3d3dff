"""Evaluation of the multi-hypothesis detector and the NN filter against ground truth over detection
thresholds (Kaltiokallio et al., SPAWC 2024, Fig. 2 and eq. 22).

:func:`beta_sweep` takes every local minimum of each step once and re-applies the threshold ``beta``:
per value, the position RMSE of three selection rules among the kept hypotheses (global minimum,
oracle, inverse-cost weighted average) and of the RW and RW+C filters fed with them.
"""
from __future__ import annotations

import numpy as np

from ..metrics.position import rmse
from ..metrics.slam import ue_state_errors
from .nearest_neighbour import NNFilterConfig, controls_from_track, filter_hypotheses

__all__ = ["beta_sweep"]


def beta_sweep(all_hyps: list, truth: np.ndarray, betas: np.ndarray) -> dict[str, list]:
    """Global minimum, oracle, weighted average and filter position RMSE per beta (paper Fig. 2, eq. 22).

    Parameters
    ----------
    all_hyps : list of list of UEMeasurement
        Per step (K), the hypotheses of every local minimum (a detector with ``beta = inf``).
    truth : (K, 4) float
        True UE states (x, y [m], heading [rad], clock [m]); the RW+C filter's controls are the true
        translations (:func:`~radiomap.slam.nearest_neighbour.controls_from_track`).
    betas : (B,) float
        Detection thresholds: a step keeps the hypotheses with cost <= (1 + beta) times its least.

    Returns
    -------
    dict of lists (B entries each)
        ``beta``; position RMSE [m] of choosing the ``global_min`` (least cost), the ``oracle``
        (nearest the truth) and the inverse-cost ``weighted_average`` (of squared errors) among the kept
        hypotheses; ``filter_rw`` / ``filter_rwc`` the position RMSE of the NN filter (RW / RW+C) fed
        with them; ``mean_hypotheses`` kept per step.
    """
    out = {k: [] for k in ("beta", "global_min", "oracle", "weighted_average", "filter_rw", "filter_rwc",
                           "mean_hypotheses")}
    for beta in betas:
        sel = []
        for h in all_hyps:
            if not h:
                sel.append([])
                continue
            c = np.array([x.cost for x in h])
            sel.append([x for x in h if x.cost <= (1 + beta) * c.min()])
        e_g, e_o, e_w = [], [], []
        for k, h in enumerate(sel):
            if not h:
                continue
            p = np.array([x.state[:2] for x in h])
            c = np.array([x.cost for x in h])
            e = np.sum((p - truth[k, :2]) ** 2, axis=1)
            e_g.append(e[np.argmin(c)])
            e_o.append(e.min())
            w = 1.0 / np.maximum(c, 1e-300)
            e_w.append(np.sum(w / w.sum() * e))
        out["beta"].append(float(beta))
        out["global_min"].append(float(np.sqrt(np.mean(e_g))))
        out["oracle"].append(float(np.sqrt(np.mean(e_o))))
        out["weighted_average"].append(float(np.sqrt(np.mean(e_w))))
        out["mean_hypotheses"].append(float(np.mean([len(h) for h in sel])))
        for name, cfg in (("filter_rw", NNFilterConfig.random_walk()), ("filter_rwc", NNFilterConfig.random_walk_control())):
            est, _ = filter_hypotheses(sel, cfg, controls_from_track(truth))
            out[name].append(rmse(ue_state_errors(est, truth)["position"]))
    return out
