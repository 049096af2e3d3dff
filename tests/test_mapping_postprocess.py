import json

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from radiomap.mapping import (MapConfig, Mapper, RadioCloud, cluster_hulls, dbscan, dbscan_kdtree, dbscan_open3d,
                              hull_of_points, occlusion_mask)
from radiomap.mapping.clustering import dbscan_grid


def naive_dbscan(p, eps, min_points):
    """O(N^2) textbook DBSCAN: returns (core mask, core component ids, distance matrix)."""
    d = np.linalg.norm(p[:, None] - p[None], axis=2)
    nb = d <= eps
    core = nb.sum(1) >= min_points
    comp = np.full(len(p), -1)
    k = 0
    for i in np.flatnonzero(core):
        if comp[i] >= 0:
            continue
        stack = [i]
        comp[i] = k
        while stack:
            j = stack.pop()
            for m in np.flatnonzero(nb[j] & core & (comp < 0)):
                comp[m] = k
                stack.append(m)
        k += 1
    return core, comp, nb


def _check_against_naive(p, labels, eps, min_points):
    core, comp, nb = naive_dbscan(p, eps, min_points)
    # core points: identical partition
    pairs = {}
    for a, b in zip(comp[core], labels[core]):
        assert pairs.setdefault(a, b) == b
    assert len(set(pairs.values())) == len(pairs)
    # border points: the label of one of their core neighbours; noise: no core neighbour
    for i in np.flatnonzero(~core):
        cn = np.flatnonzero(nb[i] & core)
        if cn.size == 0:
            assert labels[i] == -1
        else:
            assert labels[i] in set(labels[cn].tolist())


def _blobs(seed=0):
    rng = np.random.default_rng(seed)
    return np.concatenate([rng.normal(c, 1.2, (60, 3)) for c in [(0, 0, 0), (9, 0, 0), (0, 15, 3)]]
                          + [rng.uniform(-30, 30, (40, 3))])


@pytest.mark.parametrize("fn", [dbscan_open3d, dbscan_kdtree, lambda p, e, m: dbscan_kdtree(p, e, m, max_pairs_per_chunk=50)])
@pytest.mark.parametrize("eps,min_points", [(3.0, 5), (1.5, 3), (2.0, 1)])
def test_dbscan_matches_naive(fn, eps, min_points):
    p = _blobs()
    _check_against_naive(p, fn(p, eps, min_points), eps, min_points)


def test_dbscan_backends_agree_and_auto_switch():
    p = _blobs(2)
    a = dbscan_open3d(p, 3.0, 5)
    b = dbscan_kdtree(p, 3.0, 5)
    core, _, _ = naive_dbscan(p, 3.0, 5)
    np.testing.assert_array_equal(a[core], b[core])
    np.testing.assert_array_equal(a[core], dbscan_grid(p, 3.0, 5)[core])
    _, used = dbscan(p, 3.0, 5, backend="auto", memory_budget_bytes=1.0)
    assert used == "grid"  # over Open3D's memory budget: the linear-memory grid backend
    _, used = dbscan(p, 3.0, 5, backend="auto")
    assert used == "open3d"


def test_dbscan_degenerate_inputs():
    for fn in (dbscan_open3d, dbscan_kdtree, dbscan_grid):
        assert fn(np.zeros((0, 3)), 3.0, 5).shape == (0,)
        sparse = np.arange(30, dtype=float)[:, None] * [10.0, 0, 0]
        assert (fn(sparse, 3.0, 5) == -1).all()  # all noise
        p = _blobs()
        p[[3, 70]] = np.nan
        lab = fn(p, 3.0, 5)
        assert lab[3] == -1 and lab[70] == -1 and lab.max() >= 1
    with pytest.raises(ValueError, match=r"points must be \(N, 3\)"):
        dbscan(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="eps"):
        dbscan(np.zeros((4, 3)), eps=0)


def test_hull_3d_matches_scipy():
    rng = np.random.default_rng(4)
    p = rng.normal(size=(80, 3)) * [3, 2, 1]
    h = hull_of_points(p)
    ref = ConvexHull(p)
    assert h.kind == "3d"
    np.testing.assert_allclose(h.volume_m3, ref.volume, rtol=1e-9)
    np.testing.assert_allclose(h.area_m2, ref.area, rtol=1e-9)


