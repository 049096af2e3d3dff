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

A second table (``--scale N ...``) measures DBSCAN alone at city scale: a city of t_junction-like blocks
(``--block`` IPs each, 200 m apart, 20 blocks a row: the area grows with N, the density does not), written
as a chunked cloud (:mod:`radiomap.mapping.chunked`, ``--tile-m`` tiles) batch by batch, then clustered

* in memory by the grid backend in one process (the baseline: the whole cloud and its cells in memory),
* from the chunk files tile by tile in one process (``dbscan_chunked``, scheduler ``sync``),
* from the chunk files as Dask tasks on a local cluster of ``--workers`` workers (start included),
* over in-memory tiles as Dask tasks (``dbscan_tiled``; sizes up to ``--tiled-max``),

each in its own subprocess; peak RSS is the sum over the case's process tree (workers included), polled.
Labels are compared with the baseline's (``identical``: the same array).

    .venv/bin/python tools/bench_map.py                      # 1e3 1e4 1e5 1e6
    .venv/bin/python tools/bench_map.py --sizes 1000 10000 --repeats 3
    .venv/bin/python tools/bench_map.py --sizes --scale 1000000 10000000   # DBSCAN at scale only

``--baseline-root DIR`` runs every case of the first table also with the radiomap of another checkout (``git worktree add
DIR COMMIT``), alternating, ``--rounds`` times, and prints the phase times of both, the speed-up and whether the
outputs are identical (a digest of labels, kept, element labels and the elements). The whole planar chain (the
default ``radiomap map`` chain: grid DBSCAN, planar elements, front refit, occlusion, polygons) on 1e6 IPs against
the code before the speed-ups:

    .venv/bin/python tools/bench_map.py --sizes 1000000 --backends grid --baseline-root /tmp/base --rounds 3
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import hashlib, json, resource, sys, time
import numpy as np
sys.path.insert(0, {root!r})
import radiomap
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
h = hashlib.sha256()  # the outputs compared across checkouts: labels, kept, element labels, the elements' planes and IPs
for a in (res.labels, res.kept, res.element_labels, res.visible, getattr(res, "discard_reason", None)):
    if a is not None:
        h.update(np.ascontiguousarray(a).tobytes())
for e in res.elements + res.initial_elements:
    if e is not None:
        h.update(e.kind.encode() + e.normal.tobytes() + np.float64(e.offset).tobytes() + e.indices.tobytes() + e.polygon.wkb)
print(json.dumps({{"stage": "done", "times": med, "peak_rss_mb": rss_mb(), "base_rss_mb": base, "pairs": pairs,
                  "clusters": res.n_clusters, "kept": int(res.kept.sum()), "digest": h.hexdigest(),
                  "radiomap": radiomap.__file__}}), flush=True)
