"""Speed of the tracer-neutral path file: write and read (with every check) as CSV and npz, against radiomap's own
paths npz (``Paths.save`` / ``Paths.load``, the baseline) on the same paths in the same run.

    python tools/bench_pathfile.py [--sizes 10000 100000] [--repeats 3]

The paths are t_junction's trace (order <= 2, the ground kept) tiled to each size. Medians of ``--repeats``
runs; ratio = the path file's time / the baseline's (> 1: slower than the baseline).
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import radiomap as rm  # noqa: E402
from radiomap.tracing.pathfile import read_path_file, write_path_file  # noqa: E402


def tiled(p: rm.Paths, n: int) -> rm.Paths:
    return p.select(np.arange(n) % len(p))


def median_time(fn, repeats: int) -> float:
    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return statistics.median(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[10_000, 100_000])
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    base = rm.trace(rm.Scene.load(REPO / "scenes" / "t_junction"), max_order=2)
    print(f"{'paths':>8} {'file':>14} {'write s':>9} {'ratio':>7} {'read s':>9} {'ratio':>7} {'MB':>8}")
    with tempfile.TemporaryDirectory() as tmp:
        for n in a.sizes:
            p = tiled(base, n)
            ref = Path(tmp) / "ref.npz"
            tw0 = median_time(lambda: p.save(ref), a.repeats)
            tr0 = median_time(lambda: rm.Paths.load(ref), a.repeats)
            print(f"{n:>8} {'Paths npz':>14} {tw0:>9.3f} {1.0:>7.2f} {tr0:>9.3f} {1.0:>7.2f} "
                  f"{ref.stat().st_size / 1e6:>8.1f}")
            for suffix in ("npz", "csv"):
                f = Path(tmp) / f"paths.{suffix}"
                tw = median_time(lambda: write_path_file(p, f), a.repeats)
                tr = median_time(lambda: read_path_file(f), a.repeats)
                assert read_path_file(f) == p
                print(f"{n:>8} {'path file ' + suffix:>14} {tw:>9.3f} {tw / tw0:>7.2f} {tr:>9.3f} {tr / tr0:>7.2f} "
                      f"{f.stat().st_size / 1e6:>8.1f}")


if __name__ == "__main__":
    main()
