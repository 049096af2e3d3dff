"""Planar map elements (radiomap.mapping.planes, Mapper method "planar") and their metrics on hand-built clouds."""
import numpy as np
import pytest

from radiomap.mapping import MapConfig, Mapper, RadioCloud, segment_elements
from radiomap.mapping.planes import element_polygon, fit_plane, plane_scores, ransac_plane
from radiomap.metrics.elements import element_kind_checks, facade_line_iou, surface_point_scores


def _wall_x(x, y0, y1, z0, z1, n, rng, noise=0.02):
    return np.column_stack([x + rng.normal(0, noise, n), rng.uniform(y0, y1, n), rng.uniform(z0, z1, n)])


def _ground(x0, x1, y0, y1, n, rng, noise=0.02):
    return np.column_stack([rng.uniform(x0, x1, n), rng.uniform(y0, y1, n), rng.normal(0, noise, n)])


def test_l_corner_gives_two_facade_elements():
    rng = np.random.default_rng(0)
    a = _wall_x(0.0, 0.0, 20.0, 1.0, 10.0, 300, rng)
    b = np.column_stack([rng.uniform(-20, 0, 300), rng.normal(0, 0.02, 300), rng.uniform(1, 10, 300)])
    pts = np.concatenate([a, b])
    res = Mapper(MapConfig(occlusion=False))(RadioCloud(pts))
    assert res.n_clusters == 1  # DBSCAN joins the corner
    kinds = sorted(e.kind for e in res.elements)
    assert kinds == ["facade", "facade"]
    n0, n1 = (np.abs(e.normal) for e in res.elements)
    assert abs(n0 @ n1) < 0.05  # perpendicular walls
    lab = res.element_labels
    # every point of a wall in that wall's element, except points within the inlier distance of the corner
    ma, mb = np.bincount(lab[:300]).argmax(), np.bincount(lab[300:]).argmax()
    assert ma != mb
    near = np.concatenate([np.abs(a[:, 1]) < 1.0, np.abs(b[:, 0]) < 1.0])
    assert np.all((lab == np.r_[np.full(300, ma), np.full(300, mb)]) | near)
    # each polygon is a strip about 20 m x 9 m, not a blob across the corner
    for e in res.elements:
        assert 0.8 * 180 < e.area_m2 < 1.3 * 180


def test_ground_patch_and_wall_are_two_elements_of_different_kinds():
    rng = np.random.default_rng(1)
    wall = _wall_x(10.0, -10, 10, 0.3, 12, 400, rng)
    ground = _ground(0, 9.8, -10, 10, 400, rng)
    res = Mapper(MapConfig(occlusion=False))(RadioCloud(np.concatenate([wall, ground])))
    assert sorted(e.kind for e in res.elements) == ["facade", "ground"]
    g = next(e for e in res.elements if e.kind == "ground")
    assert g.normal[2] > 0.99 and abs(g.offset) < 0.05
    kinds = res.element_kinds
    assert np.mean(kinds[:400] == 0) > 0.95 and np.mean(kinds[400:] == 1) > 0.95


def test_ghosts_behind_a_facade_are_rejected_with_devices():
    """IPs 0.8 m behind a wall (the ghosts of facade-ground double bounces) are discarded."""
    rng = np.random.default_rng(2)
    true = _wall_x(10.0, -20, 20, 6, 9, 300, rng)
    ghost = _wall_x(10.8, -20, 20, 3, 6, 200, rng)
    pts = np.concatenate([true, ghost])
    bs = np.tile([0.0, 0.0, 15.0], (len(pts), 1))
    ue = np.column_stack([np.zeros(len(pts)), rng.uniform(-20, 20, len(pts)), np.full(len(pts), 1.5)])
    res = Mapper()(RadioCloud(pts, bs_position=bs, ue_position=ue))
    assert res.occlusion_done
    assert res.kept[:300].mean() > 0.97
    assert res.kept[300:].mean() < 0.05
    hulls = Mapper(MapConfig(method="hulls"))(RadioCloud(pts, bs_position=bs, ue_position=ue))
    assert hulls.kept[300:].mean() > 0.5  # the paper's method keeps them: one hull holds both layers


