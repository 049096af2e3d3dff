"""``radiomap scene``: build, city, info, convert; failures write nothing."""
from __future__ import annotations

from pathlib import Path

import pytest

import radiomap as rm
from radiomap.cli import main

from test_scene import assert_scenes_equal

SCENES = Path(__file__).resolve().parents[1] / "scenes"

SCRIPT = '''
import radiomap as rm

def build(height=10.0, name="scripted"):
    s = rm.Scene(name=name, frequency_hz=28e9)
    s.add_box("b", (0, 0, height / 2), (10, 10, height))
    s.add_base_station((20, 0, 5))
    s.add_trajectory([[-20, -20, 1.5], [20, -20, 1.5]], count=5)
    return s
'''


@pytest.fixture
def in_tmp(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    return tmp_path


def test_build_script_with_args(in_tmp, capsys):
    (in_tmp / "s.py").write_text(SCRIPT)
    assert main(["scene", "build", "s.py", "-o", "out", "--arg", "height=25.5", "--arg", 'name="tall"']) == 0
    s = rm.Scene.load(in_tmp / "out")
    assert s.name == "tall" and s.objects[0].mesh.vertices[:, 2].max() == 25.5
    assert "wrote out" in capsys.readouterr().out


@pytest.mark.parametrize("body,match", [
    (SCRIPT + "\ndef build(**kw):\n    raise RuntimeError('no bricks left')\n", "RuntimeError: no bricks left"),
    ("x = 1\n", "must define build"),
    ("def build():\n    return 42\n", "must return a radiomap.Scene; got int"),
    ("def build(:\n", "failed while loading"),
    (SCRIPT.replace("(20, 0, 5)", "(1, 1, 5)"), "base station 0 .* inside object 'b'"),
    (SCRIPT.replace('(10, 10, height))', '(10, 10, height), material="cheese")'), "unknown material 'cheese'"),
])
def test_failing_script_writes_nothing(in_tmp, capsys, body, match):
    import re

    (in_tmp / "bad.py").write_text(body)
    assert main(["scene", "build", "bad.py", "-o", "out"]) == 2
    err = capsys.readouterr().err
    assert re.search(match, err), err
    assert not (in_tmp / "out").exists()
    assert sorted(p.name for p in in_tmp.iterdir()) == ["bad.py"]


def test_failing_build_keeps_existing_output(in_tmp, capsys):
    (in_tmp / "s.py").write_text(SCRIPT)
    assert main(["scene", "build", "s.py", "-o", "out"]) == 0
    before = (in_tmp / "out" / "scene.toml").read_bytes()
    (in_tmp / "s.py").write_text(SCRIPT + "\ndef build():\n    raise ValueError('broken')\n")
    assert main(["scene", "build", "s.py", "-o", "out"]) == 2
    assert (in_tmp / "out" / "scene.toml").read_bytes() == before


def test_refuses_current_folder_and_file_outputs(in_tmp, capsys):
    (in_tmp / "s.py").write_text(SCRIPT)
    assert main(["scene", "build", "s.py", "-o", "."]) == 2
    assert main(["scene", "build", "s.py", "-o", "x.toml"]) == 2
    assert "refusing" in capsys.readouterr().err
    assert sorted(p.name for p in in_tmp.iterdir()) == ["s.py"]


def test_build_from_folder_and_xml_and_convert_round_trip(in_tmp, capsys):
    assert main(["scene", "build", str(SCENES / "t_junction"), "-o", "tj"]) == 0
    assert (in_tmp / "tj" / "scene.toml").read_bytes() == (SCENES / "t_junction" / "scene.toml").read_bytes()
    assert main(["scene", "convert", "tj", "tjm"]) == 0
    assert (in_tmp / "tjm" / "scene.xml").exists()
    assert main(["scene", "convert", "tjm/scene.xml", "tj2"]) == 0
    assert_scenes_equal(rm.Scene.load(SCENES / "t_junction"), rm.Scene.load(in_tmp / "tj2"))
    assert main(["scene", "build", "tjm/scene.xml", "-o", "tj3"]) == 0
    assert_scenes_equal(rm.Scene.load(SCENES / "t_junction"), rm.Scene.load(in_tmp / "tj3"))
    assert main(["scene", "convert", "tj", "tj4/scene.xml"]) == 0
    assert (in_tmp / "tj4" / "scene.xml").exists()
    assert main(["scene", "convert", "missing", "x"]) == 2
    assert not (in_tmp / "x").exists()


def test_info(capsys):
    assert main(["scene", "info", str(SCENES / "t_junction")]) == 0
    out = capsys.readouterr().out
    for text in ("building_a", "12 triangles", "brick", "bs3", "ue2: 28 samples", "nx=8", "ground"):
        assert text in out, text


def test_city(in_tmp, capsys):
    assert main(["scene", "city", "-o", "c", "--buildings", "4", "--ue", "20", "--bs", "2", "--seed", "3"]) == 0
    s = rm.Scene.load(in_tmp / "c")
    assert len(s.base_stations) == 2 and len(s.ue_positions) == 20 and len(s.objects) == 5


@pytest.mark.parametrize("sub", [[], ["build"], ["city"], ["info"], ["convert"]])
def test_help_has_examples(capsys, sub):
    with pytest.raises(SystemExit) as e:
        main(["scene", *sub, "--help"])
    assert e.value.code == 0
    assert "examples:" in capsys.readouterr().out


def test_build_into_the_scripts_own_folder_keeps_the_script(in_tmp, capsys):
    import shutil

    shutil.copytree(SCENES / "two_buildings", in_tmp / "tb")
    script = (in_tmp / "tb" / "build.py").read_text()
    (in_tmp / "tb" / "meshes" / "old.ply").write_bytes(b"stale")
    assert main(["scene", "build", "tb/build.py", "-o", "tb"]) == 0
    assert (in_tmp / "tb" / "build.py").read_text() == script
    assert sorted(p.name for p in (in_tmp / "tb" / "meshes").iterdir()) == ["building1.ply", "building2.ply"]
    assert (in_tmp / "tb" / "scene.toml").read_bytes() == (SCENES / "two_buildings" / "scene.toml").read_bytes()
