"""2D figures (matplotlib top views), path polylines and display selection in radiomap.render."""
from __future__ import annotations

import numpy as np
import pytest

import radiomap as rm
from radiomap import render
from radiomap.tracing.paths import PATH_FIELDS


def make_paths(bs_positions, ue_positions, rows) -> rm.Paths:
    """Paths from rows (bs, ue, order, [points...]) with the device metadata filled in."""
    n = len(rows)
    d = {k: np.full((n, *shape), fill, dtype=dtype) for k, (shape, dtype, fill) in PATH_FIELDS.items()}
    bs_positions, ue_positions = np.asarray(bs_positions, float), np.asarray(ue_positions, float)
    for i, row in enumerate(rows):
        b, u, o, *pts = row
        d["bs"][i], d["ue"][i], d["order"][i] = b, u, o
        for k, p in enumerate(pts):
            d["points"][i, k] = p
        chain = np.array([bs_positions[b], *pts, ue_positions[u]])
        d["length_m"][i] = np.linalg.norm(np.diff(chain, axis=0), axis=1).sum()
        d["delay_s"][i] = d["length_m"][i] / 299_792_458.0
        d["gain"][i] = 1.0 / d["length_m"][i]
    return rm.Paths(**d, bs_positions=bs_positions, ue_positions=ue_positions,
                    bs_rotations=np.tile(np.eye(3), (len(bs_positions), 1, 1)),
                    ue_rotations=np.tile(np.eye(3), (len(ue_positions), 1, 1)),
                    ue_trajectory=np.zeros(len(ue_positions), dtype=np.int64), ue_times_s=np.arange(len(ue_positions)))


def box_scene(material="brick", with_ground=False) -> rm.Scene:
    s = rm.Scene(name="box")
    s.add_box("b", center=(20.0, 10.0, 5.0), size=(10.0, 6.0, 10.0), material=material)
    if with_ground:
        s.add_ground((-10.0, 40.0, -10.0, 30.0))
    s.add_base_station((0.0, 0.0, 2.0))
    s.add_trajectory([[0.0, 20.0, 1.5], [30.0, 20.0, 1.5]], count=4)
    return s


def data_to_pixel(ax, fig, xy) -> tuple[int, int]:
    """(row, col) pixel of a data point in the figure_to_array image."""
    x, y = ax.transData.transform(np.asarray(xy, float))
    h = fig.canvas.get_width_height()[1]
    return int(round(h - y)), int(round(x))


def test_styles_are_stable_and_distinct():
    assert render.material_color("brick") == render.MATERIAL_COLORS["brick"]
    assert render.material_color("itu_BRICK") == render.MATERIAL_COLORS["brick"]
    assert render.material_color("my_paint") == render.material_color("my_paint")
    assert len({render.order_color(o) for o in (0, 1, 2, -1)}) == 4
    assert render.order_name(0) == "LoS" and render.order_name(-1) == "scatter" and render.order_name(5) == "order 5"
    assert np.allclose(render.to_rgb("#ff0000"), [1, 0, 0])
    with pytest.raises(ValueError, match="not a colour"):
        render.to_rgb("nope")


def test_footprint_of_box_and_walls():
    s = box_scene(with_ground=True)
    s.add_walls("w", np.array([[[0.0, -5.0], [10.0, -5.0]]]), height=8.0)
    fps = {fp.name: fp for fp in render.object_footprints(s)}
    assert fps["b"].polygon.area == pytest.approx(60.0)
    assert fps["b"].polygon.bounds == pytest.approx((15.0, 7.0, 25.0, 13.0))
    assert not fps["b"].is_ground and fps["ground"].is_ground
    assert fps["ground"].polygon.area == pytest.approx(50.0 * 40.0)
    assert fps["w"].polygon.is_empty and fps["w"].lines.length == pytest.approx(10.0)
    # Drawing order: ground first.
    assert render.object_footprints(s)[0].name == "ground"


def test_footprint_with_hole():
    from shapely.geometry import Polygon

    s = rm.Scene()
    s.add_extruded("court", Polygon([(0, 0), (20, 0), (20, 20), (0, 20)], [[(5, 5), (15, 5), (15, 15), (5, 15)]]), 10.0)
    fp = render.object_footprints(s)[0]
    assert fp.polygon.area == pytest.approx(400.0 - 100.0)
    assert len(fp.polygon.interiors) == 1


def test_path_segments_match_naive_chains():
    bs, ue = [[0.0, 0.0, 2.0]], [[10.0, 0.0, 1.5], [20.0, 5.0, 1.5]]
    p = make_paths(bs, ue, [(0, 0, 0), (0, 1, 1, [5.0, 8.0, 1.0]), (0, 1, 2, [3.0, 8.0, 1.0], [9.0, -4.0, 1.0]),
                            (0, 0, -1, [4.0, 4.0, 0.0])])
    seg, idx = render.path_segments(p)
    assert idx.tolist() == [0, 1, 1, 2, 2, 2, 3, 3]
    for i in range(len(p)):
        pts = [q for q in p.points[i] if np.all(np.isfinite(q))]
        chain = np.array([bs[0], *pts, ue[p.ue[i]]])
        assert np.array_equal(seg[idx == i], np.stack([chain[:-1], chain[1:]], axis=1))
    lengths = np.bincount(idx, np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1))
    assert np.allclose(lengths, p.length_m)
    e_seg, e_idx = render.path_segments(p.select(np.zeros(len(p), bool)))
    assert e_seg.shape == (0, 2, 3) and e_idx.shape == (0,)
    with pytest.raises(ValueError, match="BS indices"):
        render.path_segments(p, bs_positions=np.zeros((0, 3)))