def test_planes_deterministic_and_degenerate_inputs():
    rng = np.random.default_rng(3)
    pts = _wall_x(5.0, 0, 10, 0, 5, 100, rng)
    lab = np.zeros(len(pts), dtype=np.int64)
    e1, l1 = segment_elements(pts, lab, seed=7)
    e2, l2 = segment_elements(pts, lab, seed=7)
    assert np.array_equal(l1, l2) and np.allclose(e1[0].normal, e2[0].normal)
    e, lab_out = segment_elements(np.zeros((0, 3)), np.zeros(0, dtype=np.int64))
    assert e == [] and lab_out.shape == (0,)
    e, lab_out = segment_elements(pts[:3], np.zeros(3, dtype=np.int64), min_points=5)
    assert e == [] and (lab_out == -1).all()
    res = Mapper()(RadioCloud(np.zeros((0, 3))))
    assert res.n_elements == 0 and res.kept.shape == (0,)
    with pytest.raises(ValueError):
        MapConfig(method="blobs")
    with pytest.raises(ValueError):
        ransac_plane(pts[:2], 0.1, np.random.default_rng(0))


def test_fit_plane_and_scores_analytic():
    pts = np.array([[0, 0, 1.0], [1, 0, 1.0], [0, 1, 1.0], [1, 1, 1.0]])
    n, d, c, s = fit_plane(pts)
    assert np.allclose(n, [0, 0, 1]) and d == pytest.approx(1.0)
    # a plane inside a thick layer is penalised; one at its face is not
    layer = np.column_stack([np.zeros(60), np.arange(60.0), np.linspace(-1, 1, 60)])
    sc = plane_scores(layer[:, [2, 1, 0]], np.array([[1.0, 0, 0], [1.0, 0, 0]]), np.array([0.0, 1.0]), 0.1)
    assert sc[1] > sc[0]
    poly = element_polygon(np.array([[0, 0], [10, 0], [10, 5], [0, 5], [5, 2.5]]), "convex")
    assert poly.area == pytest.approx(50.0)


def test_saved_cloud_has_element_attributes(tmp_path):
    rng = np.random.default_rng(4)
    pts = np.concatenate([_wall_x(10.0, -10, 10, 0.3, 12, 200, rng), _ground(0, 9.5, -10, 10, 200, rng),
                          [[50.0, 50.0, 50.0]]])
    res = Mapper(MapConfig(occlusion=False))(RadioCloud(pts))
    res.save(tmp_path / "m")
    c = RadioCloud.load(tmp_path / "m" / "cloud.ply")
    assert c.has("element") and c.has("element_kind")
    assert c.attr("element")[-1, 0] == -1 and c.attr("element_kind")[-1, 0] == -1
    assert set(np.unique(c.attr("element_kind"))) <= {-1, 0, 1}


def test_surface_point_scores_hand_labelled():
    order = np.array([1, 1, -1, 2, 2, 0, 1])
    kept = np.array([1, 1, 1, 1, 0, 0, 0], dtype=bool)
    s = surface_point_scores(kept, order)
    assert s["precision"] == pytest.approx(3 / 4) and s["recall"] == pytest.approx(3 / 4)
    assert s["per_kind"]["scatter"]["recall"] == 1.0
    # a diffuse single bounce (kind 1) counts as a true surface point
    s = surface_point_scores(np.array([1, 1], bool), np.array([1, 2]), kind=np.array([1, 1]))
    assert s["per_kind"]["diffuse"]["precision"] == 0.5


