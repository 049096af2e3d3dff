"""The planar map on the artefacts of *estimated* paths (hand-built clouds): IPs around a BS from departure
directions that point away from the UE, small patches of mislocated IPs in front of a wall, and the
discard reason of every IP."""
import numpy as np
import pytest

from radiomap.mapping import MapConfig, Mapper, RadioCloud
from radiomap.mapping.mapper import DISCARD_REASONS
from radiomap.mapping.planes import plane_inliers, plane_serves


def _wall_x(x, y0, y1, z0, z1, n, rng, noise=0.02):
    return np.column_stack([x + rng.normal(0, noise, n), rng.uniform(y0, y1, n), rng.uniform(z0, z1, n)])


def _street_devices(n, rng, bs=(0.0, 0.0, 15.0), x_ue=(-2.0, 2.0)):
    b = np.tile(np.asarray(bs, dtype=float), (n, 1))
    u = np.column_stack([rng.choice(np.asarray(x_ue), n), rng.uniform(-30, 30, n), np.full(n, 1.5)])
    return b, u


def test_plane_serves_analytic():
    """Both devices on one side, each farther than the clearance: x = 10 serves (0, 0) and (5, 3) but not a
    pair across it, nor a device 0.3 m from it."""
    n = np.array([1.0, 0, 0])
    bs = np.array([[0, 0, 15.0], [0, 0, 15.0], [9.7, 0, 15.0], [20, 0, 15]])
    ue = np.array([[5, 3, 1.5], [12, 3, 1.5], [5, 3, 1.5], [15, 0, 1.5]])
    assert plane_serves(n, 10.0, bs, ue, 0.5).tolist() == [True, False, False, True]
    pts = np.array([[10.2, 0, 5], [10.2, 0, 5], [10.2, 0, 5], [11.0, 0, 5]])
    assert plane_inliers(pts, n, 10.0, 0.5, bs, ue).tolist() == [True, False, False, False]
    assert plane_inliers(pts, n, 10.0, 0.5).tolist() == [True, True, True, False]


def test_ips_around_a_bs_make_no_wall_across_the_street():
    """Estimates whose departure direction points away from the UE (a front-back ambiguity of the BS array)
    put IPs on a cap a few metres around the BS; in t_junction (run 1 of the estimated diffuse reproduction) 28
    of them made a facade element through the BS whose ground-standing occluder hid 783 true IPs. A plane
    through a device serves none of its IPs: they make no element, and the wall behind keeps its IPs."""
    rng = np.random.default_rng(20)
    wall = _wall_x(-10.0, -25, 25, 0.5, 12.0, 500, rng)
    cap = np.column_stack([rng.normal(0, 0.05, 40), rng.uniform(-3, 3, 40), rng.uniform(12.5, 17.5, 40)])
    pts = np.concatenate([wall, cap])
    bs, ue = _street_devices(len(pts), rng)
    res = Mapper()(RadioCloud(pts, bs_position=bs, ue_position=ue))
    assert res.kept[:500].mean() > 0.97
    assert not res.kept[500:].any()
    assert set(res.discard_reason[500:]) <= {DISCARD_REASONS.index(r) for r in ("noise", "off_plane", "behind_surface")}
    for e in res.elements:  # every element of the map can serve its IPs' devices
        assert e is None or plane_serves(e.normal, e.offset, bs[e.indices], ue[e.indices], 0.5).all()


def test_small_patch_in_front_of_a_wall_does_not_hide_it():
    """Six IPs of one link placed 0.7 m in front of a wall (a biased estimate) make a small element; stood on
    the ground as an occluder it crosses the segments of the wall's IPs behind it. A small occluder does not
    overrule a larger surface that is mostly seen (``established_fraction``): the wall keeps those IPs;
    with the rule off they are lost."""
    rng = np.random.default_rng(21)
    wall = _wall_x(-10.0, -25, 25, 0.5, 12.0, 600, rng)
    patch = _wall_x(-9.3, -2, 2, 2.0, 5.0, 6, rng, noise=0.01)
    pts = np.concatenate([wall, patch])
    bs, ue = _street_devices(len(pts), rng, x_ue=(0.0,))
    cloud = RadioCloud(pts, bs_position=bs, ue_position=ue)
    res = Mapper()(cloud)
    off = Mapper(MapConfig(established_fraction=None))(cloud)
    behind = (np.abs(wall[:, 1]) < 3.0) & (wall[:, 2] < 5.0)  # behind the patch's occluder seen from the BS
    assert behind.sum() > 10
    assert off.kept[:600][behind].mean() < 0.5  # the patch hides them without the rule
    assert res.kept[:600].mean() > 0.97 and res.kept[:600][behind].mean() > 0.9
    assert (off.discard_reason[:600][behind] == DISCARD_REASONS.index("occluded")).mean() > 0.5


def test_larger_ghost_layer_hidden_whole_by_a_wall_is_still_discarded():
    """The counter-case of the rule above: a ghost layer behind a wall with *more* IPs than the wall (dense
    multipath), hidden whole by it, loses every IP, as before."""
    rng = np.random.default_rng(22)
    wall = _wall_x(-10.0, -20, 20, 1.0, 12.0, 300, rng)
    ghost = _wall_x(-13.0, -20, 20, 1.0, 12.0, 700, rng)
    pts = np.concatenate([wall, ghost])
    bs, ue = _street_devices(len(pts), rng, x_ue=(0.0,))
    res = Mapper()(RadioCloud(pts, bs_position=bs, ue_position=ue))
    assert res.kept[:300].mean() > 0.97
    assert res.kept[300:].mean() < 0.02
    assert np.all(np.isin(res.discard_reason[300:][~res.kept[300:]],
                          [DISCARD_REASONS.index("ghost_element"), DISCARD_REASONS.index("occluded")]))


def test_discard_reasons_name_each_step(tmp_path):
    """Every IP gets one reason: kept wall IPs 0, scattered points noise, a ghost layer 0.8 m behind the wall
    behind_surface or ghost_element; the counts go to the summary and the saved cloud."""
    rng = np.random.default_rng(23)
    wall = _wall_x(-10.0, -20, 20, 6.0, 9.0, 300, rng)
    ghost = _wall_x(-10.8, -20, 20, 3.0, 6.0, 200, rng)
    noise = rng.uniform([-30, -60, 0], [30, 60, 30], (20, 3))
    pts = np.concatenate([wall, ghost, noise])
    bs, ue = _street_devices(len(pts), rng, x_ue=(0.0,))
    res = Mapper()(RadioCloud(pts, bs_position=bs, ue_position=ue))
    r = res.discard_reason
    assert r.dtype == np.int8 and r.shape == (len(pts),)
    assert np.array_equal(r == 0, res.kept)
    # the ghosts: behind the wall's front envelope, or a ghost element of their own hidden behind the wall
    assert set(r[300:500]) <= {DISCARD_REASONS.index(k) for k in ("behind_surface", "ghost_element", "occluded")}
    assert (r[300:500] == DISCARD_REASONS.index("behind_surface")).any()
    assert (r[500:] == DISCARD_REASONS.index("noise")).mean() > 0.8
    counts = res.summary()["n_by_discard_reason"]
    assert sum(counts.values()) == len(pts) and counts["kept"] == int(res.kept.sum())
    res.save(tmp_path / "m")
    saved = RadioCloud.load(tmp_path / "m" / "cloud.ply")
    assert np.array_equal(saved.attr("discard_reason")[:, 0], r.astype(np.int64))
    hulls = Mapper(MapConfig(method="hulls"))(RadioCloud(pts, bs_position=bs, ue_position=ue))
    assert set(np.unique(hulls.discard_reason)) <= {0, 1, 7}
    assert np.array_equal(hulls.discard_reason == 0, hulls.kept)


