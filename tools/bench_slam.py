#!/usr/bin/env python
"""Time per step of snapshot + filtering bistatic radio SLAM on the Kampusareena data.

Prints a table: median over repeats of the mean time per step [ms] of each stage (snapshot SLAM,
multi-hypothesis detector with landmarks and FIM covariances, NN filter, GM-PHD map filter), as process
CPU time and wall-clock time, for the paper's configuration (NLoS snapshot every step, beta = 0.1,
RW+C) and radiomap's extension (LoS detection + joint refinement), each with the compiled kernels
(:mod:`radiomap.jit`, numba) and with the numpy code paths (``RADIOMAP_JIT=0``) measured in the same run
as the baseline, with the RMSEs of both (UE position / heading / clock of the snapshot and of the NN
filter, and the map's GOSPA, which must agree). Further baselines: the snapshot solved one heading at
a time (the original's loop over headings, still vectorised over subsets) and numpy's default
multi-threaded BLAS. The paper's 6.4 ms per step (MATLAB + MEX) is the reference.

    .venv/bin/python tools/bench_slam.py [--repeats 5]
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from radiomap.datasets import load_kampusareena  # noqa: E402
from radiomap.metrics.position import rmse  # noqa: E402
from radiomap.metrics.slam import landmark_map_metrics, ue_state_errors  # noqa: E402
from radiomap.slam import (DetectorConfig, SnapshotConfig, SnapshotFilterConfig, SnapshotFilterSLAM,  # noqa: E402
                           SnapshotSLAM, blas_threads, controls_from_track, path_subsets, snapshot_candidates)


def _pipeline(cfg, meas, ctrl, repeats):
    """Median stage times over ``repeats`` runs with the compiled kernels and with the numpy paths
    (alternating, so that both see the same load), and the accuracy of each's last run."""
    runs = {True: [], False: []}
    try:
        for _ in range(repeats):
            for jit in (True, False):
                os.environ["RADIOMAP_JIT"] = "1" if jit else "0"
                runs[jit].append(SnapshotFilterSLAM(cfg)(meas, ctrl))
    finally:
        os.environ.pop("RADIOMAP_JIT", None)
    out = {}
    for jit, rs in runs.items():
        wall = {k: float(np.median([r.ms_per_step[k] for r in rs])) for k in rs[0].ms_per_step}
        cpu = {k: float(np.median([r.cpu_ms_per_step[k] for r in rs])) for k in rs[0].cpu_ms_per_step}
        out[jit] = (wall, cpu, _accuracy(rs[-1], meas))
    return out


def _accuracy(res, meas) -> dict[str, float]:
    truth = meas.ue_state
    out = {}
    for tag, est in (("snapshot", res.snapshot_state), ("filter", res.filter_state)):
        e = ue_state_errors(est, truth)
        out[f"{tag} pos m"] = rmse(e["position"])
        out[f"{tag} head deg"] = rmse(e["heading"])
        out[f"{tag} clock ns"] = rmse(e["clock"])
    out["map GOSPA m"] = float(landmark_map_metrics(meas, res.map_estimates)["gospa_mean_m"])
    return out


def _per_heading_snapshot(meas, repeats):
    """Baseline: the NLoS snapshot with one call per heading (vectorised over subsets only)."""
    slam = SnapshotSLAM(SnapshotConfig(mode="nlos"))
    cfg = slam.cfg
    out_w, out_c = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        for k in range(meas.n_steps):
            z, p = meas.step_paths(k)
            sub = path_subsets(len(z), 4)
            for th in slam.theta_grid:
                snapshot_candidates(z, p, meas.bs_pose[k], np.array([th]), sub, -1, cfg.inlier_threshold_m2,
                                    cfg.eta2_threshold)
        out_w.append((time.perf_counter() - t0) * 1e3 / meas.n_steps)
        out_c.append((time.process_time() - c0) * 1e3 / meas.n_steps)
    return float(np.median(out_w)), float(np.median(out_c))


