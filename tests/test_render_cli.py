"""``radiomap render`` and ``radiomap demo``."""
from __future__ import annotations

import numpy as np
import pytest

import radiomap as rm
from radiomap.render import offscreen
from radiomap.cli import main
from test_render_2d import box_scene, make_paths


@pytest.fixture
def scene_dir(tmp_path):
    s = box_scene(with_ground=True)
    return s, s.save(tmp_path / "scene")


def png_size(path) -> tuple[int, int]:
    import matplotlib.image as mpimg

    h, w = mpimg.imread(path).shape[:2]
    return w, h


def test_render_2d_writes_png_of_requested_size(scene_dir, tmp_path, capsys):
    s, folder = scene_dir
    p = make_paths(s.bs_positions, s.ue_positions, [(0, 0, 0), (0, 1, 1, [20.0, 7.0, 1.0])])
    p.save(tmp_path / "p.npz")
    out = tmp_path / "figs" / "a.png"
    assert main(["render", str(folder), "--paths", str(tmp_path / "p.npz"), "-o", str(out), "--view", "2d",
                 "--size", "500x300", "--max-paths", "1"]) == 0
    assert png_size(out) == (500, 300)
    assert "wrote" in capsys.readouterr().out


def test_render_bad_inputs_write_nothing(scene_dir, tmp_path, capsys):
    s, folder = scene_dir
    out = tmp_path / "b.png"
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not an npz")
    assert main(["render", str(folder), "--paths", str(bad), "-o", str(out), "--view", "2d"]) == 2
    assert "bad.npz" in capsys.readouterr().err
    other = make_paths(np.zeros((3, 3)), s.ue_positions, [(0, 0, 0)])  # traced with 3 BSs
    other.save(tmp_path / "other.npz")
    assert main(["render", str(folder), "--paths", str(tmp_path / "other.npz"), "-o", str(out), "--view", "2d"]) == 2
    assert "3 base stations" in capsys.readouterr().err
    assert main(["render", str(folder), "-o", str(out), "--size", "big"]) == 2
    assert "WIDTHxHEIGHT" in capsys.readouterr().err
    assert main(["render", str(tmp_path / "nowhere"), "-o", str(out)]) == 2
    assert main(["render", str(folder), "-o", str(tmp_path / "c.jpg"), "--view", "2d"]) == 2
    assert sorted(f.name for f in tmp_path.iterdir()) == ["bad.npz", "other.npz", "scene"]


def test_render_falls_back_to_2d_without_renderer(scene_dir, tmp_path, capsys, monkeypatch):
    _, folder = scene_dir

    def missing(name):
        raise OSError(name)

    monkeypatch.setattr(offscreen, "_load_library", missing)
    out = tmp_path / "fb.png"
    assert main(["render", str(folder), "-o", str(out), "--size", "400x300"]) == 0
    cap = capsys.readouterr()
    assert "mesa-vulkan-drivers" in cap.err and "2D top view instead" in cap.err
    assert "2d view" in cap.out and png_size(out) == (400, 300)


def test_render_help_has_examples(capsys):
    with pytest.raises(SystemExit):
        main(["render", "--help"])
    assert "examples:" in capsys.readouterr().out


def test_demo_traces_and_writes_files(scene_dir, tmp_path, capsys, monkeypatch):
    _, folder = scene_dir
    monkeypatch.setenv("RADIOMAP_NO_3D", "1")
    out = tmp_path / "demo"
    assert main(["demo", "--scene", str(folder), "-o", str(out), "--size", "320x240", "--max-order", "1",
                 "--no-map"]) == 0
    cap = capsys.readouterr()
    assert sorted(f.name for f in out.iterdir() if f.name != ".radiomap-manifest.json") == ["paths.npz", "scene_oblique.png", "scene_top.png"]
    paths = rm.Paths.load(out / "paths.npz")
    direct = rm.trace(rm.Scene.load(folder), max_order=1)
    assert paths == direct
    assert png_size(out / "scene_top.png") == (320, 240) == png_size(out / "scene_oblique.png")
    assert f"traced {len(paths)} paths" in cap.out and "LoS" in cap.out and "delay range" in cap.out
    assert "wrote:" in cap.out and "2D fallback" in cap.out


def test_demo_main_job_writes_the_radio_map(tmp_path, capsys, monkeypatch):
    """The demo's radio map is run 0 of the pilot-based chain (true paths + noise with --fast): its table shows
    that run's figures, and map.png and the mapped cloud are written."""
    from radiomap import scenes
    from radiomap.mapping import RadioCloud
    from radiomap.pipelines.pilot_based import PilotBasedConfig, prepare, run_once

    monkeypatch.setenv("RADIOMAP_NO_3D", "1")
    out = tmp_path / "demo"
    assert main(["demo", "-o", str(out), "--fast", "--size", "480x360"]) == 0
    cap = capsys.readouterr().out
    cfg = PilotBasedConfig(measurements="true-noisy")
    r = run_once(prepare(cfg, scenes.load("t_junction")), cfg, 0)
    assert f"{r['ips_total']}" in cap and f"{r['ips_kept']} kept" in cap
    assert f"precision {r['outlier_precision']:.3f}" in cap
    assert png_size(out / "map.png") == (480, 360)
    cloud = RadioCloud.load(out / "map" / "cloud.ply")
    assert len(cloud) == r["ips_total"] and int(cloud.attr("kept").sum()) == r["ips_kept"]


def test_demo_default_scene_is_t_junction():
    from radiomap import scenes
    from radiomap.cli.demo import load_demo_scene

    scene, source = load_demo_scene(None)
    assert scene.name == "t_junction" and len(scene.base_stations) == 4
    assert source == str(scenes.path("t_junction"))  # the copy installed with the package
