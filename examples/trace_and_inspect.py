"""Trace a shipped scene and inspect the paths: counts per order, one link's paths, the file round trip.

    python examples/trace_and_inspect.py --out out/examples/trace
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import radiomap as rm

SCENES = Path(__file__).resolve().parents[1] / "scenes"


def main(out: Path, small: bool = False) -> rm.Paths:
    scene = rm.Scene.load(SCENES / "t_junction")
    if small:  # every 4th UE sample of each trajectory
        for t in scene.trajectories:
            t.positions, t.headings, t.times_s = t.positions[::4], t.headings[::4], t.times_s[::4]
    paths = rm.trace(scene, max_order=2)  # every BS x UE-sample link, exact image method
    print(paths.summary())
    # one link: BS 0 and the UE sample nearest to it
    ue = int(np.argmin(np.linalg.norm(scene.ue_positions - scene.bs_positions[0], axis=1)))
    link = paths.link(0, ue)
    for k in range(len(link)):
        print(f"  order {link.order[k]:2d}  delay {link.delay_s[k] * 1e9:8.2f} ns  power {link.power_db[k]:7.1f} dB"
              f"  AoD az {np.degrees(link.aod[k, 0]):7.1f} deg  AoA az {np.degrees(link.aoa[k, 0]):7.1f} deg")
    f = paths.save(out / "paths.npz")  # an npz that numpy.load reads without radiomap
    assert rm.Paths.load(f) == paths
    print(f"saved {len(paths)} paths to {f}")
    return paths


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("out/examples/trace"))
    ap.add_argument("--small", action="store_true", help="every 4th UE sample (the tests use this)")
    a = ap.parse_args()
    main(a.out, a.small)
