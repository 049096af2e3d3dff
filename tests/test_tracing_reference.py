"""Naive, loop-based image-method reference for the tracer tests (independent of radiomap.tracing).

Enumerates every triangle, every ordered pair of triangles and (order 3) every triple of
triangles with consecutive ones distinct (``t1 == t3`` allowed: two parallel walls), mirrors the source in the
triangles' planes, computes the reflection points, checks them against the triangles with
barycentric coordinates and checks every segment against every triangle with a float64
Moller-Trumbore test (the first and last ``eps_m`` of each segment excluded). Reflection points on a
shared edge of two coplanar triangles show up twice and are merged by position. Reflections on
either side of every triangle are allowed (no back-face culling).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

SIDE_TOL = 1e-9
BARY_TOL = 1e-9


def seg_blocked(a: np.ndarray, b: np.ndarray, v0: np.ndarray, v1: np.ndarray, v2: np.ndarray,
                eps_m: float = 1e-3) -> bool:
    """Whether segment a -> b crosses one of the triangles (v0, v1, v2) (each (T, 3)) away from its ends."""
    d = b - a
    L = float(np.linalg.norm(d))
    if L <= 2 * eps_m:
        return False
    e1, e2 = v1 - v0, v2 - v0
    h = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, h)
    ok = np.abs(det) > 1e-15
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = a - v0
    u = inv * np.einsum("ij,ij->i", s, h)
    q = np.cross(s, e1)
    v = inv * (q @ d)
    t = inv * np.einsum("ij,ij->i", e2, q)
    lo, hi = eps_m / L, 1.0 - eps_m / L
    return bool(np.any(ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > lo) & (t < hi)))


def _plane(v0, v1, v2):
    n = np.cross(v1 - v0, v2 - v0)
    n = n / np.linalg.norm(n)
    return n, float(n @ v0)


def _in_tri(p, v0, v1, v2) -> bool:
    e1, e2, w = v1 - v0, v2 - v0, p - v0
    d00, d01, d11 = e1 @ e1, e1 @ e2, e2 @ e2
    d20, d21 = w @ e1, w @ e2
    den = d00 * d11 - d01 * d01
    b1 = (d11 * d20 - d01 * d21) / den
    b2 = (d00 * d21 - d01 * d20) / den
    return b1 >= -BARY_TOL and b2 >= -BARY_TOL and b1 + b2 <= 1 + BARY_TOL


def _mirror(x, n, d):
    return x - 2.0 * (n @ x - d) * n


def _cross_plane(a, b, n, d):
    """Point where segment a -> b crosses plane (n, d), or None if both ends are not strictly on opposite sides."""
    sa, sb = n @ a - d, n @ b - d
    if not (sa * sb < 0 and abs(sa) > SIDE_TOL and abs(sb) > SIDE_TOL):
        return None
    t = sa / (sa - sb)
    return a + t * (b - a)


def _third_order(s, r, planes, v0, v1, v2, free):
    """Every unblocked three-bounce path s -> t1 -> t2 -> t3 -> r over triangle triples (t1 != t2 != t3)."""
    out = []
    nt = len(planes)
    for t1 in range(nt):
        n1, d1 = planes[t1]
        if abs(n1 @ s - d1) <= SIDE_TOL:
            continue
        im1 = _mirror(s, n1, d1)
        for t2 in range(nt):
            if t2 == t1:
                continue
            n2, d2 = planes[t2]
            if abs(n2 @ im1 - d2) <= SIDE_TOL:
                continue
            im2 = _mirror(im1, n2, d2)
            for t3 in range(nt):
                if t3 == t2:
                    continue
                n3, d3 = planes[t3]
                if abs(n3 @ im2 - d3) <= SIDE_TOL:
                    continue
                im3 = _mirror(im2, n3, d3)
                p3 = _cross_plane(im3, r, n3, d3)
                if p3 is None or not _in_tri(p3, v0[t3], v1[t3], v2[t3]):
                    continue
                p2 = _cross_plane(im2, p3, n2, d2)
                if p2 is None or not _in_tri(p2, v0[t2], v1[t2], v2[t2]):
                    continue
                p1 = _cross_plane(im1, p2, n1, d1)
                if p1 is None or not _in_tri(p1, v0[t1], v1[t1], v2[t1]):
                    continue
                if free(s, p1) and free(p1, p2) and free(p2, p3) and free(p3, r):
                    L = float(np.linalg.norm(p1 - s) + np.linalg.norm(p2 - p1) + np.linalg.norm(p3 - p2)
                              + np.linalg.norm(r - p3))
                    out.append((3, (t1, t2, t3), [p1, p2, p3], L))
    return out


def reference_paths(vertices, triangles, bs, ue, max_order=2, eps_m=1e-3):
    """All paths as a list of dicts: bs, ue, order, tris (tuple of triangle ids), points, length."""
    V, T = np.asarray(vertices, float), np.asarray(triangles)
    v0, v1, v2 = V[T[:, 0]], V[T[:, 1]], V[T[:, 2]]
    planes = [_plane(v0[t], v1[t], v2[t]) for t in range(len(T))]
    out = []

    def free(a, b):
        return not seg_blocked(a, b, v0, v1, v2, eps_m)

    for bi, s in enumerate(np.asarray(bs, float)):
        for ui, r in enumerate(np.asarray(ue, float)):
            found = []
            if free(s, r):
                found.append((0, (), [], float(np.linalg.norm(r - s))))
            if max_order >= 1:
                for t in range(len(T)):
                    n, d = planes[t]
                    if not ((n @ s - d) * (n @ r - d) > 0 and abs(n @ s - d) > SIDE_TOL and abs(n @ r - d) > SIDE_TOL):
                        continue
                    im = _mirror(s, n, d)
                    p = _cross_plane(im, r, n, d)
                    if p is None or not _in_tri(p, v0[t], v1[t], v2[t]):
                        continue
                    if free(s, p) and free(p, r):
                        found.append((1, (t,), [p], float(np.linalg.norm(p - s) + np.linalg.norm(r - p))))
            if max_order >= 2:
                for t1 in range(len(T)):
                    n1, d1 = planes[t1]
                    if abs(n1 @ s - d1) <= SIDE_TOL:
                        continue
                    im1 = _mirror(s, n1, d1)
                    for t2 in range(len(T)):
                        if t2 == t1:
                            continue
                        n2, d2 = planes[t2]
                        if abs(n2 @ im1 - d2) <= SIDE_TOL:
                            continue
                        im2 = _mirror(im1, n2, d2)
                        p2 = _cross_plane(im2, r, n2, d2)
                        if p2 is None or not _in_tri(p2, v0[t2], v1[t2], v2[t2]):
                            continue
                        p1 = _cross_plane(im1, p2, n1, d1)
                        if p1 is None or not _in_tri(p1, v0[t1], v1[t1], v2[t1]):
                            continue
                        # the real source must be on the same side of plane 1 as the reflected segment
                        if (n1 @ s - d1) * (n1 @ p2 - d1) <= 0:
                            continue
                        if free(s, p1) and free(p1, p2) and free(p2, r):
                            L = float(np.linalg.norm(p1 - s) + np.linalg.norm(p2 - p1) + np.linalg.norm(r - p2))
                            found.append((2, (t1, t2), [p1, p2], L))
            if max_order >= 3:
                found.extend(_third_order(s, r, planes, v0, v1, v2, free))
            # merge duplicates (a point on an edge shared by two coplanar triangles)
            kept = []
            for f in found:
                dup = False
                for g in kept:
                    if g[0] == f[0] and abs(g[3] - f[3]) <= 1e-9 * f[3] and all(
                            np.linalg.norm(a - b) < 1e-7 for a, b in zip(g[2], f[2])):
                        dup = True
                        break
                if not dup:
                    kept.append(f)
            for order, tris, pts, L in kept:
                out.append(dict(bs=bi, ue=ui, order=order, tris=tris, points=pts, length=L))
    return out


def _in_tri_v(p, v0, v1, v2):
    """Vectorised ``_in_tri``: points p (K, 3) against triangles (K, 3) x 3, the same formula and tolerances."""
    e1, e2, w = v1 - v0, v2 - v0, p - v0
    d00, d01, d11 = (e1 * e1).sum(1), (e1 * e2).sum(1), (e2 * e2).sum(1)
    d20, d21 = (w * e1).sum(1), (w * e2).sum(1)
    den = d00 * d11 - d01 * d01
    b1 = (d11 * d20 - d01 * d21) / den
    b2 = (d00 * d21 - d01 * d20) / den
    return (b1 >= -BARY_TOL) & (b2 >= -BARY_TOL) & (b1 + b2 <= 1 + BARY_TOL)


def _cross_plane_v(a, b, n, d):
    """Vectorised ``_cross_plane`` (a, b, n (K, 3), d (K,)): crossing points (K, 3) and where they exist (K,)."""
    sa, sb = (n * a).sum(1) - d, (n * b).sum(1) - d
    ok = (sa * sb < 0) & (np.abs(sa) > SIDE_TOL) & (np.abs(sb) > SIDE_TOL)
    t = sa / np.where(ok, sa - sb, 1.0)
    return a + t[:, None] * (b - a), ok


def reference_paths_vectorised(vertices, triangles, bs, ue, max_order=3, eps_m=1e-3):
    """:func:`reference_paths` with its triangle loops vectorised in numpy, for scenes of a few hundred triangles.

    The same rules, tests and tolerances (every sequence of triangles with consecutive ones distinct, no
    pruning: all ``T (T - 1)^(m - 1)`` sequences of order m are evaluated); the reflection points are traced back
    for every sequence at once (chunked by the first triangle), and only the sequences whose points all lie in
    their triangles go to the segment-by-segment blockage test and the duplicate merge of the loop version.
    Still independent of ``radiomap.tracing``. Returns the same list of dicts.
    """
    V, T = np.asarray(vertices, float), np.asarray(triangles)
    v0, v1, v2 = V[T[:, 0]], V[T[:, 1]], V[T[:, 2]]
    nt = len(T)
    nrm = np.cross(v1 - v0, v2 - v0)
    nrm = nrm / np.linalg.norm(nrm, axis=1, keepdims=True)
    dd = (nrm * v0).sum(1)
    tri = (v0, v1, v2)
    out = []

    def free(a, b):
        return not seg_blocked(a, b, v0, v1, v2, eps_m)

    def mirror(x, t):
        return x - 2.0 * ((nrm[t] * x).sum(1) - dd[t])[:, None] * nrm[t]

    def chains(s, m, t1):
        """Sequences (K, m) starting with triangle t1 whose images all exist, and their images (K, m, 3)."""
        if abs(nrm[t1] @ s - dd[t1]) <= SIDE_TOL:
            return np.zeros((0, m), np.int64), np.zeros((0, m, 3))
        seq = np.array([[t1]])
        img = _mirror(s, nrm[t1], dd[t1])[None, None, :]
        for _ in range(m - 1):
            k = np.tile(np.arange(nt), len(seq))
            r = np.repeat(np.arange(len(seq)), nt)
            keep = k != seq[r, -1]
            k, r = k[keep], r[keep]
            prev = img[r, -1]
            keep = np.abs((nrm[k] * prev).sum(1) - dd[k]) > SIDE_TOL
            k, r, prev = k[keep], r[keep], prev[keep]
            seq = np.column_stack([seq[r], k])
            img = np.concatenate([img[r], mirror(prev, k)[:, None, :]], axis=1)
        return seq, img

    for bi, s in enumerate(np.asarray(bs, float)):
        ues = np.asarray(ue, float)
        found = [[] for _ in ues]
        for ui, r in enumerate(ues):
            if free(s, r):
                found[ui].append((0, (), [], float(np.linalg.norm(r - s))))
            if max_order >= 1:
                ss, sr = nrm @ s - dd, nrm @ r - dd
                t = np.flatnonzero((ss * sr > 0) & (np.abs(ss) > SIDE_TOL) & (np.abs(sr) > SIDE_TOL))
                im = mirror(np.tile(s, (len(t), 1)), t)
                p, ok = _cross_plane_v(im, np.tile(r, (len(t), 1)), nrm[t], dd[t])
                ok &= _in_tri_v(p, *(x[t] for x in tri))
                for j in np.flatnonzero(ok):
                    if free(s, p[j]) and free(p[j], r):
                        found[ui].append((1, (int(t[j]),), [p[j]],
                                          float(np.linalg.norm(p[j] - s) + np.linalg.norm(r - p[j]))))
        for m in range(2, max_order + 1):
            for t1 in range(nt):
                seq, img = chains(s, m, t1)
                if not len(seq):
                    continue
                for ui, r in enumerate(ues):
                    idx = np.arange(len(seq))
                    pts = [None] * m
                    nxt = np.tile(r, (len(seq), 1))
                    for j in range(m - 1, -1, -1):  # back-trace: the point on the j-th triangle, last first
                        t = seq[idx, j]
                        p, ok = _cross_plane_v(img[idx, j], nxt, nrm[t], dd[t])
                        ok &= _in_tri_v(p, *(x[t] for x in tri))
                        idx, p = idx[ok], p[ok]
                        pts = [None if q is None else q[ok] for q in pts]
                        pts[j] = p
                        nxt = p
                    if m == 2 and len(idx):  # the loop version's extra order-2 test: the source on p2's side
                        t = seq[idx, 0]
                        ok = ((nrm[t] @ s) - dd[t]) * ((nrm[t] * pts[1]).sum(1) - dd[t]) > 0
                        idx, pts = idx[ok], [q[ok] for q in pts]
                    for c in range(len(idx)):
                        chain = [s] + [q[c] for q in pts] + [r]
                        if all(free(a, b) for a, b in zip(chain[:-1], chain[1:])):
                            L = float(sum(np.linalg.norm(b - a) for a, b in zip(chain[:-1], chain[1:])))
                            found[ui].append((m, tuple(int(x) for x in seq[idx[c]]), [q[c] for q in pts], L))
        for ui in range(len(ues)):
            kept = []
            for f in found[ui]:  # merge duplicates (a point on an edge shared by two coplanar triangles), as the loops
                if not any(g[0] == f[0] and abs(g[3] - f[3]) <= 1e-9 * f[3] and all(
                        np.linalg.norm(a - b) < 1e-7 for a, b in zip(g[2], f[2])) for g in kept):
                    kept.append(f)
            for order, tris, pts, L in kept:
                out.append(dict(bs=bi, ue=ui, order=order, tris=tris, points=pts, length=L))
    return out


# ---------------------------------------------------------------------- tests against the reference
import pytest  # noqa: E402

import radiomap as rm  # noqa: E402
from radiomap.geometry.facets import scene_facets  # noqa: E402
from radiomap.tracing import TraceConfig, Tracer  # noqa: E402


def _box(center, size, yaw=0.0):
    """Closed box, outward normals (built here, independent of radiomap.scene.builders)."""
    sx, sy, sz = np.asarray(size, float) / 2
    v = np.array([[-sx, -sy, -sz], [sx, -sy, -sz], [sx, sy, -sz], [-sx, sy, -sz],
                  [-sx, -sy, sz], [sx, -sy, sz], [sx, sy, sz], [-sx, sy, sz]])
    c, s = np.cos(yaw), np.sin(yaw)
    v = v @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T + np.asarray(center, float)
    f = np.array([[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4],
                  [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]])
    return v, f


def random_city(seed: int, n_boxes: int = 4, n_ue: int = 4, ground: bool = True, extent: float = 40.0):
    """A small random scene: boxes with random sizes and yaws, optional ground, 1 BS and UE samples outside."""
    rng = np.random.default_rng(seed)
    sc = rm.Scene(name=f"city{seed}", frequency_hz=28e9)
    boxes = []
    for k in range(n_boxes):
        c = rng.uniform(-extent / 2, extent / 2, 2)
        size = rng.uniform(4, 12, 3)
        yaw = rng.uniform(0, np.pi)
        boxes.append((c, size, yaw))
        sc.add_mesh(f"b{k}", _box((c[0], c[1], size[2] / 2), size, yaw), "concrete" if k % 2 else "brick")
    if ground:
        e = extent
        sc.add_mesh("ground", (np.array([[-e, -e, 0], [e, -e, 0], [e, e, 0], [-e, e, 0]], float),
                               np.array([[0, 1, 2], [0, 2, 3]])), "medium_dry_ground")

    def outside(p):
        for c, size, yaw in boxes:
            d = p[:2] - c
            cc, ss = np.cos(-yaw), np.sin(-yaw)
            x, y = cc * d[0] - ss * d[1], ss * d[0] + cc * d[1]
            if abs(x) < size[0] / 2 + 0.5 and abs(y) < size[1] / 2 + 0.5 and p[2] < size[2] + 0.5:
                return False
        return True

    pts = []
    while len(pts) < 1 + n_ue:
        p = np.array([*rng.uniform(-extent / 2, extent / 2, 2), rng.uniform(1.0, 6.0)])
        if outside(p):
            pts.append(p)
    sc.add_base_station(pts[0], orientation=(rng.uniform(-np.pi, np.pi), 0.1, 0.0))
    sc.add_trajectory(np.array(pts[1:]))
    return sc


def compare_with_reference(scene, max_order=2, **trace_kw):
    paths = rm.trace(scene, max_order=max_order, **trace_kw)
    mesh, _ = scene.merged_mesh()
    fc = scene_facets(scene)
    ref = reference_paths(mesh.vertices, mesh.triangles, scene.bs_positions, scene.ue_positions, max_order)
    ref_keys = sorted((r["bs"], r["ue"], r["order"], tuple(int(fc.tri_facet[t]) for t in r["tris"]), r["length"])
                      for r in ref)
    got_keys = sorted((int(b), int(u), int(o), tuple(int(x) for x in f[:o]), float(L))
                      for b, u, o, f, L in zip(paths.bs, paths.ue, paths.order, paths.facets, paths.length_m))
    assert [k[:4] for k in got_keys] == [k[:4] for k in ref_keys]
    np.testing.assert_allclose([k[4] for k in got_keys], [k[4] for k in ref_keys], rtol=1e-9)
    return paths, ref


@pytest.mark.parametrize("seed,n_boxes,ground", [(0, 4, True), (1, 4, True), (4, 4, True), (1, 6, False),
                                                 (5, 6, False)])
def test_tracer_matches_brute_force_on_random_cities(seed, n_boxes, ground):
    scene = random_city(seed, n_boxes=n_boxes, n_ue=3, ground=ground, extent=30.0)
    paths, ref = compare_with_reference(scene)
    assert len(ref) == len(paths)
    assert (paths.order == 1).any() and (paths.order == 2).any()


def test_reference_blockage_helper_sees_a_crossing():
    v, f = _box((0, 0, 0), (2, 2, 2))
    tri = [v[f[:, k]] for k in range(3)]
    assert seg_blocked(np.array([-5.0, 0.1, 0.2]), np.array([5.0, 0.1, 0.2]), *tri)
    assert not seg_blocked(np.array([-5.0, 3.0, 0.2]), np.array([5.0, 3.0, 0.2]), *tri)


@pytest.mark.skipif(not (Path(__file__).resolve().parents[1] / "scenes" / "t_junction" / "scene.toml").exists(),
                    reason="scene not shipped")
def test_tracer_matches_brute_force_on_shipped_t_junction_subset():
    sc = rm.Scene.load(Path(__file__).resolve().parents[1] / "scenes" / "t_junction")
    sub = rm.Scene(name="tj_subset", frequency_hz=sc.frequency_hz)
    for o in sc.objects:
        sub.add_mesh(o.name, o.mesh, o.material)
    for b in sc.base_stations[:2]:
        sub.add_base_station(b.position, b.orientation)
    ue = sc.ue_positions
    sub.add_trajectory(ue[np.linspace(0, len(ue) - 1, 5).astype(int)])
    paths, ref = compare_with_reference(sub)
    assert (paths.order == 2).any()


@pytest.mark.parametrize("seed,ground", [(4, True), (5, False), (7, True)])
def test_tracer_matches_brute_force_at_order_3(seed, ground):
    scene = random_city(seed, n_boxes=3, n_ue=3, ground=ground, extent=30.0)
    paths, ref = compare_with_reference(scene, max_order=3)
    assert (paths.order == 3).any()
    assert paths.width == 3


VIS_ON = dict(visibility="on", visibility_resolution=64, visibility_ue_resolution=16)


@pytest.mark.parametrize("seed,n_boxes,ground,order", [(0, 4, True, 2), (1, 6, False, 2), (4, 3, True, 3),
                                                       (5, 3, False, 3)])
def test_visibility_pruning_keeps_the_brute_force_paths(seed, n_boxes, ground, order):
    scene = random_city(seed, n_boxes=n_boxes, n_ue=3, ground=ground, extent=30.0)
    tr = Tracer(TraceConfig(max_order=order, **VIS_ON))
    plain = Tracer(TraceConfig(max_order=order))(scene)
    paths, ref = compare_with_reference(scene, max_order=order, **VIS_ON)
    assert len(paths) == len(plain) == len(ref)
    tr(scene)
    # the pruning did something: facets hidden from the BS, or (UE, facet) combinations left out
    assert tr.stats.get("facets_hidden_bs", 0) > 0 or tr.stats["ue_facet_pairs"] < 3 * tr.stats["n_facets"]


def small_irregular_city(seed: int, jagged: bool = True):
    """Two irregular buildings (rotated, non-convex, pitched) on coarse terrain, 3 UE samples, BS near them."""
    from radiomap.scene.citygen import irregular_city

    sc = irregular_city(n_buildings=2, seed=seed, n_ue=3, ue_spacing_m=20.0, ground_cell_m=30.0, block_m=25.0,
                        street_m=12.0, bs_height_m=6.0, jagged_fraction=0.5 if jagged else 0.0)
    mid = sc.ue_positions[1]
    sc.base_stations[0].position = np.array([mid[0] + 2.0, mid[1] + 1.0, mid[2] + 4.5])
    return sc


@pytest.mark.parametrize("seed", [0, 3, 5, 6, 7])
def test_brute_force_identical_on_irregular_cities_orders_1_2(seed):
    sc = small_irregular_city(seed)
    for vis in ("off", "on"):
        paths, ref = compare_with_reference(sc, max_order=2, visibility=vis, visibility_resolution=64,
                                            visibility_ue_resolution=16)
    assert (paths.order == 1).any()


@pytest.mark.parametrize("seed", [19, 23])
def test_brute_force_identical_on_irregular_cities_order_3(seed):
    sc = small_irregular_city(seed, jagged=False)
    paths, ref = compare_with_reference(sc, max_order=3, **VIS_ON)
    assert (paths.order == 3).sum() >= 2


@pytest.mark.parametrize("seed,ground", [(4, True), (5, False)])
def test_vectorised_reference_is_the_loop_reference(seed, ground):
    """The numpy reference (used on the Munich sub-area in tools/bench_trace.py --munich-crop) gives the loop
    reference's paths, sequences, points and lengths, orders 0-3."""
    sc = random_city(seed, n_boxes=3, n_ue=2, ground=ground, extent=30.0)
    mesh, _ = sc.merged_mesh()
    a = reference_paths(mesh.vertices, mesh.triangles, sc.bs_positions, sc.ue_positions, 3)
    b = reference_paths_vectorised(mesh.vertices, mesh.triangles, sc.bs_positions, sc.ue_positions, 3)
    assert [(r["ue"], r["order"], r["tris"]) for r in a] == [(r["ue"], r["order"], r["tris"]) for r in b]
    assert {1, 3} <= {r["order"] for r in a}
    np.testing.assert_allclose([r["length"] for r in a], [r["length"] for r in b], rtol=1e-12)
    for r, q in zip(a, b):
        np.testing.assert_allclose(np.reshape(r["points"], (-1, 3)), np.reshape(q["points"], (-1, 3)), atol=1e-9)
