#!/usr/bin/env python
"""Time per step of snapshot + filtering bistatic radio SLAM on the Kampusareena data.

Prints a table: median over repeats of the mean time per step [ms] of each stage (snapshot SLAM,
multi-hypothesis detector with landmarks and FIM covariances, NN filter, GM-PHD map filter), as process
CPU time and wall-clock time, for the paper's configuration (NLoS snapshot every step, beta = 0.1,
RW+C) and radiomap's extension (LoS detection + joint refinement), against two baselines measured in
the same run: the snapshot solved one heading at a time (the original's loop over headings, still
vectorised over subsets) and numpy's default multi-threaded BLAS. The paper's 6.4 ms per step
(MATLAB + MEX) is the target.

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
from radiomap.slam import (DetectorConfig, SnapshotConfig, SnapshotFilterConfig, SnapshotFilterSLAM,  # noqa: E402
                           SnapshotSLAM, blas_threads, controls_from_track, path_subsets, snapshot_candidates)


def _pipeline(cfg, meas, ctrl, repeats):
    runs = [SnapshotFilterSLAM(cfg)(meas, ctrl) for _ in range(repeats)]
    wall = {k: float(np.median([r.ms_per_step[k] for r in runs])) for k in runs[0].ms_per_step}
    cpu = {k: float(np.median([r.cpu_ms_per_step[k] for r in runs])) for k in runs[0].cpu_ms_per_step}
    return wall, cpu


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
    SnapshotFilterSLAM(paper)(meas, ctrl)  # warm-up (imports, caches)
    rows = []
    w, c = _pipeline(paper, meas, ctrl, args.repeats)
    rows.append(("paper: NLoS snapshot + NN (RW+C) + GM-PHD", w, c))
    w2, c2 = _pipeline(ext, meas, ctrl, args.repeats)
    rows.append(("extension: LoS detection + refinement", w2, c2))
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
    for name, w, c in rows:
        for st in ("snapshot", "detector", "nn_filter", "gmphd", "total"):
            print(f"{name if st == 'snapshot' else '':46s} {st:10s} {c[st]:12.2f} {w[st]:13.2f}")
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
