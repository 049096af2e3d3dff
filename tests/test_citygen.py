"""Synthetic cities: seeded, closed buildings, devices on streets, target triangle counts."""
from __future__ import annotations

import numpy as np
import pytest
import shapely
import trimesh
from shapely.geometry import Point, Polygon

import radiomap as rm
from radiomap.scene.citygen import FOOTPRINT_KINDS, city_with_triangles, synthetic_city

from test_scene import assert_scenes_equal


def _buildings(s):
    return [o for o in s.objects if o.name.startswith("building_")]


def _footprint_of(mesh):
    """Union of the bottom-cap triangles (z = 0) of a building mesh."""
    v = mesh.vertices
    bottom = mesh.triangles[np.all(v[mesh.triangles][:, :, 2] == 0.0, axis=1)]
    return shapely.union_all([Polygon(v[t, :2]) for t in bottom])


def test_same_seed_same_scene_and_different_seed_differs(tmp_path):
    a = synthetic_city(n_buildings=9, seed=5, n_bs=2, n_ue=30)
    b = synthetic_city(n_buildings=9, seed=5, n_bs=2, n_ue=30)
    assert_scenes_equal(a, b, exact=True)
    c = synthetic_city(n_buildings=9, seed=6, n_bs=2, n_ue=30)
    assert not np.array_equal(a.objects[0].mesh.vertices, c.objects[0].mesh.vertices)
    # A Generator works as the seed too, and the scene survives save/load exactly.
    d = synthetic_city(n_buildings=9, seed=np.random.default_rng(5), n_bs=2, n_ue=30)
    assert_scenes_equal(a, d)
    a.save(tmp_path / "city")
    assert_scenes_equal(a, rm.Scene.load(tmp_path / "city"))
    assert rm.Scene.load(tmp_path / "city").metadata == a.metadata


@pytest.mark.parametrize("cell", [None, 4.0])
def test_buildings_closed_outward_and_heights(cell):
    s = synthetic_city(n_buildings=12, seed=2, height_range_m=(8.0, 20.0), facade_cell_m=cell)
    kinds = s.metadata["citygen"]["kinds"]
    assert len(_buildings(s)) == 12 and len(kinds) == 12
    for o, kind in zip(_buildings(s), kinds):
        t = trimesh.Trimesh(o.mesh.vertices, o.mesh.triangles, process=False)
        assert t.is_watertight and t.is_winding_consistent, o.name
        fp = _footprint_of(o.mesh)
        h = o.mesh.vertices[:, 2].max()
        assert 8.0 <= h <= 20.0
        assert t.volume == pytest.approx(fp.area * h, rel=1e-9)  # positive: outward normals
        assert (len(fp.interiors) == 1) == (kind == "courtyard")
    assert s.objects[-1].name == "ground"


def test_all_footprint_kinds_drawn_and_l_shapes_concave():
    s = synthetic_city(n_buildings=25, seed=0)
    kinds = s.metadata["citygen"]["kinds"]
    assert set(kinds) == set(FOOTPRINT_KINDS)
    for o, kind in zip(_buildings(s), kinds):
        fp = _footprint_of(o.mesh)
        if kind == "l_shape":
            assert fp.convex_hull.area > fp.area * 1.05
            assert len(fp.exterior.coords) - 1 == 6
        if kind == "convex":
            assert fp.convex_hull.area == pytest.approx(fp.area, rel=1e-9)
    only = synthetic_city(n_buildings=4, seed=1, kinds=("rectangle",))
    assert set(only.metadata["citygen"]["kinds"]) == {"rectangle"}


