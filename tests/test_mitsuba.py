"""Mitsuba / Sionna RT XML: exact round trip, hand-written XML with transforms, bad input."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

import radiomap as rm
from radiomap.io import write_mesh_ply
from radiomap.scene.mitsuba import DEVICES_FILE, SIONNA_EXTRA_ITU, parse_transform, write_mitsuba
from radiomap.scene import SceneError

from test_scene import assert_scenes_equal, rich_scene

SCENES = Path(__file__).resolve().parents[1] / "scenes"


def test_round_trip_rich_scene_exact(tmp_path):
    s = rich_scene()
    xml = s.to_mitsuba(tmp_path / "mx")
    assert xml == tmp_path / "mx" / "scene.xml"
    assert (tmp_path / "mx" / DEVICES_FILE).exists()
    for src in (xml, tmp_path / "mx"):  # the XML file or its folder
        r = rm.Scene.from_mitsuba(src)
        assert_scenes_equal(s, r, exact=True)
        assert r.metadata == s.metadata


@pytest.mark.parametrize("name", ["two_buildings", "t_junction"])
def test_round_trip_shipped_scenes(tmp_path, name):
    s = rm.Scene.load(SCENES / name)
    r = rm.Scene.from_mitsuba(write_mitsuba(s, tmp_path / name))
    assert_scenes_equal(s, r, exact=True)
    # And back to a scene folder: identical to the original folder's content.
    r.save(tmp_path / "again")
    assert (tmp_path / "again" / "scene.toml").read_bytes() == (SCENES / name / "scene.toml").read_bytes()


def test_export_xml_format(tmp_path):
    import xml.etree.ElementTree as ET

    s = rich_scene()
    root = ET.parse(write_mitsuba(s, tmp_path / "mx")).getroot()
    assert root.tag == "scene" and root.attrib["version"] == "2.1.0"
    bsdfs = {b.attrib["id"]: b for b in root.findall("bsdf")}
    assert bsdfs["mat-itu_brick"].attrib["type"] == "itu-radio-material"
    assert bsdfs["mat-itu_brick"].find("string").attrib == {"name": "type", "value": "brick"}
    custom = bsdfs["mat-my_stone"]
    assert custom.attrib["type"] == "radio-material"
    vals = {f.attrib["name"]: float(f.attrib["value"]) for f in custom.findall("float")}
    m = s.materials["my_stone"]
    assert vals["relative_permittivity"] == m.relative_permittivity(s.frequency_hz)
    assert vals["conductivity"] == m.conductivity(s.frequency_hz)
    shapes = root.findall("shape")
    assert [sh.attrib["id"] for sh in shapes] == [f"mesh-{o.name}" for o in s.objects]
    for sh, o in zip(shapes, s.objects):
        fn = sh.find("string").attrib["value"]
        v = trimesh.load(tmp_path / "mx" / fn, process=False)
        np.testing.assert_array_equal(v.vertices, o.mesh.vertices)
        assert sh.find("ref").attrib["name"] == "bsdf"


def test_without_side_file_geometry_and_materials_survive(tmp_path):
    s = rich_scene()
    write_mitsuba(s, tmp_path / "mx")
    (tmp_path / "mx" / DEVICES_FILE).unlink()
    r = rm.Scene.from_mitsuba(tmp_path / "mx", frequency_hz=s.frequency_hz)
    assert r.name == "mx" and r.frequency_hz == s.frequency_hz
    assert not r.base_stations and not r.trajectories
    for oa, ob in zip(s.objects, r.objects):
        assert oa.name == ob.name
        np.testing.assert_array_equal(oa.mesh.vertices, ob.mesh.vertices)
        np.testing.assert_array_equal(oa.mesh.triangles, ob.mesh.triangles)
        ma, mb = s.material(oa.material), r.material(ob.material)
        f = s.frequency_hz
        assert mb.relative_permittivity(f) == pytest.approx(ma.relative_permittivity(f), rel=1e-15)
        assert mb.conductivity(f) == pytest.approx(ma.conductivity(f), rel=1e-15)


def _ply(path, v, f):
    path.parent.mkdir(parents=True, exist_ok=True)
    write_mesh_ply(path, np.asarray(v, dtype=float), np.asarray(f))


def _rot(axis, deg):
    from scipy.spatial.transform import Rotation

    a = np.asarray(axis, dtype=float)
    return Rotation.from_rotvec(np.deg2rad(deg) * a / np.linalg.norm(a)).as_matrix()


HAND_XML = """<?xml version="1.0"?>
<scene version="2.1.0">
  <default name="sx" value="2.5"/>
  <integrator type="path"><integer name="max_depth" value="12"/></integrator>
  <bsdf type="twosided" id="mat-itu_brick">
    <bsdf type="diffuse"><rgb value="0.6 0.09 0.05" name="reflectance"/></bsdf>
  </bsdf>
  <bsdf type="itu-radio-material" id="mat-itu_concrete">
    <string name="type" value="concrete"/>
    <float name="thickness" value="0.2"/>
  </bsdf>
  <bsdf type="radio-material" id="mat-custom">
    <float name="relative_permittivity" value="4.5"/>
    <float name="conductivity" value="0.25"/>
  </bsdf>
  <bsdf type="twosided" id="mat-itu_marble.001"><bsdf type="diffuse"/></bsdf>
  <shape type="ply" id="mesh-translated">
    <string name="filename" value="meshes/tri.ply"/>
    <boolean name="face_normals" value="true"/>
    <ref id="mat-itu_brick" name="bsdf"/>
    <transform name="to_world"><translate x="1" y="-2" z="3"/></transform>
  </shape>
  <shape type="ply" id="mesh-composed">
    <string name="filename" value="meshes/tri.ply"/>
    <ref id="mat-itu_concrete"/>
    <transform name="to_world">
      <scale x="$sx" y="1" z="0.5"/>
      <rotate z="1" angle="30"/>
      <rotate value="1 1 0" angle="-45"/>
      <translate value="10 20 30"/>
    </transform>
  </shape>
  <shape type="obj" id="matrixed">
    <string name="filename" value="meshes/quad.obj"/>
    <ref id="mat-custom" name="bsdf"/>
    <transform name="to_world">
      <matrix value="0 -1 0 5  1 0 0 6  0 0 2 7  0 0 0 1"/>
      <scale value="3"/>
    </transform>
  </shape>
  <shape type="rectangle" id="mesh-floor">
    <bsdf type="itu-radio-material"><string name="type" value="wood"/></bsdf>
    <boolean name="flip_normals" value="true"/>
    <transform name="to_world"><scale x="50" y="20"/></transform>
  </shape>
  <shape type="ply" id="mesh-stone">
    <string name="filename" value="meshes/tri.ply"/>
    <ref id="mat-itu_marble.001" name="bsdf"/>
  </shape>