def test_select_display_paths_keeps_whole_ue_groups():
    rng = np.random.default_rng(0)
    ue = np.zeros((20, 3))
    rows = [(0, u, int(o)) for u in range(20) for o in rng.integers(0, 3, size=5)]
    p = make_paths([[0.0, 0.0, 10.0]], ue + np.arange(20)[:, None] * [1.0, 0, 0], rows)
    for m in (100, 99, 37, 5, 3, 0):
        q = render.select_display_paths(p, m)
        assert len(q) <= m
        if m >= 5:
            counts = np.bincount(q.ue, minlength=20)
            assert set(counts[counts > 0].tolist()) == {5}  # whole fans
            assert len(q) > m // 2  # not needlessly sparse
        assert render.select_display_paths(p, m) == q  # deterministic
    assert render.select_display_paths(p, None) is p
    with pytest.raises(ValueError, match="max_paths"):
        render.select_display_paths(p, -1)


def test_top_view_box_pixels_have_material_colour():
    s = box_scene("metal")
    fig = render.figure_top_view(s, size=(640, 480))
    ax = fig.axes[0]
    img = render.figure_to_array(fig)
    assert img.shape == (480, 640, 3)
    r, c = data_to_pixel(ax, fig, (20.0, 10.0))
    want = np.round(render.to_rgb(render.MATERIAL_COLORS["metal"]) * 255)
    assert np.abs(img[r - 2:r + 3, c - 2:c + 3].astype(float) - want).max() <= 2
    r2, c2 = data_to_pixel(ax, fig, (5.0, 10.0))  # open street: background, not metal
    assert np.abs(img[r2, c2].astype(float) - want).max() > 50
    assert img.std() > 10  # not blank


def test_top_view_los_line_changes_pixels_along_its_row():
    s = rm.Scene(name="los")
    s.add_box("far", center=(100.0, 100.0, 5.0), size=(4.0, 4.0, 10.0))
    s.add_base_station((0.0, 0.0, 2.0))
    s.add_trajectory([[60.0, 0.0, 1.5]])
    p = make_paths(s.bs_positions, s.ue_positions, [(0, 0, 0)])

    def draw(paths):
        from matplotlib.figure import Figure

        fig = Figure(figsize=(6.4, 4.8), dpi=100)
        ax = fig.add_axes((0.1, 0.1, 0.6, 0.8))
        render.plot_top_view(ax, s, paths=paths, show_devices=False, path_width=2.0)
        ax.set_xlim(-10, 110)
        ax.set_ylim(-60, 110)
        return fig, ax, render.figure_to_array(fig)

    fig, ax, with_line = draw(p)
    _, _, without = draw(None)
    red = np.round(render.to_rgb(render.ORDER_COLORS[0]) * 255)
    r0, c0 = data_to_pixel(ax, fig, (10.0, 0.0))
    r1, c1 = data_to_pixel(ax, fig, (50.0, 0.0))
    assert r0 == r1
    band = with_line[r0 - 1:r0 + 2, c0:c1].astype(float)
    is_red = np.abs(band - red).max(axis=2) < 60
    assert is_red.any(axis=0).mean() > 0.95  # every column between BS and UE has red on that row
    assert not (np.abs(without[r0 - 1:r0 + 2, c0:c1].astype(float) - red).max(axis=2) < 60).any()
    rfar, _ = data_to_pixel(ax, fig, (10.0, 40.0))
    assert np.array_equal(with_line[rfar, c0:c1], without[rfar, c0:c1])  # nothing drawn elsewhere


def test_top_view_clouds_hulls_and_degenerate_inputs(tmp_path):
    s = box_scene(with_ground=True)
    rng = np.random.default_rng(1)
    cloud = rng.uniform([14, 6, 0], [26, 14, 10], size=(50, 3))
    cloud[3] = np.nan  # dropped, not drawn
    hull = rm.TriMesh(*(lambda m: (m.vertices, m.triangles))(
        __import__("radiomap.scene.builders", fromlist=["box_mesh"]).box_mesh((20, 10, 5), (12, 8, 10))))
    fig = render.figure_top_view(s, clouds={"estimated": (cloud, "magenta")}, hulls=[hull, None], size=(800, 600))
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert "estimated (49 points)" in labels and "hulls (1)" in labels and "ground: medium_dry_ground" in labels
    out = render.save_figure(fig, tmp_path / "a.png")
    import matplotlib.image as mpimg

    assert mpimg.imread(out).shape[:2] == (600, 800)
    # An empty scene and empty paths still draw.
    empty = rm.Scene(name="empty")
    fig = render.figure_top_view(empty, paths=make_paths(np.zeros((0, 3)), np.zeros((0, 3)), []), clouds=np.zeros((0, 3)))
    assert render.figure_to_array(fig).shape == (960, 1280, 3)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        render.figure_top_view(s, clouds=np.zeros((4, 2)))
    with pytest.raises(ValueError, match="size"):
        render.figure_top_view(s, size=(10, 10))


def test_save_figure_is_atomic(tmp_path):
    s = box_scene()
    good = render.save_figure(render.figure_top_view(s, size=(320, 240)), tmp_path / "f.png")
    before = good.read_bytes()
    fig = render.figure_top_view(s, size=(320, 240))

    def boom(*a, **k):
        raise RuntimeError("disk full")

    fig.savefig = boom
    with pytest.raises(RuntimeError, match="disk full"):
        render.save_figure(fig, good)
    assert good.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.png"]  # no temporary left behind
    with pytest.raises(ValueError, match=r"\.png"):
        render.save_figure(fig, tmp_path / "f.jpg")
