"""Mapping on dense, diffuse-like multipath with the ground kept (tools/synth_multipath.py, reduced variant)."""
import importlib.util
from pathlib import Path

import numpy as np
import pytest

from radiomap.metrics.maps import distances_to_mesh
from radiomap.scene import Scene

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def synth():
    spec = importlib.util.spec_from_file_location("synth_multipath", ROOT / "tools" / "synth_multipath.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    scene = Scene.load(ROOT / "scenes" / "t_junction")
    links = mod._served_links(scene)[::4]
    cloud = mod.synth_cloud(scene, links, tile_m=3.0, max_paths=50, seed=1)
    return mod, scene, cloud


def test_generator_single_bounces_lie_on_surfaces(synth):
    mod, scene, cloud = synth
    m, _ = scene.merged_mesh()
    v, t = m.vertices, m.triangles
    single = cloud.attr("n_interactions")[:, 0] == 1
    assert single.sum() > 100 and (~single).sum() > 0
    d = distances_to_mesh(cloud.points[single], v, t)
    assert np.percentile(d, 95) < 0.3  # measurement noise only
    ghosts = distances_to_mesh(cloud.points[~single], v, t)
    assert np.median(ghosts) > 0.1  # ghosts lie off the surfaces (behind them)
    assert set(np.unique(cloud.attr("kind"))) <= {0, 1, 2}


def test_planar_map_holds_on_diffuse_like_multipath_with_the_ground(synth):
    mod, scene, cloud = synth
    r = mod.evaluate(scene, cloud, "planar")
    assert r["precision"] >= 0.95 and r["recall"] >= 0.9
    assert r["facade_element_within_2m"] >= 0.95
    assert r["ground_in_ground"] >= 0.9
    assert r["spanning"] == 0
    # the discarded single bounces, by mapping step, add up to those not kept
    lost = sum(r["true_discarded_by_step"].values())
    n_true = int(np.sum(cloud.attr("n_interactions")[:, 0] == 1))
    assert lost == n_true - round(r["recall"] * n_true)
    h = mod.evaluate(scene, cloud, "hulls")
    assert r["precision"] >= h["precision"] - 0.01
