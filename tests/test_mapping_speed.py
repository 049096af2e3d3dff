"""The planar mapping chain's speed-ups give the outputs of the code before them.

Naive references of the replaced code are kept here: the obstruction pairs cast all at once and sorted as one key
array, the trust sweep recounted with sets, the polygons built when the element is made. The numba kernels are
compared with their numpy twins (RADIOMAP_JIT=0), the whole chain on a seeded street cloud with both.
"""
import numpy as np
import pytest

from radiomap.jit import jit_enabled
from radiomap.mapping import MapConfig, Mapper, RadioCloud
from radiomap.mapping.hulls import Hull
from radiomap.mapping.occlusion import occlusion_pairs, trusted_visibility
from radiomap.mapping.planes import LazyPolygon, MapElement, element_polygon, make_element, ransac_plane
from radiomap.mapping.polygons import closing_polygon


def _street(n, seed=0):
    """A small street like tools/bench_map.py's cloud: facades (60 %), clutter, 4 BSs, UEs in the street."""
    rng = np.random.default_rng(seed)
    walls = [((15, -40), (15, 40)), ((-10, 10), (-10, 40)), ((-40, 10), (-10, 10)), ((-10, -10), (-10, -40))]
    nf = int(0.6 * n)
    w = rng.integers(0, len(walls), nf)
    a = np.array([walls[i][0] for i in w], float)
    b = np.array([walls[i][1] for i in w], float)
    xy = a + rng.random(nf)[:, None] * (b - a) + rng.normal(0, 0.2, (nf, 2))
    fac = np.column_stack([xy, rng.uniform(1.5, 15, nf)])
    clutter = np.column_stack([rng.uniform(-40, 20, n - nf), rng.uniform(-40, 40, n - nf), rng.uniform(0, 20, n - nf)])
    pts = np.concatenate([fac, clutter])
    bs = np.array([[0, 0, 15], [0, -40, 15], [0, 40, 15], [-40, 0, 15.0]])[rng.integers(0, 4, n)]
    ue = np.column_stack([rng.uniform(-3, 3, n), rng.uniform(-40, 40, n), np.full(n, 1.5)])
    return pts, bs, ue


def _old_occlusion_pairs(points, labels, hulls, bs, ue, margin_m=1e-3):
    """The pairs as cast before the speed-ups: every ray at once in the cloud's order, one global key sort."""
    import open3d as o3d

    p, lab = np.asarray(points, float), np.asarray(labels, np.int64)
    clustered = (lab >= 0) & np.all(np.isfinite(p), 1) & np.all(np.isfinite(bs), 1) & np.all(np.isfinite(ue), 1)
    scene = o3d.t.geometry.RaycastingScene()
    g2k = {}
    for k, h in enumerate(hulls):
        if h is not None and len(h.triangles):
            g2k[int(scene.add_triangles(o3d.core.Tensor(h.vertices.astype(np.float32)),
                                        o3d.core.Tensor(h.triangles.astype(np.uint32))))] = k
    idx = np.flatnonzero(clustered)
    out = [np.zeros(0, np.int64)]
    nh = max(len(hulls), 1)
    if g2k and idx.size:
        lut = np.full(max(g2k) + 1, -1, dtype=np.int64)
        for g, k in g2k.items():
            lut[g] = k
        for seg, origin in enumerate((bs, ue)):
            o = origin[idx]
            d = p[idx] - o
            length = np.linalg.norm(d, axis=1)
            hits = scene.list_intersections(o3d.core.Tensor(np.concatenate([o, d], axis=1).astype(np.float32)))
            t = hits["t_hit"].numpy().astype(np.float64)
            hk = lut[hits["geometry_ids"].numpy().astype(np.int64)]
            ray = np.repeat(np.arange(len(idx)), np.diff(hits["ray_splits"].numpy().astype(np.int64)))
            lo = margin_m / np.maximum(length[ray], 1e-12)
            hit = (hk != lab[idx][ray]) & (t > lo) & (t < 1.0 - lo)
            out.append((idx[ray[hit]] * nh + hk[hit]) * 2 + seg)
    key = np.unique(np.concatenate(out))
    return key // (2 * nh), (key // 2) % nh, (key % 2).astype(np.int8)