def test_spanning_element_is_flagged_and_line_iou():
    from shapely.geometry import box

    from radiomap.mapping.planes import make_element

    fv = np.array([[0, -10, 0], [0, 10, 0], [0, 10, 10], [0, -10, 10]], float)
    ft = np.array([[0, 1, 2], [0, 2, 3]])
    gv = np.array([[-50, -50, 0], [50, -50, 0], [50, 50, 0], [-50, 50, 0]], float)
    gt = np.array([[0, 1, 2], [0, 2, 3]])
    rng = np.random.default_rng(5)
    on = _wall_x(0.0, -10, 10, 0, 10, 100, rng)
    across = np.column_stack([rng.uniform(-20, 0, 100), np.zeros(100), rng.uniform(0, 10, 100)])  # spans a street
    pts = np.concatenate([on, across])
    e_ok = make_element(pts, np.arange(100), np.array([1.0, 0, 0]), 0.0, "facade")
    e_bad = make_element(pts, np.arange(100, 200), np.array([0, 1.0, 0]), 0.0, "facade")
    kinds = np.zeros(200, dtype=np.int64)
    chk = element_kind_checks(pts, kinds, np.ones(200, int), (fv, ft), (gv, gt), [e_ok, e_bad])
    assert chk["spanning_elements"] == [1]
    assert chk["facade_within_fraction"] == pytest.approx(0.5 + np.mean(np.abs(across[:, 0]) <= 2) / 2, abs=0.01)
    fp = [box(0, -10, 20, 10)]
    assert facade_line_iou([e_ok], fp) > 0.2
    assert facade_line_iou([e_bad], fp) < facade_line_iou([e_ok], fp)


def test_closing_polygon_matches_the_exact_disc_union():
    """The raster closing (used above 200 points) against shapely's exact union of discs, eroded."""
    import shapely

    from radiomap.mapping.planes import closing_polygon

    rng = np.random.default_rng(10)
    uv = np.column_stack([rng.uniform(0, 20, 3000), rng.uniform(0, 9, 3000)])
    uv = uv[(uv[:, 0] < 8) | (uv[:, 1] < 3)]  # an L: the closing must stay concave
    exact = shapely.union_all(shapely.buffer(shapely.points(uv), 1.5, quad_segs=8)).buffer(-1.25, quad_segs=8)
    got = closing_polygon(uv, 1.5, 0.25)
    assert got.symmetric_difference(exact).area < 0.05 * exact.area
    assert shapely.contains_xy(got.buffer(1e-9), uv[:, 0], uv[:, 1]).all()
    assert got.area < 0.9 * shapely.MultiPoint(uv).convex_hull.area  # the notch of the L (108 m2 of 141) stays open
    # a single straight line of points: a strip 2 x margin wide, margin beyond both ends
    line = np.column_stack([np.linspace(0, 20, 201), np.zeros(201)])
    b = closing_polygon(line, 1.5, 0.25).bounds
    np.testing.assert_allclose(b, [-0.25, -0.25, 20.25, 0.25], atol=0.3)
    # element_polygon takes the raster path above its threshold and agrees with the exact one below it
    big = element_polygon(uv, "buffer", 1.5, 0.25, exact_max_points=100)
    small = element_polygon(uv, "buffer", 1.5, 0.25, exact_max_points=10 ** 6)
    assert big.symmetric_difference(small).area < 0.05 * small.area


def test_plane_pieces_are_the_components_of_the_eps_graph():
    """The grid-DBSCAN components (min_points 1) against a naive union-find over all pairs within eps."""
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial.distance import cdist

    from radiomap.mapping.planes import _components

    rng = np.random.default_rng(11)
    pts = np.concatenate([_wall_x(0.0, 0, 10, 0, 5, 150, rng), _wall_x(0.0, 14, 20, 0, 5, 80, rng),
                          [[0.0, 11.5, 2.0], [0.0, 40.0, 0.0]]])
    got = _components(pts, 3.0)
    ref = connected_components(cdist(pts, pts) <= 3.0, directed=False)[1]
    # same partition (labels may be numbered differently)
    pairs = np.unique(np.column_stack([got, ref]), axis=0)
    assert len(pairs) == len(np.unique(got)) == len(np.unique(ref)) == 2  # the bridging point joins the walls
    assert got[-1] != got[0]