def test_devices_on_streets_never_inside_buildings():
    street = 12.0
    s = synthetic_city(n_buildings=16, seed=4, street_m=street, n_ue=200, n_bs=5, n_trajectories=3)
    fps = shapely.union_all([_footprint_of(o.mesh) for o in _buildings(s)])
    ue = s.ue_positions
    assert ue.shape == (600, 3) and np.all(ue[:, 2] == 1.5)
    d = np.array([fps.distance(Point(p[:2])) for p in ue])
    assert d.min() >= street / 2 + 1.0 - 1e-9  # street half-width plus the 1 m setback
    bs = s.bs_positions
    assert len(bs) == 5 and len({tuple(p) for p in bs}) == 5
    pitch = 40.0 + street
    # At intersections: coordinates are k * pitch - street / 2.
    k = (bs[:, :2] + street / 2) / pitch
    np.testing.assert_allclose(k, np.round(k), atol=1e-12)
    # The first four are the outer corners; each looks towards the city centre.
    cols = 4
    corners = {(-street / 2, -street / 2), (cols * pitch - street / 2, cols * pitch - street / 2)}
    assert corners <= {tuple(p[:2]) for p in bs[:4]}
    centre = np.array([cols * pitch - street, cols * pitch - street]) / 2
    for b in s.base_stations:
        to_c = centre - b.position[:2]
        np.testing.assert_allclose(b.rotation[:2, 0], to_c / np.linalg.norm(to_c), atol=1e-12)
    assert np.all(bs[:, 2] == 12.0)
    # Every UE sample is on a street centre line, and samples are evenly spaced by arc length:
    # straight steps are all equal, steps around a corner are shorter.
    on_line = lambda x: np.isclose((x + street / 2) / pitch, np.round((x + street / 2) / pitch), atol=1e-9)  # noqa: E731
    assert np.all(on_line(ue[:, 0]) | on_line(ue[:, 1]))
    for t in s.trajectories:
        steps = np.linalg.norm(np.diff(t.positions, axis=0), axis=1)
        straight = np.isclose(steps, steps.max(), rtol=1e-9)
        assert straight.mean() > 0.8 and steps.min() > 0


def test_devices_outside_by_raycast():
    pytest.importorskip("radiomap.geometry.raycast")
    s = synthetic_city(n_buildings=9, seed=7, n_ue=50, n_bs=3)
    s.check_devices_outside()
    c = _footprint_of(s.objects[4].mesh).representative_point()  # a point inside building 4's footprint
    s.add_base_station((c.x, c.y, 5.0))
    with pytest.raises(rm.SceneError, match="base station 3 .* inside object 'building_004'"):
        s.check_devices_outside()


def test_facade_grid_is_coplanar():
    s = synthetic_city(n_buildings=1, seed=0, kinds=("rectangle",), facade_cell_m=2.5, ground=False)
    m = s.objects[0].mesh
    n = m.normals()
    side = np.abs(n[:, 2]) < 1e-12
    # Side triangles fall in exactly 4 planes (the rectangle's facades), each with many triangles.
    planes = {(tuple(np.round(nn, 12)), round(float(nn @ c), 9)) for nn, c in
              zip(n[side], m.vertices[m.triangles[side, 0]])}
    assert len(planes) == 4
    assert side.sum() > 40
    assert np.all(m.areas() > 0)


@pytest.mark.parametrize("target", [1000, 10000])
def test_city_with_triangles_reaches_target(target):
    s = city_with_triangles(target, seed=1)
    assert abs(s.n_triangles - target) <= 0.1 * target
    assert s.metadata["citygen"]["target_triangles"] == target


def test_bad_arguments():
    with pytest.raises(ValueError, match="n_buildings"):
        synthetic_city(n_buildings=0)
    with pytest.raises(ValueError, match="height_range_m"):
        synthetic_city(height_range_m=(10, 5))
    with pytest.raises(ValueError, match="kinds"):
        synthetic_city(kinds=("pyramid",))
    with pytest.raises(ValueError, match="unknown material"):
        synthetic_city(materials=("cheese",))
    with pytest.raises(ValueError, match="n_bs"):
        synthetic_city(n_buildings=1, n_bs=5)
    with pytest.raises(ValueError, match="target"):
        city_with_triangles(10)


