"""Geometry builders: closed meshes, outward normals, analytic volumes, mesh files, trajectories."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh
from shapely.geometry import MultiPolygon, Polygon

from radiomap.scene import builders as b


def _tm(m):
    return trimesh.Trimesh(m.vertices, m.triangles, process=False)


def _check_closed(m, volume, rtol=1e-12):
    t = _tm(m)
    assert t.is_watertight
    assert t.is_winding_consistent
    assert t.volume > 0  # outward normals
    assert t.volume == pytest.approx(volume, rel=rtol)


def test_box_volume_normals_and_yaw():
    m = b.box_mesh((1.0, -2.0, 3.0), (2.0, 3.0, 4.0), yaw=0.3)
    assert m.n_triangles == 12 and len(m.vertices) == 8
    _check_closed(m, 24.0)
    # Each face normal points away from the centre.
    centre = np.array([1.0, -2.0, 3.0])
    tri_c = m.vertices[m.triangles].mean(axis=1)
    assert np.all(np.einsum("ij,ij->i", m.normals(), tri_c - centre) > 0)
    # Yaw rotates the +x face normal to (cos, sin, 0).
    n = m.normals()
    assert np.isclose(n @ [np.cos(0.3), np.sin(0.3), 0.0], 1.0).sum() == 2
    np.testing.assert_allclose(m.vertices.mean(axis=0), centre, atol=1e-12)


@pytest.mark.parametrize("size", [(0, 1, 1), (1, -1, 1), (1, 1, np.nan)])
def test_box_bad_size(size):
    with pytest.raises(ValueError, match="size"):
        b.box_mesh((0, 0, 0), size)


def test_box_bad_center_shape():
    with pytest.raises(ValueError, match="3 values"):
        b.box_mesh((0, 0), (1, 1, 1))


def test_thin_walls_one_quad_each_normal_right_of_direction():
    seg = np.array([[[0.0, 0.0], [10.0, 0.0]], [[-45.0, 0.0], [-45.0, 110.0]]])
    m = b.walls_mesh(seg, 30.0, base_z=1.0)
    assert m.n_triangles == 4
    n = m.normals()
    np.testing.assert_allclose(n[:2], [[0, -1, 0]] * 2, atol=1e-15)
    np.testing.assert_allclose(n[2:], [[1, 0, 0]] * 2, atol=1e-15)
    assert m.vertices[:, 2].min() == 1.0 and m.vertices[:, 2].max() == 31.0
    np.testing.assert_allclose(m.areas().sum(), 10 * 30 + 110 * 30)


def test_thick_walls_are_boxes():
    seg = [[[0.0, 0.0], [10.0, 0.0]], [[0.0, 0.0], [0.0, 6.0]]]
    m = b.walls_mesh(seg, 3.0, thickness=0.5)
    assert m.n_triangles == 24
    # Two closed boxes: total volume (overlap counted twice).
    _check_closed(m, 3.0 * 0.5 * (10 + 6))


@pytest.mark.parametrize("seg,match", [(np.zeros((0, 2, 2)), "K >= 1"), (np.zeros((2, 3)), r"\(K, 2, 2\)"),
                                       ([[[1.0, 1.0], [1.0, 1.0]]], "non-zero length"),
                                       ([[[np.nan, 1.0], [1.0, 1.0]]], "finite")])
def test_walls_bad_input(seg, match):
    with pytest.raises(ValueError, match=match):
        b.walls_mesh(seg, 3.0)


def test_walls_bad_height():
    with pytest.raises(ValueError, match="height"):
        b.walls_mesh([[[0, 0], [1, 0]]], 0.0)


def test_extrusion_with_hole_volume_and_watertight():
    outer = [(0, 0), (20, 0), (20, 12), (0, 12)]
    hole = [(5, 3), (5, 8), (12, 8), (12, 3)]
    p = Polygon(outer, [hole])
    m = b.extrude_mesh(p, 7.0, base_z=2.0)
    _check_closed(m, (240.0 - 35.0) * 7.0)
    assert m.vertices[:, 2].min() == 2.0 and m.vertices[:, 2].max() == 9.0
    # No vertex inside the hole region was invented: all vertices are ring vertices.
    ring = np.array(outer + hole, dtype=float)
    assert {tuple(v) for v in m.vertices[:, :2]} == {tuple(v) for v in ring}
    # Side walls of the hole face into the courtyard: the normal at x=5 face is -x.
    tri_c = m.vertices[m.triangles].mean(axis=1)
    at_hole_x5 = np.isclose(tri_c[:, 0], 5.0) & (np.abs(m.normals()[:, 2]) < 1e-12)
    assert at_hole_x5.sum() == 2
    np.testing.assert_allclose(m.normals()[at_hole_x5], [[1, 0, 0]] * 2, atol=1e-12)


def test_extrusion_clockwise_ring_and_l_shape():
    ring = np.array([[0, 0], [0, 10], [5, 10], [5, 5], [10, 5], [10, 0]], dtype=float)  # clockwise
    m = b.extrude_mesh(ring, 3.0)
    _check_closed(m, 75.0 * 3.0)
    # Concave polygon: caps must cover exactly the L, not its convex hull.
    top = m.normals()[:, 2] > 0.5
    assert m.areas()[top].sum() == pytest.approx(75.0)


def test_extrusion_multipolygon_and_two_holes():
    p1 = Polygon([(0, 0), (10, 0), (10, 10), (0, 10)], [[(1, 1), (1, 3), (3, 3), (3, 1)],
                                                         [(6, 6), (6, 9), (9, 9), (9, 6)]])
    p2 = Polygon([(20, 0), (24, 0), (22, 3)])
    m = b.extrude_mesh(MultiPolygon([p1, p2]), 2.0)
    _check_closed(m, (100 - 4 - 9) * 2.0 + 6.0 * 2.0)


@pytest.mark.parametrize("fp", [np.zeros((2, 2)), [[0, 0], [1, 1], [2, 2]],
                                Polygon([(0, 0), (2, 2), (2, 0), (0, 2)])])
def test_extrusion_bad_footprints(fp):
    with pytest.raises(ValueError, match="footprint"):
        b.extrude_mesh(fp, 3.0)


def test_cylinder_volume_approaches_analytic():
    m = b.cylinder_mesh((3.0, -1.0), 2.0, 5.0, base_z=1.0, segments=64)
    assert m.n_triangles == 4 * 64
    n = 64
    polygon_area = 0.5 * n * 4.0 * np.sin(2 * np.pi / n)
    _check_closed(m, polygon_area * 5.0)
    assert _tm(m).volume == pytest.approx(np.pi * 4.0 * 5.0, rel=2e-3)
    with pytest.raises(ValueError, match="segments"):
        b.cylinder_mesh((0, 0), 1.0, 1.0, segments=2)


def test_ground_normal_up():
    g = b.ground_mesh((-10, 20, -5, 5), z=0.5)
    np.testing.assert_allclose(g.normals(), [[0, 0, 1]] * 2)
    assert g.areas().sum() == pytest.approx(300.0)
    assert np.all(g.vertices[:, 2] == 0.5)
    with pytest.raises(ValueError, match="xmin < xmax"):
        b.ground_mesh((1, 0, 0, 1))
    with pytest.raises(ValueError, match="extent"):
        b.ground_mesh((0, 1, 0))


def test_quad_grid_coplanar():
    g = b.subdivide_quad_grid((0, 0, 0), (10, 0, 0), (0, 0, 5), 4, 3)
    assert g.n_triangles == 24
    np.testing.assert_allclose(g.normals(), [[0, -1, 0]] * 24, atol=1e-15)
    assert g.areas().sum() == pytest.approx(50.0)


# ---------------------------------------------------------------------------- mesh files
def test_load_ply_obj_stl_roundtrip(tmp_path):
    box = b.box_mesh((1, 2, 3), (2, 4, 6))
    t = _tm(box)
    for ext in ("ply", "obj", "stl"):
        f = tmp_path / f"box.{ext}"
        t.export(f)
        m = b.load_mesh_file(f)
        assert _tm(m).volume == pytest.approx(48.0)
        np.testing.assert_allclose(np.sort(m.vertices, axis=0)[[0, -1]], [[0, 0, 0], [2, 4, 6]], atol=1e-6)


def test_gltf_y_up_converted_to_z_up(tmp_path):
    # A triangle in glTF's y-up frame: its "up" vertex has y = 5.
    v = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 5.0, 0.0], [0.0, 0.0, 2.0]])
    f = np.array([[0, 1, 2], [0, 3, 1]])
    tm = trimesh.Trimesh(v, f, process=False)
    for ext in ("glb", "gltf"):
        path = tmp_path / f"tri.{ext}"
        tm.export(path)
        m = b.load_mesh_file(path)
        # (x, y, z) -> (x, -z, y)
        expect = np.column_stack([v[:, 0], -v[:, 2], v[:, 1]])
        got = {tuple(np.round(p, 6)) for p in m.vertices}
        assert got == {tuple(np.round(p, 6)) for p in expect}
        # y_up=False keeps the file's axes.
        m2 = b.load_mesh_file(path, y_up=False)
        assert {tuple(np.round(p, 6)) for p in m2.vertices} == {tuple(np.round(p, 6)) for p in v}
    # Orientation preserved (rotation, not mirror): normal of triangle 0 was +z in y-up -> -y in z-up.
    m = b.load_mesh_file(tmp_path / "tri.glb")
    assert np.allclose(np.abs(m.normals()[:, 1]).max(), 1.0)


def test_multi_mesh_file_merged_with_node_transforms(tmp_path):
    s = trimesh.Scene()
    s.add_geometry(trimesh.creation.box((1, 1, 1)), node_name="a")
    s.add_geometry(trimesh.creation.box((1, 1, 1)), node_name="b",
                   transform=trimesh.transformations.translation_matrix([10, 0, 0]))
    path = tmp_path / "two.glb"
    s.export(path)
    m = b.load_mesh_file(path, y_up=False)
    assert m.n_triangles == 24
    assert m.vertices[:, 0].max() == pytest.approx(10.5)


def test_bad_mesh_files(tmp_path):
    with pytest.raises(ValueError, match="not found") as e:
        b.load_mesh_file(tmp_path / "missing.ply")
    assert "missing.ply" in str(e.value)
    empty = tmp_path / "empty.ply"
    empty.write_bytes(b"")
    with pytest.raises(ValueError, match="empty"):
        b.load_mesh_file(empty)
    pts = tmp_path / "points.ply"
    pts.write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
                   "property float z\nend_header\n0 0 0\n1 0 0\n0 1 0\n")
    with pytest.raises(ValueError, match="points.ply"):
        b.load_mesh_file(pts)
    junk = tmp_path / "junk.obj"
    junk.write_text("this is not an obj file\n")
    with pytest.raises(ValueError, match="junk.obj"):
        b.load_mesh_file(junk)


# ---------------------------------------------------------------------------- trajectories
def test_waypoints_spacing_exact():
    wp = [[-70, -2, 1.5], [-2, -2, 1.5], [-2, -70, 1.5]]
    p = b.waypoints_trajectory(wp, spacing_m=5.0)
    assert len(p) == 28  # 136 m of path: arc 0, 5, ..., 135
    # Consecutive samples are 5 m apart along the polyline (the corner sample pair cuts the corner).
    arc = np.where(p[:, 1] == -2, p[:, 0] + 70, 68 + (-2 - p[:, 1]))
    np.testing.assert_allclose(arc, 5.0 * np.arange(28), atol=1e-12)
    np.testing.assert_allclose(p[0], wp[0])
    # A length that is a multiple of the spacing includes both ends exactly.
    q = b.waypoints_trajectory([[2, -70, 1.5], [2, 70, 1.5]], spacing_m=5.0)
    assert len(q) == 29
    np.testing.assert_array_equal(q[-1], [2, 70, 1.5])
    np.testing.assert_allclose(np.diff(q[:, 1]), 5.0)


def test_waypoints_count_exact():
    p = b.waypoints_trajectory([[0, 50, 1.5], [0, 10, 1.5]], count=40)
    assert p.shape == (40, 3)
    np.testing.assert_array_equal(p[[0, -1]], [[0, 50, 1.5], [0, 10, 1.5]])
    np.testing.assert_allclose(np.diff(p[:, 1]), -40.0 / 39.0)
    # Evenly spaced by arc length over a bent polyline with a duplicate waypoint.
    wp = np.array([[0, 0, 0], [3, 0, 0], [3, 0, 0], [3, 4, 0]], dtype=float)
    q = b.waypoints_trajectory(wp, count=8)
    d = np.linalg.norm(np.diff(q, axis=0), axis=1)
    arc = np.concatenate([[0], np.cumsum(d)])
    # Samples straddling the corner are closer in Euclidean terms; compare arc via reference.
    ref_arc = np.linspace(0, 7, 8)
    ref = np.array([[min(s, 3.0), max(s - 3.0, 0.0), 0.0] for s in ref_arc])
    np.testing.assert_allclose(q, ref, atol=1e-12)
    assert arc[-1] <= 7.0 + 1e-12


def test_waypoints_degenerate_and_bad():
    one = b.waypoints_trajectory([[1, 2, 3]], count=3)
    np.testing.assert_array_equal(one, [[1, 2, 3]] * 3)
    assert len(b.waypoints_trajectory([[1, 2, 3]], spacing_m=1.0)) == 1
    with pytest.raises(ValueError, match="exactly one"):
        b.waypoints_trajectory([[0, 0, 0], [1, 0, 0]])
    with pytest.raises(ValueError, match="exactly one"):
        b.waypoints_trajectory([[0, 0, 0], [1, 0, 0]], spacing_m=1, count=2)
    with pytest.raises(ValueError, match="spacing_m"):
        b.waypoints_trajectory([[0, 0, 0], [1, 0, 0]], spacing_m=-1)
    with pytest.raises(ValueError, match="count"):
        b.waypoints_trajectory([[0, 0, 0], [1, 0, 0]], count=0)
    with pytest.raises(ValueError, match=r"\(K, 3\)"):
        b.waypoints_trajectory(np.zeros((3, 2)), count=2)
    with pytest.raises(ValueError, match="finite"):
        b.waypoints_trajectory([[0, 0, np.nan], [1, 0, 0]], count=2)


def test_extrusion_levels_and_densified_footprint_stay_watertight():
    import shapely

    p = Polygon([(0, 0), (20, 0), (20, 12), (0, 12)], [[(5, 3), (5, 8), (12, 8), (12, 3)]])
    dense = shapely.segmentize(p, 2.0)
    m = b.extrude_mesh(dense, 7.0, levels=4)
    _check_closed(m, (240.0 - 35.0) * 7.0)
    side = np.abs(m.normals()[:, 2]) < 1e-12
    n_edges = len(dense.exterior.coords) - 1 + len(dense.interiors[0].coords) - 1
    assert side.sum() == 2 * 4 * n_edges
    # Side triangles of one facade are coplanar: all triangles at y = 0 have normal -y.
    at_y0 = side & np.all(np.isclose(m.vertices[m.triangles][:, :, 1], 0.0), axis=1)
    assert at_y0.sum() == 2 * 4 * 10
    np.testing.assert_allclose(m.normals()[at_y0], [[0, -1, 0]] * int(at_y0.sum()), atol=1e-12)
    with pytest.raises(ValueError, match="levels"):
        b.extrude_mesh(p, 1.0, levels=0)
