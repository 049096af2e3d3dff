"""3D rendering in radiomap.render: renderer checks, geometry assembly, camera framing, and real renders.

The real off-screen renders run only with ``RADIOMAP_TEST_3D=1``: on a CPU-only machine Filament on
Mesa llvmpipe compiles its shaders on first use (minutes on a loaded 2-core box), which does not
fit the test budget. Everything up to the Open3D call (primitives, camera, projection, legend) is
tested here without a renderer through a stand-in for the render step.
"""
from __future__ import annotations

import os

import numpy as np
import pytest

import radiomap as rm
from radiomap import render
from radiomap.render import offscreen, scene3d
from test_render_2d import box_scene, make_paths

REAL_3D = bool(os.environ.get("RADIOMAP_TEST_3D"))


def test_missing_libraries_raise_clear_error(monkeypatch):
    def missing(name):
        raise OSError(f"{name}: cannot open shared object file")

    monkeypatch.setattr(offscreen, "_load_library", missing)
    with pytest.raises(render.RendererUnavailable, match="libvulkan1 mesa-vulkan-drivers") as e:
        render.check_renderer()
    assert isinstance(e.value, RuntimeError)
    assert "libvulkan.so.1" in str(e.value) and "libEGL.so.1" in str(e.value)
    with pytest.raises(render.RendererUnavailable, match="mesa-vulkan-drivers"):
        render.render_scene_3d(box_scene(), size=(128, 96))


def test_no_icd_falls_back_to_egl_or_raises(monkeypatch):
    loaded = []
    monkeypatch.setattr(offscreen, "_load_library", lambda name: loaded.append(name))
    monkeypatch.setattr(offscreen, "_vulkan_icds", lambda: [])
    assert render.check_renderer() == "egl"
    assert loaded == ["libvulkan.so.1", "libEGL.so.1"]
    monkeypatch.setenv("RADIOMAP_NO_3D", "1")
    with pytest.raises(render.RendererUnavailable, match="RADIOMAP_NO_3D"):
        render.check_renderer()


def test_renderer_crash_and_timeout_become_renderer_unavailable(monkeypatch):
    """The child process's failures are reported as RendererUnavailable (so the CLI can fall back)."""
    import subprocess

    monkeypatch.setattr(offscreen, "check_renderer", lambda: "vulkan")

    class Done:
        returncode, stdout, stderr = -11, b"", b"Segmentation fault\n"

    monkeypatch.setattr(subprocess, "run", lambda *a, **k: Done())
    with pytest.raises(render.RendererUnavailable, match="crashed.*-11"):
        render.render_3d(box_scene(), size=(128, 96))

    def slow(*a, **k):
        raise subprocess.TimeoutExpired("python", k["timeout"])

    monkeypatch.setattr(subprocess, "run", slow)
    monkeypatch.setenv("RADIOMAP_RENDER_TIMEOUT", "7")
    with pytest.raises(render.RendererUnavailable, match="within 7 s"):
        render.render_3d(box_scene(), size=(128, 96))


def test_child_process_protocol_is_exact_and_refuses_pickle():
    """Requests and answers of the render child travel as .npz (no pickle), bit for bit."""
    import pickle

    prims = [offscreen.Primitive("m", "mesh", np.random.default_rng(0).normal(size=(4, 3)), np.array([0.1, 0.2, 0.3]),
                                 np.array([[0, 1, 2], [1, 2, 3]]), "defaultUnlit", 1.5, 0.35),
             offscreen.Primitive("p", "points", np.zeros((0, 3)), np.zeros((0, 3)), None, "defaultUnlit", 4.0)]
    camera = {"projection": "perspective", "fov_deg": 40.0, "near": np.float64(0.1) / 3, "far": 1e3 / 7,
              "centre": np.array([1.0, 2.0, 3.0]) / 3, "eye": np.ones(3), "up": np.array([0.0, 0.0, 1.0])}
    size, back, cam = offscreen._decode_request(offscreen._encode_request((200, 100), prims, camera))
    assert size == (200, 100) and cam.keys() == camera.keys() and cam["projection"] == "perspective"
    for k in ("fov_deg", "near", "far", "centre", "eye", "up"):
        assert np.array_equal(cam[k], camera[k])
    for a, b in zip(prims, back):
        assert (a.name, a.kind, a.shader, a.width, a.alpha) == (b.name, b.kind, b.shader, b.width, b.alpha)
        assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.color, b.color)
        assert (a.triangles is None and b.triangles is None) or np.array_equal(a.triangles, b.triangles)
    img = np.arange(24, dtype=np.uint8).reshape(2, 4, 3)
    status, (i2, v2, p2) = offscreen._decode_result(offscreen._encode_result((img, np.eye(4), 2 * np.eye(4))))
    assert status == "ok" and i2.dtype == np.uint8 and np.array_equal(i2, img) and np.array_equal(p2, 2 * np.eye(4))
    err = offscreen._decode_result(offscreen._encode_result(error=offscreen.RendererUnavailable("no driver")))
    assert err == ("error", ("RendererUnavailable", "no driver"))
    with pytest.raises(ValueError, match="pickle"):
        offscreen._decode_request(pickle.dumps(((200, 100), prims, camera)))