def test_empty_cloud_reasons():
    res = Mapper()(RadioCloud(np.zeros((0, 3))))
    assert res.discard_reason.shape == (0,)
    assert res.summary()["n_by_discard_reason"]["kept"] == 0


def test_established_fraction_validated():
    with pytest.raises(ValueError, match="established_fraction"):
        MapConfig(established_fraction=1.5)


def test_front_layer_of_a_wall_is_no_second_surface():
    """Twelve IPs 0.8 m in front of a wall, spread enough to make their own element (a link's estimates placed off
    the wall), are a front layer: they leave the map (reason front_layer), the wall stays whole. The same patch
    3 m in front of the wall (deeper than ``front_layer_depth_m``) is a surface of its own and stays."""
    rng = np.random.default_rng(24)
    wall = _wall_x(-10.0, -25, 25, 0.5, 12.0, 600, rng)
    for x, layer in ((-9.2, True), (-7.0, False)):
        patch = _wall_x(x, -3, 3, 6.0, 10.0, 12, rng, noise=0.02)
        pts = np.concatenate([wall, patch])
        bs, ue = _street_devices(len(pts), rng, x_ue=(0.0,))
        res = Mapper()(RadioCloud(pts, bs_position=bs, ue_position=ue, bs=np.zeros(len(pts), dtype=np.int64),
                                  ue=np.arange(len(pts)) % 50))
        assert res.kept[:600].mean() > 0.97
        if layer:
            assert not res.kept[600:].any()
            assert (res.discard_reason[600:] == DISCARD_REASONS.index("front_layer")).mean() > 0.9
        else:
            assert res.kept[600:].mean() > 0.9
    off = Mapper(MapConfig(front_layer_depth_m=None))(RadioCloud(np.concatenate([wall, _wall_x(-9.2, -3, 3, 6, 10, 12,
                                                                                                  rng)]),
                                                                 bs_position=np.tile([0.0, 0, 15], (612, 1)),
                                                                 ue_position=_street_devices(612, rng, x_ue=(0.0,))[1]))
    assert off.kept[600:].mean() > 0.9  # without the rule the patch is an element of its own


def test_element_of_one_link_is_not_in_the_map():
    """All IPs of one link share its UE fix: with the fix 13 m off they are moved together and can be coplanar.
    An element seen by one link only is no element (reason one_link) and hides nothing; two links suffice."""
    rng = np.random.default_rng(25)
    wall = _wall_x(-10.0, -25, 25, 0.5, 12.0, 600, rng)
    junk = _wall_x(-4.0, -3, 3, 3.0, 8.0, 15, rng)  # a patch in the street in front of the wall
    pts = np.concatenate([wall, junk])
    bs, ue = _street_devices(len(pts), rng, x_ue=(0.0,))
    link_ue = np.r_[np.arange(600) % 40, np.full(15, 99)]
    cloud = RadioCloud(pts, bs_position=bs, ue_position=ue, bs=np.zeros(len(pts), dtype=np.int64), ue=link_ue)
    res = Mapper()(cloud)
    assert not res.kept[600:].any()
    assert (res.discard_reason[600:] == DISCARD_REASONS.index("one_link")).all()
    assert res.kept[:600].mean() > 0.97
    two = RadioCloud(pts, bs_position=bs, ue_position=ue, bs=np.zeros(len(pts), dtype=np.int64),
                     ue=np.r_[link_ue[:600], np.arange(15) % 2 + 98])
    assert Mapper()(two).kept[600:].mean() > 0.9
    assert Mapper(MapConfig(min_links=1))(cloud).kept[600:].mean() > 0.9
    with pytest.raises(ValueError, match="min_links"):
        MapConfig(min_links=0)


def test_estimated_surface_truth_hand_labelled():
    """The geometric definition for estimates: a merge of two neighbouring tiles (unmatched, on the wall between
    them) is a true surface point; a matched single bounce 1.5 m off the wall is not; a double bounce on the
    wall is not; an unmatched IP on the wall far from its link's single bounces, or of a link without any, is not."""
    from radiomap.metrics.elements import estimated_surface_truth, surface_point_scores

    wall = (np.array([[10.0, -50, 0], [10.0, 50, 0], [10.0, 50, 30], [10.0, -50, 30]]), np.array([[0, 1, 2], [0, 2, 3]]))
    true_pts = np.array([[10.0, 0, 5], [10.0, 2, 5], [np.nan, np.nan, np.nan]])
    true_link = np.array([[0, 0], [0, 0], [0, 0]])
    pts = np.array([[10.0, 1, 5], [11.5, 0, 5], [10.0, 0.5, 5], [10.0, 20, 5], [10.0, 1, 5], [10.1, 0, 5]])
    order = np.array([-2, 1, 2, -2, -2, 1])
    link = np.array([[0, 0], [0, 0], [0, 0], [0, 0], [0, 1], [0, 0]])
    t = estimated_surface_truth(pts, order, link, true_pts, true_link, [wall, None])
    assert t.tolist() == [True, False, False, False, False, True]
    # tolerances: 1.6 m to the surface takes the mislocated single bounce in
    assert estimated_surface_truth(pts, order, link, true_pts, true_link, [wall], surface_tol_m=1.6)[1]
    kept = np.array([1, 0, 0, 0, 0, 1], dtype=bool)  # the merge and the well-placed single bounce
    old = surface_point_scores(kept, order)
    new = surface_point_scores(kept, order, truth=t)
    assert old["precision"] == pytest.approx(1 / 2) and old["recall"] == pytest.approx(1 / 2)
    assert new["precision"] == pytest.approx(1.0) and new["recall"] == pytest.approx(1.0)
    assert new["n_true"] == 2 and new["n_kept_true"] == 2
    assert not estimated_surface_truth(np.zeros((0, 3)), np.zeros(0, int), np.zeros((0, 2), int), true_pts, true_link,
                                       [wall]).any()
    with pytest.raises(ValueError, match="one row per IP"):
        estimated_surface_truth(pts, order[:2], link, true_pts, true_link, [wall])