def _street(rng, n_wall=400):
    """Two buildings' facades at x = 0 (y < 0) and x = 20 (y > 0), a ground patch between them, devices above."""
    wall = _wall_x(0.0, -30, 30, 1.0, 12.0, n_wall, rng)
    ground = _ground(2.0, 18.0, -30, 30, 300, rng)
    return wall, ground


def test_mirror_ghosts_below_the_ground_are_rejected():
    """Dense mirror images of a wall in the ground (ground-then-facade paths: IPs below the ground) form a
    plane of their own; they are discarded, the wall and the ground stay."""
    rng = np.random.default_rng(12)
    wall, ground = _street(rng)
    mirror = wall[:300] * [1.0, 1.0, -1.0]  # the wall's image in z = 0, one metre in front of nothing
    pts = np.concatenate([wall, ground, mirror])
    n = len(pts)
    bs = np.tile([10.0, 0.0, 15.0], (n, 1))
    ue = np.column_stack([np.full(n, 10.0), rng.uniform(-30, 30, n), np.full(n, 1.5)])
    res = Mapper()(RadioCloud(pts, bs_position=bs, ue_position=ue))
    nw, ng = len(wall), len(ground)
    assert res.kept[:nw].mean() > 0.95 and res.kept[nw:nw + ng].mean() > 0.9
    assert not res.kept[nw + ng:].any()
    assert sorted({e.kind for e in res.elements if e is not None}) == ["facade", "ground"]


def test_ghost_element_behind_a_wall_does_not_hide_the_wall():
    """A dense ghost layer 3 m behind a wall (its own element) is hidden by the wall; the wall's IPs, whose
    UE segments the ghost element's facade-on-the-ground occluder does not cross, all stay. Without the
    trusted-element rule a ghost element in front of a second wall would hide it (checked below)."""
    rng = np.random.default_rng(13)
    wall = _wall_x(10.0, -20, 20, 1.0, 12.0, 500, rng)
    ghost = _wall_x(13.0, -20, 20, 1.0, 12.0, 500, rng)
    pts = np.concatenate([wall, ghost])
    n = len(pts)
    bs = np.tile([0.0, 0.0, 15.0], (n, 1))
    ue = np.column_stack([np.zeros(n), rng.uniform(-20, 20, n), np.full(n, 1.5)])
    res = Mapper()(RadioCloud(pts, bs_position=bs, ue_position=ue))
    assert res.kept[:500].mean() > 0.97 and not res.kept[500:].any()


def test_wide_gap_in_a_facade_plane_stays_open():
    """Two coplanar walls 25 m apart (a street between them): the facade occluder covers each wall down to the
    ground but not the street, so IPs seen through the street stay; a narrow gap (sparse IPs) is closed."""
    from radiomap.mapping.mapper import facade_occluder
    from radiomap.mapping.planes import make_element

    rng = np.random.default_rng(14)
    pts = np.concatenate([_wall_x(0.0, -40, -12.5, 2, 10, 200, rng), _wall_x(0.0, 12.5, 40, 2, 10, 200, rng)])
    e = make_element(pts, np.arange(len(pts)), np.array([1.0, 0, 0]), 0.0, "facade")
    occ = facade_occluder(e, 0.0)
    v = occ.vertices
    assert v[:, 2].min() == pytest.approx(0.0, abs=1e-6)  # down to the ground
    assert occ.area_m2 == pytest.approx(2 * 27.5 * 10.25, rel=0.1)  # the two walls, not the 25 m street
    closed = facade_occluder(e, 0.0, max_gap_m=30.0)
    assert closed.area_m2 == pytest.approx(80.5 * 10.25, rel=0.05)


def _ray_ellipsoid(b, d, u, length):
    """Point at distance s along the unit ray b + s d with |X - b| + |X - u| = length (closed form)."""
    bu = u - b
    s = (length ** 2 - np.sum(bu ** 2, axis=1)) / (2.0 * (length - np.sum(d * bu, axis=1)))
    return b + s[:, None] * d


