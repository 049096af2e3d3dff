"""A Monte Carlo sweep on a Dask cluster: one task per run, each result stored as it arrives, resumable.

LoS positioning error of t_junction's served links versus the angle noise, 2 runs per noise level.

    python examples/monte_carlo_sweep.py --out out/examples/sweep                   # a local cluster of 2 workers
    python examples/monte_carlo_sweep.py --out out/examples/sweep --scheduler tcp://10.0.0.5:8786
"""
from __future__ import annotations

import argparse
import functools
from pathlib import Path

import numpy as np

import radiomap as rm
from radiomap.positioning.los import LosConfig, locate_los
from radiomap.sweep import run_sweep

SCENES = Path(__file__).resolve().parents[1] / "scenes"


def one_run(run_id: str, paths: rm.Paths, bs_positions: np.ndarray, bs_rotations: np.ndarray,
            ue_positions: np.ndarray) -> dict:
    """Run ``"<sigma_deg>-<k>"``: LoS ML fixes from noisy LoS delay and angles; the seed comes from the id."""
    sigma_deg, k = run_id.split("-")
    sigma = np.deg2rad(float(sigma_deg))
    rng = np.random.default_rng(int(k) * 1000 + int(float(sigma_deg) * 10))
    los = paths.select(paths.order == 0)
    z = np.column_stack([los.delay_s + rng.normal(0, 0.5e-9, len(los)),
                         los.aod[:, 0] + rng.normal(0, sigma, len(los)), los.aod[:, 1] + rng.normal(0, sigma, len(los))])
    cfg = LosConfig(sigma_delay_s=0.5e-9, sigma_azimuth_rad=sigma, sigma_elevation_rad=sigma)
    fix = locate_los(z, bs_positions[los.bs], bs_rotations[los.bs], ue_positions[los.ue, 2], cfg)
    err = np.linalg.norm(fix.position[:, :2] - ue_positions[los.ue, :2], axis=1)
    return {"sigma_deg": float(sigma_deg), "mae_m": float(np.mean(err)), "p90_m": float(np.quantile(err, 0.9))}


def main(out: Path, small: bool = False, scheduler: str | None = None):
    scene = rm.Scene.load(SCENES / "t_junction")
    paths = rm.trace(scene, max_order=0)  # LoS only
    fn = functools.partial(one_run, paths=paths, bs_positions=scene.bs_positions,
                           bs_rotations=np.stack([b.rotation for b in scene.base_stations]),
                           ue_positions=scene.ue_positions)
    levels = [0.5, 2.0] if small else [0.25, 0.5, 1.0, 2.0, 4.0]
    ids = [f"{s}-{k}" for s in levels for k in range(2)]
    results = run_sweep(fn, ids, out / "runs", scheduler=scheduler, n_workers=2, progress=not small)
    for s in levels:
        r = [x for x in results if x["sigma_deg"] == s]
        print(f"angle noise {s:4.2f} deg: LoS fix MAE {np.mean([x['mae_m'] for x in r]):.3f} m, "
              f"p90 {np.mean([x['p90_m'] for x in r]):.3f} m")
    return results


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("out/examples/sweep"))
    ap.add_argument("--scheduler", default=None, help="Dask scheduler address (default: a local cluster)")
    ap.add_argument("--small", action="store_true", help="two noise levels (the tests use this)")
    a = ap.parse_args()
    main(a.out, a.small, a.scheduler)