def test_feature_edges_of_a_box_and_a_quad():
    from radiomap.scene.builders import box_mesh, ground_mesh

    b = box_mesh((0, 0, 0), (2, 4, 6))
    e = render.feature_edges(b.vertices, b.triangles)
    assert len(e) == 12  # the diagonals of the faces are not creases
    assert sorted(np.round(np.linalg.norm(e[:, 1] - e[:, 0], axis=1)).tolist()) == [2] * 4 + [4] * 4 + [6] * 4
    g = ground_mesh((0, 10, 0, 5))
    assert len(render.feature_edges(g.vertices, g.triangles)) == 4  # boundary only
    assert render.feature_edges(np.zeros((0, 3)), np.zeros((0, 3), int)).shape == (0, 2, 3)


def test_sphere_mesh_is_closed_and_round():
    v, f = scene3d._sphere_mesh(8)
    assert np.allclose(np.linalg.norm(v, axis=1), 1.0)
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    assert np.all(counts == 2)  # watertight
    tri = v[f]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert np.all(np.einsum("ij,ij->i", n, tri.mean(axis=1)) > 0)  # outward
    vs, fs = scene3d._spheres(np.array([[1.0, 2.0, 3.0], [10, 0, 0]]), 0.5, 8)
    assert len(vs) == 2 * len(v) and len(fs) == 2 * len(f)
    assert np.allclose(np.linalg.norm(vs[: len(v)] - [1, 2, 3], axis=1), 0.5)


def test_oblique_camera_frames_every_corner():
    lo, hi = np.array([-100.0, -100, 0]), np.array([100.0, 100, 30])
    for az, el in [(-120, 35), (0, 10), (45, 80)]:
        eye, ctr, up, far = scene3d._camera_oblique(lo, hi, 4 / 3, 40.0, az, el)
        fwd = (ctr - eye) / np.linalg.norm(ctr - eye)
        right = np.cross(fwd, up)
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        rel = corners - eye
        depth = rel @ fwd
        assert np.all(depth > 0) and np.all(depth < far)
        tv = np.tan(np.deg2rad(20.0))
        u, v = (rel @ right) / depth / (tv * 4 / 3), (rel @ up) / depth / tv
        assert np.all(np.abs(u) <= 1.0) and np.all(np.abs(v) <= 1.0)  # inside the frustum
        assert max(np.abs(u).max(), np.abs(v).max()) > 0.9  # and tight


