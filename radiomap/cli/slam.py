"""``radiomap slam INPUT -o OUT/``: snapshot + filtering bistatic radio SLAM on your own channel estimates."""
from __future__ import annotations

import argparse

ORDER = 55

_EPILOG = """\
input format (see radiomap.datasets.measurements), one BS, 2D, radians, metres:
  CSV, one row per path:
    step,range_m,aod_rad,aoa_rad,power_db,bs_x,bs_y,bs_heading_rad
    0,23.06,1.2548,0.3906,-41.7,2.25,2.5,-1.5987
  range_m = c * ToA (it may contain an unknown clock bias), AoD in the BS frame, AoA in the UE frame,
  |angle| <= pi. npz: arrays bs_pose (K, 3), step, range_m, aod_rad, aoa_rad, power_db (P,), format tag
  'slam_measurements' (write it with radiomap.datasets.save_measurements); an optional ue_state (K, 4)
  ground truth (x, y, heading, clock_m) is used for error figures only.

outputs in OUT/: trajectory.csv (filtered and snapshot UE states per step), landmarks.csv (GM-PHD
landmark estimates per step), map.csv (final GM-PHD mixture), run.npz, summary.json, map.png.

examples:
  radiomap slam paths.csv -o out/slam
  radiomap slam paths.npz -o out/slam --beta 0.1 --snapshot-mode auto
  radiomap slam paths.npz -o out/slam --model rwc --controls odometry.csv
  radiomap slam paths.npz -o out/slam --config radiomap.toml   # [snapshot_filter] table
"""


def _run(args: argparse.Namespace) -> int:
    from pathlib import Path

    import numpy as np

    from radiomap.config import load_config
    from radiomap.datasets.measurements import load_measurements
    from radiomap.io import atomic_write_bytes, check_output_dir, output_dir, write_json_outputs
    from radiomap.metrics import rmse, ue_state_errors
    from radiomap.slam import NNFilterConfig, SnapshotFilterConfig, SnapshotFilterSLAM

    inputs = [args.input, args.controls, args.config]
    check_output_dir(args.output, inputs, args.force)  # before any work: never lose a user's file
    meas = load_measurements(args.input)
    cfg = load_config(SnapshotFilterConfig, args.config) if args.config else SnapshotFilterConfig()
    if not args.config:
        cfg.nn = NNFilterConfig.random_walk_control() if args.model == "rwc" else NNFilterConfig.random_walk()
    if args.beta is not None:
        cfg.detector.beta = float(args.beta)
        cfg.detector.__post_init__()
    if args.snapshot_mode is not None:
        cfg.snapshot.mode = args.snapshot_mode
        cfg.snapshot.__post_init__()
    controls = None
    if cfg.nn.control:
        if not args.controls:
            raise ValueError("--model rwc needs --controls FILE: K rows of dx, dy [m] (translation since the "
                             "previous step); got none" + (f" (the config {args.config} sets nn.control = true)"
                                                           if args.config else ""))
        try:
            controls = np.loadtxt(args.controls, delimiter=",", ndmin=2, comments="#", dtype=np.float64)
        except (OSError, ValueError, UnicodeDecodeError) as e:
            raise ValueError(f"{args.controls}: unreadable controls CSV: {' '.join(str(e).split())}") from None
        if not np.all(np.isfinite(controls)):
            raise ValueError(f"{args.controls}: controls must be finite")
        if controls.shape != (meas.n_steps, 2):
            raise ValueError(f"{args.controls}: controls must be ({meas.n_steps}, 2); got {controls.shape}")
    try:
        run = SnapshotFilterSLAM(cfg)(meas, controls, progress=not args.no_progress)
    except ValueError as e:  # e.g. a step over the candidate limit: say which file
        raise ValueError(f"{args.input}{f' with config {args.config}' if args.config else ''}: {e}") from None
    out = Path(args.output)
    with output_dir(out, inputs, args.force) as tmp:
        rows = ["step,x_m,y_m,heading_rad,clock_m,snapshot_x_m,snapshot_y_m,snapshot_heading_rad,snapshot_clock_m,"
                "snapshot_los,n_hypotheses,association"]
        for k in range(meas.n_steps):
            f, s = run.filter_state[k], run.snapshot_state[k]
            rows.append(",".join([str(k)] + [f"{v:.6f}" for v in (*f, *s)] +
                                 [str(int(run.snapshot_los[k])), str(len(run.hypotheses[k])), str(run.association[k])]))
        atomic_write_bytes(tmp / "trajectory.csv", ("\n".join(rows) + "\n").encode())
        lm_rows = ["step,x_m,y_m"] + [f"{k},{p[0]:.6f},{p[1]:.6f}" for k, pts in enumerate(run.map_estimates)
                                      for p in np.asarray(pts).reshape(-1, 2)]
        atomic_write_bytes(tmp / "landmarks.csv", ("\n".join(lm_rows) + "\n").encode())
        run.save(tmp / "run.npz")
        summary = {"n_steps": meas.n_steps, "n_paths": meas.n_paths, "ms_per_step": run.ms_per_step,
                   "steps_with_estimate": int(np.isfinite(run.filter_state[:, 0]).sum()),
                   "mean_hypotheses_per_step": float(np.mean([len(h) for h in run.hypotheses]))}
        if meas.ue_state is not None:
            for tag, est in (("filter", run.filter_state), ("snapshot", run.snapshot_state)):
                e = ue_state_errors(est, meas.ue_state)
                summary[f"{tag}_position_rmse_m"] = rmse(e["position"])
                summary[f"{tag}_heading_rmse_deg"] = rmse(e["heading"])
                summary[f"{tag}_clock_rmse_ns"] = rmse(e["clock"])
        write_json_outputs(tmp, "summary.json", summary)  # ms_per_step goes to timings.json
        _plot(meas, run, tmp / "map.png")
    print(f"{meas.n_steps} steps, {meas.n_paths} paths -> {out}/ (trajectory.csv, landmarks.csv, run.npz, "
          f"summary.json, map.png)")
    for k, v in summary.items():
        if k != "ms_per_step":
            print(f"  {k}: {v:.3f}" if isinstance(v, float) else f"  {k}: {v}")
    print(f"  ms_per_step: {run.ms_per_step['total']:.2f}")
    return 0


