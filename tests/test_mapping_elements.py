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