class _Capture:
    """Stand-in for the render step: records the primitives, returns a synthetic image and matrices."""

    def __init__(self):
        self.prims, self.camera = None, None

    def __call__(self, size, prims, camera, isolate=None):
        self.prims, self.camera = prims, camera
        w, h = size
        img = np.full((h, w, 3), 255, np.uint8)
        img[h // 3: 2 * h // 3, w // 3: 2 * w // 3] = (200, 100, 50)
        return img, np.eye(4), np.eye(4)


def test_render_3d_assembles_materials_paths_devices_clouds_and_hulls(monkeypatch):
    cap = _Capture()
    monkeypatch.setattr(scene3d, "run_render", cap)
    s = box_scene("glass", with_ground=True)
    p = make_paths(s.bs_positions, s.ue_positions, [(0, 0, 0), (0, 1, 1, [20.0, 7.0, 1.0]), (0, 2, -1, [9.0, 9.0, 9.0])])
    from radiomap.scene.builders import box_mesh

    hull = box_mesh((20, 10, 5), (12, 8, 10))
    res = render.render_3d(s, paths=p, clouds={"RPs": np.array([[1.0, 2, 3], [np.nan, 0, 0]])}, hulls=[hull],
                           size=(200, 150))
    assert res.image.shape == (150, 200, 3)
    names = {q.name: q for q in cap.prims}
    glass = render.to_rgb(render.MATERIAL_COLORS["glass"])
    box = s.objects[0].mesh
    up = box.normals()[:, 2] > 0.99
    assert names["obj0"].color.shape == (12, 3)
    want_roof = glass * (render.AMBIENT + (1 - render.AMBIENT) * render.LIGHT_DIRECTION[2])
    assert np.allclose(names["obj0"].color[up], want_roof)  # baked two-sided Lambert shading
    assert np.all(names["obj0"].color <= glass + 1e-12) and np.all(names["obj0"].color >= render.AMBIENT * glass - 1e-12)
    g = s.objects[1].mesh
    assert np.all(names["obj1"].color > render.shade_faces(g.vertices, g.triangles, render.MATERIAL_COLORS[
        "medium_dry_ground"]))  # ground lighter than its material
    assert np.allclose(names["paths0"].color, render.to_rgb(render.ORDER_COLORS[0]))
    assert names["paths0"].vertices.shape == (1, 2, 3) and names["paths1"].vertices.shape == (2, 2, 3)
    assert np.allclose(names["paths-1"].color, render.to_rgb(render.ORDER_COLORS[-1]))
    assert names["cloud0"].vertices.shape == (1, 3)  # NaN row dropped
    assert names["hull0"].shader == "defaultLitTransparency" and len(names["hull0_edges"].vertices) == 12
    assert names["bs"].kind == "mesh" and names["edges"].kind == "lines"
    labels = [entry[0] for entry in res.legend]
    for want in ("glass", "ground: medium_dry_ground", "LoS (1 paths)", "1 bounce (1 paths)", "scatter (1 paths)",
                 "RPs (1 points)", "hull (1)".replace("hull", "hulls")):
        assert want in labels
    assert [t for t, _ in res.labels] == ["bs0", "ue0"]
    # Top view: telephoto straight down, extent covers the content with the image's aspect ratio.
    res = render.render_3d(s, view="top", size=(200, 100))
    cam = cap.camera
    assert cam["fov_deg"] <= 1.0 and np.allclose(cam["eye"][:2], cam["centre"][:2]) and cam["eye"][2] > 1000
    half_h = np.tan(np.deg2rad(cam["fov_deg"] / 2)) * (cam["eye"][2] - cam["centre"][2])
    assert res.extent[3] - res.extent[2] == pytest.approx(2 * half_h)
    x0, x1, y0, y1 = res.extent
    assert (x1 - x0) / (y1 - y0) == pytest.approx(2.0)
    lo, hi = s.bounds()
    assert x0 < lo[0] and x1 > hi[0] and y0 < lo[1] and y1 > hi[1]
    with pytest.raises(ValueError, match="view"):
        render.render_3d(s, view="side")


def test_figure_3d_has_requested_size_and_legend(monkeypatch, tmp_path):
    monkeypatch.setattr(scene3d, "run_render", _Capture())
    s = box_scene()
    out = tmp_path / "f.png"
    img = render.render_scene_3d(s, size=(640, 480), out=out, title="my title")
    import matplotlib.image as mpimg

    assert mpimg.imread(out).shape[:2] == (480, 640) and img.shape == (480, 640, 3)
    fig = render.figure_3d(s, size=(640, 480))
    texts = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "brick" in texts and any(t.startswith("UE ue0") for t in texts)
    assert "black bar" in " ".join(t.get_text() for t in fig.texts)


def test_projection_matches_pixels():
    """Render3D.project with OpenGL matrices: the centre maps to the image centre, corners to the corners."""
    from radiomap.render import Render3D

    proj = np.diag([0.1, 0.2, -0.01, 1.0])  # orthographic: x in [-10, 10], y in [-5, 5]
    r = Render3D(np.zeros((100, 200, 3), np.uint8), "top", np.eye(4), proj)
    px, ok = r.project(np.array([[0.0, 0, 0], [-10, 5, 0], [10, -5, 0], [30, 0, 0]]))
    assert np.allclose(px[:3], [[100, 50], [0, 0], [200, 100]])
    assert ok.tolist() == [True, True, True, False]


@pytest.mark.skipif(not REAL_3D, reason="real Open3D renders only with RADIOMAP_TEST_3D=1 (slow on CPU)")
def test_real_top_render_shows_box_and_los_line():
    s = rm.Scene(name="real")
    s.add_box("b", center=(20.0, 10.0, 5.0), size=(10.0, 6.0, 10.0), material="metal")
    s.add_base_station((0.0, -20.0, 2.0))
    s.add_trajectory([[40.0, -20.0, 1.5]])
    p = make_paths(s.bs_positions, s.ue_positions, [(0, 0, 0)])
    res = render.render_3d(s, paths=p, view="top", size=(320, 240))
    img = res.image.astype(float)
    assert res.image.shape == (240, 320, 3) and img.std() > 5
    px, front = res.project(np.array([[20.0, 10.0, 10.0]]))
    assert front[0]
    c, r = px[0]
    roof = img[int(r) - 2:int(r) + 3, int(c) - 2:int(c) + 3].reshape(-1, 3).mean(axis=0)
    palette = {k: render.to_rgb(v) * 255 for k, v in render.MATERIAL_COLORS.items()}
    assert min(palette, key=lambda k: np.linalg.norm(palette[k] - roof)) == "metal"
    red = render.to_rgb(render.ORDER_COLORS[0]) * 255
    (c0, r0), (c1, _) = res.project(np.array([[10.0, -20.0, 2.0], [30.0, -20.0, 2.0]]))[0]
    band = img[int(round(r0)) - 1:int(round(r0)) + 2, int(c0):int(c1)]
    assert (np.abs(band - red).max(axis=2) < 60).any(axis=0).mean() > 0.9  # the LoS line crosses that row
    far = img[int(round(r0)) - 40, int(c0):int(c1)]
    assert not (np.abs(far - red).max(axis=1) < 60).any()