def _walls_and_rays(seed=0, n=3000):
    """Random vertical and horizontal rectangles (as hulls) and IPs on them, labelled with their rectangle."""
    rng = np.random.default_rng(seed)
    hulls, pts, lab = [], [], []
    for k in range(12):
        c = rng.uniform(-30, 30, 3)
        c[2] = rng.uniform(2, 12)
        sx, sy = rng.uniform(3, 20, 2)
        if k % 3 == 2:  # horizontal
            v = c + np.array([[-sx, -sy, 0], [sx, -sy, 0], [sx, sy, 0], [-sx, sy, 0]]) / 2
            q = c + np.column_stack([rng.uniform(-sx / 2, sx / 2, n // 12), rng.uniform(-sy / 2, sy / 2, n // 12),
                                     np.zeros(n // 12)])
        else:
            ang = rng.uniform(0, np.pi)
            e = np.array([np.cos(ang), np.sin(ang), 0.0])
            v = np.array([c - sx / 2 * e - [0, 0, sy / 2], c + sx / 2 * e - [0, 0, sy / 2],
                          c + sx / 2 * e + [0, 0, sy / 2], c - sx / 2 * e + [0, 0, sy / 2]])
            s = rng.uniform(-sx / 2, sx / 2, n // 12)
            q = c + s[:, None] * e + np.column_stack([np.zeros((n // 12, 2)), rng.uniform(-sy / 2, sy / 2, n // 12)])
        hulls.append(Hull(v, np.array([[0, 1, 2], [0, 2, 3]]), "planar", 0.0, sx * sy, n // 12))
        pts.append(q)
        lab.append(np.full(n // 12, k))
    pts, lab = np.concatenate(pts), np.concatenate(lab)
    lab[rng.random(len(lab)) < 0.1] = -1  # noise: never cast
    bs = np.array([[0, 0, 20.0], [40, 40, 25.0]])[rng.integers(0, 2, len(pts))]
    ue = np.column_stack([rng.uniform(-40, 40, (len(pts), 2)), np.full(len(pts), 1.5)])
    return pts, lab, hulls, bs, ue


@pytest.mark.parametrize("jit", ["0", "1"])
@pytest.mark.parametrize("batch", [1 << 17, 97])
def test_occlusion_pairs_equal_the_old_all_at_once_cast(monkeypatch, jit, batch):
    if jit == "1" and not jit_enabled():
        pytest.skip("numba not installed")
    monkeypatch.setenv("RADIOMAP_JIT", jit)
    pts, lab, hulls, bs, ue = _walls_and_rays()
    ref = _old_occlusion_pairs(pts, lab, hulls, bs, ue)
    got = occlusion_pairs(pts, lab, hulls, bs, ue, batch_rays=batch)
    assert len(ref[0]) > 500  # the rectangles do hide one another
    for a, b in zip(got, ref):
        assert a.dtype == b.dtype and np.array_equal(a, b)
    assert np.all(np.diff(got[0]) >= 0)


def test_occlusion_pairs_degenerate(monkeypatch):
    pts, lab, hulls, bs, ue = _walls_and_rays(n=240)
    for jit in ("0", "1"):
        monkeypatch.setenv("RADIOMAP_JIT", jit)
        for args in ((np.full(len(lab), -1), hulls), (lab, [None] * len(hulls)), (lab, [])):
            pi, ph, ps = occlusion_pairs(pts, args[0], args[1], bs, ue)
            assert len(pi) == len(ph) == len(ps) == 0 and pi.dtype == np.int64 and ps.dtype == np.int8
        bad = bs.copy()
        bad[:50] = np.nan  # non-finite devices: never cast
        pi, _, _ = occlusion_pairs(pts, lab, hulls, bad, ue)
        assert not np.isin(pi, np.arange(50)).any()


def _naive_trust(pts, el, cand, occluders, dev, margin, frac, ranked=False, established_fraction=None):
    """trusted_visibility's rule with sets, element by element in order of support."""
    lab = np.where(cand, el, -1)
    pi, ph, _ = _old_occlusion_pairs(pts, lab, occluders, dev[0], dev[1], margin)
    blockers = {}
    for i, h in zip(pi.tolist(), ph.tolist()):
        blockers.setdefault(i, set()).add(h)
    ne = len(occluders)
    size = np.bincount(lab[cand], minlength=ne)
    order = sorted(range(ne), key=lambda k: (-size[k], k))
    trusted = np.zeros(ne, bool)
    for r, k in enumerate(order):
        if size[k] == 0:
            break
        ahead = {j for j in order[:r] if trusted[j]}
        n_blocked = sum(1 for i in np.flatnonzero(lab == k) if blockers.get(i, set()) & ahead)
        trusted[k] = size[k] - n_blocked >= frac * size[k]
    rank = {k: r for r, k in enumerate(order)}
    any_trusted = {i for i in range(len(lab)) if {j for j in blockers.get(i, set()) if trusted[j]}}
    f = frac if established_fraction is None else established_fraction
    established = np.array([trusted[k] and size[k] > 0 and
                            sum(1 for i in np.flatnonzero(lab == k) if i not in any_trusted) >= f * size[k]
                            for k in range(ne)], dtype=bool)

    def hides(i):
        k = lab[i]
        if ranked:
            return {j for j in blockers.get(i, set()) if trusted[j] and rank[j] < rank[k]}
        if established_fraction is not None:
            return {j for j in blockers.get(i, set()) if trusted[j] and (rank[j] < rank[k] or not established[k])}
        return {j for j in blockers.get(i, set()) if trusted[j]}

    vis = np.array([bool(c) and trusted[lab[i]] and not hides(i) for i, c in enumerate(cand)])
    return vis, trusted, established


@pytest.mark.parametrize("jit", ["0", "1"])
@pytest.mark.parametrize("seed, frac, ranked, est", [(0, 0.5, False, None), (4, 0.7, True, None), (5, 0.85, False, None),
                                                     (0, 0.5, True, 0.5), (4, 0.7, False, 0.5), (5, 0.5, False, 0.9)])
def test_trusted_visibility_equals_a_naive_sweep(monkeypatch, jit, seed, frac, ranked, est):
    if jit == "1" and not jit_enabled():
        pytest.skip("numba not installed")
    monkeypatch.setenv("RADIOMAP_JIT", jit)
    pts, lab, hulls, bs, ue = _walls_and_rays(seed=seed)
    cand = (lab >= 0) & (np.arange(len(lab)) % 7 != 0)  # some IPs of the elements are no candidates
    vis, trusted, established = trusted_visibility(pts, lab, cand, hulls, (bs, ue), 1e-3, frac, ranked, est)
    v2, t2, e2 = _naive_trust(pts, lab, cand, hulls, (bs, ue), 1e-3, frac, ranked, est)
    assert np.array_equal(trusted, t2) and np.array_equal(vis, v2) and np.array_equal(established, e2)
    assert 0 < trusted.sum() < len(trusted)  # some rectangles are hidden ghosts here


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_closing_polygon_kernel_equals_the_kd_tree_dilation(monkeypatch, seed):
    if not jit_enabled():
        pytest.skip("numba not installed")
    rng = np.random.default_rng(seed)
    # an L of dense points, a sparse scatter, a line: gaps, holes and thin parts
    uv = np.concatenate([np.column_stack([rng.uniform(0, 30, 3000), rng.uniform(0, 3, 3000)]),
                         np.column_stack([rng.uniform(0, 3, 2000), rng.uniform(0, 20, 2000)]),
                         rng.uniform(-10, 40, (300, 2)), np.column_stack([np.linspace(0, 30, 200), np.full(200, 12.0)])])
    out = {}
    for jit in ("0", "1"):
        monkeypatch.setenv("RADIOMAP_JIT", jit)
        out[jit] = [closing_polygon(uv, r, 0.25).wkb for r in (0.7, 1.5, 3.0)]
    assert out["0"] == out["1"]


def test_lazy_polygon_is_the_eager_one():
    rng = np.random.default_rng(3)
    pts = np.column_stack([np.full(900, 5.0), rng.uniform(0, 20, 900), rng.uniform(0, 8, 900)])
    n = np.array([1.0, 0.0, 0.0])
    for k, idx in enumerate((np.arange(900), np.arange(150), np.arange(1))):
        e = make_element(pts, idx, n, 5.0, "facade", 0, "buffer", 1.5, 0.25)
        assert isinstance(e.__dict__["_polygon"], LazyPolygon)  # not built yet
        uv = (pts[idx] - e.center) @ e.axes.T
        assert e.polygon.equals_exact(element_polygon(uv, "buffer", 1.5, 0.25), 0.0)
        assert e.__dict__["_polygon"] is e.polygon  # built once, kept
    e2 = MapElement("facade", n, 5.0, e.center, e.axes, e.polygon, e.indices)  # a given polygon stays as it is
    assert e2.polygon is e.polygon
    with pytest.raises(ValueError, match="polygon method"):
        make_element(pts, np.arange(5), n, 5.0, "facade", polygon="hull")


def test_ransac_device_rows_equal_gathered_devices():
    """Devices gathered only for the scored subsets and the plane's inliers give the plane and inliers of the
    per-plane gather (and plane_inliers tests the devices of the points near the plane only)."""
    from radiomap.mapping.planes import plane_inliers, plane_serves

    pts, bs, ue = _street(30000, seed=2)
    rows = np.flatnonzero(pts[:, 0] > 10)  # the east facade and clutter: more points than the scored subsets
    a = ransac_plane(pts[rows], 0.5, np.random.default_rng(7), 64, 0.7, bs[rows], ue[rows])
    b = ransac_plane(pts[rows], 0.5, np.random.default_rng(7), 64, 0.7, bs, ue, device_rows=rows)
    assert np.array_equal(a[0], b[0]) and a[1] == b[1] and np.array_equal(a[2], b[2]) and a[2].sum() > 1000
    n, d = a[0], a[1]
    naive = (np.abs(pts[rows] @ n - d) <= 0.5) & plane_serves(n, d, bs[rows], ue[rows], 0.5)
    assert np.array_equal(plane_inliers(pts[rows], n, d, 0.5, bs, ue, rows), naive)


def _outputs(res):
    out = [res.labels, res.kept, res.visible, res.element_labels]
    for e in res.elements + res.initial_elements:
        if e is not None:
            out += [e.normal, np.array([e.offset]), e.indices, np.frombuffer(e.polygon.wkb, np.uint8), *e.mesh()]
    return out


def test_planar_chain_identical_with_and_without_numba(monkeypatch):
    """The default chain (grid DBSCAN, elements, front refit, occlusion, polygons) on a seeded street: the numba
    kernels and their numpy twins give the same labels, kept IPs and elements (planes, IPs, polygons, meshes)."""
    if not jit_enabled():
        pytest.skip("numba not installed")
    pts, bs, ue = _street(6000)
    cloud = RadioCloud(pts, bs_position=bs, ue_position=ue)
    out = {}
    for jit in ("0", "1"):
        monkeypatch.setenv("RADIOMAP_JIT", jit)
        res = Mapper(MapConfig(backend="grid"))(cloud)
        out[jit] = _outputs(res)
    assert res.n_elements > 3 and res.kept.sum() > 500
    assert len(out["0"]) == len(out["1"])
    assert all(a.dtype == b.dtype and np.array_equal(a, b) for a, b in zip(out["0"], out["1"]))


@pytest.mark.parametrize("eps, min_points", [(1.2, 5), (1.0, 1), (0.4, 3)])
def test_grid_dbscan_cell_links_kernel_equals_numpy(monkeypatch, eps, min_points):
    """The numba offset loop of grid_core_clusters gives the numpy loop's clusters (dense facades, sparse clutter,
    cells at every offset)."""
    if not jit_enabled():
        pytest.skip("numba not installed")
    from radiomap.mapping.clustering import dbscan_grid

    pts, _, _ = _street(20000, seed=5)
    out = {}
    for jit in ("0", "1"):
        monkeypatch.setenv("RADIOMAP_JIT", jit)
        out[jit] = dbscan_grid(pts, eps, min_points)
    assert np.array_equal(out["0"], out["1"]) and out["1"].max() > 0