"""


def _rss_now_mb(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return 0.0


def _tree_rss_mb(pid: int) -> float:
    """Summed RSS of ``pid`` and all its descendants (Dask workers included)."""
    children: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(d.name))
    total, todo = 0.0, [pid]
    while todo:
        q = todo.pop()
        total += _rss_now_mb(q)
        todo += children.get(q, [])
    return total


def run_child(code: str, limit_gb: float, timeout_s: float, tree: bool = False) -> tuple[list, str, float, str | None]:
    """Run ``code`` in a fresh interpreter, polling its RSS (its process tree's with ``tree``); kill it past the
    limits. Returns (JSON records it printed, its stderr, the peak RSS seen [MB], why it was killed or None)."""
    env = dict(os.environ, OMP_NUM_THREADS="2")
    cpu0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env=env, cwd=str(ROOT), start_new_session=tree)
    t0 = time.time()
    peak_seen = 0.0
    killed = None
    while p.poll() is None:
        r = _tree_rss_mb(p.pid) if tree else _rss_now_mb(p.pid)
        peak_seen = max(peak_seen, r)
        if r > limit_gb * 1024:
            killed = f"RSS {r / 1024:.1f} GB > limit {limit_gb:g} GB"
        elif time.time() - t0 > timeout_s:
            killed = f"time > {timeout_s:g} s"
        if killed:
            os.killpg(p.pid, 9) if tree else p.kill()
            break
        time.sleep(0.1 if tree else 0.05)
    out, err = p.communicate()
    cpu1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    recs = [json.loads(x) for x in out.splitlines() if x.startswith("{")]
    if recs:  # CPU seconds of the child and the descendants it waited for (Dask workers once closed)
        recs[-1]["cpu_s"] = (cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime)
    return recs, err, peak_seen, killed


def run_case(n: int, backend: str, repeats: int, limit_gb: float, timeout_s: float,
             max_pairs_n: int = 1_000_000, root: Path = ROOT) -> dict:
    code = CHILD.format(root=str(root), n=n, backend=backend, repeats=repeats, max_pairs_n=max_pairs_n)
    t0 = time.time()
    recs, err, peak_seen, killed = run_child(code, limit_gb, timeout_s)
    ready = next((r for r in recs if r["stage"] == "ready"), {})
    done = next((r for r in recs if r["stage"] == "done"), None)
    row = {"n": n, "backend": backend, "pairs": ready.get("pairs"), "base_rss_mb": ready.get("base_rss_mb"),
           "elapsed_s": time.time() - t0}
    if done is None:
        row["failed"] = killed or (err.strip().splitlines()[-1] if err.strip() else "no result")
        row["peak_rss_mb"] = peak_seen
    else:
        row.update(times=done["times"], peak_rss_mb=done["peak_rss_mb"], clusters=done["clusters"], kept=done["kept"],
                   digest=done["digest"])
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="*", default=[1000, 10000, 100000, 1000000])
    ap.add_argument("--backends", nargs="+", default=["open3d", "kdtree", "grid"])
    ap.add_argument("--scale", type=int, nargs="*", default=[], metavar="N",
                    help="DBSCAN at city scale on N IPs: chunked (one process and Dask) and tiled vs in-memory grid")
    ap.add_argument("--block", type=int, default=50000, help="--scale: IPs per city block")
    ap.add_argument("--tile-m", type=float, default=100.0, help="--scale: chunk tile side [m]")
    ap.add_argument("--workers", type=int, default=2, help="--scale: local Dask workers")
    ap.add_argument("--tiled-max", type=int, default=1_000_000, help="--scale: largest N for the in-memory tiled case")
    ap.add_argument("--no-baseline-above", type=int, default=10_000_000,
                    help="--scale: skip the in-memory grid baseline above this N")
    ap.add_argument("--workdir", default=None, help="--scale: folder for the chunked clouds (default: a temporary one)")
    ap.add_argument("--repeats", type=int, default=3, help="repeats per case below 1e5 points (median reported)")
    ap.add_argument("--rss-limit-gb", type=float, default=6.0, help="kill a case whose RSS passes this")
    ap.add_argument("--timeout-s", type=float, default=900.0, help="kill a case running longer")
    ap.add_argument("--json", default=None, help="also write the rows here")
    ap.add_argument("--baseline-root", default=None, metavar="DIR",
                    help="also run every case with the radiomap of this checkout (e.g. `git worktree add DIR COMMIT`), "
                         "alternating with this one, and print a table of the ratios and whether the outputs are identical")
    ap.add_argument("--rounds", type=int, default=1,
                    help="--baseline-root: rounds of (this, baseline) subprocesses per case (medians reported)")
    a = ap.parse_args(argv)
    rows = []
    pairs = []
    for n in a.sizes:
        for b in a.backends:
            reps = a.repeats if n < 100000 else 1
            if a.baseline_root:
                runs = {"this": [], "baseline": []}
                for _ in range(max(1, a.rounds)):
                    for side, root in (("this", ROOT), ("baseline", Path(a.baseline_root).resolve())):
                        r = run_case(n, b, reps, a.rss_limit_gb, a.timeout_s, max_pairs_n=0, root=root)  # no pair count
                        runs[side].append(r)
                        print(f"  done n={n} {b} {side}: {r.get('failed') or 'ok'} ({r['elapsed_s']:.1f} s)",
                              file=sys.stderr, flush=True)
                pairs.append((n, b, runs))
                rows.append(runs["this"][0])
                continue
            r = run_case(n, b, reps, a.rss_limit_gb, a.timeout_s)
            rows.append(r)
            print(f"  done n={n} {b}: {r.get('failed') or 'ok'} ({r['elapsed_s']:.1f} s)", file=sys.stderr, flush=True)
    print_main_table(rows)
    if pairs:
        print_baseline_table(pairs, a.baseline_root)
    if a.scale:
        scale_rows = scale_table(a)
        rows.append({"scale": scale_rows})
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=2))
    return 0


def print_baseline_table(pairs: list, baseline_root: str) -> None:
    """This checkout against ``--baseline-root`` per (size, backend): medians over the rounds of each phase's time,
    the ratio baseline / this, peak RSS, and whether every round of both gave the same outputs (digest of labels,
    kept, element labels, visibility and the elements' planes, IPs and polygons)."""
    import numpy as np

    load = os.getloadavg()
    print(f"\nThis checkout ({ROOT}) against the baseline ({baseline_root}), each case in its own subprocess, "
          f"alternating; medians over the rounds; load average {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} (1 / 5 / "
          f"15 min) on {os.cpu_count()} CPUs at the end\n")
    print("| IPs | backend | phase | this s | baseline s | speed-up (baseline / this) | rounds |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for n, b, runs in pairs:
        ok = {k: [r for r in v if "times" in r] for k, v in runs.items()}
        if not ok["this"] or not ok["baseline"]:
            print(f"| {n:.0e} | {b} | FAILED | {runs['this'][0].get('failed', '')} | {runs['baseline'][0].get('failed', '')} "
                  "| | |")
            continue
        phases = [k for k in ok["this"][0]["times"] if k != "total"] + ["total"]
        for ph in phases:
            t = float(np.median([r["times"].get(ph, np.nan) for r in ok["this"]]))
            tb = float(np.median([r["times"].get(ph, np.nan) for r in ok["baseline"]]))
            print(f"| {n:.0e} | {b} | {ph} | {t:.2f} | {tb:.2f} | {tb / t:.2f}x | {len(ok['this'])} |")
        rss = [float(np.median([r["peak_rss_mb"] for r in ok[k]])) for k in ("this", "baseline")]
        digests = {r["digest"] for r in ok["this"] + ok["baseline"]}
        print(f"| {n:.0e} | {b} | peak RSS MB | {rss[0]:.0f} | {rss[1]:.0f} | {rss[1] / rss[0]:.2f}x | |")
        print(f"| {n:.0e} | {b} | outputs identical | {'yes' if len(digests) == 1 else 'NO'} | | | |")


def print_main_table(rows: list[dict]) -> None:
    """The post-processing table (one row per size and backend; ratios to Open3D's total and KD-tree's DBSCAN)."""
    if not rows:
        return
    print("| IPs | DBSCAN backend | neighbour pairs | Open3D lists (pred.) | DBSCAN s | hulls s | occlusion s | "
          "total s | vs open3d | DBSCAN vs kdtree | peak RSS MB | RSS increase MB | clusters |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    base_total = {r["n"]: r["times"]["total"] for r in rows if r["backend"] == "open3d" and "times" in r}
    base_kd = {r["n"]: r["times"]["dbscan"] for r in rows if r["backend"] == "kdtree" and "times" in r}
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
                  f"{t.get('occlusion', float('nan')):.3f} | {t['total']:.3f} | {ratio} | "
                  f"{format(t['dbscan'] / base_kd[r['n']], '.3g') + 'x' if r['n'] in base_kd else 'n/a'} | "
                  f"{r['peak_rss_mb']:.0f} | "
                  f"{inc:.0f} | {r['clusters']} |")
        else:
            print(f"| {r['n']:.0e} | {r['backend']} | {r['pairs'] if r['pairs'] is None else format(r['pairs'], '.3g')} "
                  f"| {pred} | FAILED: {r['failed']} | | | | | | {r['peak_rss_mb']:.0f} (at kill) | | |")


SCALE = r"""
import json, resource, sys, time
import numpy as np
sys.path.insert(0, {root!r})
exec({cloud_src!r})

def city(n, block):
    # blocks of `block` IPs (cloud(block, seed=1000 + k)), 200 m apart, 20 a row: (points, attrs) per block
    for k, s in enumerate(range(0, n, block)):
        c = cloud(min(block, n - s), seed=1000 + k)
        off = np.array([200.0 * (k % 20), 200.0 * (k // 20), 0.0])
        yield c.points + off, {{a: c.attr(a) + (off if a.endswith("position") else 0) for a in c.attributes}}

def rss_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0

n, block, case, folder, out = {n}, {block}, {case!r}, {folder!r}, {out!r}
t0, c0 = time.perf_counter(), time.process_time()
if case == "write":
    from radiomap.mapping.chunked import ChunkedCloudWriter
    with ChunkedCloudWriter(folder, tile_m={tile_m}, overwrite=True) as w:
        for p, a in city(n, block):
            w.append(p, **a)
    lab = None
elif case in ("grid", "tiled"):
    p = np.concatenate([p for p, _ in city(n, block)])
    t0, c0 = time.perf_counter(), time.process_time()
    if case == "grid":
        from radiomap.mapping.clustering import dbscan_grid
        lab = dbscan_grid(p, 3.0, 5)
    else:
        from radiomap.mapping.tiled import dbscan_tiled
        lab = dbscan_tiled(p, 3.0, 5, scheduler="local", n_workers={workers})
else:
    from radiomap.mapping.tiled import dbscan_chunked
    lab = dbscan_chunked(folder, 3.0, 5, scheduler="sync" if case == "chunked" else "local", n_workers={workers})
dt, dc = time.perf_counter() - t0, time.process_time() - c0
if lab is not None:
    np.save(out, lab)
print(json.dumps({{"seconds": dt, "own_cpu_s": dc, "ru_maxrss_mb": rss_mb(),
                  "clusters": None if lab is None else int(lab.max() + 1),
                  "noise": None if lab is None else int((lab < 0).sum())}}), flush=True)
"""

SCALE_CASES = [("write", "write the chunked cloud", "1"), ("grid", "grid, in memory", "1"),
               ("chunked", "grid per tile, from chunk files", "1"),
               ("chunked-dask", "grid per tile, from chunk files, Dask", "{w} workers + client"),
               ("tiled", "grid per tile, in-memory tiles, Dask", "{w} workers + client")]


def scale_table(a: argparse.Namespace) -> list[dict]:
    """DBSCAN at city scale (see the module docstring): one row per (N, case), ratios against the in-memory grid."""
    import numpy as np

    src = CHILD[CHILD.index("def cloud("):CHILD.index("n, backend, repeats")]
    src = "from radiomap.mapping import RadioCloud\n" + src
    work = Path(a.workdir) if a.workdir else Path(tempfile.mkdtemp(prefix="bench_map_"))
    rows = []
    try:
        for n in a.scale:
            folder = work / f"city_{n}"
            labels = {}
            for case, _, _ in SCALE_CASES:
                if (case == "tiled" and n > a.tiled_max) or (case == "grid" and n > a.no_baseline_above):
                    continue
                out = work / f"labels_{n}_{case}.npy"
                code = SCALE.format(root=str(ROOT), cloud_src=src, n=n, block=a.block, case=case, folder=str(folder),
                                    out=str(out), tile_m=a.tile_m, workers=a.workers)
                t0 = time.time()
                recs, err, peak, killed = run_child(code, a.rss_limit_gb, a.timeout_s, tree=True)
                row = {"n": n, "case": case, "elapsed_s": time.time() - t0}
                if recs:
                    row.update(recs[-1])
                    row["peak_rss_mb"] = max(peak, recs[-1]["ru_maxrss_mb"])
                    if out.exists():
                        labels[case] = np.load(out)
                        out.unlink()
                else:
                    row["failed"] = killed or (err.strip().splitlines()[-1] if err.strip() else "no output")
                    row["peak_rss_mb"] = peak
                rows.append(row)
                print(f"  done scale n={n} {case}: {row.get('failed') or 'ok'} ({row['elapsed_s']:.1f} s)",
                      file=sys.stderr, flush=True)
            for row in rows:
                if row["n"] == n and row["case"] in labels and "grid" in labels and row["case"] != "grid":
                    row["identical"] = bool(np.array_equal(labels[row["case"]], labels["grid"]))
            shutil.rmtree(folder, ignore_errors=True)
    finally:
        if not a.workdir:
            shutil.rmtree(work, ignore_errors=True)
    load = os.getloadavg()[0]
    print(f"\nDBSCAN at city scale (eps 3 m, 5 points; blocks of {a.block} IPs 200 m apart; chunk tiles "
          f"{a.tile_m:g} m; s: wall time of the DBSCAN (Dask: cluster start included); DBSCAN CPU s: the "
          f"client process's during it; CPU s: all the case's processes, cloud generation included; peak RSS summed over them; load average {load:.1f} on "
          f"{os.cpu_count()} CPUs)\n")
    print("| IPs | DBSCAN | processes | s | vs grid in memory | DBSCAN CPU s (client) | CPU s (all processes) | "
          "peak RSS MB | labels identical to grid's | clusters | noise |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    base = {r["n"]: r["seconds"] for r in rows if r["case"] == "grid" and "seconds" in r}
    names = {c: (d, p.format(w=a.workers)) for c, d, p in SCALE_CASES}
    for r in rows:
        desc, procs = names[r["case"]]
        if "failed" in r:
            print(f"| {r['n']:.0e} | {desc} | {procs} | FAILED: {r['failed']} | | | | {r['peak_rss_mb']:.0f} (at kill) "
                  "| | | |")
            continue
        ratio = "baseline" if r["case"] == "grid" else (
            f"{r['seconds'] / base[r['n']]:.2f}x" if r["n"] in base and r["case"] != "write" else "n/a")
        ident = {True: "yes", False: "NO"}.get(r.get("identical"), "n/a" if r["case"] != "grid" else "(reference)")
        print(f"| {r['n']:.0e} | {desc} | {procs} | {r['seconds']:.1f} | {ratio} | {r['own_cpu_s']:.1f} | "
              f"{r['cpu_s']:.1f} | "
              f"{r['peak_rss_mb']:.0f} | {ident} | "
              f"{r['clusters'] if r['clusters'] is not None else ''} | {r['noise'] if r['noise'] is not None else ''} |")
    return rows


if __name__ == "__main__":
    sys.exit(main())
