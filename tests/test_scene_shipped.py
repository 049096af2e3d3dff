"""The scenes shipped in scenes/: in sync with their build scripts, geometry as in DESIGN.md."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

import radiomap as rm

from test_scene import assert_scenes_equal

SCENES = Path(__file__).resolve().parents[1] / "scenes"
C = 299_792_458.0


def _build(name, **kw) -> rm.Scene:
    spec = importlib.util.spec_from_file_location(f"scene_build_{name}", SCENES / name / "build.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.build(**kw)


@pytest.mark.parametrize("name", ["two_buildings", "t_junction"])
def test_saved_folder_matches_script(name):
    assert_scenes_equal(_build(name), rm.Scene.load(SCENES / name), exact=True)


def test_two_buildings_geometry():
    s = rm.Scene.load(SCENES / "two_buildings")
    assert s.frequency_hz == 28e9
    assert [o.name for o in s.objects] == ["building1", "building2"]
    b1, b2 = (o.mesh for o in s.objects)
    assert np.all(b1.vertices[:, 0] == -45.0) and np.all(b2.vertices[:, 0] == 40.0)
    for m, normal in ((b1, [1, 0, 0]), (b2, [-1, 0, 0])):  # facing the road
        assert m.n_triangles == 2
        np.testing.assert_allclose(m.normals(), [normal] * 2, atol=1e-15)
        assert m.vertices[:, 1].min() == 0.0 and m.vertices[:, 1].max() == 110.0
        assert m.vertices[:, 2].min() == 0.0 and m.vertices[:, 2].max() == 30.0
    np.testing.assert_array_equal(s.bs_positions, [[0, 100, 1.5]])
    ue = s.ue_positions
    assert ue.shape == (40, 3)
    np.testing.assert_array_equal(ue[[0, -1]], [[0, 50, 1.5], [0, 10, 1.5]])
    np.testing.assert_allclose(np.diff(ue[:, 1]), -40 / 39)
    assert s.trajectories[0].array == {"kind": "ura", "nx": 2, "nz": 2, "spacing_wl": 0.5}
    assert s.base_stations[0].array["nx"] == 1 and s.base_stations[0].array["nz"] == 1
    assert "110" in s.description


def _boxes(s):
    out = {}
    for o in s.objects:
        if o.name.startswith("building"):
            out[o.name] = (o.mesh.vertices.min(axis=0), o.mesh.vertices.max(axis=0))
    return out


def test_t_junction_geometry_and_devices_on_streets():
    s = rm.Scene.load(SCENES / "t_junction")
    assert s.frequency_hz == 27.2e9
    boxes = _boxes(s)
    np.testing.assert_array_equal(boxes["building_a"][0], [15, -70, 0])
    np.testing.assert_array_equal(boxes["building_a"][1], [65, 70, 30])
    np.testing.assert_array_equal(boxes["building_b"][0], [-70, 10, 0])
    np.testing.assert_array_equal(boxes["building_c"][1], [-10, -10, 30])
    assert all(s.material(o.material).name == "brick" for o in s.objects if o.name.startswith("building"))
    assert s.objects[s.object_index("ground")].mesh.normals()[0, 2] == 1.0
    np.testing.assert_array_equal(s.bs_positions, [[0, 0, 15], [0, -70, 15], [0, 70, 15], [-70, 0, 15]])
    assert all(b.array == {"kind": "ura", "nx": 8, "nz": 8, "spacing_wl": 0.5} for b in s.base_stations)
    # Each BS looks along a street: its boresight points into free space for at least 20 m.
    for b in s.base_stations:
        ahead = b.position + np.outer(np.linspace(1, 20, 20), b.rotation[:, 0])
        for lo, hi in boxes.values():
            assert not np.any(np.all((ahead > lo) & (ahead < hi), axis=1)), b.name
    lens = [len(t) for t in s.trajectories]
    assert lens == [29, 28, 28]
    ue1, ue2, ue3 = (t.positions for t in s.trajectories)
    np.testing.assert_array_equal(ue1[[0, -1]], [[2, -70, 1.5], [2, 70, 1.5]])
    np.testing.assert_array_equal(ue2[0], [-70, -2, 1.5])
    np.testing.assert_array_equal(ue3[0], [-2, 70, 1.5])
    for t in (ue1, ue2, ue3):
        np.testing.assert_allclose(t[:, 2], 1.5)
        steps = np.linalg.norm(np.diff(t, axis=0), axis=1)
        assert np.all(steps <= 5.0 + 1e-12) and np.all(steps > 3.5)  # the corner step cuts the corner
    # No device strictly inside (or on) a building footprint: at least 1 m from every box.
    pts = np.concatenate([s.bs_positions, s.ue_positions])
    for lo, hi in boxes.values():
        gap = np.maximum(lo[:2] - pts[:, :2], pts[:, :2] - hi[:2]).max(axis=1)
        assert gap.min() >= 1.0


def test_shipped_devices_outside_raycast():
    pytest.importorskip("radiomap.geometry.raycast")
    for name in ("two_buildings", "t_junction"):
        rm.Scene.load(SCENES / name).check_devices_outside()


def test_two_buildings_trace_gives_exactly_the_expected_paths():
    """LoS, one reflection per facade and the two double bounces, delays from image sources."""
    pytest.importorskip("radiomap.tracing")
    s = rm.Scene.load(SCENES / "two_buildings")
    paths = rm.trace(s, max_order=2)
    ue = s.ue_positions
    bs = s.bs_positions[0]

    def mirror(p, x0):
        q = np.array(p, dtype=float)
        q[0] = 2 * x0 - q[0]
        return q

    images = {0: [bs], 1: [mirror(bs, -45), mirror(bs, 40)],
              2: [mirror(mirror(bs, -45), 40), mirror(mirror(bs, 40), -45)]}
    order = np.asarray(paths.order)
    for u in range(len(ue)):
        sel = np.asarray(paths.ue) == u
        assert sorted(order[sel].tolist()) == [0, 1, 1, 2, 2], u
        for k, imgs in images.items():
            expect = np.sort([np.linalg.norm(ue[u] - im) / C for im in imgs])
            got = np.sort(np.asarray(paths.delay_s)[sel & (order == k)])
            np.testing.assert_allclose(got, expect, rtol=1e-9, atol=1e-13)