def test_front_layer_needs_a_much_larger_surface():
    """A true wall strip in front of an established ghost layer not much larger than it (true paths + noise,
    t_junction with the ground, run 11: 17 wall IPs 1.1 m in front of 41 ghosts) is not a front layer; a patch
    of 8 IPs in front of a 300-IP wall is."""
    from radiomap.mapping.ghosts import front_layers
    from radiomap.mapping.planes import make_element

    rng = np.random.default_rng(26)
    x = np.array([1.0, 0, 0])

    def case(n_front, n_back):
        front = _wall_x(-10.0, -5, 5, 6, 9, n_front, rng)
        back = _wall_x(-11.1, -20, 20, 3, 9, n_back, rng)
        pts = np.concatenate([front, back])
        n = len(pts)
        els = [make_element(pts, np.arange(n_front), x, -10.0, "facade"),
               make_element(pts, np.arange(n_front, n), x, -11.1, "facade")]
        el = np.r_[np.zeros(n_front, int), np.ones(n_back, int)]
        dev = _street_devices(n, rng, x_ue=(0.0,))
        return front_layers(pts, els, el, np.ones(n, bool), dev, np.array([True, True]))

    assert case(17, 41).tolist() == [False, False]
    assert case(8, 300).tolist() == [True, False]


def _naive_link_residuals(pts, el, members, link, normals, offsets, k, floor, min_ips):
    """Reference: loops over elements and (element, link) groups."""
    out = np.zeros(len(el), dtype=bool)
    for e in set(el[members & (el >= 0)].tolist()):
        m = np.flatnonzero(members & (el == e))
        r = pts[m] @ normals[e] - offsets[e]
        dev = np.abs(r - np.median(r))
        gate = max(k * 1.4826 * np.median(dev), floor)
        for j, i in enumerate(m):
            same = np.sum((link[m] == link[i]).all(axis=1))
            out[i] = same >= min_ips and dev[j] > gate
    return out


def test_link_residual_outliers_against_a_naive_reference():
    """Per element its median residual and 1.4826 MAD; only (element, link) groups of >= min_link_ips IPs are
    judged. Hand cases: an IP 0.8 m off a 0.1 m-spread element among 5 of its link is flagged, the same offset as
    a link's single IP is not; on a 1 cm-spread element an IP 0.2 m off stays (the 0.4 m floor). Random cases
    agree with the loop reference."""
    from radiomap.mapping.ghosts import link_residual_outliers

    rng = np.random.default_rng(30)
    normals = np.array([[1.0, 0, 0], [0, 1.0, 0]])
    offsets = np.array([0.0, 5.0])
    # element 0 (x = 0, spread 0.1 m): link (0, 1) five IPs, the last 0.8 m off; link (0, 2) one IP 0.8 m off
    r0 = np.r_[rng.normal(0, 0.1, 40), 0.8, 0.8]
    lk0 = np.r_[[[0, k % 8 + 10] for k in range(36)], [[0, 1]] * 5, [[0, 2]]]
    p0 = np.column_stack([r0, rng.uniform(-10, 10, 42), rng.uniform(0, 10, 42)])
    # element 1 (y = 5, spread 1 cm): link (1, 3) four IPs, one 0.2 m off
    r1 = np.r_[rng.normal(0, 0.01, 20), 0.2]
    lk1 = np.r_[[[1, k % 5 + 20] for k in range(17)], [[1, 3]] * 4]
    p1 = np.column_stack([rng.uniform(-10, 10, 21), 5.0 + r1, rng.uniform(0, 10, 21)])
    pts = np.concatenate([p0, p1])
    el = np.r_[np.zeros(42, dtype=np.int64), np.ones(21, dtype=np.int64)]
    link = np.concatenate([lk0, lk1]).astype(np.int64)
    members = np.ones(len(pts), dtype=bool)
    got = link_residual_outliers(pts, el, members, link, normals, offsets, 2.5, 0.4, 3)
    assert got[40] and not got[41]
    assert not got[42:].any()
    assert got.sum() == 1
    np.testing.assert_array_equal(got, _naive_link_residuals(pts, el, members, link, normals, offsets, 2.5, 0.4, 3))
    for seed in range(5):  # random elements, links and members against the reference
        g = np.random.default_rng(seed)
        n = 300
        e = g.integers(-1, 4, n)
        nv = g.normal(size=(4, 3))
        nv /= np.linalg.norm(nv, axis=1, keepdims=True)
        off = g.normal(size=4)
        p = g.normal(0, 3, (n, 3))
        lk = np.column_stack([g.integers(0, 2, n), g.integers(0, 6, n)])
        mem = g.random(n) < 0.8
        for k, fl, mi in ((2.5, 0.4, 3), (1.0, 0.0, 1), (3.0, 1.0, 5)):
            np.testing.assert_array_equal(link_residual_outliers(p, e, mem, lk, nv, off, k, fl, mi),
                                          _naive_link_residuals(p, e, mem, lk, nv, off, k, fl, mi))
    assert not link_residual_outliers(np.zeros((0, 3)), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=bool),
                                      np.zeros((0, 2), dtype=np.int64), normals, offsets).any()


def test_link_residual_in_the_map():
    """A wall sampled 15 times by each of 40 links (diffuse tiles), 0.05 m noise: 12 IPs of those links 0.45 m in
    front (inside the 0.5 m RANSAC band) are discarded as link_residual with a 0.3 m floor; the same 12 IPs as the
    only IP of their links on the wall (specular bounces) are kept; the default floor (the 0.5 m RANSAC
    tolerance) and residual_sigma=None keep them all."""
    rng = np.random.default_rng(31)
    wall = _wall_x(-10.0, -25, 25, 0.5, 12.0, 600, rng, noise=0.05)
    off = _wall_x(-9.55, -20, 20, 2.0, 10.0, 12, rng, noise=0.0)
    pts = np.concatenate([wall, off])
    bs, ue = _street_devices(len(pts), rng, x_ue=(0.0,))
    ue_id = np.r_[np.arange(600) % 40, np.arange(12)]
    cloud = RadioCloud(pts, bs_position=bs, ue_position=ue, bs=np.zeros(len(pts), dtype=np.int64), ue=ue_id)
    cfg = MapConfig(residual_floor_m=0.3)
    res = Mapper(cfg)(cloud)
    assert (res.discard_reason[600:] == DISCARD_REASONS.index("link_residual")).all()
    assert res.kept[:600].mean() > 0.99
    single = RadioCloud(pts, bs_position=bs, ue_position=ue, bs=np.zeros(len(pts), dtype=np.int64),
                        ue=np.r_[ue_id[:600], np.arange(12) + 100])
    assert Mapper(cfg)(single).kept[600:].all()
    assert Mapper()(cloud).kept[600:].all()
    assert Mapper(MapConfig(residual_sigma=None, residual_floor_m=0.3))(cloud).kept[600:].all()
    with pytest.raises(ValueError, match="residual_sigma"):
        MapConfig(residual_sigma=0.0)
    with pytest.raises(ValueError, match="residual_min_link_ips"):
        MapConfig(residual_min_link_ips=0)


def _ground(x0, x1, y0, y1, n, rng, z=0.0, noise=0.02):
    return np.column_stack([rng.uniform(x0, x1, n), rng.uniform(y0, y1, n), z + rng.normal(0, noise, n)])


