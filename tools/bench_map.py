#!/usr/bin/env python
"""Post-processing time and peak memory for 1e3 .. 1e6 incidence points (DBSCAN backends, hulls, occlusion).

Every (size, backend) case runs in its own subprocess, so the peak RSS (``ru_maxrss``, which sees
Open3D's C++ allocations, unlike tracemalloc) belongs to that case alone; the table reports it
and the increase over the child's peak RSS just before post-processing (after imports, a warm-up
run on 2000 points and the cloud generation). The parent polls the child's RSS and kills it above ``--rss-limit-gb``: that is how
"Open3D's DBSCAN blows past memory" shows up (it keeps every point's neighbour list:
about 12 bytes per neighbour pair, predicted in the table from the exact pair count).

The cloud: t_junction-like street facades (three buildings, z 1.5..15 m) with 60 % of the points
on the facades (0.2 m noise) and 40 % clutter in the street volume (the multi-bounce ghosts), BS
and UE positions per point. The area is fixed, so density (and neighbours per point) grows with N.

    .venv/bin/python tools/bench_map.py                      # 1e3 1e4 1e5 1e6
    .venv/bin/python tools/bench_map.py --sizes 1000 10000 --repeats 3
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import json, resource, sys, time
import numpy as np
sys.path.insert(0, {root!r})
from radiomap.mapping import MapConfig, Mapper, RadioCloud
from radiomap.mapping.clustering import neighbour_counts

def rss_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0

def cloud(n, seed=0):
    rng = np.random.default_rng(seed)
    walls = [((15, -70), (15, 70)), ((-10, 10), (-10, 70)), ((-70, 10), (-10, 10)), ((-10, -10), (-10, -70)),
             ((-70, -10), (-10, -10))]
    nf = int(0.6 * n)
    w = rng.integers(0, len(walls), nf)
    a = np.array([walls[i][0] for i in w], float)
    b = np.array([walls[i][1] for i in w], float)
    t = rng.random(nf)[:, None]
    xy = a + t * (b - a)
    xy += rng.normal(0, 0.2, (nf, 2))
    fac = np.column_stack([xy, rng.uniform(1.5, 15, nf)])
    clutter = np.column_stack([rng.uniform(-70, 40, n - nf), rng.uniform(-70, 70, n - nf), rng.uniform(0, 20, n - nf)])
    pts = np.concatenate([fac, clutter])
    bs = np.array([[0, 0, 15], [0, -70, 15], [0, 70, 15], [-70, 0, 15.0]])[rng.integers(0, 4, n)]
    ue = np.column_stack([rng.uniform(-3, 3, n), rng.uniform(-70, 70, n), np.full(n, 1.5)])
    return RadioCloud(pts, bs_position=bs, ue_position=ue)

n, backend, repeats = {n}, {backend!r}, {repeats}
Mapper(MapConfig(backend=backend))(cloud(2000, seed=1))  # warm-up: lazy imports, thread pools, Qhull
c = cloud(n)
pairs = int(neighbour_counts(c.points, 3.0).sum()) if n <= {max_pairs_n} else None
base = rss_mb()
print(json.dumps({{"stage": "ready", "base_rss_mb": base, "pairs": pairs}}), flush=True)
rows = []
for _ in range(repeats):
    t0 = time.perf_counter()
    res = Mapper(MapConfig(backend=backend))(c)
    rows.append(dict(res.timings_s, total=time.perf_counter() - t0))
med = {{k: float(np.median([r[k] for r in rows])) for k in rows[0]}}
print(json.dumps({{"stage": "done", "times": med, "peak_rss_mb": rss_mb(), "base_rss_mb": base, "pairs": pairs,
                  "clusters": res.n_clusters, "kept": int(res.kept.sum())}}), flush=True)
"""