def test_hull_planar_and_degenerate():
    rng = np.random.default_rng(5)
    yz = rng.uniform(0, 10, (50, 2))
    wall = np.column_stack([np.full(50, 15.0), yz])  # a facade at x = 15: Qhull cannot do 3D
    h = hull_of_points(wall)
    assert h.kind == "planar" and h.volume_m3 == 0
    np.testing.assert_allclose(h.area_m2, ConvexHull(yz).volume, rtol=1e-9)
    np.testing.assert_allclose(h.vertices[:, 0], 15.0, atol=1e-9)
    # tilted plane
    rot = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    tilted = np.column_stack([yz, np.zeros(50)]) @ rot.T + 5
    np.testing.assert_allclose(hull_of_points(tilted).area_m2, ConvexHull(yz).volume, rtol=1e-9)
    line = np.outer(np.linspace(0, 1, 10), [1.0, 2.0, 0.5])
    assert hull_of_points(line).kind == "linear"
    assert hull_of_points(np.ones((6, 3))).kind == "point"
    assert hull_of_points(np.zeros((0, 3))) is None
    assert hull_of_points(np.array([[1.0, 2, 3], [np.nan, 0, 0]])).kind == "point"


def test_concave_hull_tighter_than_convex():
    rng = np.random.default_rng(6)
    # an L-shaped flat cluster: the concave hull must cut the missing corner
    a = rng.uniform(0, 10, (400, 2))
    a = a[(a[:, 0] < 3) | (a[:, 1] < 3)]
    p = np.column_stack([a, np.zeros(len(a))])
    cv = hull_of_points(p)
    cc = hull_of_points(p, concave=True, concave_ratio=0.5)
    assert cc.kind == "concave" and cc.area_m2 < 0.8 * cv.area_m2
    np.testing.assert_allclose(cc.area_m2, 51.0, rtol=0.1)  # true L area 10*10 - 7*7
    thick = np.column_stack([a, rng.uniform(0, 2, len(a))])
    h = hull_of_points(thick, concave=True, concave_ratio=0.1)
    from radiomap.mapping.hulls import mesh_volume
    np.testing.assert_allclose(mesh_volume(h.vertices, h.triangles), h.volume_m3, rtol=1e-6)


def test_occlusion_hand_built():
    # wall hull at x = 10 spanning y -5..5, z 0..10 ; IPs: behind the wall, in front of it, and on it
    rng = np.random.default_rng(0)
    wall = np.column_stack([np.full(40, 10.0), rng.uniform(-5, 5, 40), rng.uniform(0, 10, 40)])
    far = np.column_stack([np.full(10, 30.0), rng.uniform(-1, 1, 10), rng.uniform(4, 6, 10)])
    side = np.column_stack([rng.uniform(0, 2, 10), np.full(10, 20.0), rng.uniform(0, 2, 10)])
    pts = np.concatenate([wall, far, side])
    labels = np.repeat([0, 1, 2], [40, 10, 10])
    hulls = cluster_hulls(pts, labels)
    bs = np.zeros((60, 3)) + [0, 0, 5]
    ue = np.zeros((60, 3)) + [0, -1, 1.5]
    occ = occlusion_mask(pts, labels, hulls, bs, ue)
    assert occ.visible[:40].all()  # own hull never blocks
    assert not occ.visible[40:50].any() and (occ.blocker[40:50] == 0).all()
    assert occ.visible[50:].all()
    # only the UE segment blocked: the BS sees the far cluster over the wall
    bs_high = np.zeros((60, 3)) + [0, 0, 30]
    occ2 = occlusion_mask(pts, labels, hulls, bs_high, ue)
    assert not occ2.blocked_bs[40:50].any() and occ2.blocked_ue[40:50].all()
    # noise points are never visible; empty input works
    occ3 = occlusion_mask(pts, np.full(60, -1), hulls, bs, ue)
    assert not occ3.visible.any()
    e = occlusion_mask(np.zeros((0, 3)), np.zeros(0, int), [], np.zeros((0, 3)), np.zeros((0, 3)))
    assert e.visible.shape == (0,)