def test_front_layer_ips_on_the_surface_plane_join_it():
    """A layer of 40 IPs 0.3-1.0 m above a 600-IP ground (estimates placed off it): its IPs within the 0.5 m RANSAC
    tolerance of the ground plane are ground points, in the ground element (kept, kind ground; here the plane search
    already gives them to it, :func:`adopt_onto` is tested on its own below); those above it are discarded
    (front_layer). In the estimated diffuse reproduction of t_junction the front-layer rule discarded 5-23 true
    ground IPs per run before."""
    from radiomap.mapping.planes import KIND_CODES

    rng = np.random.default_rng(40)
    ground = _ground(-20, 20, -4, 4, 600, rng)
    lz = np.r_[np.linspace(0.3, 0.45, 12), np.linspace(0.65, 1.0, 28)]
    layer = np.column_stack([rng.uniform(-4, 4, 40), rng.uniform(-3, 3, 40), lz])
    wall = _wall_x(-10.0, -25, 25, 1.0, 12.0, 300, rng)
    pts = np.concatenate([ground, layer, wall])
    bs, ue = _street_devices(len(pts), rng, x_ue=(0.0,))
    cloud = RadioCloud(pts, bs_position=bs, ue_position=ue, bs=np.zeros(len(pts), dtype=np.int64),
                       ue=np.arange(len(pts)) % 60)
    res = Mapper()(cloud)
    low, high = slice(600, 612), slice(612, 640)
    assert res.kept[:600].mean() > 0.97
    assert res.kept[low].all() and (res.element_kinds[low] == KIND_CODES["ground"]).all()
    assert len(set(res.element_labels[low].tolist()) | set(res.element_labels[:600][res.kept[:600]].tolist())) == 1
    assert not res.kept[high].any()  # front_layer, or behind the ground's front envelope (refitted with the layer)
    assert (res.discard_reason[high] == DISCARD_REASONS.index("front_layer")).mean() > 0.8


def test_front_layer_of_against_the_loop_it_replaced():
    """front_layer_of (grouped medians, IPs sorted by element once) agrees with the per-element loop reference
    on random parallel layers, and returns the largest qualifying surface."""
    from radiomap.mapping.ghosts import front_layer_of, front_layers
    from radiomap.mapping.planes import make_element

    def reference(pts, els, el, dev, est, depth=1.5, margin=1.5):
        ne = len(els)
        out = np.full(ne, -1)
        size = np.bincount(el[el >= 0], minlength=ne)
        for a in range(ne):
            best = -1
            for b in range(ne):
                ea, eb = els[a], els[b]
                if a == b or ea.kind != eb.kind or not est[b] or size[b] < 4 * size[a] or size[a] == 0:
                    continue
                if abs(ea.normal @ eb.normal) < np.cos(np.deg2rad(10)):
                    continue
                mb = el == b
                side = 1.0 if np.median(np.r_[dev[0][mb] @ eb.normal, dev[1][mb] @ eb.normal] - eb.offset) >= 0 else -1.0
                q = pts[el == a]
                t = side * (q @ eb.normal - eb.offset)
                if not 0 < np.median(t) <= depth:
                    continue
                uv = (q - eb.center) @ eb.axes.T
                u0, u1, v0, v1 = eb.extent
                ins = (uv[:, 0] >= u0 - margin) & (uv[:, 0] <= u1 + margin) & (uv[:, 1] >= v0 - margin) & \
                      (uv[:, 1] <= v1 + margin)
                if ins.mean() >= 0.5 and (best < 0 or size[b] > size[best]):
                    best = b
            out[a] = best
        return out

    x = np.array([1.0, 0, 0])
    for seed in range(6):
        rng = np.random.default_rng(100 + seed)
        xs = np.r_[-10.0, -10.0 + rng.uniform(0.2, 2.0, 3), -11.0]
        ns = np.r_[300, rng.integers(5, 40, 3), 120]
        parts = [_wall_x(xx, -10, 10, 2, 9, nn, rng) for xx, nn in zip(xs, ns)]
        pts = np.concatenate(parts)
        el = np.repeat(np.arange(len(parts)), ns)
        els = [make_element(pts, np.flatnonzero(el == k), x, xs[k], "facade") for k in range(len(parts))]
        dev = _street_devices(len(pts), rng, x_ue=(0.0,))
        est = rng.random(len(parts)) < 0.8
        est[0] = True
        got = front_layer_of(pts, els, el, np.ones(len(pts), bool), dev, est)
        np.testing.assert_array_equal(got, reference(pts, els, el, dev, est))
        np.testing.assert_array_equal(front_layers(pts, els, el, np.ones(len(pts), bool), dev, est), got >= 0)


def test_sparse_ground_bounces_in_a_cluster_form_one_ground_element():
    """One DBSCAN cluster: a wall and ground bounces in groups of 3, 4.5 m apart (specular ground bounces are metres
    apart). At the 3 m connectivity radius every ground piece is smaller than min_points and no element takes them;
    a ground plane below every device of its IPs is linked at ``ground_eps_m`` (6 m) into one ground element. A
    horizontal plane *above* the devices is not (it is no ground)."""
    from radiomap.mapping.planes import segment_elements

    rng = np.random.default_rng(41)
    wall = _wall_x(-10.0, -25, 25, 0.5, 12.0, 300, rng)
    cx = np.arange(-8.0, 30.0, 4.5)
    grp = np.concatenate([np.column_stack([np.full(3, c) + rng.uniform(-0.4, 0.4, 3), rng.uniform(-1, 1, 3),
                                           rng.normal(0, 0.05, 3)]) for c in cx])
    for z, devz, linked in ((0.0, 1.5, True), (20.0, 1.5, False)):
        g = grp + [0.0, 0.0, z]
        pts = np.concatenate([wall, g])
        bs, ue = _street_devices(len(pts), rng, x_ue=(0.0,))
        ue[:, 2] = devz
        lab = np.zeros(len(pts), dtype=np.int64)
        els, el = segment_elements(pts, lab, bs_position=bs, ue_position=ue)
        assert (el[300:] < 0).all()
        els, el = segment_elements(pts, lab, bs_position=bs, ue_position=ue, ground_eps_m=6.0)
        if linked:
            assert (el[300:] >= 0).all() and len(set(el[300:].tolist())) == 1 and els[el[300]].kind == "ground"
        else:
            assert (el[300:] < 0).all()
        assert (el[:300] >= 0).mean() > 0.95