def test_facade_ground_ghosts_a_few_tenths_behind_the_facade_are_rejected():
    """Ghosts of facade-then-ground double bounces lie 0.05-0.4 m behind the facade (inside the noise band of
    the front-envelope test); the per-link excess-length test rejects them, keeps the single bounces, and
    does nothing without a ground element."""
    from radiomap.mapping.ghosts import ground_bounce_ghosts
    from radiomap.mapping.planes import make_element

    rng = np.random.default_rng(15)
    n = 400
    bs = np.tile([0.0, 0.0, 12.0], (n, 1))
    ue = np.column_stack([rng.uniform(1, 4, n), rng.uniform(-25, 25, n), np.full(n, 1.5)])
    w = np.column_stack([np.full(n, 10.0), rng.uniform(-25, 25, n), rng.uniform(1.0, 10.0, n)])  # bounce points
    d = (w - bs) / np.linalg.norm(w - bs, axis=1, keepdims=True)
    ue_img = ue * [1.0, 1.0, -1.0]
    ghost_len = np.linalg.norm(w - bs, axis=1) + np.linalg.norm(w - ue_img, axis=1)
    ghost = _ray_ellipsoid(bs, d, ue, ghost_len)
    noise = lambda m: rng.normal(0, 0.03, (m, 3))  # noqa: E731
    true = w + noise(n)
    depth = ghost[:, 0] - 10.0
    assert 0.02 < np.median(depth) < 0.5  # the ghosts sit a few tenths behind the wall
    pts = np.concatenate([true, ghost + noise(n)])
    b2, u2 = np.concatenate([bs, bs]), np.concatenate([ue, ue])
    e = make_element(pts, np.arange(2 * n), np.array([1.0, 0, 0]), 10.0, "facade")
    flag = ground_bounce_ghosts(pts, e, b2, u2, np.array([0, 0, 1.0]), 0.0)
    assert flag[:n].mean() < 0.05 and flag[n:].mean() > 0.6
    # the whole chain with a ground patch in front of the wall
    gnd = _ground(1.0, 9.5, -25, 25, 300, rng)
    gb = np.tile([0.0, 0.0, 12.0], (300, 1))
    gu = np.column_stack([rng.uniform(1, 4, 300), rng.uniform(-25, 25, 300), np.full(300, 1.5)])
    cloud = RadioCloud(np.concatenate([pts, gnd]), bs_position=np.concatenate([b2, gb]),
                       ue_position=np.concatenate([u2, gu]))
    res = Mapper()(cloud)
    assert res.kept[:n].mean() > 0.95 and res.kept[n:2 * n].mean() < 0.4
    off = Mapper(MapConfig(ground_ghost_separation=None))(cloud)
    assert off.kept[n:2 * n].mean() > res.kept[n:2 * n].mean() + 0.3


def test_main_ground_lies_below_its_devices():
    """A dense horizontal ghost plane above the UEs (dense multipath without a ground, t_junction: 5414 IPs at
    z = 10.9 m) is not taken for the ground; the low patch below every device is."""
    from radiomap.mapping.planes import make_element

    rng = np.random.default_rng(16)
    high = _ground(0, 20, 0, 20, 600, rng) + [0, 0, 10.9]
    low = _ground(0, 10, 0, 10, 100, rng)
    pts = np.concatenate([high, low])
    up = np.array([0, 0, 1.0])
    els = [make_element(pts, np.arange(600), up, 10.9, "ground"), make_element(pts, np.arange(600, 700), up, 0.0,
                                                                               "ground")]
    dev = (np.tile([0.0, 0.0, 15.0], (700, 1)), np.tile([5.0, 5.0, 1.5], (700, 1)))
    assert Mapper._ground(els) == 0  # by support alone
    assert Mapper._ground(els, dev) == 1
    assert Mapper._ground(els[:1], dev) is None
