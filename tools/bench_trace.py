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

A second table (``--real``) traces real and irregular meshes: Sionna RT's bundled ``munich`` and
``etoile`` (when the ``sionna-rt`` package is installed; radiomap only reads their XML + PLY), the
shipped ``t_junction`` (its first BS and 80 UE samples, exported with ``Scene.to_mitsuba`` for
Sionna RT, with ``--sionna`` only) and
OpenStreetMap-like cities from :func:`radiomap.scene.citygen.irregular_city`, 1 BS x 100 (and,
with ``--ues 1000``, x 1000) UE samples, orders 2 and 3. On the real scenes the UEs are seeded
street points (open sky above, 1.5 m over the ground) within 150 m of the BS. Each case runs in a
fresh process, for its peak memory (max RSS), after a small trace that loads the numba kernels (so
their compilation is excluded, as Sionna RT's is). Columns: wall time of the ``trace`` call, its
CPU time (all threads of the process), of which the facet grouping and Open3D scene build, the median
time of ``--warm`` later calls on the same scene (the tracer keeps the facets and the Open3D scene of the
last traced meshes, as Sionna RT's timed calls reuse its loaded scene, and with them the BS's hidden facets
the join tree and the last extension's join without UE-side regions: a later trace from the same BS), the median
of as many ``fresh`` later calls that compute those again (``clear_geometry_cache(keep_facets=True)`` before each),
on Sionna RT's scenes the median of as many ``moved`` later calls from the same BS that each trace new street UE
samples (seeds 101, 102, ...; what derives from the BS kept, what derives from the UEs made anew), paths per
order, peak RSS, Open3D's ray rate on the scene, and, with ``--sionna`` (Sionna RT importable, with
``DRJIT_LIBLLVM_PATH`` pointing at ``libLLVM-19.so``), Sionna RT 2.2's ``PathSolver`` time for the
same links in the same run (1e6 samples per source, specular reflection only: ``refraction=False``,
``diffuse_reflection=False``; ``merge_shapes=False``; the median of 2 calls after a first call that
compiles its kernels, so JIT is excluded), its paths, and how many of them radiomap finds (same UE,
same order, delay within 1e-6 relative, interaction points within 5 cm).

A third table (``--diffuse``) measures diffuse scattering (:mod:`radiomap.tracing.diffuse`) on the
shipped ``t_junction`` with the ground kept: S = 0.3 on brick and concrete, Lambertian, 2 m tiles
(``--tile``), orders <= 2 and 3, every path or the strongest 50 per link, against the specular trace
of the same scene in the same run (ratio). Paths per link are counted over the pilot-based
reproduction's 169 served links (BS-UE distance <= 70 m); ``diffuse pairs`` are the (leg, leg) joins
the tracer evaluated.

    python tools/bench_trace.py              # full table
    python tools/bench_trace.py --quick      # without the 3300-building city
    python tools/bench_trace.py --real --sionna --ues 100 1000   # real meshes and irregular cities
    python tools/bench_trace.py --diffuse --repeats 1             # diffuse scattering on t_junction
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
from radiomap.tracing.tracer import clear_geometry_cache  # noqa: E402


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
    same = same_as_reference(p, ref, fc)
    return (f"brute-force reference on a {len(sc.objects)}-object citygen city ({sc.n_triangles} triangles, "
            f"{len(sc.ue_positions)} UE samples, order <= 2): {len(ref)} reference paths, {len(p)} traced, "
            f"{'IDENTICAL' if same else 'DIFFERENT'} (reference took {t_ref:.1f} s)")


def same_as_reference(p: rm.Paths, ref: list[dict], fc, max_order: int = 3) -> bool:
    """Whether traced paths ``p`` are the reference's of order <= ``max_order``: the same (UE, order, facet
    sequence) multiset (reference triangles mapped to facets by ``fc.tri_facet``) and lengths within 1e-9."""
    ref = [r for r in ref if r["order"] <= max_order]
    rk = sorted((r["ue"], r["order"], tuple(int(fc.tri_facet[x]) for x in r["tris"])) for r in ref)
    gk = sorted((int(u), int(o), tuple(int(x) for x in f[:o])) for u, o, f in zip(p.ue, p.order, p.facets))
    rl = np.sort([r["length"] for r in ref])
    return rk == gk and len(rl) == len(p) and np.allclose(np.sort(p.length_m), rl, rtol=1e-9, atol=0)


SIONNA_SCENES = ("munich", "etoile")


def sionna_scene_xml(name: str) -> Path | None:
    """Path of a scene bundled with the ``sionna-rt`` package (found without importing it), or None."""
    import importlib.util

    spec = importlib.util.find_spec("sionna")
    if spec is None or not spec.submodule_search_locations:
        return None
    for root in spec.submodule_search_locations:
        xml = Path(root) / "rt" / "scenes" / name / f"{name}.xml"
        if xml.exists():
            return xml
    return None


def street_points(scene: rm.Scene, n: int, center: np.ndarray, radius_m: float, seed: int = 0,
                  height_m: float = 1.5) -> np.ndarray:
    """(n, 3) seeded street points: uniform in a disc around ``center`` where a ray from above first meets the
    ground (within 0.5 m of the scene's lowest point), ``height_m`` above it."""
    rc = RayCaster.from_scene(scene)
    lo, hi = scene.bounds()
    rng = np.random.default_rng(seed)
    out: list[np.ndarray] = []
    for _ in range(1000):
        r = radius_m * np.sqrt(rng.random(4 * n))
        a = rng.uniform(0.0, 2.0 * np.pi, 4 * n)
        xy = center[None, :2] + np.stack([r * np.cos(a), r * np.sin(a)], 1)
        org = np.column_stack([xy, np.full(len(xy), hi[2] + 1.0)])
        d, _ = rc.first_hit(org, np.tile([0.0, 0.0, -1.0], (len(org), 1)))
        z = org[:, 2] - d
        ok = np.isfinite(d) & (z < lo[2] + 0.5)
        out.extend(np.column_stack([xy[ok], z[ok] + height_m]))
        if len(out) >= n:
            break
    return np.asarray(out[:n])


def scene_xml(name: str) -> Path | None:
    """Mitsuba XML Sionna RT reads for a ``--real`` scene: its bundled ones, or t_junction exported by radiomap."""
    if name == "t_junction":
        out = Path("/tmp/bench_trace_t_junction_mitsuba")
        if not (out / "scene.xml").exists():
            rm.Scene.load(REPO / "scenes" / "t_junction").to_mitsuba(out)
        return out / "scene.xml"
    if name == "munich_crop":
        out = Path(f"/tmp/bench_trace_munich_crop{CROP_HALF_M:g}_mitsuba")
        if not (out / "scene.xml").exists():
            munich_crop(0)[0].to_mitsuba(out)
        return out / "scene.xml"
    return sionna_scene_xml(name)


MUNICH_BS = np.array([8.5, 21.0, 27.0])
CROP_BS = np.array([-53.5, -17.4, 10.0])  # a street point of Munich, 10 m up
CROP_HALF_M = 30.0


def munich_crop(n_ue: int, half_m: float = CROP_HALF_M) -> tuple[rm.Scene, np.ndarray]:
    """Munich's triangles whose xy bounding box meets the square of half-side ``half_m`` around a BS 10 m
    above a street at ``CROP_BS`` (each object keeps its name and material; cut objects are open
    surfaces; the ground's two large triangles are kept whole), the BS, and ``n_ue`` seeded street points
    within ``0.8 half_m`` of it."""
    full = rm.Scene.from_mitsuba(sionna_scene_xml("munich"))
    sc = rm.Scene(name="munich_crop", frequency_hz=full.frequency_hz)
    for mat in full.materials.values():
        sc.add_material(mat)
    for o in full.objects:
        v, f = np.asarray(o.mesh.vertices), np.asarray(o.mesh.triangles)
        xy = v[f][:, :, :2]
        keep = np.all((xy.min(axis=1) <= CROP_BS[:2] + half_m) & (xy.max(axis=1) >= CROP_BS[:2] - half_m), axis=1)
        if keep.any():
            used, inv = np.unique(f[keep], return_inverse=True)
            sc.add_mesh(o.name, (v[used], inv.reshape(-1, 3)), o.material)
    sc.add_base_station(CROP_BS)
    ue = street_points(sc, n_ue, CROP_BS, 0.8 * half_m, seed=0) if n_ue else np.zeros((0, 3))
    if n_ue:
        sc.add_trajectory(ue)
    return sc, ue


def real_scene(name: str, n_ue: int) -> tuple[rm.Scene, np.ndarray]:
    """A real (Sionna RT) or irregular scene with 1 BS and ``n_ue`` street UE samples; also the UE array."""
    if name == "t_junction":  # the shipped scene, its first BS and all its UE samples (n_ue is ignored)
        full = rm.Scene.load(REPO / "scenes" / "t_junction")
        sc = rm.Scene(name="t_junction", frequency_hz=full.frequency_hz)
        for o in full.objects:
            sc.add_mesh(o.name, o.mesh, o.material)
        sc.add_base_station(full.bs_positions[0])
        sc.add_trajectory(full.ue_positions)
        return sc, full.ue_positions
    if name == "munich_crop":
        return munich_crop(n_ue)
    if name in SIONNA_SCENES:
        sc = rm.Scene.from_mitsuba(sionna_scene_xml(name))
        lo, hi = sc.bounds()
        if name == "munich":
            bs = MUNICH_BS
        else:
            c = 0.5 * (lo + hi)
            bs = street_points(sc, 1, c, 120.0, seed=7, height_m=25.0)[0]
        ue = street_points(sc, n_ue, bs, 150.0, seed=0)
        sc.add_base_station(bs)
        sc.add_trajectory(ue)
        return sc, ue
    from radiomap.scene import citygen

    target = int(name.split("_")[1].rstrip("k")) * 1000
    sc = citygen.city_with_triangles(target, seed=0, irregular=True, n_ue=n_ue)
    mid = sc.ue_positions[len(sc.ue_positions) // 2]
    sc.base_stations[0].position = np.array([mid[0], mid[1], mid[2] + 10.5])
    return sc, sc.ue_positions


def warm_up_kernels() -> None:
    """Load (or compile) the tracer's numba kernels on a small irregular city at order 3 with every pruning step on,
    so that a timed trace excludes them, as Sionna RT's time excludes its first (compiling) call."""
    from radiomap.scene.citygen import irregular_city

    sc = irregular_city(n_buildings=3, seed=4, n_ue=4, ue_spacing_m=15.0, ground_cell_m=30.0, block_m=25.0,
                        street_m=12.0, bs_height_m=6.0, jagged_fraction=0.5)
    Tracer(TraceConfig(max_order=3, scatter=False, visibility="on", visibility_resolution=16))(sc)


def run_case(spec: str) -> dict:
    """One ``--real`` case ``scene:n_ue:order`` (run in its own process by :func:`main`)."""
    import resource

    name, n_ue, order, warm = spec.split(":")
    warm_up_kernels()
    sc, ue = real_scene(name, int(n_ue))
    tr = Tracer(TraceConfig(max_order=int(order), scatter=False))
    t, c = time.perf_counter(), time.process_time()
    p = tr(sc)
    el, cpu = time.perf_counter() - t, time.process_time() - c
    setup = tr.stats.get("t_setup_s", 0.0)
    again = []  # later calls on the same scene (its facets and Open3D scene kept): Sionna RT's protocol
    fresh = []  # the same, each with the BS's hidden facets and the join tree computed again
    for _ in range(int(warm)):
        t, c = time.perf_counter(), time.process_time()
        tr(sc)
        again.append((time.perf_counter() - t, time.process_time() - c))
        clear_geometry_cache(keep_facets=True)
        t = time.perf_counter()
        tr(sc)
        fresh.append(time.perf_counter() - t)
    moved = []  # later calls from the same BS, each with new UE samples (everything derived from the BS kept)
    if name in SIONNA_SCENES:
        for i in range(int(warm)):
            other = street_points(sc, len(ue), sc.bs_positions[0], 150.0, seed=101 + i)
            sc.trajectories = []
            sc.add_trajectory(other)
            t = time.perf_counter()
            tr(sc)
            moved.append(time.perf_counter() - t)
        sc.trajectories = []
        sc.add_trajectory(ue)
    out = dict(name=name, tri=sc.n_triangles, facets=tr.stats["n_facets"], ues=len(ue), order=int(order), t=el,
               cpu=cpu, setup=setup, t_warm=statistics.median([a for a, _ in again]) if again else None,
               cpu_warm=statistics.median([b for _, b in again]) if again else None,
               t_fresh=statistics.median(fresh) if fresh else None,
               t_moved=statistics.median(moved) if moved else None,
               orders=np.bincount(p.order[p.order >= 0], minlength=int(order) + 1).tolist(),
               rss_gb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6, rate=ray_rate(sc, n=200_000),
               t_ue_vis=tr.stats.get("t_ue_visibility_s", 0.0), hidden_bs=tr.stats.get("facets_hidden_bs", 0))
    if name in SIONNA_SCENES + ("t_junction", "munich_crop"):
        np.save(f"/tmp/bench_trace_{name}_{n_ue}_ue.npy", ue)
        p.save(f"/tmp/bench_trace_{name}_{n_ue}_{order}.npz")
        out["bs"] = sc.bs_positions[0].tolist()
    return out


def sionna_case(spec: str) -> dict:
    """Sionna RT's PathSolver on the same links as :func:`run_case` (same process rules)."""
    os.environ.setdefault("DRJIT_LIBLLVM_PATH", "/usr/lib/x86_64-linux-gnu/libLLVM-19.so")
    import sionna.rt as srt

    name, n_ue, order, bs = spec.split(":")
    ue = np.load(f"/tmp/bench_trace_{name}_{n_ue}_ue.npy")
    scene = srt.load_scene(str(scene_xml(name)), merge_shapes=False)
    scene.tx_array = srt.PlanarArray(num_rows=1, num_cols=1, pattern="iso", polarization="V")
    scene.rx_array = srt.PlanarArray(num_rows=1, num_cols=1, pattern="iso", polarization="V")
    scene.add(srt.Transmitter("tx", position=[float(x) for x in bs.split(",")]))
    for i, q in enumerate(ue):
        scene.add(srt.Receiver(f"rx{i}", position=q.tolist()))
    solver = srt.PathSolver()
    kw = dict(max_depth=int(order), samples_per_src=10 ** 6, los=True, specular_reflection=True,
              diffuse_reflection=False, refraction=False, synthetic_array=True)
    paths = solver(scene, **kw)  # compiles the kernels
    times, cpus = [], []
    for _ in range(2):
        t, c = time.perf_counter(), time.process_time()
        paths = solver(scene, **kw)
        np.asarray(paths.tau.numpy())
        times.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
    tau = np.asarray(paths.tau.numpy())
    inter = np.asarray(paths.interactions.numpy())
    verts = np.asarray(paths.vertices.numpy())
    rx, _, k = np.nonzero(np.asarray(paths.valid.numpy()))
    depth = (inter[:, rx, 0, k] != 0).sum(axis=0)
    mine = rm.Paths.load(f"/tmp/bench_trace_{name}_{n_ue}_{order}.npz")
    found = 0
    for j in range(len(rx)):
        cand = np.flatnonzero((mine.ue == rx[j]) & (mine.order == depth[j])
                              & (np.abs(mine.delay_s - tau[rx[j], 0, k[j]]) <= 1e-6 * tau[rx[j], 0, k[j]] + 1e-12))
        ok = False
        for c in cand:
            d = depth[j]
            if d == 0 or np.max(np.linalg.norm(mine.points[c, :d] - verts[:d, rx[j], 0, k[j]], axis=1)) < 0.05:
                ok = True
                break
        found += ok
    return dict(t_sionna=statistics.median(times), cpu_sionna=statistics.median(cpus), n_sionna=int(len(rx)),
                found=int(found),
                orders_sionna=np.bincount(depth, minlength=int(order) + 1).tolist())


def _num(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f}"


def _subprocess_json(args: list[str]) -> dict | None:
    import json
    import subprocess

    r = subprocess.run([sys.executable, __file__, *args], capture_output=True, text=True)
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("{")]
    if r.returncode or not lines:
        print(f"  ({' '.join(args)} failed: {r.stderr.strip().splitlines()[-1] if r.stderr.strip() else r.returncode})")
        return None
    return json.loads(lines[-1])


def real_table(ues: list[int], sionna: bool, orders: list[int], big: bool, only: list[str] | None = None,
               warm: int = 2) -> None:
    names = [n for n in SIONNA_SCENES if sionna_scene_xml(n) is not None]
    if not names:
        print("(sionna-rt not installed: munich and etoile skipped)")
    sionna_ok = sionna and bool(names)
    names = ["t_junction"] * sionna_ok + names + ["irregular_10k"] + (["irregular_268k"] if big else [])
    if only:
        names = [n for n in names if n in only]
    print(f"radiomap tracer on real and irregular meshes: 1 BS, no scattering, one run each in its own process, "
          f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}")
    hdr = (f"{'scene':<16}{'triangles':>10}{'facets':>8}{'UEs':>6}{'order':>6}{'time s':>9}{'cpu s':>8}{'setup s':>8}"
           f"{'warm s':>8}{'cpu s':>8}{'fresh s':>8}{'moved s':>8}"
           f"{'paths LoS/1/2/3':>18}"
           f"{'peak GB':>9}{'o3d rays/s':>12}{'sionna s':>10}{'cpu s':>8}{'ratio':>7}{'warm':>7}{'fresh':>7}{'moved':>7}"
           f"{'sionna paths':>18}"
           f"{'found':>10}")
    print(hdr)
    print("-" * len(hdr))
    for name in names:
        for n_ue in ues:
            for order in orders:
                if name == "irregular_268k" and (n_ue < 1000 or order > 2):
                    continue
                r = _subprocess_json(["--case", f"{name}:{n_ue}:{order}:{warm}"])
                if r is None:
                    continue
                sio = "-", "-", "-", "-", "-", "-", "-", "-"
                if name == "t_junction" and (n_ue != ues[0] or not sionna_ok):
                    continue
                if sionna and name in SIONNA_SCENES + ("t_junction",):
                    q = _subprocess_json(["--sionna-case", f"{name}:{n_ue}:{order}:{','.join(map(str, r['bs']))}"])
                    if q:
                        sio = (f"{q['t_sionna']:.2f}", f"{q['t_sionna'] / r['t']:.2f}",
                               "/".join(map(str, q["orders_sionna"])), f"{q['found']}/{q['n_sionna']}",
                               f"{q['cpu_sionna']:.2f}",
                               f"{q['t_sionna'] / r['t_warm']:.2f}" if r.get("t_warm") else "-",
                               f"{q['t_sionna'] / r['t_fresh']:.2f}" if r.get("t_fresh") else "-",
                               f"{q['t_sionna'] / r['t_moved']:.2f}" if r.get("t_moved") else "-")
                print(f"{name:<16}{r['tri']:>10}{r['facets']:>8}{r['ues']:>6}{order:>6}{r['t']:>9.2f}{r['cpu']:>8.2f}"
                      f"{r['setup']:>8.2f}{_num(r.get('t_warm')):>8}{_num(r.get('cpu_warm')):>8}"
                      f"{_num(r.get('t_fresh')):>8}{_num(r.get('t_moved')):>8}"
                      f"{'/'.join(map(str, r['orders'])):>18}{r['rss_gb']:>9.2f}{r['rate']:>12.3g}{sio[0]:>10}"
                      f"{sio[4]:>8}{sio[1]:>7}{sio[5]:>7}{sio[6]:>7}{sio[7]:>7}{sio[2]:>18}{sio[3]:>10}", flush=True)
    print("cpu s: CPU time of all the process's threads during the timed call; warm s: the median of later calls on "
          "the same scene (facet grouping and Open3D scene kept, as Sionna RT's timed calls reuse its loaded scene, "
          "and what derives from the BS alone kept too: its hidden facets, the facets' join tree, the last "
          "extension's join without UE-side regions: a later trace from the same BS); fresh s: "
          "the median of later calls with those computed again (only the facets and Open3D scene kept); moved s "
          "(Sionna RT's scenes): the median of later calls from the same BS, each with new street UE samples (seeds "
          "101, 102, ...: what derives from the UE samples made anew); "
          "ratio: Sionna RT time / radiomap time (> 1: radiomap faster), warm, fresh, moved: the same with those "
          "times (Sionna RT's for the first UE samples); found: "
          "Sionna RT paths that radiomap also "
          "has (same UE and order, delay within 1e-6, points within 5 cm).")


def crop_table(n_ue: int, sionna: bool, sionna_ues: int) -> None:
    """Munich sub-area (:func:`munich_crop`): the brute-force reference against the tracer with ``n_ue`` UEs, orders
    1-3 (default visibility and ``visibility="on"``), and with ``sionna`` Sionna RT at ``max_depth`` 2 and 3 against
    the tracer on ``sionna_ues`` other street UEs (seeded the same way)."""
    sys.path.insert(0, str(REPO / "tests"))
    from test_tracing_reference import reference_paths_vectorised  # noqa: E402

    from radiomap.geometry.facets import scene_facets

    sc, ue = munich_crop(n_ue)
    mesh, _ = sc.merged_mesh()
    fc = scene_facets(sc)
    print(f"Munich sub-area: {2 * CROP_HALF_M:g} m square around the BS at {CROP_BS.tolist()}, {sc.n_triangles} "
          f"triangles, {len(fc)} facets, {len(sc.objects)} objects, 1 BS x {len(ue)} street UEs; load average "
          f"{os.getloadavg()[0]:.1f}")
    t = time.perf_counter()
    ref = reference_paths_vectorised(mesh.vertices, mesh.triangles, sc.bs_positions, sc.ue_positions, 3)
    t_ref = time.perf_counter() - t
    counts = np.bincount([r["order"] for r in ref], minlength=4)
    print(f"brute-force reference (every triangle, pair and triple; tests/test_tracing_reference.py): "
          f"{len(ref)} paths, LoS/1/2/3 = {'/'.join(map(str, counts))}, {t_ref:.1f} s")
    hdr = f"{'max_order':>10}{'visibility':>12}{'paths':>8}{'LoS/1/2/3':>16}{'time s':>9}{'brute force':>13}"
    print(hdr)
    print("-" * len(hdr))
    for order in (1, 2, 3):
        for vis in ("auto", "on"):
            t = time.perf_counter()
            p = rm.trace(sc, max_order=order, scatter=False, visibility=vis, visibility_resolution=64)
            el = time.perf_counter() - t
            same = same_as_reference(p, ref, fc, order)
            print(f"{order:>10}{vis:>12}{len(p):>8}{'/'.join(map(str, np.bincount(p.order, minlength=4))):>16}"
                  f"{el:>9.2f}{'IDENTICAL' if same else 'DIFFERENT':>13}", flush=True)
    if not sionna:
        return
    print(f"against Sionna RT 2.2 (1e6 samples per source, specular only), 1 BS x {sionna_ues} street UEs:")
    hdr = f"{'max_order':>10}{'radiomap s':>12}{'paths LoS/1/2/3':>18}{'sionna s':>10}{'ratio':>7}{'sionna paths':>16}" \
          f"{'found':>10}"
    print(hdr)
    print("-" * len(hdr))
    for order in (2, 3):
        r = _subprocess_json(["--case", f"munich_crop:{sionna_ues}:{order}"])
        if r is None:
            continue
        q = _subprocess_json(["--sionna-case", f"munich_crop:{sionna_ues}:{order}:{','.join(map(str, r['bs']))}"])
        if q is None:
            continue
        print(f"{order:>10}{r['t']:>12.2f}{'/'.join(map(str, r['orders'])):>18}{q['t_sionna']:>10.2f}"
              f"{q['t_sionna'] / r['t']:>7.2f}{'/'.join(map(str, q['orders_sionna'])):>16}"
              f"{str(q['found']) + '/' + str(q['n_sionna']):>10}", flush=True)
    print("ratio: Sionna RT time / radiomap time; found: Sionna RT paths that radiomap also has (same UE and order, "
          "delay within 1e-6, points within 5 cm).")


def diffuse_table(repeats: int, tile_m: float, orders: list[int]) -> None:
    """Diffuse scattering on t_junction (module docstring): one row per case, ratio to the specular trace."""
    from radiomap.scene.materials import ITU_MATERIALS

    spec = rm.Scene.load(REPO / "scenes" / "t_junction")
    rough = spec.copy()
    for m in ("brick", "concrete"):
        rough.add_material(dataclasses.replace(ITU_MATERIALS[m], scattering_coefficient=0.3))
    bsp, uep = spec.bs_positions, spec.ue_positions
    served = np.linalg.norm(bsp[:, None] - uep[None], axis=2) <= 70.0
    cases = [("specular, order <= 2 (baseline)", spec, 2, 0)]
    for o in orders:
        cases += [(f"diffuse, order <= {o}, every path", rough, o, 0)] * (o <= 2)
        cases += [(f"diffuse, order <= {o}, strongest 50", rough, o, 50)]
    rows = []
    for name, sc, order, cap in cases:
        tr = Tracer(TraceConfig(max_order=order, diffuse_tile_m=tile_m, max_paths_per_link=cap, progress=False))
        times = []
        for _ in range(repeats):
            t = time.perf_counter()
            p = tr(sc)
            times.append(time.perf_counter() - t)
        keep = served[p.bs, p.ue]
        per = np.bincount(p.bs[keep] * len(uep) + p.ue[keep], minlength=served.size)[served.ravel()]
        dif = np.any(p.kinds[keep] == 1, axis=1)
        rows.append(dict(name=name, t=statistics.median(times), per_mean=per.mean(), per_med=float(np.median(per)),
                         dif=float(dif.mean()) if len(dif) else 0.0, tiles=tr.stats.get("diffuse_tiles", 0),
                         pairs=tr.stats.get("diffuse_pairs", 0), rays=tr.n_rays))
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"diffuse scattering on t_junction (ground kept; S = 0.3 on brick and concrete, Lambertian, {tile_m:g} m "
          f"tiles), {int(served.sum())} served links, median of {repeats}, {os.cpu_count()} CPUs, load average "
          f"{load:.1f}")
    hdr = (f"{'case':<36}{'time s':>9}{'ratio':>8}{'paths/link':>12}{'median':>8}{'diffuse':>9}{'tiles':>8}"
           f"{'pairs':>11}{'rays':>11}")
    print(hdr)
    print("-" * len(hdr))
    for r in rows:
        print(f"{r['name']:<36}{r['t']:>9.2f}{r['t'] / rows[0]['t']:>8.1f}{r['per_mean']:>12.1f}{r['per_med']:>8.0f}"
              f"{100 * r['dif']:>8.1f}%{r['tiles']:>8}{r['pairs']:>11}{r['rays']:>11}")
    print("paths/link: mean over the served links (median next to it); diffuse: share of those paths with a diffuse "
          "interaction; pairs: (leg, leg) joins evaluated; ratio: time / the specular baseline's.")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="skip the 3300-building box city")
    ap.add_argument("--no-check", action="store_true", help="skip the brute-force comparison")
    ap.add_argument("--real", action="store_true", help="only the real / irregular mesh table")
    ap.add_argument("--sionna", action="store_true", help="with --real: time Sionna RT on the same links")
    ap.add_argument("--ues", type=int, nargs="+", default=[100], help="with --real: UE counts")
    ap.add_argument("--orders", type=int, nargs="+", default=[2, 3], help="with --real: max orders")
    ap.add_argument("--scenes", nargs="+", help="with --real: only these rows (t_junction, munich, etoile, "
                    "irregular_10k, irregular_268k)")
    ap.add_argument("--big", action="store_true", help="with --real: add the 268k-triangle irregular city "
                                                       "(1000 UEs, order 2)")
    ap.add_argument("--warm", type=int, default=2, help="with --real: later calls timed on the same scene (median)")
    ap.add_argument("--diffuse", action="store_true", help="only the diffuse-scattering table (t_junction)")
    ap.add_argument("--tile", type=float, default=2.0, help="with --diffuse: tile edge [m]")
    ap.add_argument("--diffuse-orders", type=int, nargs="+", default=[2, 3], help="with --diffuse: max orders")
    ap.add_argument("--munich-crop", type=int, metavar="N_UE", help="only the Munich sub-area check: brute-force "
                    "reference, orders 1-3, N_UE street UEs (with --sionna: Sionna RT at max_depth 2 and 3 on --ues UEs)")
    ap.add_argument("--case", help=argparse.SUPPRESS)
    ap.add_argument("--sionna-case", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.case or args.sionna_case:
        import json

        print(json.dumps(run_case(args.case) if args.case else sionna_case(args.sionna_case)))
        return 0
    if args.munich_crop:
        crop_table(args.munich_crop, args.sionna, args.ues[0])
        return 0
    if args.real:
        real_table(args.ues, args.sionna, args.orders, args.big, args.scenes, args.warm)
        return 0
    if args.diffuse:
        diffuse_table(args.repeats, args.tile, args.diffuse_orders)
        return 0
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