def test_ground_only_ransac_finds_a_line_of_ground_bounces():
    """DBSCAN noise: a line of 20 ground bounces along a street (collinear, 4 m apart) among 60 points on a tilted
    plane of ghosts. The free plane search takes the tilted plane first; the ground-only search (horizontal
    triplet planes and horizontal planes through random points: a line's triplets span no plane) finds the
    ground (level, at the line's mean height), and in the map the line becomes a ground element (kept)."""
    from radiomap.mapping.planes import KIND_CODES, ransac_plane

    rng = np.random.default_rng(42)
    line = np.column_stack([np.linspace(-40, 36, 20), np.full(20, -2.0), rng.normal(0, 0.05, 20)])
    uv = rng.uniform(-15, 15, (60, 2))
    tilt = np.column_stack([uv[:, 0] * np.cos(0.6), 30.0 + uv[:, 1], 12.0 + uv[:, 0] * np.sin(0.6)])
    pts = np.concatenate([line, tilt])
    n, d, inl = ransac_plane(pts, 0.5, np.random.default_rng(0), 256)
    assert abs(n[2]) < np.cos(np.deg2rad(15)) and not inl[:20].all()
    n, d, inl = ransac_plane(pts, 0.5, np.random.default_rng(0), 256, horizontal=True)
    assert n.tolist() == [0.0, 0.0, 1.0] and abs(d - np.median(line[:, 2])) < 0.05 and inl[:20].all()
    bs, ue = _street_devices(len(pts), rng, x_ue=(0.0,))
    res = Mapper()(RadioCloud(pts, bs_position=bs, ue_position=ue, bs=np.zeros(len(pts), dtype=np.int64),
                              ue=np.arange(len(pts)) % 20))
    assert res.kept[:20].all() and (res.element_kinds[:20] == KIND_CODES["ground"]).all()


def test_ground_only_ransac_on_an_exact_line_is_horizontal():
    """Regression (review): exactly collinear ground bounces (every triplet degenerate) gave the PCA plane of the
    line, normal (0, 1, 0) for a line along x, before the horizontal search ran."""
    from radiomap.mapping.planes import ransac_plane

    x = np.linspace(-40, 36, 20)
    for line in (np.column_stack([x, np.full(20, -2.0), np.zeros(20)]), np.column_stack([x, 0.5 * x, np.full(20, 0.3)])):
        n, d, inl = ransac_plane(line, 0.5, np.random.default_rng(0), 256, horizontal=True)
        assert n.tolist() == [0.0, 0.0, 1.0] and abs(d - line[0, 2]) < 1e-12 and inl.all()
        n, d, inl = ransac_plane(line, 0.5, np.random.default_rng(0), 256)  # the free search: a plane through it
        assert inl.all() and np.isclose(np.linalg.norm(n), 1.0)  # (which one is LAPACK's choice in a 2D null space)


def _naive_undetermined(pts, els, el, members, tol):
    out = np.zeros(len(els), dtype=bool)
    for k, e in enumerate(els):
        m = members & (el == k)
        if e is None or e.kind != "other" or not m.any():
            continue
        uv = (pts[m] - e.center) @ e.axes.T
        c = np.cov(uv.T, bias=True) if m.sum() > 1 else np.zeros((2, 2))
        out[k] = np.sqrt(max(np.linalg.eigvalsh(c)[0], 0.0)) < tol
    return out


def test_undetermined_tilt_hand_cases_and_reference():
    """A compact column of IPs (0.3 m across) and a line of IPs, each fitted by a 45-degree plane, are of undetermined
    tilt; a 6 m x 6 m patch of a 30-degree roof is not; a facade line is never flagged (its kind fixes the plane).
    Random elements agree with an eigen-decomposition per element."""
    from radiomap.mapping.planes import make_element, undetermined_tilt

    rng = np.random.default_rng(43)
    n45 = np.array([np.sqrt(0.5), 0.0, np.sqrt(0.5)])
    col = np.column_stack([rng.normal(0, 0.15, 8), rng.normal(0, 0.15, 8), 17.0 + np.linspace(0, 2, 8) * 0.2])
    line = np.column_stack([np.linspace(-9, 9, 10), np.zeros(10), np.zeros(10)])
    a, b = rng.uniform(-3, 3, (2, 40))
    roof = np.column_stack([a * np.cos(np.pi / 6), b, 10 + a * np.sin(np.pi / 6)])
    nroof = np.array([-np.sin(np.pi / 6), 0.0, np.cos(np.pi / 6)])
    fline = np.column_stack([np.full(10, -10.0), np.linspace(-9, 9, 10), np.full(10, 3.0)])
    parts = [col, line, roof, fline]
    pts = np.concatenate(parts)
    el = np.repeat(np.arange(4), [len(p) for p in parts])
    els = [make_element(pts, np.flatnonzero(el == 0), n45, float(n45 @ col.mean(0)), "other"),
           make_element(pts, np.flatnonzero(el == 1), n45, 0.0, "other"),
           make_element(pts, np.flatnonzero(el == 2), nroof, float(nroof @ roof.mean(0)), "other"),
           make_element(pts, np.flatnonzero(el == 3), np.array([1.0, 0, 0]), -10.0, "facade")]
    got = undetermined_tilt(pts, els, el, np.ones(len(pts), bool), 0.5)
    assert got.tolist() == [True, True, False, False]
    np.testing.assert_array_equal(got, _naive_undetermined(pts, els, el, np.ones(len(pts), bool), 0.5))
    for seed in range(5):
        g = np.random.default_rng(seed)
        p = g.normal(0, g.uniform(0.1, 2.0), (200, 3))
        e = g.integers(-1, 5, 200)
        mem = g.random(200) < 0.8
        nv = g.normal(size=(5, 3))
        nv /= np.linalg.norm(nv, axis=1, keepdims=True)
        es = [make_element(p, np.flatnonzero(e == k), nv[k], 0.0, "other" if k % 4 else "ground") if (e == k).any()
              else None for k in range(5)]
        for tol in (0.3, 1.0):
            np.testing.assert_array_equal(undetermined_tilt(p, es, e, mem, tol), _naive_undetermined(p, es, e, mem, tol))
    assert not undetermined_tilt(np.zeros((0, 3)), [], np.zeros(0, dtype=np.int64), np.zeros(0, bool), 0.5).any()


def test_column_above_a_bs_is_no_map_element():
    """Regression (estimated diffuse reproduction of t_junction, 1.5 elements per run spanning the street): 4-9
    unmatched estimates of several links with a departure at the zenith put IPs in a column 2-4 m straight above the
    BS; RANSAC fits them a 30-60 degree plane (kind other), which no surface supports. Its tilt is undetermined:
    the column leaves the map (reason undetermined_tilt) and the wall stays whole."""
    from radiomap.mapping.planes import KIND_CODES

    rng = np.random.default_rng(44)
    wall = _wall_x(-10.0, -25, 25, 0.5, 12.0, 500, rng)
    col = np.column_stack([rng.normal(0, 0.25, 9), rng.normal(0, 0.25, 9), 15.0 + rng.uniform(1.8, 3.8, 9)])
    pts = np.concatenate([wall, col])
    bs, ue = _street_devices(len(pts), rng, x_ue=(6.0,))
    cloud = RadioCloud(pts, bs_position=bs, ue_position=ue, bs=np.zeros(len(pts), dtype=np.int64),
                       ue=np.arange(len(pts)) % 6)
    res = Mapper(MapConfig(min_points=4))(cloud)
    assert not res.kept[500:].any()
    assert res.kept[:500].mean() > 0.97
    assert (res.element_kinds[res.kept] != KIND_CODES["other"]).all()


