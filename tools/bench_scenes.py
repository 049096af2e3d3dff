"""Scene construction and IO timings on synthetic cities of ~1k, 10k and 40k triangles.

Usage::

    python tools/bench_scenes.py            # default targets 1000 10000 40000, 3 repetitions
    python tools/bench_scenes.py --targets 1000 10000 --reps 5

Prints a table of medians [s]: city generation, Scene.save, Scene.load, Mitsuba export and
import; the baseline is a plain trimesh PLY export + load of the same merged mesh in the same run
(ratios = operation / baseline: save, load, and the Mitsuba export + import round trip).
"""
from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path


def _median_time(fn, reps: int) -> float:
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    import trimesh

    import radiomap as rm
    from radiomap.scene.citygen import city_with_triangles

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--targets", type=int, nargs="+", default=[1000, 10000, 40000])
    p.add_argument("--reps", type=int, default=3)
    args = p.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for target in args.targets:
            gen = _median_time(lambda: city_with_triangles(target, seed=0), args.reps)
            scene = city_with_triangles(target, seed=0)
            mesh, _ = scene.merged_mesh()
            tm = trimesh.Trimesh(mesh.vertices, mesh.triangles, process=False)
            def baseline():
                tm.export(tmp / "base.ply")
                trimesh.load(tmp / "base.ply", process=False)

            base = _median_time(baseline, args.reps)
            save = _median_time(lambda: scene.save(tmp / "s"), args.reps)
            load = _median_time(lambda: rm.Scene.load(tmp / "s"), args.reps)
            mx = _median_time(lambda: scene.to_mitsuba(tmp / "m"), args.reps)
            mi = _median_time(lambda: rm.Scene.from_mitsuba(tmp / "m"), args.reps)
            rows.append((target, scene.n_triangles, len(scene.objects), gen, save, load, mx, mi, base))
    hdr = ("target", "triangles", "objects", "generate", "save", "load", "to_mitsuba", "from_mitsuba",
           "baseline", "save/base", "load/base", "mitsuba/base")
    print(" | ".join(f"{h:>12}" for h in hdr))
    for r in rows:
        vals = [f"{r[0]:>12d}", f"{r[1]:>12d}", f"{r[2]:>12d}"] + [f"{x:>12.4f}" for x in r[3:]]
        vals += [f"{r[4] / r[8]:>12.1f}", f"{r[5] / r[8]:>12.1f}", f"{(r[6] + r[7]) / r[8]:>12.1f}"]
        print(" | ".join(vals))
    print(f"medians of {args.reps} runs [s]; baseline = trimesh PLY export + load of the merged mesh; "
          "mitsuba/base = (to_mitsuba + from_mitsuba) / baseline")


if __name__ == "__main__":
    main()