def _rss_now_mb(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return 0.0


def run_case(n: int, backend: str, repeats: int, limit_gb: float, timeout_s: float,
             max_pairs_n: int = 1_000_000) -> dict:
    code = CHILD.format(root=str(ROOT), n=n, backend=backend, repeats=repeats, max_pairs_n=max_pairs_n)
    env = dict(os.environ, OMP_NUM_THREADS="2")
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env=env)
    t0 = time.time()
    peak_seen = 0.0
    killed = None
    while p.poll() is None:
        r = _rss_now_mb(p.pid)
        peak_seen = max(peak_seen, r)
        if r > limit_gb * 1024:
            killed = f"RSS {r / 1024:.1f} GB > limit {limit_gb:g} GB"
        elif time.time() - t0 > timeout_s:
            killed = f"time > {timeout_s:g} s"
        if killed:
            p.kill()
            break
        time.sleep(0.05)
    out, err = p.communicate()
    recs = [json.loads(x) for x in out.splitlines() if x.startswith("{")]
    ready = next((r for r in recs if r["stage"] == "ready"), {})
    done = next((r for r in recs if r["stage"] == "done"), None)
    row = {"n": n, "backend": backend, "pairs": ready.get("pairs"), "base_rss_mb": ready.get("base_rss_mb"),
           "elapsed_s": time.time() - t0}
    if done is None:
        row["failed"] = killed or (err.strip().splitlines()[-1] if err.strip() else f"exit {p.returncode}")
        row["peak_rss_mb"] = peak_seen
    else:
        row.update(times=done["times"], peak_rss_mb=done["peak_rss_mb"], clusters=done["clusters"], kept=done["kept"])
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 10000, 100000, 1000000])
    ap.add_argument("--backends", nargs="+", default=["open3d", "kdtree", "grid"])
    ap.add_argument("--tiled", type=int, default=0, metavar="N",
                    help="also run the Dask-tiled DBSCAN on N points (2 local workers) and check its labels against "
                         "the grid backend's")
    ap.add_argument("--repeats", type=int, default=3, help="repeats per case below 1e5 points (median reported)")
    ap.add_argument("--rss-limit-gb", type=float, default=6.0, help="kill a case whose RSS passes this")
    ap.add_argument("--timeout-s", type=float, default=900.0, help="kill a case running longer")
    ap.add_argument("--json", default=None, help="also write the rows here")
    a = ap.parse_args(argv)
    rows = []
    for n in a.sizes:
        for b in a.backends:
            r = run_case(n, b, a.repeats if n < 100000 else 1, a.rss_limit_gb, a.timeout_s)
            rows.append(r)
            print(f"  done n={n} {b}: {r.get('failed') or 'ok'} ({r['elapsed_s']:.1f} s)", file=sys.stderr, flush=True)
    print("| IPs | DBSCAN backend | neighbour pairs | Open3D lists (pred.) | DBSCAN s | hulls s | occlusion s | "
          "total s | vs open3d | peak RSS MB | RSS increase MB | clusters |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    base_total = {r["n"]: r["times"]["total"] for r in rows if r["backend"] == "open3d" and "times" in r}
    for r in rows:
        pred = f"{r['pairs'] * 12 / 1e6:.0f} MB" if r.get("pairs") is not None else "not counted"
        if "times" in r:
            t = r["times"]
            ran = any(q["n"] == r["n"] and q["backend"] == "open3d" for q in rows)
            ratio = (f"{t['total'] / base_total[r['n']]:.2f}x" if r["n"] in base_total
                     else ("open3d failed" if ran else "n/a"))
            inc = r["peak_rss_mb"] - r["base_rss_mb"]
            pairs = "not counted" if r["pairs"] is None else f"{r['pairs']:.3g}"
            print(f"| {r['n']:.0e} | {r['backend']} | {pairs} | {pred} | {t.get('dbscan', float('nan')):.3f} | {t.get('hulls', t.get('elements', float('nan'))):.3f} | "
                  f"{t.get('occlusion', float('nan')):.3f} | {t['total']:.3f} | {ratio} | {r['peak_rss_mb']:.0f} | "
                  f"{inc:.0f} | {r['clusters']} |")
        else:
            print(f"| {r['n']:.0e} | {r['backend']} | {r['pairs'] if r['pairs'] is None else format(r['pairs'], '.3g')} "
                  f"| {pred} | FAILED: {r['failed']} | | | | | {r['peak_rss_mb']:.0f} (at kill) | | |")
    if a.tiled:
        print(tiled_check(a.tiled))
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=2))
    return 0


TILED = r"""
import json, sys, time
import numpy as np
sys.path.insert(0, {root!r})
exec({cloud_src!r})
from radiomap.mapping.clustering import dbscan_grid
from radiomap.mapping.tiled import dbscan_tiled
p = cloud({n}).points
t0 = time.perf_counter(); ref = dbscan_grid(p, 3.0, 5); t1 = time.perf_counter()
got = dbscan_tiled(p, 3.0, 5, scheduler=None, n_workers=2); t2 = time.perf_counter()
print(json.dumps({{"grid_s": t1 - t0, "tiled_s": t2 - t1, "identical": bool(np.array_equal(ref, got)),
                  "clusters": int(ref.max() + 1)}}))
"""


def tiled_check(n: int) -> str:
    """The Dask-tiled DBSCAN (a local cluster of 2 workers, cluster start included) against the grid backend."""
    src = CHILD[CHILD.index("def cloud("):CHILD.index("n, backend, repeats")]
    code = TILED.format(root=str(ROOT), cloud_src="from radiomap.mapping import RadioCloud\n" + src, n=n)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    r = json.loads(out.strip().splitlines()[-1])
    return (f"tiled DBSCAN on {n:.0e} points, 2 local Dask workers: {r['tiled_s']:.1f} s (grid backend in one "
            f"process: {r['grid_s']:.1f} s); labels identical to the single-machine run: {r['identical']}; "
            f"{r['clusters']} clusters")


if __name__ == "__main__":
    sys.exit(main())