</scene>
"""

TRI_V = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 2.0, 1.0]])
QUAD_V = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]])


def _hand_scene(folder: Path, xml: str = HAND_XML) -> Path:
    _ply(folder / "meshes" / "tri.ply", TRI_V, [[0, 1, 2]])
    trimesh.Trimesh(QUAD_V, [[0, 1, 2], [0, 2, 3]], process=False).export(folder / "meshes" / "quad.obj")
    (folder / "scene.xml").write_text(xml)
    return folder / "scene.xml"


def test_hand_written_sionna_xml_with_transforms(tmp_path):
    s = rm.Scene.from_mitsuba(_hand_scene(tmp_path), frequency_hz=3.5e9)
    assert [o.name for o in s.objects] == ["translated", "composed", "matrixed", "floor", "stone"]
    assert [o.material for o in s.objects] == ["brick", "concrete", "custom", "wood", "marble"]
    assert s.frequency_hz == 3.5e9 and s.name == tmp_path.name
    got = {o.name: o.mesh for o in s.objects}
    np.testing.assert_allclose(got["translated"].vertices, TRI_V + [1, -2, 3], atol=1e-12)
    # scale, then rotate about z, then about (1, 1, 0), then translate (row vectors: v @ M^T).
    r = _rot([1, 1, 0], -45) @ _rot([0, 0, 1], 30)
    expect = (TRI_V * [2.5, 1.0, 0.5]) @ r.T + [10, 20, 30]
    np.testing.assert_allclose(got["composed"].vertices, expect, atol=1e-12)
    m = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 2]], dtype=float)
    expect = (3.0 * QUAD_V) @ m.T + [5 * 3, 6 * 3, 7 * 3]  # the scale comes after the matrix
    np.testing.assert_allclose(got["matrixed"].vertices, expect, atol=1e-12)
    # Rectangle primitive [-1, 1]^2 scaled, normals flipped to -z.
    fl = got["floor"]
    np.testing.assert_allclose(np.sort(np.unique(fl.vertices[:, 0])), [-50, 50])
    np.testing.assert_allclose(fl.normals(), [[0, 0, -1]] * 2)
    assert fl.areas().sum() == pytest.approx(100 * 40)
    # Materials: ITU by name, Sionna's extra ITU marble, custom radio-material frequency-independent.
    assert s.material("marble") == SIONNA_EXTRA_ITU["marble"]
    cm = s.material("custom")
    assert cm.relative_permittivity(1e9) == 4.5 and cm.relative_permittivity(60e9) == 4.5
    assert cm.conductivity(28e9) == 0.25
    # A translation keeps the triangle normal.
    assert np.allclose(got["translated"].normals(), [np.cross(TRI_V[1], TRI_V[2]) / np.linalg.norm(
        np.cross(TRI_V[1], TRI_V[2]))])


def test_parse_transform_mirror_and_lookat():
    import xml.etree.ElementTree as ET

    el = ET.fromstring('<transform><scale x="-1"/></transform>')
    np.testing.assert_array_equal(parse_transform(el), np.diag([-1.0, 1, 1, 1]))
    mesh = rm.TriMesh(TRI_V, [[0, 1, 2]])
    n0 = mesh.normals()[0]
    flipped = mesh.transformed(parse_transform(el))
    np.testing.assert_allclose(flipped.normals()[0], n0 * [-1, 1, 1])  # geometric mirror of the normal
    el = ET.fromstring('<transform><lookat origin="1 2 3" target="1 2 10" up="0 1 0"/></transform>')
    m = parse_transform(el)
    np.testing.assert_allclose(m[:3, 2], [0, 0, 1])  # local z looks at the target
    np.testing.assert_allclose(m[:3, 3], [1, 2, 3])
    np.testing.assert_allclose(m[:3, :3] @ m[:3, :3].T, np.eye(3), atol=1e-12)


@pytest.mark.parametrize("edit,match", [
    (lambda x: x.replace("</scene>", ""), "malformed XML"),
    (lambda x: x.replace("<scene ", "<world ").replace("</scene>", "</world>"), "root element must be <scene>"),
    (lambda x: x.replace("meshes/quad.obj", "meshes/missing.obj"), "missing.obj.*not found"),
    (lambda x: x.replace('id="mat-itu_brick"', 'id="mat-unobtainium"', 1).replace(
        'ref id="mat-itu_brick"', 'ref id="mat-unobtainium"'), "unknown material 'unobtainium'"),
    (lambda x: x.replace('ref id="mat-custom"', 'ref id="mat-nothing"'), "unknown bsdf id 'mat-nothing'"),
    (lambda x: x.replace('type="rectangle"', 'type="sphere"'), "unsupported shape type 'sphere'"),
    (lambda x: x.replace('<rotate z="1" angle="30"/>', '<rotate z="1"/>'), "numeric angle"),
    (lambda x: x.replace('<translate x="1" y="-2" z="3"/>', '<shear x="1"/>'), "unsupported transform"),
    (lambda x: x.replace('value="0 -1 0 5  1 0 0 6  0 0 2 7  0 0 0 1"', 'value="1 2 3"'), "16"),
    (lambda x: x.replace('<string name="type" value="concrete"/>', ''), "lacks"),
    (lambda x: x.replace('<ref id="mat-itu_marble.001" name="bsdf"/>', ''), "has no material"),
])
def test_bad_xml_names_file_and_element(tmp_path, edit, match):
    xml = _hand_scene(tmp_path, edit(HAND_XML))
    with pytest.raises(SceneError, match=match) as e:
        rm.Scene.from_mitsuba(xml)
    assert "scene.xml" in str(e.value)


def test_bad_mesh_files(tmp_path):
    xml = _hand_scene(tmp_path)
    tri = tmp_path / "meshes" / "tri.ply"
    tri.write_bytes(b"")
    with pytest.raises(SceneError, match=r"shape 'mesh-translated'.*tri.ply.*empty"):
        rm.Scene.from_mitsuba(xml)
    tri.write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
                   "property float z\nend_header\n0 0 0\n1 0 0\n0 1 0\n")
    with pytest.raises(SceneError, match="tri.ply"):
        rm.Scene.from_mitsuba(xml)
    _ply(tri, [[0, 0, 0], [1, np.nan, 0], [0, 1, 0]], [[0, 1, 2]])
    with pytest.raises(SceneError, match="tri.ply.*(NaN|finite)"):
        rm.Scene.from_mitsuba(xml)


def test_missing_xml_and_ambiguous_folder(tmp_path):
    with pytest.raises(SceneError, match="not found"):
        rm.Scene.from_mitsuba(tmp_path / "none.xml")
    (tmp_path / "a.xml").write_text("<scene/>")
    (tmp_path / "b.xml").write_text("<scene/>")
    with pytest.raises(SceneError, match="one Mitsuba .xml"):
        rm.Scene.from_mitsuba(tmp_path)
    assert rm.Scene.from_mitsuba(tmp_path / "a.xml").n_triangles == 0


def test_failed_export_writes_nothing(tmp_path, monkeypatch):
    import radiomap.scene.mitsuba as mod

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(mod, "write_mesh_ply", boom)
    with pytest.raises(OSError):
        write_mitsuba(rich_scene(), tmp_path / "out")
    assert list(tmp_path.iterdir()) == []


def test_export_keeps_other_files(tmp_path):
    (tmp_path / "mx").mkdir()
    (tmp_path / "mx" / "README").write_text("keep me")
    write_mitsuba(rich_scene(), tmp_path / "mx")
    assert (tmp_path / "mx" / "README").read_text() == "keep me"


def test_round_trip_gives_same_paths(tmp_path):
    pytest.importorskip("radiomap.tracing")
    s = rm.Scene.load(SCENES / "t_junction")
    r = rm.Scene.from_mitsuba(write_mitsuba(s, tmp_path / "tj"))
    pa, pb = rm.trace(s, max_order=2), rm.trace(r, max_order=2)
    assert len(pa.delay_s) == len(pb.delay_s) > 0
    for f in ("delay_s", "order", "bs", "ue", "points", "aod", "aoa", "gain"):
        np.testing.assert_array_equal(np.asarray(getattr(pa, f)), np.asarray(getattr(pb, f)), err_msg=f)


def test_export_writes_thickness_and_scattering_coefficient(tmp_path):
    """Every bsdf carries thickness (default 10 m: a half-space, as radiomap traces) and scattering_coefficient;
    a material with the ITU coefficients stays an itu-radio-material whatever its thickness and S."""
    import xml.etree.ElementTree as ET

    from radiomap.scene.materials import DEFAULT_THICKNESS_M, ITU_MATERIALS, Material

    scene = rm.Scene.load(Path(__file__).resolve().parents[1] / "scenes" / "t_junction")
    b = ITU_MATERIALS["brick"]
    scene.add_material(Material("brick", b.a, b.b, b.c, b.d, b.freq_range_ghz, thickness_m=0.25,
                                scattering_coefficient=0.3))
    xml = write_mitsuba(scene, tmp_path / "x")
    bsdfs = {e.get("id"): e for e in ET.parse(xml).getroot().iter("bsdf")}
    fl = {k: {f.get("name"): float(f.get("value")) for f in e.iter("float")} for k, e in bsdfs.items()}
    assert bsdfs["mat-itu_brick"].get("type") == "itu-radio-material"
    assert fl["mat-itu_brick"] == {"thickness": 0.25, "scattering_coefficient": 0.3}
    assert fl["mat-itu_concrete"] == {"thickness": DEFAULT_THICKNESS_M, "scattering_coefficient": 0.0}
    back = rm.Scene.from_mitsuba(xml)
    m = back.material("brick")
    assert (m.thickness_m, m.scattering_coefficient) == (0.25, 0.3)


def test_export_marble_and_plywood_stay_itu_materials(tmp_path):
    """Regression: marble (Sionna RT's munich) was exported as a radio-material named mat-marble, which Sionna RT
    2.2 refuses; the ITU materials Sionna RT knows and radiomap's table lacks stay itu-radio-materials."""
    import xml.etree.ElementTree as ET

    from radiomap.scene.mitsuba import SIONNA_EXTRA_ITU

    scene = rm.Scene.load(Path(__file__).resolve().parents[1] / "scenes" / "t_junction")
    for name in ("marble", "plywood"):
        scene.add_material(SIONNA_EXTRA_ITU[name])
    scene.objects[0].material, scene.objects[1].material = "marble", "plywood"
    xml = write_mitsuba(scene, tmp_path / "x")
    bsdfs = {e.get("id"): e for e in ET.parse(xml).getroot().iter("bsdf")}
    for name in ("marble", "plywood"):
        b = bsdfs[f"mat-itu_{name}"]
        assert b.get("type") == "itu-radio-material"
        assert [e.get("value") for e in b.iter("string") if e.get("name") == "type"] == [name]
    back = rm.Scene.from_mitsuba(xml)
    assert back.objects[0].material == "marble" and back.material("marble") == SIONNA_EXTRA_ITU["marble"]
    # a marble with other coefficients is a custom material, written with its permittivity
    m = SIONNA_EXTRA_ITU["marble"]
    scene.add_material(type(m)("marble", m.a * 2, m.b, m.c, m.d, m.freq_range_ghz))
    bsdfs = {e.get("id"): e for e in ET.parse(write_mitsuba(scene, tmp_path / "y")).getroot().iter("bsdf")}
    assert bsdfs["mat-marble"].get("type") == "radio-material"


@pytest.mark.parametrize("field, value", [("thickness_m", 0.0), ("thickness_m", float("nan")),
                                          ("scattering_coefficient", 1.5), ("scattering_coefficient", -0.1)])
def test_material_rejects_bad_thickness_and_scattering(field, value):
    from radiomap.scene.materials import Material

    with pytest.raises(ValueError, match=field):
        Material("m", 2.0, **{field: value})
