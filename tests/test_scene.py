"""Scene model: exact save/load round trip, bad scene files, device checks."""
from __future__ import annotations

import logging

import numpy as np
import pytest
from shapely.geometry import Polygon

import radiomap as rm
from radiomap.io import write_mesh_ply
from radiomap.scene.materials import Material
from radiomap.scene import SceneError


def assert_scenes_equal(a: rm.Scene, b: rm.Scene, exact: bool = True) -> None:
    """Objects, materials, devices, trajectories, scatterers (bit-identical floats when ``exact``)."""
    eq = np.array_equal if exact else (lambda x, y: np.allclose(x, y, rtol=0, atol=1e-9))
    assert a.name == b.name and a.frequency_hz == b.frequency_hz and a.description == b.description
    assert [o.name for o in a.objects] == [o.name for o in b.objects]
    for oa, ob in zip(a.objects, b.objects):
        assert oa.material == ob.material
        assert a.material(oa.material) == b.material(ob.material)
        assert eq(oa.mesh.vertices, ob.mesh.vertices), oa.name
        assert np.array_equal(oa.mesh.triangles, ob.mesh.triangles), oa.name
    assert a.materials == b.materials
    assert len(a.base_stations) == len(b.base_stations)
    for ba, bb in zip(a.base_stations, b.base_stations):
        assert ba.name == bb.name and ba.array == bb.array
        assert eq(ba.position, bb.position) and eq(ba.orientation, bb.orientation)
    assert len(a.trajectories) == len(b.trajectories)
    for ta, tb in zip(a.trajectories, b.trajectories):
        assert ta.name == tb.name and ta.array == tb.array
        assert eq(ta.positions, tb.positions) and eq(ta.headings, tb.headings) and eq(ta.times_s, tb.times_s)
    assert eq(a.scatterers, b.scatterers)


def rich_scene() -> rm.Scene:
    s = rm.Scene(name="rich", frequency_hz=27.2e9, description="all kinds of content")
    s.add_material(Material("my_stone", a=4.1, b=-0.01, c=0.02, d=1.1, freq_range_ghz=(1.0, 90.0)))
    s.add_box("box", (0.1 + 0.2, 1 / 3, 15.0), (10.0, 20.0 / 3, 30.0), material="brick", yaw=0.123456789)
    s.add_extruded("court", Polygon([(20, 20), (40, 20), (40, 40), (20, 40)], [[(25, 25), (25, 30), (30, 30), (30, 25)]]),
                   12.5, material="my_stone")
    s.add_walls("walls", [[[-50, 0], [-50, 100]], [[-50, 100], [-20, 100 + 1e-7]]], 7.0, material="glass")
    s.add_cylinder("tower", (60.0, -30.0), 4.0, 50.0, material="metal", segments=12)
    s.add_ground((-100, 100, -100, 100), z=-1e-300)
    s.add_base_station((0, 0, 15), orientation=(np.pi / 3, 0.1, -0.05),
                       array={"kind": "ura", "nx": 8, "nz": 4, "spacing_wl": 0.5}, name="macro")
    s.add_base_station((1e-17, -70.0, 15.000000000000002))
    s.add_trajectory([[2, -70, 1.5], [2, 70, 1.5]], spacing_m=7.0)
    s.add_trajectory(np.random.default_rng(0).normal(size=(5, 3)), headings=np.linspace(-3, 3, 5),
                     times_s=np.linspace(0, 1e-3, 5), array={"kind": "ura", "nx": 2, "nz": 2, "spacing_wl": 0.5},
                     name="random")
    s.add_scatterers([[1.0, 2.0, 3.0], [np.pi, np.e, -1.0 / 7]])
    s.metadata = {"note": "x", "n": 3, "nested": {"a": [1.0, 2.5]}}
    return s