def test_mapper_end_to_end_and_save(tmp_path):
    rng = np.random.default_rng(1)
    wall = np.column_stack([np.full(60, 10.0) + rng.normal(0, 0.1, 60), rng.uniform(-5, 5, 60), rng.uniform(0, 10, 60)])
    ghost = np.column_stack([np.full(20, 25.0) + rng.normal(0, 0.1, 20), rng.uniform(-1, 1, 20), rng.uniform(3, 6, 20)])
    stray = np.array([[-40.0, 40.0, 3.0], [np.nan, 0, 0]])
    pts = np.concatenate([wall, ghost, stray])
    n = len(pts)
    cloud = RadioCloud(pts, bs=np.zeros(n, int), ue=np.zeros(n, int), bs_position=np.tile([0, 0, 5.0], (n, 1)),
                       ue_position=np.tile([0, -1, 1.5], (n, 1)), order=np.repeat([1, 2, 2], [60, 20, 2]))
    res = Mapper(MapConfig())(cloud)
    assert res.n_clusters == 2 and res.occlusion_done
    assert res.kept[:60].all() and not res.kept[60:].any()
    np.testing.assert_allclose(res.discard_rate, 22 / 82)
    assert res.final_hulls[1] is None and res.final_hulls[0].n_points == 60
    out = res.save(tmp_path / "map")
    s = json.loads((out / "summary.json").read_text())
    assert s["n_kept"] == 60 and s["n_clusters"] == 2 and s["n_nonfinite"] == 1
    back = RadioCloud.load(out / "cloud.ply")
    np.testing.assert_array_equal(back.attr("kept")[:, 0], res.kept.astype(int))
    assert (out / "hulls" / "hull_000.ply").exists() and not (out / "hulls" / "hull_001.ply").exists()


def test_mapper_without_devices_and_empty():
    rng = np.random.default_rng(2)
    pts = np.column_stack([np.full(30, 10.0), rng.uniform(0, 5, 30), rng.uniform(0, 5, 30)])
    res = Mapper()(RadioCloud(pts))
    assert not res.occlusion_done and any("occlusion" in x for x in res.notes)
    assert res.kept.all() and res.n_clusters == 1
    e = Mapper()(RadioCloud(np.zeros((0, 3))))
    assert e.n_clusters == 0 and e.kept.shape == (0,)
    noise = Mapper()(np.arange(20, dtype=float)[:, None] * [10.0, 0, 0])
    assert noise.n_clusters == 0 and noise.discard_rate == 1.0


def test_map_metrics():
    import radiomap as rm
    from radiomap.mapping.hulls import Hull
    from radiomap.metrics.maps import (building_footprints, distances_to_mesh, facade_coverage, facade_mesh,
                                       hull_footprint_iou, outlier_precision_recall, within_distance)

    scene = rm.Scene("t")
    scene.add_box("b", center=(20, 0, 15), size=(10, 20, 30))
    scene.add_ground((-50, 50, -50, 50))
    v, t = facade_mesh(scene)
    assert len(t) == 8  # 4 walls x 2 triangles, no roof, floor or ground
    pts = np.array([[14.0, 0, 5], [15.0, 3, 10], [20, 0, 40], [0, 0, 1], [np.nan, 0, 0]])
    d = distances_to_mesh(pts, v, t)
    np.testing.assert_allclose(d[:4], [1.0, 0.0, np.sqrt(125.0), 15.0], atol=1e-4)  # roof is not a facade
    assert np.isnan(d[4])
    k, frac = within_distance(pts, v, t, 2.0)
    assert k == 2 and frac == 2 / 5
    p, r = outlier_precision_recall([True, True, False, False], [True, False, True, False])
    assert p == 0.5 and r == 0.5
    assert np.isnan(outlier_precision_recall([False], [False])[0])
    # a hull covering the x = 15 wall (20 x 30 m) fully: coverage = its share of the facade area
    wall = Hull(np.array([[15, -10, 0], [15, 10, 0], [15, 10, 30], [15, -10, 30.0]]), np.array([[0, 1, 2], [0, 2, 3]]),
                "planar", 0.0, 600.0, 4)
    cov = facade_coverage(v, t, [wall, None], threshold_m=0.5, n_samples=20000)
    np.testing.assert_allclose(cov, (600 + 2 * 0.5 * 30) / 1800, atol=0.012)  # + strips of the side walls
    assert facade_coverage(v, t, []) == 0.0
    fp = building_footprints(scene)
    assert len(fp) == 1 and abs(fp[0].area - 200) < 1e-9
    box = Hull(np.array([[15, -10, 0], [25, -10, 0], [25, 0, 0], [15, 0, 5.0]]), np.zeros((0, 3), int), "3d", 0, 0, 4)
    np.testing.assert_allclose(hull_footprint_iou([box], fp), 0.5)
    assert hull_footprint_iou([], fp) == 0.0