def _plot(meas, run, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from radiomap.render import save_figure

    fig, ax = plt.subplots(figsize=(7, 6))
    lm = np.concatenate([np.asarray(p).reshape(-1, 2) for p in run.map_estimates]) if run.map_estimates else \
        np.zeros((0, 2))
    ax.plot(lm[:, 0], lm[:, 1], "r+", ms=6, label="GM-PHD landmarks (all steps)")
    if meas.ue_state is not None:
        ax.plot(meas.ue_state[:, 0], meas.ue_state[:, 1], "b-", lw=2, label="true UE track")
    ax.plot(run.snapshot_state[:, 0], run.snapshot_state[:, 1], "o", mfc="none", color="0.5", ms=5,
            label="snapshot (global minimum)")
    ax.plot(run.filter_state[:, 0], run.filter_state[:, 1], "kx-", lw=0.8, ms=6, label="NN filter")
    ax.plot(meas.bs_pose[:, 0], meas.bs_pose[:, 1], "bv", ms=10, label="BS")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title("radiomap slam: UE track and landmark map")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)


def register(sub: argparse._SubParsersAction) -> None:
    from . import FORMATTER

    p = sub.add_parser("slam", help="bistatic radio SLAM from your channel estimates (snapshot + NN/GM-PHD)",
                       formatter_class=FORMATTER, epilog=_EPILOG,
                       description="Robust snapshot SLAM per step (heading grid, RANSAC over minimal path subsets), "
                                   "multi-hypothesis detector, nearest-neighbour UE filter and GM-PHD landmark map "
                                   "(Kaltiokallio et al., SPAWC 2024) on per-step ToA/AoD/AoA/power estimates.")
    p.add_argument("input", help="measurement file (.csv or .npz, format below)")
    p.add_argument("-o", "--output", required=True,
                   help="output folder (new, or one radiomap wrote; only radiomap's own entries are replaced)")
    p.add_argument("--force", action="store_true",
                   help="also write into an existing folder radiomap did not create (its other files are kept)")
    p.add_argument("--model", choices=["rw", "rwc"], default="rw",
                   help="UE dynamic model: random walk, or random walk + control input (needs --controls)")
    p.add_argument("--controls", help="CSV of K rows 'dx,dy' [m]: UE translation since the previous step (rwc)")
    p.add_argument("--beta", type=float, default=None, help="detection threshold (default 0.1)")
    p.add_argument("--snapshot-mode", choices=["nlos", "auto"], default=None,
                   help="nlos: every step NLoS (paper); auto: LoS detection first (default nlos)")
    p.add_argument("--config", help="TOML file with a [snapshot_filter] table (overrides --model)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_run)