def test_save_load_exact_round_trip(tmp_path):
    s = rich_scene()
    s.save(tmp_path / "sc")
    r = rm.Scene.load(tmp_path / "sc")
    assert_scenes_equal(s, r, exact=True)
    assert r.metadata == s.metadata
    # Loading from the scene.toml path works too, and saving the loaded scene gives identical files.
    r2 = rm.Scene.load(tmp_path / "sc" / "scene.toml")
    assert_scenes_equal(s, r2)
    r2.save(tmp_path / "sc2")
    for f in ["scene.toml"] + [f"meshes/{o.name}.ply" for o in s.objects]:
        assert (tmp_path / "sc" / f).read_bytes() == (tmp_path / "sc2" / f).read_bytes(), f


def test_empty_scene_round_trip(tmp_path):
    s = rm.Scene(name="empty")
    s.save(tmp_path / "e")
    r = rm.Scene.load(tmp_path / "e")
    assert_scenes_equal(s, r)
    assert r.n_triangles == 0 and r.ue_positions.shape == (0, 3)


def test_save_keeps_other_files_and_replaces_meshes(tmp_path):
    folder = tmp_path / "sc"
    folder.mkdir()
    (folder / "build.py").write_text("print('hi')\n")
    (folder / "notes").mkdir()
    (folder / "notes" / "a.txt").write_text("a")
    (folder / "meshes").mkdir()
    (folder / "meshes" / "stale.ply").write_text("old")
    s = rm.Scene()
    s.add_box("b", (0, 0, 5), (1, 1, 10))
    s.save(folder)
    assert (folder / "build.py").read_text() == "print('hi')\n"
    assert (folder / "notes" / "a.txt").read_text() == "a"
    assert sorted(p.name for p in (folder / "meshes").iterdir()) == ["b.ply"]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporaries left


def test_failed_save_writes_nothing(tmp_path, monkeypatch):
    import radiomap.scene.scene as scene_mod

    s = rm.Scene()
    s.add_box("a", (0, 0, 5), (1, 1, 10))
    s.add_box("b", (5, 0, 5), (1, 1, 10))
    s.save(tmp_path / "good")
    before = (tmp_path / "good" / "scene.toml").read_bytes()
    calls = []

    def failing(path, v, f):
        calls.append(path)
        if len(calls) % 2 == 0:
            raise OSError("disk full")
        return write_mesh_ply(path, v, f)

    monkeypatch.setattr(scene_mod, "write_mesh_ply", failing)
    s2 = s.copy()
    s2.name = "changed"
    with pytest.raises(OSError):
        s2.save(tmp_path / "good")
    with pytest.raises(OSError):
        s2.save(tmp_path / "new")
    assert (tmp_path / "good" / "scene.toml").read_bytes() == before
    assert not (tmp_path / "new").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["good"]


