#!/usr/bin/env python
"""Benchmark of the exact image-method tracer (``radiomap.tracing``); prints a table, asserts nothing.

Rows: the shipped scenes (``scenes/two_buildings``, ``scenes/t_junction``, all their links) and seeded
synthetic cities from :func:`radiomap.scene.citygen.city_with_triangles` of about 1k, 10k and 40k
triangles (facades cut into grids of coplanar quads), plus a 40k-triangle city of ~3300 plain box
buildings (many facets: the hard case for second-order pairs), also traced with
``min_gain_db = -110`` (specular paths longer than lambda / (4 pi 10^(-110/20)) = 270 m at 28 GHz
pruned exactly). Each city has 1 BS x 100 UE samples
along a street route; the BS is moved to 12 m above the route's middle sample so that the links have
paths (citygen puts it at an outer corner). Order <= 2, no scattering.

Columns: wall time (median of ``--repeats`` runs, whole ``trace`` call including facet grouping and
the Open3D scene build), paths per order, links per second, time relative to the 1k city, the rays
the tracer handed to Open3D, the Open3D ray-casting rate measured on the same scene in the same run
(500k random segments through ``RayCaster.blocked``), and the time those rays alone take at that rate
(the ray-casting floor). A last check compares the tracer with the naive brute-force reference of
the tests (``tests/test_tracing_reference.py``) on two small citygen cities (plain, and with
non-convex footprints and facade grids).

    python tools/bench_trace.py              # full table
    python tools/bench_trace.py --quick      # without the 3300-building city
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import radiomap as rm  # noqa: E402
from radiomap.geometry.raycast import RayCaster  # noqa: E402
from radiomap.tracing import TraceConfig, Tracer  # noqa: E402


def local_city(n_buildings: int, seed: int, cell: float | None = None) -> rm.Scene:
    """Fallback when radiomap.scene.citygen is missing: random boxes on a street grid (no facade grids)."""
    rng = np.random.default_rng(seed)
    cols = int(np.ceil(np.sqrt(n_buildings)))
    sc = rm.Scene(name=f"boxes{n_buildings}")
    for k in range(n_buildings):
        i, j = divmod(k, cols)
        size = rng.uniform(20, 38, 2)
        h = rng.uniform(10, 40)
        v = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0], [-1, -1, 2], [1, -1, 2], [1, 1, 2], [-1, 1, 2]],
                     float) * [size[0] / 2, size[1] / 2, h / 2] + [55 * i + 20, 55 * j + 20, 0]
        f = np.array([[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4], [1, 2, 6], [1, 6, 5],
                      [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]])
        sc.add_mesh(f"b{k}", (v, f), "concrete")
    y = np.linspace(0, 100, 100)
    sc.add_base_station((-7.5, 50, 12))
    sc.add_trajectory(np.stack([np.full(100, -7.5), y, np.full(100, 1.5)], 1))
    return sc


def city(target: int | None, seed: int = 0, boxes: int | None = None) -> rm.Scene:
    try:
        from radiomap.scene import citygen
    except ImportError:
        return local_city(max(4, (target or 12 * boxes) // 12), seed)
    if boxes:
        sc = citygen.synthetic_city(n_buildings=boxes, seed=seed, kinds=("rectangle",), n_ue=100)
    else:
        sc = citygen.city_with_triangles(target, seed=seed, n_ue=100, n_bs=1)
    mid = sc.ue_positions[len(sc.ue_positions) // 2]
    sc.base_stations[0].position = np.array([mid[0], mid[1], 12.0])
    return sc


def ray_rate(scene: rm.Scene, n: int = 500_000, seed: int = 0) -> float:
    """Open3D blocked-segment rays per second on this scene (random segments in its bounding box)."""
    rc = RayCaster.from_scene(scene)
    lo, hi = scene.bounds()
    rng = np.random.default_rng(seed)
    a = lo + rng.random((n, 3)) * (hi - lo)
    b = lo + rng.random((n, 3)) * (hi - lo)
    times = []
    for _ in range(3):
        t = time.perf_counter()
        rc.blocked(a, b)
        times.append(time.perf_counter() - t)
    return n / statistics.median(times)


def bench(name: str, scene: rm.Scene, repeats: int, cfg: TraceConfig) -> dict:
    scene.check_devices_outside()
    tr = Tracer(cfg)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        p = tr(scene)
        times.append(time.perf_counter() - t)
    rate = ray_rate(scene)
    counts = np.bincount(p.order[p.order >= 0], minlength=3)
    links = len(scene.base_stations) * len(scene.ue_positions)
    return dict(name=name, tri=scene.n_triangles, facets=tr.stats["n_facets"], links=links, paths=len(p),
                orders=counts.tolist(), t=statistics.median(times), rays=tr.n_rays, rate=rate,
                pairs=tr.stats.get("pairs_order2", 0), shadowed=tr.stats.get("facets_shadowed", 0))


def brute_force_check(facades: bool = False) -> str:
    sys.path.insert(0, str(REPO / "tests"))
    from test_tracing_reference import reference_paths  # noqa: E402

    from radiomap.geometry.facets import scene_facets

    try:
        from radiomap.scene import citygen

        if facades:  # non-convex footprints, facades cut into grids: many triangles per facet
            sc = citygen.synthetic_city(n_buildings=4, seed=5, kinds=("convex", "l_shape"), n_ue=3,
                                        ue_spacing_m=15.0, facade_cell_m=12.0, height_range_m=(8.0, 20.0))
        else:
            sc = citygen.synthetic_city(n_buildings=4, seed=1, n_ue=6, ue_spacing_m=12.0)
    except ImportError:
        if facades:
            return "brute-force facade check skipped (no radiomap.scene.citygen)"
        sc = local_city(4, 1)
    mid = sc.ue_positions[len(sc.ue_positions) // 2]
    sc.base_stations[0].position = np.array([mid[0] + 3.0, mid[1] + 2.0, 10.0]) if facades else \
        np.array([mid[0], mid[1], 12.0])
    p = rm.trace(sc, max_order=2)
    mesh, _ = sc.merged_mesh()
    fc = scene_facets(sc)
    t = time.perf_counter()
    ref = reference_paths(mesh.vertices, mesh.triangles, sc.bs_positions, sc.ue_positions, 2)
    t_ref = time.perf_counter() - t
    rk = sorted((r["ue"], r["order"], tuple(int(fc.tri_facet[x]) for x in r["tris"])) for r in ref)
    gk = sorted((int(u), int(o), tuple(int(x) for x in f[:o])) for u, o, f in zip(p.ue, p.order, p.facets))
    rl = np.sort([r["length"] for r in ref])
    same = rk == gk and np.allclose(np.sort(p.length_m), rl, rtol=1e-9, atol=0)
    return (f"brute-force reference on a {len(sc.objects)}-object citygen city ({sc.n_triangles} triangles, "
            f"{len(sc.ue_positions)} UE samples, order <= 2): {len(ref)} reference paths, {len(p)} traced, "
            f"{'IDENTICAL' if same else 'DIFFERENT'} (reference took {t_ref:.1f} s)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="skip the 3300-building box city")
    ap.add_argument("--no-check", action="store_true", help="skip the brute-force comparison")
    args = ap.parse_args()
    cfg = TraceConfig(max_order=2, scatter=False)
    rows = []
    for sname in ("two_buildings", "t_junction"):
        folder = REPO / "scenes" / sname
        if (folder / "scene.toml").exists():
            rows.append(bench(f"scenes/{sname}", rm.Scene.load(folder), args.repeats, cfg))
    cities = [(f"citygen ~{t // 1000}k tri", dict(target=t), {}) for t in (1000, 10000, 40000)]
    if not args.quick:
        cities.append(("citygen 3300 boxes", dict(target=None, boxes=3300), {}))
        cities.append(("  same, >= -110 dB", dict(target=None, boxes=3300), {"min_gain_db": -110.0}))
    base = None
    for name, kw, over in cities:
        r = bench(name, city(**kw), args.repeats, dataclasses.replace(cfg, **over))
        rows.append(r)
        if base is None:
            base = r["t"]
        r["growth"] = r["t"] / base
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"radiomap tracer benchmark: order <= 2, no scattering, median of {args.repeats}, "
          f"{os.cpu_count()} CPUs, load average {load:.1f}")
    hdr = (f"{'scene':<22}{'triangles':>10}{'facets':>8}{'links':>7}{'paths':>7}{'LoS/1/2':>14}{'pairs2':>9}"
           f"{'shadowed':>9}{'time s':>9}{'links/s':>9}{'t/t_1k':>8}{'rays':>9}{'o3d rays/s':>12}{'ray floor s':>12}")
    print(hdr)
    print("-" * len(hdr))
    for r in rows:
        floor = r["rays"] / r["rate"]
        g = f"{r['growth']:.2f}" if "growth" in r else "-"
        print(f"{r['name']:<22}{r['tri']:>10}{r['facets']:>8}{r['links']:>7}{r['paths']:>7}"
              f"{'/'.join(map(str, r['orders'])):>14}{r['pairs']:>9}{r['shadowed']:>9}{r['t']:>9.3f}"
              f"{r['links'] / r['t']:>9.0f}{g:>8}{r['rays']:>9}{r['rate']:>12.3g}{floor:>12.4f}")
    print("pairs2: second-order facet pairs kept after pruning (per BS, summed); shadowed: first reflectors "
          "skipped as hidden behind one convex building; ray floor: rays / o3d rate.")
    if not args.no_check:
        print(brute_force_check())
        print(brute_force_check(facades=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