def _snapshot_only(meas, repeats):
    slam = SnapshotSLAM(SnapshotConfig(mode="nlos"))
    w, c = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        for k in range(meas.n_steps):
            slam(*meas.step_paths(k), meas.bs_pose[k], map=False)
        w.append((time.perf_counter() - t0) * 1e3 / meas.n_steps)
        c.append((time.process_time() - c0) * 1e3 / meas.n_steps)
    return float(np.median(w)), float(np.median(c))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--baseline-repeats", type=int, default=1)
    args = ap.parse_args()
    meas = load_kampusareena(seed=0)
    truth = meas.ue_state
    ctrl = controls_from_track(truth)
    paper = SnapshotFilterConfig()
    ext = SnapshotFilterConfig(snapshot=SnapshotConfig(mode="auto"), detector=DetectorConfig(refine=True),
                               map_on_filtered_state=True)
    ext.phd.average_covariance = False
    for cfg in (paper, ext):
        SnapshotFilterSLAM(cfg)(meas, ctrl)  # warm-up (imports, caches, numba's compiled kernels)
    rows = []
    for name, cfg in (("paper: NLoS snapshot + NN (RW+C) + GM-PHD", paper), ("extension: LoS detection + refinement", ext)):
        res = _pipeline(cfg, meas, ctrl, args.repeats)
        rows.append((name, *res[True]))
        rows.append(("  baseline: the same, numpy paths", *res[False]))
    with blas_threads(1):
        sw, sc = _snapshot_only(meas, args.repeats)
        bw, bc = _per_heading_snapshot(meas, args.baseline_repeats)
    # multi-threaded BLAS baseline (numpy's default): the pipeline sets one thread itself, so time the
    # snapshot loop outside blas_threads
    mw, mc = _snapshot_only(meas, args.repeats)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"Kampusareena, {meas.n_steps} steps, {meas.n_paths} paths; median of {args.repeats} repeats; "
          f"{os.cpu_count()} cores, 1-min load average {load:.1f}")
    print()
    hdr = f"{'configuration':46s} {'stage':10s} {'CPU ms/step':>12s} {'wall ms/step':>13s}"
    print(hdr)
    print("-" * len(hdr))
    for i, (name, w, c, _) in enumerate(rows):
        base = rows[i + 1] if i % 2 == 0 else None
        for st in ("snapshot", "detector", "nn_filter", "gmphd", "total"):
            ratio = f"   baseline / compiled {base[2][st] / c[st]:.1f}x CPU" if base and c[st] > 0 else ""
            print(f"{name if st == 'snapshot' else '':46s} {st:10s} {c[st]:12.2f} {w[st]:13.2f}{ratio}")
    print()
    keys = list(rows[0][3])
    print(f"{'accuracy (RMSE over the steps)':46s} " + " ".join(f"{k:>15s}" for k in keys))
    for name, _, _, acc in rows:
        print(f"{name[:46]:46s} " + " ".join(f"{acc[k]:15.4f}" for k in keys))
    print()
    print(f"{'snapshot SLAM alone (NLoS, 360 headings)':46s} {'':10s} {sc:12.2f} {sw:13.2f}")
    print(f"{'baseline: one heading per call':46s} {'':10s} {bc:12.2f} {bw:13.2f}   "
          f"ratio {bc / sc:.1f}x CPU")
    print(f"{'baseline: default multi-threaded BLAS':46s} {'':10s} {mc:12.2f} {mw:13.2f}   "
          f"ratio {mw / sw:.1f}x wall")
    print(f"{'paper (MATLAB + MEX), proposed RW+C':46s} {'':10s} {6.40:12.2f}")
    print()
    print(f"pipeline vs the paper's 6.4 ms: {rows[0][2]['total'] / 6.4:.2f}x (CPU), {rows[0][1]['total'] / 6.4:.2f}x "
          "(wall; includes waiting for the other processes on this machine)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