def test_wall_foot_ips_nearer_the_ground_go_to_it():
    """At a wall's foot the facade's 0.5 m RANSAC band reaches into the street: IPs 0.1 m above the ground and 0.4 m
    in front of the wall go to the ground element (nearer plane), IPs 0.1 m in front of the wall at 0.4 m height
    stay on the wall."""
    from radiomap.mapping.planes import KIND_CODES

    rng = np.random.default_rng(45)
    wall = _wall_x(-10.0, -25, 25, 0.0, 12.0, 600, rng)
    ground = _ground(-9.5, 20, -25, 25, 500, rng)
    foot_g = np.column_stack([np.full(10, -9.6), np.linspace(-20, 20, 10), np.full(10, 0.1)])
    foot_w = np.column_stack([np.full(10, -9.9), np.linspace(-19, 21, 10), np.full(10, 0.4)])
    pts = np.concatenate([wall, ground, foot_g, foot_w])
    bs, ue = _street_devices(len(pts), rng, x_ue=(0.0,))
    res = Mapper()(RadioCloud(pts, bs_position=bs, ue_position=ue, bs=np.zeros(len(pts), dtype=np.int64),
                              ue=np.arange(len(pts)) % 50))
    k = res.element_kinds
    assert res.kept[1100:].all()
    assert (k[1100:1110] == KIND_CODES["ground"]).all() and (k[1110:1120] == KIND_CODES["facade"]).all()


def test_row_keys_match_unique_rows():
    from radiomap.mapping.ghosts import row_keys

    rng = np.random.default_rng(46)
    r = rng.integers(0, [3, 50, 7], (500, 3))
    _, a = np.unique(r, axis=0, return_inverse=True)
    _, b = np.unique(row_keys(r), return_inverse=True)
    np.testing.assert_array_equal(a.reshape(-1), b.reshape(-1))
    assert row_keys(np.zeros((0, 2), dtype=np.int64)).shape == (0,)
    with pytest.raises(ValueError, match=">= 0"):
        row_keys(np.array([[-1, 2]]))
    with pytest.raises(ValueError, match="int64"):
        row_keys(np.array([[2 ** 40, 2 ** 40]]))


def test_below_ground_judges_against_the_local_ground():
    """A ground element fitted 0.8 degrees off level over x in [0, 30] (its plane 1 m above the street at x = -60):
    true ground IPs of another ground element at x = -60, z = -0.3 lie 1.3 m below the plane yet on the local ground
    (the nearest ground IPs' median height), and are not flagged; mirror-image ghosts 3 m below the street there
    are. Against the plane alone (``k_local=0``) both are flagged."""
    from radiomap.mapping.ghosts import below_ground
    from radiomap.mapping.planes import make_element

    rng = np.random.default_rng(47)
    t = np.deg2rad(0.8)
    nrm = np.array([np.sin(t), 0.0, np.cos(t)])
    main = _ground(0, 30, -5, 5, 300, rng)
    far = _ground(-65, -55, -5, 5, 40, rng, z=-0.3, noise=0.05)
    ghost = _ground(-65, -55, -5, 5, 10, rng, z=-3.0, noise=0.05)
    pts = np.concatenate([main, far, ghost])
    g = make_element(pts, np.arange(300), nrm, float(nrm @ [15.0, 0.0, 0.0]), "ground")
    dev = _street_devices(len(pts), rng, x_ue=(0.0,))
    local = np.arange(340)
    got = below_ground(pts, dev, g, 0.3, local_indices=local)
    assert not got[:340].any() and got[340:].all()
    plane = below_ground(pts, dev, g, 0.3, k_local=0)
    assert plane[300:].all()


def _e8_cloud(noise_m, seed=0):
    """Two walls at x = -45 and 40 seen by one BS (0, 100, 1.5) from a straight UE track x = 0, y 50 -> 10, all at
    1.5 m: the specular points form two lines at the devices' height."""
    yu = np.linspace(50, 10, 40)
    pts = np.array([[x, (y + 100) / 2, 1.5] for x in (-45.0, 40.0) for y in yu])
    pts = pts + np.random.default_rng(seed).normal(0, noise_m, pts.shape)
    n = len(pts)
    return RadioCloud(pts, bs_position=np.tile([0.0, 100.0, 1.5], (n, 1)),
                      ue_position=np.column_stack([np.zeros(n), np.tile(yu, 2), np.full(n, 1.5)]),
                      bs=np.zeros(n, dtype=np.int64), ue=np.tile(np.arange(40), 2))


def test_line_of_wall_ips_at_the_devices_height_keeps_its_wall():
    """Regression (review): a single BS and a straight trajectory at one height put each wall's specular points on a
    line; with 1 cm of noise RANSAC fits them a tilted plane (kind other), whose tilt they do not determine. The
    vertical plane through the line serves every link (the horizontal one passes the devices), so each wall stays a
    facade: 80 of 80 kept (0 before, all undetermined_tilt)."""
    from radiomap.mapping.planes import KIND_CODES

    res = Mapper()(_e8_cloud(0.01))
    assert res.kept.all()
    assert (res.element_kinds == KIND_CODES["facade"]).all()
    for x in (-45.0, 40.0):
        e = [f for f in res.elements if f is not None and abs(f.center[0] - x) < 1.0]
        assert len(e) == 1 and abs(abs(e[0].normal[0]) - 1.0) < 1e-3 and e[0].normal[2] == 0 and abs(abs(e[0].offset) - abs(x)) < 0.05


