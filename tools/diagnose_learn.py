#!/usr/bin/env python
"""Where a range network's Chamfer distance comes from, on the reproduction's 40-step trajectories.

For a checkpoint (default: the shipped model) and each scene (two_buildings, curved, moved; the evaluation
noise seed of ``radiomap reproduce radio-point-cloud``), network alone, heading known, prints:

* detection: RP bins detected / missed / false alarms, the empty-class probability of the false alarms
  and of the true detections (``bins`` and ``peaks`` heads);
* range errors on the detected true bins: signed mean and median, quantiles of the absolute error, the
  share of gross errors (> 5 m), the error by true range band, and per direction bin;
* the two halves of the Chamfer distance (mean NN distance estimate -> truth and truth -> estimate), the
  share of map points more than 5 m from any true RP, and the step whose points lie farthest from the truth;
* what the final Chamfer would be with one cause removed (``what_if``): without the false alarms; with the
  true ranges on every detected bin (false alarms kept / dropped) or on one true-range band only; with the
  range errors scaled by 0.5 and 0.25; with the true BS range (the UE placement); with the true ranges
  rounded to the bins' centres (the bin layout without offsets); and a label check: every labelled RP
  lies at ``UE + range x (its bin's direction, rotated by the heading)`` (largest distance, m);
* with a ``bins`` head: the final Chamfer for each range read-out (``argmax``, ``mean``; a ``peaks`` head: its
  own) and RP detection
  threshold on the empty-class probability (0.5 is the model's rule; the others are diagnostics on the
  evaluation trajectory itself, not a way to choose a threshold).

``--peaks DATA.npz [--examples N]`` checks instead how precise the CIR's interpolated peaks
(:func:`radiomap.learning.features.cir_peaks`, the input of the ``peaks`` head) are on a training set, against
the labels' true path lengths (``peak_precision``): the distance of every labelled RP path (and of the LoS) to
the nearest interpolated peak, how often that peak is the RP's own (no other path of the example lies nearer
to it), and the delay gap from each RP path to the nearest other path.

    .venv/bin/python tools/diagnose_learn.py [CHECKPOINT] [--scenes two_buildings curved moved] [--threads 1]
    .venv/bin/python tools/diagnose_learn.py --peaks out/rpc/train_randomised.npz --examples 3000
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402


def _raw_outputs(est, cirs: np.ndarray) -> np.ndarray:
    """(N, 2, M, 2 K + 1) raw head outputs of a ``bins`` network ((N, 2, M, 3 S + 1) of a ``peaks`` one)."""
    import torch

    from radiomap.learning import cir_features
    from radiomap.learning.model import torch_threads

    with torch_threads(est.threads), torch.no_grad():
        x = torch.from_numpy(cir_features(cirs, est.cfg)).to(est.device)
        return est.model(x).float().cpu().numpy()


def diagnose(est, ds) -> dict:
    """The figures listed in the module docstring for range estimator ``est`` on trajectory dataset ``ds``."""
    from scipy.spatial import cKDTree

    from radiomap.learning import evaluate_sequence, range_accuracy

    r = est(ds.cir)
    res = evaluate_sequence(r, ds, with_icp=False)
    acc = range_accuracy(r, ds)
    both = r.rp_valid & ds.rp_mask
    err = r.rp_range_m - ds.rp_range_m
    e = err[both]
    tr = ds.rp_range_m[both]
    bands = {}
    for lo, hi in ((0, 40), (40, 60), (60, 100), (100, 1e9)):
        s = (tr >= lo) & (tr < hi)
        if s.any():
            bands[f"{lo}-{hi if hi < 1e9 else 'inf'} m"] = (int(s.sum()), float(np.abs(e[s]).mean()), float(e[s].mean()))
    al = res["alignment"]
    pts, ref = al.map_points(), ds.true_map
    d_et = cKDTree(ref).query(pts)[0]
    d_te = cKDTree(pts).query(ref)[0]
    step = np.repeat(np.arange(len(ds)), r.rp_valid.sum(1))
    per_step = np.array([d_et[step == t].mean() if np.any(step == t) else np.nan for t in range(len(ds))])
    out = {"ue_rmse_m": res["ue_rmse_m"], "chamfer_first_m": res["chamfer_first_m"],
           "chamfer_final_m": res["chamfer_final_m"], "n_points": len(pts), "reference_points": len(ref), **acc,
           "signed_mean_m": float(e.mean()), "signed_median_m": float(np.median(e)),
           "abs_quantiles_m": dict(zip(("50", "75", "90", "95", "99"), np.quantile(np.abs(e), [.5, .75, .9, .95, .99]).tolist())),
           "share_within_1m": float((np.abs(e) < 1).mean()), "share_over_5m": float((np.abs(e) > 5).mean()),
           "bands": bands, "est_to_true_m": float(d_et.mean()), "true_to_est_m": float(d_te.mean()),
           "map_points_over_5m": float((d_et > 5).mean()),
           "worst_step": int(np.nanargmax(per_step)), "worst_step_mean_m": float(np.nanmax(per_step)),
           "median_step_mean_m": float(np.nanmedian(per_step)),
           "per_direction": {"true": ds.rp_mask.sum(0).tolist(), "detected": both.sum(0).tolist(),
                             "false_alarms": (r.rp_valid & ~ds.rp_mask).sum(0).tolist(),
                             "mae_m": [float(np.abs(err[both[:, i], i]).mean()) if both[:, i].any() else float("nan")
                                       for i in range(both.shape[1])]}}
    out["what_if"] = what_if(r, ds, est.cfg)
    if est.cfg.head in ("bins", "peaks"):
        from radiomap.learning import RangeEstimates
        from radiomap.learning.model import decode, to_rp_range

        import torch

        raw = _raw_outputs(est, ds.cir)
        k = est.cfg.n_range_bins if est.cfg.head == "bins" else est.cfg.used_samples
        lg = raw[..., :k + 1]
        p = np.exp(lg - lg.max(-1, keepdims=True))
        p_empty = (p / p.sum(-1, keepdims=True))[..., 0]
        fa = r.rp_valid & ~ds.rp_mask
        out["p_empty_false_alarms"] = float(p_empty[:, 1][fa].mean()) if fa.any() else float("nan")
        out["p_empty_true_detections"] = float(p_empty[:, 1][both].mean()) if both.any() else float("nan")
        grid = {}
        for mode in (("argmax", "mean") if est.cfg.head == "bins" else (est.cfg.bins_decode,)):
            cfg1 = dataclasses.replace(est.cfg, bins_decode=mode)
            rng = decode(torch.from_numpy(raw), cfg1).numpy()
            # undo the decoder's detection to read every direction's range, then apply each threshold
            lg_t = torch.from_numpy(raw.copy())
            lg_t[..., 0] = -1e4                           # every direction "detected": the range of each
            every = decode(lg_t, cfg1).numpy().astype(np.float64)
            bs_v = rng[:, 0] > 0
            every[:, 1] = to_rp_range(rng[:, 0], bs_v, every[:, 1], r.directions_rad, est.cfg.rp_target)
            for thr in (0.5, 0.3, 0.1):
                det = p_empty[:, 1] < thr
                e2 = RangeEstimates(rng[:, 0], np.where(det, every[:, 1], 0.0), rng[:, 0] > 0, det, r.directions_rad,
                                    0.0)
                g = evaluate_sequence(e2, ds, with_icp=False)
                grid[f"{mode}, p_empty < {thr}"] = (g["chamfer_final_m"], int(det.sum()), int((det & ~ds.rp_mask).sum()))
        out["readout_grid"] = grid
    return out


def what_if(r, ds, cfg) -> dict:
    """Final Chamfer distances [m] with one cause of error removed, and the label check (module docstring)."""
    from radiomap.learning import RangeEstimates, evaluate_sequence

    both = r.rp_valid & ds.rp_mask
    tr, e = ds.rp_range_m.astype(np.float64), r.rp_range_m - ds.rp_range_m
    true_bs = np.where(r.bs_valid, (ds.bs_range_m * ds.bs_mask).sum(1, keepdims=True), 0.0)

    def final(rp, valid, bs=None) -> float:
        x = RangeEstimates(r.bs_range_m if bs is None else bs, rp, r.bs_valid, valid, r.directions_rad, 0.0)
        return float(evaluate_sequence(x, ds, with_icp=False)["chamfer_final_m"])

    w = float(cfg.range_bin_m) if cfg.head == "bins" else float("nan")
    out = {"no false alarms": final(r.rp_range_m, both),
           "true ranges on detected bins": final(np.where(both, tr, r.rp_range_m), r.rp_valid),
           "true ranges, no false alarms": final(np.where(both, tr, r.rp_range_m), both),
           "true ranges at < 60 m only": final(np.where(both & (tr < 60), tr, r.rp_range_m), r.rp_valid),
           "true ranges at >= 60 m only": final(np.where(both & (tr >= 60), tr, r.rp_range_m), r.rp_valid),
           "range errors x 0.5": final(np.where(both, tr + 0.5 * e, r.rp_range_m), r.rp_valid),
           "range errors x 0.25": final(np.where(both, tr + 0.25 * e, r.rp_range_m), r.rp_valid),
           "true BS range": final(r.rp_range_m, r.rp_valid, true_bs)}
    if np.isfinite(w):
        out["true ranges at bin centres"] = final(np.where(ds.rp_mask, (np.floor(tr / w) + 0.5) * w, 0.0), ds.rp_mask,
                                                  true_bs)
    a = ds.headings_rad[:, None] + r.directions_rad[None, :]
    pred = ds.ue_positions[:, None, :2] + tr[..., None] * np.stack([np.cos(a), np.sin(a)], -1)
    gap = np.linalg.norm(pred - ds.rp_points[..., :2], axis=-1)[ds.rp_mask]
    out["label check: largest |RP - (UE + range u)| [m]"] = float(gap.max()) if gap.size else 0.0
    return out


def peak_precision(cir: np.ndarray, rp_delay: np.ndarray, rp_mask: np.ndarray, los_delay: np.ndarray,
                   beta: float) -> dict:
    """How near the interpolated peaks of CIRs lie to the true path delays.

    Parameters
    ----------
    cir : (N, Z, A) complex
        CIRs (only the samples the network reads).
    rp_delay : (N, M) float
        True RP path delays [samples] (path length over ``c T_s``); ignored where ``rp_mask`` is False.
    rp_mask : (N, M) bool
    los_delay : (N,) float
        True LoS delays [samples]; NaN where there is no LoS.
    beta : float
        ``B T_s``.

    Returns
    -------
    dict
        ``rp_err`` (K,) |distance| [samples] from each RP path to the nearest peak, ``rp_own`` (K,) bool (that
        peak's nearest true path, LoS or RP, is this one), ``rp_gap`` (K,) delay gap [samples] to the nearest
        other path of the example, ``los_err`` (N',) for the examples with a LoS, ``peaks_per_cir``.
    """
    from radiomap.learning.features import cir_peaks

    c = np.asarray(cir)
    n, z = c.shape[:2]
    pk = cir_peaks(c, beta)  # the same at any per-example scale (powers in dB re each CIR's strongest sample)
    isp = pk[..., 1] > 0
    pos = np.arange(z)[None] + pk[..., 2]

    def nearest(t):   # (n, k) true delays -> index and distance of the nearest peak
        d = np.where(isp[:, None, :], np.abs(pos[:, None, :] - t[..., None]), np.inf)
        j = d.argmin(-1)
        return j, np.take_along_axis(d, j[..., None], -1)[..., 0]

    mask = np.asarray(rp_mask, bool)
    t_rp = np.where(mask, np.asarray(rp_delay, float), np.nan)
    los = np.asarray(los_delay, float)
    j, err = nearest(np.nan_to_num(t_rp))
    paths = np.concatenate([los[:, None], t_rp], axis=1)                       # (n, 1 + M), NaN = none
    near = np.take_along_axis(pos, j, 1)
    dd = np.abs(near[..., None] - paths[:, None, :])
    own = np.where(np.isnan(dd), np.inf, dd).argmin(-1) == np.arange(1, mask.shape[1] + 1)[None]
    gap = np.abs(t_rp[..., None] - paths[:, None, :])
    gap[:, np.arange(mask.shape[1]), np.arange(1, mask.shape[1] + 1)] = np.nan   # not to itself
    gap = np.where(np.isnan(gap), np.inf, gap).min(-1)
    has = np.isfinite(los)
    _, el = nearest(np.nan_to_num(los)[:, None])
    return {"rp_err": err[mask], "rp_own": own[mask], "rp_gap": gap[mask], "los_err": el[has, 0],
            "peaks_per_cir": float(isp.sum(1).mean()) if n else 0.0}


def _print_peaks(d: dict, sample_m: float) -> None:
    e, own, gap = d["rp_err"] * sample_m, d["rp_own"], d["rp_gap"]

    def q(v) -> str:
        return (f"median {np.median(v):.2f} m, 68 % {np.percentile(v, 68):.2f} m, 90 % {np.percentile(v, 90):.2f} m"
                if len(v) else "none")
    print(f"{len(e)} RP paths, {d['peaks_per_cir']:.1f} peaks per CIR")
    print(f"RP path to the nearest interpolated peak: {q(e)}; within 0.25 / 0.5 / 1 m: "
          f"{100 * np.mean(e <= .25):.0f} / {100 * np.mean(e <= .5):.0f} / {100 * np.mean(e <= 1):.0f} %")
    print(f"RP paths with a peak of their own: {100 * own.mean():.1f} % ({q(e[own])}); sharing one: {q(e[~own])}")
    print(f"delay gap to the nearest other path: median {np.median(gap):.2f} samples; under 1 sample "
          f"{100 * np.mean(gap < 1):.0f} %")
    print(f"LoS to the nearest interpolated peak: {q(d['los_err'] * sample_m)}")


def _peaks_main(path: str, n: int) -> int:
    from radiomap.learning import LearnDataset, LearnModelConfig
    from radiomap.learning.model import path_labels, sample_length_m

    ds = LearnDataset.load(path)
    a = ds.arrays()
    idx = np.arange(min(n, len(ds)))
    cfg = LearnModelConfig.preset("cpu-peaks", sampling_rate_hz=ds.config.sampling_rate_hz,
                                  bandwidth_hz=ds.config.bandwidth_hz)
    w = sample_length_m(cfg)
    geo = {k: a[k][idx] for k in ("rp_points", "ue_positions")} | {"bs_position": ds.bs_position}
    los = np.where(a["bs_mask"][idx].any(1), np.sum(np.where(a["bs_mask"][idx], a["bs_range_m"][idx], 0), 1), np.nan)
    d = peak_precision(a["cir"][idx, :cfg.used_samples], path_labels(geo) / w, a["rp_mask"][idx], los / w,
                       cfg.bandwidth_hz / cfg.sampling_rate_hz)
    print(f"{path}: {len(idx)} examples, first {cfg.used_samples} samples, {w:.3f} m per sample")
    _print_peaks(d, w)
    return 0


def _print(name: str, d: dict) -> None:
    print(f"\n## {name}: UE RMSE {d['ue_rmse_m']:.3f} m, Chamfer step 1 {d['chamfer_first_m']:.2f} m, "
          f"step 40 {d['chamfer_final_m']:.2f} m ({d['n_points']} map points, {d['reference_points']} true RPs)")
    print(f"RP bins: detected {d['rp_detected']}, missed {d['rp_missed']}, false alarms {d['rp_false_alarms']}"
          + (f" (p_empty of false alarms {d['p_empty_false_alarms']:.2f}, of true detections "
             f"{d['p_empty_true_detections']:.2f})" if "p_empty_false_alarms" in d else ""))
    q = d["abs_quantiles_m"]
    print(f"RP range error on detected bins: MAE {d['rp_range_mae_m']:.2f} m, signed mean {d['signed_mean_m']:+.2f} / "
          f"median {d['signed_median_m']:+.2f} m; |e| quantiles 50/75/90/95/99 %: {q['50']:.2f} / {q['75']:.2f} / "
          f"{q['90']:.2f} / {q['95']:.2f} / {q['99']:.2f} m; within 1 m {100 * d['share_within_1m']:.0f} %, "
          f"over 5 m {100 * d['share_over_5m']:.0f} %")
    print("by true range: " + "; ".join(f"{b}: {n} bins, MAE {m:.2f} m, bias {s:+.2f} m" for b, (n, m, s) in d["bands"].items()))
    print(f"Chamfer halves: estimate -> truth {d['est_to_true_m']:.2f} m, truth -> estimate {d['true_to_est_m']:.2f} m; "
          f"map points over 5 m from a true RP: {100 * d['map_points_over_5m']:.0f} %; worst step {d['worst_step']} "
          f"({d['worst_step_mean_m']:.2f} m mean NN distance against a median step's {d['median_step_mean_m']:.2f} m)")
    pd = d["per_direction"]
    used = [i for i, n in enumerate(pd["true"]) if n or pd["false_alarms"][i]]
    print("direction [deg] | " + " | ".join(str(10 * i) for i in used))
    for key, fmt in (("true", "{}"), ("detected", "{}"), ("false_alarms", "{}"), ("mae_m", "{:.1f}")):
        print(f"{key:15s} | " + " | ".join(fmt.format(pd[key][i]) for i in used))
    print("what if: " + "; ".join(f"{k} {v:.3g}" for k, v in d["what_if"].items()))
    for k, (c, n, fa) in d.get("readout_grid", {}).items():
        print(f"  read-out {k:20s}: final Chamfer {c:.2f} m ({n} RP detections, {fa} false alarms)")


def main(argv: list[str] | None = None) -> int:
    from radiomap.learning import RangeEstimator, generate_dataset
    from radiomap.pipelines.radio_point_cloud import load_scene, trajectory_config, variant_scene

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[1])
    ap.add_argument("checkpoint", nargs="?", help="a checkpoint (default: the shipped model)")
    ap.add_argument("--scenes", nargs="+", default=["two_buildings", "curved", "moved"],
                    choices=["two_buildings", "curved", "moved"])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--peaks", metavar="DATA", help="check the interpolated CIR peaks on this dataset instead")
    ap.add_argument("--examples", type=int, default=3000, help="examples of --peaks DATA to check")
    a = ap.parse_args(argv)
    if a.peaks:
        return _peaks_main(a.peaks, a.examples)
    est = (RangeEstimator.from_checkpoint(a.checkpoint, threads=a.threads, device="cpu") if a.checkpoint
           else RangeEstimator.pretrained(threads=a.threads, device="cpu"))
    base = load_scene("two_buildings")
    print(f"checkpoint: {a.checkpoint or 'shipped'} (head {est.cfg.head}, read-out {est.cfg.bins_decode})")
    for name in a.scenes:
        sc = base if name == "two_buildings" else variant_scene(base, name)
        ds = generate_dataset(sc, trajectory_config(est.checkpoint.get("data_info", {})), progress=False)
        _print(name, diagnose(est, ds))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