# ---------------------------------------------------------------------- irregular cities
def test_irregular_city_is_seeded_closed_rotated_pitched_and_on_terrain():
    from radiomap.geometry.facets import object_is_closed, scene_facets, signed_volume
    from radiomap.scene.citygen import irregular_city, terrain_height

    a = irregular_city(n_buildings=9, seed=3, n_ue=20)
    b = irregular_city(n_buildings=9, seed=3, n_ue=20)
    assert all(np.array_equal(x.mesh.vertices, y.mesh.vertices) and np.array_equal(x.mesh.triangles, y.mesh.triangles)
               for x, y in zip(a.objects, b.objects))
    np.testing.assert_array_equal(a.ue_positions, b.ue_positions)
    c = irregular_city(n_buildings=9, seed=4, n_ue=20)
    assert not np.array_equal(a.objects[0].mesh.vertices, c.objects[0].mesh.vertices)
    meta = a.metadata["citygen"]
    assert meta["irregular"] and len(meta["yaw_rad"]) == 9
    # every building is a closed solid with outward normals
    for o in a.objects[:-1]:
        assert object_is_closed(o.mesh) and signed_volume(o.mesh) > 0
    # rotated: facade normals are not all axis-aligned; pitched: some roof triangles are tilted
    fc = scene_facets(a)
    bld = fc.object < len(a.objects) - 1
    n = fc.normal[bld]
    vertical = np.abs(n[:, 2]) < 1e-9
    assert np.mean(np.min(np.abs(n[vertical, :2]), axis=1) > 1e-3) > 0.5
    tilted = (np.abs(n[:, 2]) > 0.05) & (np.abs(n[:, 2]) < 0.99)
    assert tilted.sum() >= 2 and max(meta["roof_pitch_rad"]) > 0
    # the ground is triangulated terrain: many facets, heights equal to terrain_height at its vertices
    ground = a.objects[-1].mesh
    assert (fc.object == len(a.objects) - 1).sum() > 50
    np.testing.assert_allclose(ground.vertices[:, 2], terrain_height(ground.vertices[:, :2], 0.5), atol=1e-12)
    assert np.all(ground.normals()[:, 2] > 0)
    # devices stand above the terrain and outside every building
    a.check_devices_outside()
    np.testing.assert_allclose(a.ue_positions[:, 2] - terrain_height(a.ue_positions[:, :2], 0.5), 1.5, atol=1e-9)
    # footprint kinds include non-convex ones and the star
    kinds = irregular_city(n_buildings=16, seed=0, n_ue=2).metadata["citygen"]["kinds"]
    assert {"star", "l_shape", "courtyard"} & set(kinds)


def test_irregular_city_targets_triangles_and_rejects_bad_arguments():
    from radiomap.scene.citygen import irregular_city

    s = city_with_triangles(20000, seed=2, irregular=True)
    assert abs(s.n_triangles - 20000) <= 0.1 * 20000 and s.metadata["citygen"]["irregular"]
    with pytest.raises(ValueError, match="jitter_m"):
        irregular_city(jitter_m=-1)
    with pytest.raises(ValueError, match="kinds"):
        irregular_city(kinds=("pyramid",))
    with pytest.raises(ValueError, match="ground_cell_m"):
        irregular_city(ground_cell_m=0)


def test_cli_city_irregular_writes_a_loadable_scene(tmp_path, capsys):
    from radiomap.cli import main

    out = tmp_path / "c"
    assert main(["scene", "city", "-o", str(out), "--irregular", "--buildings", "4", "--ue", "10", "--seed", "2"]) == 0
    s = rm.Scene.load(out)
    assert len(s.objects) == 5 and len(s.ue_positions) == 10 and s.metadata["citygen"]["irregular"]
    assert s.n_triangles > 100