def test_noisy_2d_two_walls_are_kept():
    """A 2D cloud (every IP and device at z = 1.5 m up to 1 cm): two walls at x = -10 and 10 with 5 cm of noise
    across, one BS, UEs along the street. Every wall IP is kept on a vertical facade element."""
    from radiomap.mapping.planes import KIND_CODES

    rng = np.random.default_rng(48)
    n = 200
    side = np.where(np.arange(n) < n // 2, -10.0, 10.0)
    pts = np.column_stack([side + rng.normal(0, 0.05, n), rng.uniform(-30, 30, n), 1.5 + rng.normal(0, 0.01, n)])
    bs = np.tile([0.0, 0.0, 1.5], (n, 1))
    ue = np.column_stack([rng.uniform(-2, 2, n), rng.uniform(-30, 30, n), np.full(n, 1.5)])
    res = Mapper()(RadioCloud(pts, bs_position=bs, ue_position=ue, bs=np.zeros(n, dtype=np.int64),
                              ue=np.arange(n) % 25))
    assert res.kept.mean() > 0.97
    assert (res.element_kinds[res.kept] == KIND_CODES["facade"]).all()


def test_resolve_tilt_hand_cases():
    """A line at the devices' height becomes its vertical plane; a line of ground bounces below the devices along
    a street (vertical plane through the devices) becomes the horizontal one; a column above a BS is dropped; without
    devices the inlier test alone decides."""
    from radiomap.mapping.planes import make_element, resolve_tilt

    n45 = np.array([np.sqrt(0.5), 0.0, np.sqrt(0.5)])
    wall = np.column_stack([np.full(10, -10.0), np.linspace(-9, 9, 10), np.full(10, 1.5)])
    gline = np.column_stack([np.zeros(10), np.linspace(-9, 9, 10), np.zeros(10)])
    col = np.column_stack([np.full(8, 0.1), np.zeros(8), 17.0 + np.linspace(0, 2, 8)])
    pts = np.concatenate([wall, gline, col])
    el = np.repeat(np.arange(3), [10, 10, 8])
    els = [make_element(pts, np.flatnonzero(el == k), n45, float(n45 @ pts[el == k].mean(0)), "other") for k in range(3)]
    bs = np.tile([0.0, 20.0, 15.0], (len(pts), 1))
    bs[:10, 2] = 1.5
    ue = np.column_stack([np.zeros(len(pts)), np.linspace(-20, 20, len(pts)), np.full(len(pts), 1.5)])
    drop, refit = resolve_tilt(pts, els, el, np.ones(len(pts), bool), 0.5, bs, ue)
    assert drop.tolist() == [False, False, True]
    assert refit[0][2] == "facade" and np.allclose(np.abs(refit[0][0]), [1, 0, 0]) and np.isclose(abs(refit[0][1]), 10)
    assert refit[1][2] == "ground" and np.allclose(refit[1][0], [0, 0, 1]) and abs(refit[1][1]) < 1e-12
    assert set(refit) == {0, 1}
    drop, refit = resolve_tilt(pts, els, el, np.ones(len(pts), bool), 0.5)
    assert drop.tolist() == [False, False, True] and set(refit) == {0, 1}
    d0, r0 = resolve_tilt(np.zeros((0, 3)), [], np.zeros(0, dtype=np.int64), np.zeros(0, bool), 0.5)
    assert d0.shape == (0,) and r0 == {}


def test_ghost_layer_under_the_ground_is_below_ground_in_the_map():
    """Regression (review): a dense mirror-image layer of 30 IPs 3 m under a 600-IP ground made its own ground element,
    and the local below-ground reference (the median of the 16 nearest ground IPs) was that layer itself, so none of
    it was flagged (ghost_element, or kept without the trust rule). The ground is opaque: a layer with ground IPs
    right above it is left out of the reference, and all 30 are below_ground; the ground stays."""
    rng = np.random.default_rng(3)
    ground = _ground(-9, 20, -25, 25, 600, rng)
    ghost = _ground(-2, 2, -1, 1, 30, rng, z=-3.0, noise=0.05)
    wall = _wall_x(-10.0, -25, 25, 0.5, 12.0, 300, rng)
    pts = np.concatenate([ground, ghost, wall])
    bs, ue = _street_devices(len(pts), rng, x_ue=(0.0,))
    cloud = RadioCloud(pts, bs_position=bs, ue_position=ue, bs=np.zeros(len(pts), dtype=np.int64),
                       ue=np.arange(len(pts)) % 60)
    for cfg in (MapConfig(), MapConfig(trust_fraction=None)):
        res = Mapper(cfg)(cloud)
        assert (res.discard_reason[600:630] == DISCARD_REASONS.index("below_ground")).all()
        assert res.kept[:600].mean() > 0.97


def test_uncovered_ground_leaves_out_layers_under_the_ground():
    """A layer 3 m under the main ground is covered (left out); a true piece 1.3 m under a plane fitted off level,
    with no ground above it, and a piece at the plane's height stay; no groups give none."""
    from radiomap.mapping.ghosts import uncovered_ground
    from radiomap.mapping.planes import make_element

    rng = np.random.default_rng(49)
    main = _ground(0, 30, -5, 5, 300, rng)
    under = _ground(10, 14, -2, 2, 40, rng, z=-3.0)
    far = _ground(-65, -55, -5, 5, 40, rng, z=-1.3)
    side = _ground(31, 40, -5, 5, 40, rng)
    pts = np.concatenate([main, under, far, side])
    groups = [np.arange(300), np.arange(300, 340), np.arange(340, 380), np.arange(380, 420)]
    g = make_element(pts, groups[0], np.array([0.0, 0, 1]), 0.0, "ground")
    got = uncovered_ground(pts, groups, 0, g, 0.3, 6.0)
    np.testing.assert_array_equal(got, np.r_[groups[0], groups[2], groups[3]])
    assert uncovered_ground(pts, [], 0, g, 0.3, 6.0).shape == (0,)


def test_adopt_onto_hand_cases():
    """adopt_onto picks the front layer's IPs that the surface's plane holds and serves: within the tolerance of the
    plane, with BS and UE on one side and clear of it; IPs farther off, or whose UE is across the plane or on it,
    stay. IPs of an element without a surface map through ``target`` to their own layer's surface only."""
    from radiomap.mapping.ghosts import adopt_onto
    from radiomap.mapping.planes import make_element

    z = np.array([0.2, 0.45, 0.7, 0.3, 0.3, -0.4, 0.1])
    pts = np.concatenate([_ground(-10, 10, -10, 10, 50, np.random.default_rng(50)),
                          np.column_stack([np.arange(7.0), np.zeros(7), z])])
    el = np.r_[np.zeros(50, dtype=np.int64), np.ones(7, dtype=np.int64)]
    els = [make_element(pts, np.arange(50), np.array([0.0, 0, 1]), 0.0, "ground"),
           make_element(pts, np.arange(50, 57), np.array([0.0, 0, 1]), 0.35, "ground")]
    bs = np.tile([0.0, 0.0, 15.0], (57, 1))
    ue = np.tile([0.0, 5.0, 1.5], (57, 1))
    ue[53, 2] = -1.0  # across the plane
    ue[54, 2] = 0.3  # on it (within the clearance)
    idx = np.arange(50, 57)
    got = adopt_onto(pts, el, idx, np.array([-1, 0]), els, (bs, ue), 0.5)
    np.testing.assert_array_equal(got, [50, 51, 55, 56])
    assert adopt_onto(pts, el, idx[:0], np.array([-1, 0]), els, (bs, ue), 0.5).shape == (0,)
    # regression (review): a target of -1 (no surface) indexed the last element; element 0's IPs have none
    np.testing.assert_array_equal(adopt_onto(pts, el, np.arange(45, 57), np.array([-1, 0]), els, (bs, ue), 0.5),
                                  [50, 51, 55, 56])


def test_few_links_large_ids_and_config_checks():
    """Regression (review): the (element, link) keys of the min_links rule were ``element * span + link`` in int64,
    which wraps for link ids near 2^62; links are now numbered densely first. Against a naive set count. And
    noise_plane_eps_factor must be finite and > 0."""
    rng = np.random.default_rng(51)
    n = 300
    el = rng.integers(-1, 6, n)
    bs = rng.integers(0, 2, n) * (2 ** 30)
    ue = rng.integers(0, 4, n) * (2 ** 31) + 2 ** 31
    cloud = RadioCloud(rng.normal(size=(n, 3)), bs=bs, ue=ue)
    members = rng.random(n) < 0.9
    got = Mapper._few_links(cloud, el, members & (el >= 0), 6, 3)
    want = [len({(bs[i], ue[i]) for i in np.flatnonzero(members & (el == k))}) < 3 for k in range(6)]
    assert got.tolist() == want
    for bad in (0.0, -1.0, np.inf, np.nan):
        with pytest.raises(ValueError, match="noise_plane_eps_factor"):
            MapConfig(noise_plane_eps_factor=bad)


def test_resolve_tilt_no_wall_guessed_from_a_sloped_line_or_near_a_device():
    """The vertical plane is guessed only through a near-horizontal line whose devices stand clear of it by
    ``vertical_clearance_m``: a line sloped 25 degrees (ghosts across a junction's corner in t_junction) and a level
    line 2 m from its BS with a 3 m clearance (estimates around a BS) are dropped; the same level line 10 m away is
    a facade."""
    from radiomap.mapping.planes import make_element, resolve_tilt

    t = np.linspace(-4, 4, 9)
    slope = np.column_stack([20 + t, np.zeros(9), 5 + t * np.tan(np.deg2rad(25))])
    near = np.column_stack([t, np.full(9, 2.0), np.full(9, 14.0)])
    far = np.column_stack([t, np.full(9, 10.0), np.full(9, 14.0)])
    n45 = np.array([0.0, np.sqrt(0.5), np.sqrt(0.5)])
    for q, want in ((slope, None), (near, None), (far, "facade")):
        els = [make_element(q, np.arange(9), n45, float(n45 @ q.mean(0)), "other")]
        bs = np.tile([0.0, 0.0, 15.0], (9, 1))
        ue = np.tile([30.0, -20.0, 1.5], (9, 1))
        drop, refit = resolve_tilt(q, els, np.zeros(9, dtype=np.int64), np.ones(9, bool), 0.5, bs, ue,
                                   vertical_clearance_m=3.0)
        assert drop[0] == (want is None) and (refit[0][2] if refit else None) == want


@pytest.mark.parametrize("noise_m", [0.05, 0.2])
def test_2d_walls_kept_with_a_ue_near_a_wall_and_noise(noise_m):
    """Regression (review): resolve_tilt asked *every* IP of a line-like element to be within the tolerance and
    its devices clear of the plane, so in a 2D cloud one UE of 60 within 3 m of a wall, or one IP off by 20 cm
    noise, unmapped the whole wall (0/120 kept). Now 90 % must hold: both walls stay facades."""
    from radiomap.mapping.planes import KIND_CODES

    rng = np.random.default_rng(60)
    n = 240
    side = np.where(np.arange(n) < n // 2, -10.0, 10.0)
    pts = np.column_stack([side + rng.normal(0, noise_m, n), rng.uniform(-40, 40, n), 1.5 + rng.normal(0, 0.01, n)])
    bs = np.where((np.arange(n) % 2 == 0)[:, None], [0.0, 0.0, 1.5], [3.0, 20.0, 1.5])
    ue_id = np.arange(n) % 60
    ue_xy = np.column_stack([rng.uniform(-6.5, 6.5, 60), rng.uniform(-40, 40, 60)])
    ue_xy[:4, 0] = [-8.0, 7.5, 8.0, -7.8]  # four UEs within 3 m of a wall
    ue = np.column_stack([ue_xy[ue_id], np.full(n, 1.5)])
    res = Mapper()(RadioCloud(pts, bs_position=bs, ue_position=ue, bs=(np.arange(n) % 2).astype(np.int64), ue=ue_id))
    for w in (-10.0, 10.0):
        on = side == w
        assert res.kept[on].mean() > 0.9, (w, res.kept[on].mean())
        assert (res.element_kinds[res.kept & on] == KIND_CODES["facade"]).all()


def test_mapper_accepts_far_apart_device_ids():
    """Regression (review): link_residual_outliers keyed links by raw ids shifted by their minimum, so ids 2^30 and
    2^31 apart overflowed row_keys and the whole Mapper raised; ids are numbered densely now and the map is the
    one of small ids."""
    rng = np.random.default_rng(61)
    n = 240
    side = np.where(np.arange(n) < n // 2, -10.0, 10.0)
    pts = np.column_stack([side + rng.normal(0, 0.05, n), rng.uniform(-40, 40, n), rng.uniform(1, 12, n)])
    b, u = (np.arange(n) % 2).astype(np.int64), (np.arange(n) % 40).astype(np.int64)
    bs = np.where((b == 0)[:, None], [0.0, 0.0, 10.0], [3.0, 20.0, 10.0])
    ue = np.column_stack([rng.uniform(-6, 6, 40)[u], rng.uniform(-40, 40, 40)[u], np.full(n, 1.5)])
    small = Mapper()(RadioCloud(pts, bs_position=bs, ue_position=ue, bs=b, ue=u))
    big = Mapper()(RadioCloud(pts, bs_position=bs, ue_position=ue, bs=b * 2 ** 30, ue=u * 2 ** 31 + 2 ** 31))
    assert small.kept.sum() > 100
    np.testing.assert_array_equal(small.kept, big.kept)
    np.testing.assert_array_equal(small.element_labels, big.element_labels)


def test_exactly_flat_2d_cloud_is_mapped_and_flat_ground_stays_ground():
    """Regression (review): in an exactly flat 2D cloud (every IP and device at z = 1.5 m) every random triplet spans
    the horizontal plane through the devices, which serves none, so no element was found (0/240 kept). The vertical
    planes through random pairs are candidates there: both walls are facades. Exact ground bounces (z = 0, devices
    above) stay one ground element."""
    from radiomap.mapping.planes import KIND_CODES

    rng = np.random.default_rng(62)
    n = 240
    side = np.where(np.arange(n) < n // 2, -10.0, 10.0)
    pts = np.column_stack([side + rng.normal(0, 0.02, n), rng.uniform(-40, 40, n), np.full(n, 1.5)])
    ue_id = np.arange(n) % 60
    ue = np.column_stack([rng.uniform(-6, 6, 60)[ue_id], rng.uniform(-40, 40, 60)[ue_id], np.full(n, 1.5)])
    bs = np.tile([0.0, 0.0, 1.5], (n, 1))
    res = Mapper()(RadioCloud(pts, bs_position=bs, ue_position=ue, bs=np.zeros(n, dtype=np.int64), ue=ue_id))
    for w in (-10.0, 10.0):
        on = side == w
        assert res.kept[on].mean() > 0.9, (w, res.kept[on].mean())
        assert (res.element_kinds[res.kept & on] == KIND_CODES["facade"]).all()
    g = np.column_stack([rng.uniform(-8, 8, 200), rng.uniform(-40, 40, 200), np.zeros(200)])
    gu = np.column_stack([rng.uniform(-6, 6, 200), rng.uniform(-40, 40, 200), np.full(200, 1.5)])
    res = Mapper()(RadioCloud(g, bs_position=np.tile([0.0, 0.0, 15.0], (200, 1)), ue_position=gu,
                              bs=np.zeros(200, dtype=np.int64), ue=np.arange(200) % 50))
    assert res.kept.mean() > 0.9 and (res.element_kinds[res.kept] == KIND_CODES["ground"]).all()
