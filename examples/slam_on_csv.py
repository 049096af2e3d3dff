"""Snapshot SLAM + filtering on your own CSV of channel-parameter estimates (one BS, 2D).

The CSV holds one row per path: ``step,range_m,aod_rad,aoa_rad,power_db,bs_x,bs_y,bs_heading_rad``
(``range_m`` = c ToA, possibly with an unknown clock bias; AoD in the BS frame, AoA in the UE frame).
Here the CSV is written from the shipped Kampusareena 60 GHz measurements first.

    python examples/slam_on_csv.py --out out/examples/slam
    radiomap slam out/examples/slam/measurements.csv -o out/examples/slam/run   # the same from the command line
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from radiomap.datasets import load_kampusareena, load_measurements, save_measurements
from radiomap.metrics.slam import ue_state_errors
from radiomap.slam import NNFilterConfig, SnapshotFilterConfig, SnapshotFilterSLAM


def main(out: Path, small: bool = False):
    data = load_kampusareena(seed=0)  # with ground truth, clock bias as in the original evaluation
    csv = save_measurements(out / "measurements.csv", data)  # the CSV layout a user brings
    meas = load_measurements(csv)
    # a random-walk UE model: no odometry needed (the paper's RW+C model takes controls (K, 2) [m] as well)
    run = SnapshotFilterSLAM(SnapshotFilterConfig(nn=NNFilterConfig.random_walk()))(meas)
    run.save(out / "run.npz")
    err = ue_state_errors(run.filter_state, data.ue_state)  # truth from the original data set
    rmse = {k: float(np.sqrt(np.nanmean(v ** 2))) for k, v in err.items()}
    print(f"{meas.n_steps} steps, {meas.n_paths} paths; filter RMSE: position {rmse['position']:.2f} m, "
          f"heading {rmse['heading']:.2f} deg, clock {rmse['clock']:.2f} ns")
    return run


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("out/examples/slam"))
    ap.add_argument("--small", action="store_true")
    a = ap.parse_args()
    main(a.out, a.small)
