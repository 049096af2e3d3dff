"""Scores of range estimates against a dataset's labels: per-direction range accuracy, and the
positioning and mapping metrics of a trajectory (radio point cloud paper, Figs. 2-3).

* :func:`range_accuracy`: detections, false alarms, misses and range errors per direction bin.
* :func:`evaluate_sequence`: the UE poses by alignment to the known BS (heading known, and with
  ``with_icp`` the heading by ICP; :mod:`radiomap.positioning.alignment`), the UE RMSE, and the Chamfer
  distance (:func:`radiomap.metrics.chamfer_distance`: 0.5 x (mean NN distance est -> true + mean NN
  distance true -> est), not squared) of the map accumulated up to each step against all true RPs of
  the trajectory; the paper's eq. 19 as printed is the sum of the two means (``*_sum_m``).
* :func:`statistical_outlier_filter`: Open3D's statistical outlier removal, for the filtered final Chamfer.

Used by ``radiomap learn eval`` and the radio point cloud reproduction; imports the alignment, the
metrics and Open3D only when called.
"""
from __future__ import annotations

import numpy as np

__all__ = ["evaluate_sequence", "range_accuracy", "statistical_outlier_filter"]


def evaluate_sequence(est, ds, align_cfg=None, with_icp: bool = True) -> dict:
    """Positioning and mapping metrics of range estimates on a trajectory dataset.

    Parameters
    ----------
    est : RangeEstimates
        (T, M) estimates for the T steps of ``ds`` (in order).
    ds : LearnDataset
        The trajectory dataset (true poses, true RPs).
    align_cfg : AlignConfig, optional
    with_icp : bool
        Also run the unknown-heading variant.

    Returns
    -------
    dict
        ``ue_errors_m`` (T,), ``ue_rmse_m``, ``chamfer_m`` (T,) of the map after each step,
        ``chamfer_first_m``, ``chamfer_final_m``, their ``*_sum_m`` (eq. 19 as printed), ``n_points``,
        the ``alignment`` result, and with ``with_icp`` the same under ``icp`` plus ``heading_errors_deg``
        and ``heading_rmse_deg`` (steps 1..T-1; step 0 is the known start).
    """
    from ..metrics import chamfer_distance, position_errors, rmse
    from ..positioning.alignment import align_known_heading, align_unknown_heading

    ref = ds.true_map

    def metrics(al) -> dict:
        err = position_errors(al.ue_positions, ds.ue_positions)
        ch = np.full(len(al), np.nan)
        for t in range(len(al)):  # the map after step t (eq. 15 up to t)
            m = al.map_points(t + 1)
            if len(m) and len(ref):
                ch[t] = chamfer_distance(m, ref)
        fin = ch[np.isfinite(ch)]
        out = {"ue_errors_m": err, "ue_rmse_m": rmse(err), "chamfer_m": ch,
               "chamfer_first_m": float(fin[0]) if fin.size else float("nan"),
               "chamfer_final_m": float(ch[-1]) if len(ch) else float("nan"),
               "n_points": int(len(al.map_points())), "alignment": al}
        final = al.map_points()
        if len(final) > 10 and len(ref):
            kept = statistical_outlier_filter(final)
            out["chamfer_final_filtered_m"] = chamfer_distance(final[kept], ref)
            out["n_points_filtered"] = int(kept.sum())
        out["chamfer_first_sum_m"] = 2 * out["chamfer_first_m"]
        out["chamfer_final_sum_m"] = 2 * out["chamfer_final_m"]
        return out

    res = metrics(align_known_heading(est, ds.bs_position, ds.headings_rad))
    if with_icp:
        al = align_unknown_heading(est, ds.bs_position, float(ds.headings_rad[0]), align_cfg)
        icp = metrics(al)
        he = np.degrees(np.angle(np.exp(1j * (al.headings_rad - ds.headings_rad))))
        icp["heading_errors_deg"] = he
        icp["heading_rmse_deg"] = float(np.sqrt(np.mean(he[1:] ** 2))) if len(he) > 1 else float("nan")
        res["icp"] = icp
    return res


def statistical_outlier_filter(points: np.ndarray, nb_neighbors: int = 10, std_ratio: float = 1.0) -> np.ndarray:
    """(N,) bool: points kept by Open3D's statistical outlier removal (mean distance to ``nb_neighbors``
    neighbours within ``std_ratio`` standard deviations of the cloud's average)."""
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    _, idx = pcd.remove_statistical_outlier(nb_neighbors=nb_neighbors, std_ratio=std_ratio)
    keep = np.zeros(len(points), dtype=bool)
    keep[np.asarray(idx, dtype=np.int64)] = True
    return keep


def range_accuracy(est, ds) -> dict:
    """Per-direction detection and range errors against the dataset labels.

    Parameters
    ----------
    est : RangeEstimates
        (N, M) estimates of the N examples of ``ds``.
    ds : LearnDataset
        Labels ``bs_range_m``, ``bs_mask``, ``rp_range_m``, ``rp_mask`` (N, M).

    Returns
    -------
    dict
        ``rp_detected`` (bins detected and true), ``rp_false_alarms``, ``rp_missed`` (counts),
        ``rp_range_mae_m`` and ``rp_range_median_m`` over the detected true bins [m],
        ``bs_direction_correct`` (share of examples whose BS bins equal the labels) and
        ``bs_range_mae_m`` [m].
    """
    both = est.rp_valid & ds.rp_mask
    fa = est.rp_valid & ~ds.rp_mask
    miss = ~est.rp_valid & ds.rp_mask
    bs_bin_ok = np.all(est.bs_valid == ds.bs_mask, axis=1)
    d = np.abs(est.rp_range_m[both] - ds.rp_range_m[both])
    bs_err = np.abs(np.sum(est.bs_range_m * est.bs_valid, 1) - np.sum(ds.bs_range_m * ds.bs_mask, 1))
    return {"rp_detected": int(both.sum()), "rp_false_alarms": int(fa.sum()), "rp_missed": int(miss.sum()),
            "rp_range_mae_m": float(d.mean()) if d.size else float("nan"),
            "rp_range_median_m": float(np.median(d)) if d.size else float("nan"),
            "bs_direction_correct": float(bs_bin_ok.mean()), "bs_range_mae_m": float(bs_err.mean())}
