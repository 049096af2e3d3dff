"""The shipped scenes inside the package equal the saved top-level scenes/ folders, and the resolver finds
scenes by folder, by XML file and by name from any directory."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

import radiomap as rm
from radiomap import scenes

ROOT = Path(__file__).resolve().parents[1]


def test_package_copies_equal_the_source_folders():
    src = sorted(p.name for p in (ROOT / "scenes").iterdir() if (p / "scene.toml").is_file())
    assert scenes.names() == src
    for name in src:
        a, b = ROOT / "scenes" / name, scenes.path(name)
        files_a = sorted(str(p.relative_to(a)) for p in a.rglob("*") if p.is_file() and p.name != "build.py")
        files_b = sorted(str(p.relative_to(b)) for p in b.rglob("*") if p.is_file())
        assert files_a == files_b, name
        for f in files_a:
            assert (a / f).read_bytes() == (b / f).read_bytes(), f"{name}/{f} differs: re-copy scenes/{name}"


def test_resolver_forms(tmp_path):
    s = scenes.load("two_buildings")
    ref = rm.Scene.load(ROOT / "scenes" / "two_buildings")
    assert s.to_dict() == ref.to_dict() and s.n_triangles == ref.n_triangles
    assert scenes.resolve(ROOT / "scenes" / "t_junction") == ROOT / "scenes" / "t_junction"
    assert scenes.resolve(ROOT / "scenes" / "t_junction" / "scene.toml") == ROOT / "scenes" / "t_junction"
    xml = s.to_mitsuba(tmp_path / "mx")
    assert scenes.resolve(xml) == xml
    back = scenes.load(xml)
    assert back.n_triangles == s.n_triangles and len(back.base_stations) == len(s.base_stations)
    with pytest.raises(ValueError, match=r"no_such_scene: not a scene.*shipped scenes: \['t_junction'"):
        scenes.resolve("no_such_scene")
    with pytest.raises(ValueError, match="no shipped scene 'x'"):
        scenes.path("x")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="not a scene"):
        scenes.resolve(tmp_path / "empty")


def test_shipped_name_works_from_another_directory(tmp_path):
    code = "from radiomap import scenes; s = scenes.load('t_junction'); print(len(s.base_stations), s.n_triangles)"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True,
                         check=True).stdout.split()
    assert out[0] == "4" and int(out[1]) > 0
