"""Map figures (``radiomap map`` writes map.png), clouds coloured by an attribute (``render --color-by``)."""
from __future__ import annotations

import numpy as np
import pytest

from radiomap.cli import main
from radiomap.mapping import MapConfig, Mapper, RadioCloud
from radiomap.render import figure_map, figure_to_array, split_cloud


def _street_cloud(seed=0):
    """A wall at x = 10 (its IPs at z 2..10) and the ground in front of it, with devices at x = 0."""
    rng = np.random.default_rng(seed)
    wall = np.column_stack([10 + rng.normal(0, 0.02, 300), rng.uniform(-20, 20, 300), rng.uniform(2, 10, 300)])
    ground = np.column_stack([rng.uniform(0, 9, 300), rng.uniform(-20, 20, 300), rng.normal(0, 0.02, 300)])
    pts = np.concatenate([wall, ground, [[40.0, 40.0, 5.0]]])
    n = len(pts)
    bs = np.tile([0.0, 0.0, 15.0], (n, 1))
    ue = np.column_stack([np.full(n, 2.0), rng.uniform(-20, 20, n), np.full(n, 1.5)])
    order = np.r_[np.ones(600, int), 2]
    return RadioCloud(pts, bs_position=bs, ue_position=ue, order=order, power_db=rng.uniform(-120, -80, n),
                      bs=np.zeros(n, int), ue=np.arange(n))


def test_split_cloud_groups_and_errors():
    c = _street_cloud()
    res = Mapper()(c)
    c.set_attr("kept", res.kept)
    c.set_attr("element_kind", res.element_kinds)
    g = split_cloud(c, "kept")
    assert sum(len(p) for p, _ in g.values()) == len(c)
    assert set(g) == {"kept", "discarded"}
    k = split_cloud(c, "element_kind")
    assert len(k["facade element"][0]) == int((res.element_kinds == 0).sum()) > 250
    assert len(k["ground element"][0]) == int((res.element_kinds == 1).sum()) > 250
    p = split_cloud(c, "power_db", n_bins=4)
    assert len(p) == 4 and sum(len(x) for x, _ in p.values()) == len(c)
    with pytest.raises(ValueError, match="no such attribute"):
        split_cloud(c, "colour")


def test_map_figure_shows_walls_and_ground_apart():
    res = Mapper()(_street_cloud())
    img = figure_to_array(figure_map(res))
    assert img.shape[0] == 1000 and img.shape[1] == 1400
    assert sorted(e.kind for e in res.elements if e is not None) == ["facade", "ground"]


def test_cli_map_writes_map_png_and_element_attributes(tmp_path, capsys):
    c = _street_cloud()
    c.save(tmp_path / "c.ply")
    assert main(["map", str(tmp_path / "c.ply"), "-o", str(tmp_path / "m")]) == 0
    assert (tmp_path / "m" / "map.png").stat().st_size > 10000
    out = RadioCloud.load(tmp_path / "m" / "cloud.ply")
    assert out.has("element") and out.has("element_kind") and out.has("kept") and out.has("label")
    assert out.attr("element")[-1, 0] == -1  # the lone point is in no element
    assert main(["map", str(tmp_path / "c.ply"), "-o", str(tmp_path / "h"), "--method", "hulls", "--no-figure"]) == 0
    assert not (tmp_path / "h" / "map.png").exists()
    assert main(["render", str(_scene_dir(tmp_path)), "--view", "2d", "--cloud", str(tmp_path / "m" / "cloud.ply"),
                 "--color-by", "element_kind", "-o", str(tmp_path / "k.png")]) == 0
    assert (tmp_path / "k.png").exists()


def _scene_dir(tmp_path):
    from test_render_2d import box_scene

    return box_scene(with_ground=True).save(tmp_path / "scene")