def test_save_over_file_refused(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(SceneError, match="not a folder"):
        rm.Scene().save(tmp_path / "f")


# ------------------------------------------------------------------------- bad scene files
def _saved(tmp_path):
    s = rm.Scene(name="t")
    s.add_box("b", (0, 0, 5), (2, 2, 10))
    s.add_base_station((10, 0, 5))
    s.add_trajectory([[5, 5, 1.5], [6, 5, 1.5]])
    s.save(tmp_path / "s")
    return tmp_path / "s"


def _rewrite(folder, old, new):
    f = folder / "scene.toml"
    text = f.read_text()
    assert old in text, old
    f.write_text(text.replace(old, new, 1))


def test_missing_folder_and_file(tmp_path):
    with pytest.raises(SceneError, match="scene file not found") as e:
        rm.Scene.load(tmp_path / "nope")
    assert "nope" in str(e.value)


def test_malformed_toml(tmp_path):
    d = _saved(tmp_path)
    (d / "scene.toml").write_text("name = [unclosed\n")
    with pytest.raises(SceneError, match="malformed TOML") as e:
        rm.Scene.load(d)
    assert "scene.toml" in str(e.value)
    (d / "scene.toml").write_bytes(b"\xff\xfe\x00bad")
    with pytest.raises(SceneError, match="scene.toml"):
        rm.Scene.load(d)


@pytest.mark.parametrize("old,new,match", [
    ('mesh = "meshes/b.ply"', 'mush = "meshes/b.ply"', r"objects\[0\] is missing field 'mesh'"),
    ('material = "concrete"', 'material = "unobtainium"', "unknown material 'unobtainium'"),
    ('material = "concrete"', 'material = 3', r"objects\[0\].material must be str"),
    ("format_version = 1", "format_version = 7", "format_version"),
    ('frequency_hz = 28000000000.0', 'frequency_hz = -1.0', "frequency_hz"),
    ("position = [\n    10.0,", "position = [\n    nan,", r"base_stations\[0\].*finite"),
    ("position = [\n    10.0,\n    0.0,\n    5.0,\n]", "position = [1.0, 2.0]", r"base_stations\[0\].*3 values"),
    ("positions = [\n    [\n        5.0,", "positions = [\n    [\n        nan,", r"trajectories\[0\].*finite"),
    ("positions = [", "positions = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]\nold_positions = [",
     r"trajectories\[0\].positions must be \(N, 3\); got shape \(6,\)"),
    ("headings = [", "headings = [1.0]\nold_headings = [", r"trajectories\[0\].*headings"),
    ("scatterers = []", "scatterers = [[1.0, 2.0]]", r"scatterers must be \(N, 3\)"),
    ("scatterers = []", 'scatterers = "x"', "scatterers must be numbers"),
    ("[materials]", "materials = 5\n[unused]", "materials must be a table"),
])
def test_bad_fields_name_file_and_field(tmp_path, old, new, match):
    d = _saved(tmp_path)
    _rewrite(d, old, new)
    with pytest.raises(SceneError, match=match) as e:
        rm.Scene.load(d)
    assert "scene.toml" in str(e.value)


def test_bad_mesh_files(tmp_path):
    d = _saved(tmp_path)
    ply = d / "meshes" / "b.ply"
    good = ply.read_bytes()
    ply.unlink()
    with pytest.raises(SceneError, match="not found") as e:
        rm.Scene.load(d)
    assert "b.ply" in str(e.value) and "objects[0]" in str(e.value)
    ply.write_bytes(b"")
    with pytest.raises(SceneError, match="empty"):
        rm.Scene.load(d)
    ply.write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
                   "property float z\nend_header\n0 0 0\n1 0 0\n0 1 0\n")
    with pytest.raises(SceneError, match="b.ply"):
        rm.Scene.load(d)
    write_mesh_ply(ply, [[0, 0, 0], [1, 0, np.nan], [0, 1, 0]], [[0, 1, 2]])
    with pytest.raises(SceneError, match="not finite") as e:
        rm.Scene.load(d)
    assert "b.ply" in str(e.value)
    write_mesh_ply(ply, [[0, 0, 0], [1, 0, 0]], [[0, 1, 5]])
    with pytest.raises(SceneError, match="indices"):
        rm.Scene.load(d)
    ply.write_bytes(good)
    assert rm.Scene.load(d).n_triangles == 12


def test_degenerate_triangles_skipped_with_warning(tmp_path, caplog):
    d = _saved(tmp_path)
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0]], dtype=float)
    write_mesh_ply(d / "meshes" / "b.ply", v, [[0, 1, 2], [0, 1, 3]])  # second one is collinear
    with caplog.at_level(logging.WARNING):
        s = rm.Scene.load(d)
    assert s.n_triangles == 1
    assert "degenerate" in caplog.text


def test_scene_argument_errors():
    s = rm.Scene()
    s.add_box("a", (0, 0, 1), (1, 1, 1))
    with pytest.raises(SceneError, match="already used"):
        s.add_box("a", (0, 0, 1), (1, 1, 1))
    with pytest.raises(SceneError, match="file-safe"):
        s.add_box("x/y", (0, 0, 1), (1, 1, 1))
    with pytest.raises(SceneError, match="unknown material"):
        s.add_box("c", (0, 0, 1), (1, 1, 1), material="cheese")
    with pytest.raises(SceneError, match=r"\(T, 3\)"):
        s.add_trajectory(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="exactly one"):
        s.add_trajectory(np.zeros((3, 3)), spacing_m=1.0, count=3)
    # Sionna-style names resolve to the ITU table.
    s.add_box("d", (0, 0, 1), (1, 1, 1), material="itu_brick")
    assert s.material("itu_brick").name == "brick"


# ------------------------------------------------------------------------- device checks
def test_check_devices_outside():
    pytest.importorskip("radiomap.geometry.raycast")
    s = rm.Scene()
    s.add_box("b", (0, 0, 15), (10, 10, 30))
    s.add_walls("w", [[[20, -5], [20, 5]]], 10.0)
    s.add_ground((-50, 50, -50, 50))
    s.add_base_station((10, 0, 15))
    s.add_trajectory([[11, 0, 1.5], [31, 0, 1.5]], count=5)  # crosses the thin wall: an open surface
    s.check_devices_outside()
    s.add_base_station((1, 2, 3))
    with pytest.raises(SceneError, match=r"base station 1 .* inside object 'b'"):
        s.check_devices_outside()
    s.base_stations.pop()
    s.add_trajectory([[-10, 0, 1.5], [10, 0, 1.5]], count=3)  # middle sample at the box centre line
    with pytest.raises(SceneError, match="UE sample .* inside object 'b'"):
        s.check_devices_outside()


def test_add_mesh_file_gltf_converted_and_transformed(tmp_path):
    import trimesh

    v = np.array([[0.0, 0.0, 0.0], [4.0, 0.0, 0.0], [0.0, 3.0, 0.0]])  # y-up: "up" is +y
    trimesh.Trimesh(v, [[0, 1, 2]], process=False).export(tmp_path / "t.glb")
    s = rm.Scene()
    t = np.eye(4)
    t[:3, 3] = [10.0, 0.0, 0.0]
    s.add_mesh_file("t", tmp_path / "t.glb", material="wood", transform=t)
    got = {tuple(np.round(p, 9)) for p in s.objects[0].mesh.vertices}
    assert got == {(10.0, 0.0, 0.0), (14.0, 0.0, 0.0), (10.0, 0.0, 3.0)}  # z-up after conversion
    with pytest.raises(ValueError, match="nothing.ply"):
        s.add_mesh_file("u", tmp_path / "nothing.ply")


def test_check_devices_outside_open_wall_and_roof_meshes():
    """A building made of separate open meshes (walls, roof; OpenStreetMap-style) still contains its devices,
    while a room whose surfaces face inwards, the street and the space above the roof do not."""
    pytest.importorskip("radiomap.geometry.raycast")
    from radiomap.geometry.mesh import TriMesh
    from radiomap.geometry.raycast import points_enclosed
    from radiomap.scene.builders import box_mesh

    b = box_mesh((0, 0, 5), (10, 10, 10))
    v, f = b.vertices, b.triangles
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    nz = n[:, 2] / np.linalg.norm(n, axis=1)
    s = rm.Scene()
    s.add_mesh("walls", TriMesh(v, f[np.abs(nz) < 0.5]), "concrete")
    s.add_mesh("roof", TriMesh(v, f[nz > 0.5]), "concrete")
    s.add_ground((-50, 50, -50, 50))
    pts = np.array([[0, 0, 1.5], [20, 0, 1.5], [0, 0, 15.0], [4.9, 4.9, 9.9]])
    assert points_enclosed(s, pts).tolist() == [True, False, False, True]
    s.add_base_station((20, 0, 10))
    s.add_trajectory([[30, 0, 1.5], [40, 0, 1.5]], count=3)
    s.check_devices_outside()  # all outside
    s.add_trajectory([[0, 0, 1.5], [1, 0, 1.5]], count=2)
    with pytest.raises(SceneError, match=r"UE sample 3 at \[0.0, 0.0, 1.5\] lies inside a building"):
        s.check_devices_outside()
    room = rm.Scene()
    room.add_mesh("room", TriMesh(v, f[:, [0, 2, 1]]), "concrete")  # the same box, faces turned inwards
    assert points_enclosed(room, pts[:1]).tolist() == [False]
