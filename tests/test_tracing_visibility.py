"""Conservative facet visibility (radiomap.tracing.visibility): what it proves hidden is hidden, and pruning with it
changes no path (the tracer with and without it, and the brute-force reference)."""
from __future__ import annotations

import numpy as np
import pytest

import radiomap as rm
from radiomap.geometry.facets import scene_facets
from radiomap.geometry.raycast import RayCaster
from radiomap.tracing import TraceConfig, Tracer
from radiomap.tracing.visibility import DepthCubeMap, hidden_facets

from test_tracing import quad
from test_tracing_reference import _box, compare_with_reference, seg_blocked


def block_grid(open_walls: bool = False) -> rm.Scene:
    """4 x 4 blocks and a ground; with ``open_walls`` the blocks are open (no roof, no floor: not closed, so the
    convex-shadow pruning cannot help and only the cube maps prune)."""
    sc = rm.Scene(name="grid")
    k = 0
    for i in range(4):
        for j in range(4):
            h = 12 + 4 * ((i + j) % 3)
            v, f = _box((i * 20.0, j * 20.0, h / 2), (12, 12, h))
            if open_walls:
                f = f[4:]  # drop the floor and roof triangles
            sc.add_mesh(f"b{k}", (v, f), "concrete")
            k += 1
    sc.add_mesh("ground", quad((-20, -20, 0), (100, 0, 0), (0, 100, 0), 4, 4), "medium_dry_ground")
    sc.add_base_station((10.0, 3.0, 8.0))
    sc.add_trajectory([[10, 25, 1.5], [10, 50, 1.5], [30, 10, 1.5], [50, 10.5, 1.5], [10, 70, 1.5]])
    return sc


def test_hidden_facets_are_hidden_from_every_sampled_point():
    sc = block_grid(open_walls=True)
    fc = scene_facets(sc)
    mesh, _ = sc.merged_mesh()
    rc = RayCaster(fc.vertices, fc.triangles)
    src = sc.bs_positions[0]
    cand = np.arange(len(fc))
    hidden, n_rays = hidden_facets(rc, fc, src, cand, resolution=128)
    assert n_rays == 6 * 129 ** 2
    assert 10 <= hidden.sum() < len(fc)
    tri = [mesh.vertices[mesh.triangles[:, k]] for k in range(3)]
    rng = np.random.default_rng(0)
    for f in np.flatnonzero(hidden):
        # random points of the facet (barycentric samples of its triangles) and its hull vertices
        ts = fc.tri_index[fc.tri_indptr[f]:fc.tri_indptr[f + 1]]
        w = rng.dirichlet(np.ones(3), size=(len(ts), 20))
        pts = np.einsum("tsk,tkj->tsj", w, np.stack([t[ts] for t in tri], axis=1)).reshape(-1, 3)
        pts = np.concatenate([pts, fc.hull[f, :fc.hull_count[f]]])
        assert all(seg_blocked(src, q, *tri) for q in pts), f"facet {f} is visible"


def test_visible_facet_is_never_hidden_and_empty_inputs():
    sc = rm.Scene(name="one")
    sc.add_mesh("wall", quad((10, -5, 0), (0, 10, 0), (0, 0, 10)), "concrete")
    fc = scene_facets(sc)
    rc = RayCaster(fc.vertices, fc.triangles)
    hidden, _ = hidden_facets(rc, fc, np.zeros(3), np.arange(len(fc)), resolution=32)
    assert not hidden.any()
    h0, n0 = hidden_facets(rc, fc, np.zeros(3), np.zeros(0, np.int64))
    assert h0.shape == (0,) and n0 == 0
    # a small wall right behind a big one is hidden; a sphere around the source is never hidden
    sc.add_mesh("small", quad((20, -1, 3), (0, 2, 0), (0, 0, 2)), "concrete")
    fc = scene_facets(sc)
    rc = RayCaster(fc.vertices, fc.triangles)
    cube = DepthCubeMap(rc, fc, np.zeros(3), resolution=64)
    assert cube.hidden_spheres(fc.center, fc.radius).tolist() == [False, True]
    assert cube.hidden_facets(fc, np.arange(2), np.linalg.norm(fc.center, axis=1) - fc.radius).tolist() == [False, True]
    assert not cube.hidden_spheres(np.zeros((1, 3)), np.ones(1))[0]
    with pytest.raises(ValueError, match="power of two"):
        DepthCubeMap(rc, fc, np.zeros(3), resolution=48)


def test_visibility_pruning_changes_no_path_on_open_blocks():
    sc = block_grid(open_walls=True)
    for order in (1, 2, 3):
        on = Tracer(TraceConfig(max_order=order, visibility="on", visibility_resolution=128,
                                visibility_ue_resolution=32))
        off = Tracer(TraceConfig(max_order=order, visibility="off"))
        a, b = on(sc), off(sc)
        assert on.stats["facets_hidden_bs"] >= 10
        assert on.stats["ue_facet_pairs"] < off.stats["n_facets"] * len(sc.ue_positions)
        assert len(a) == len(b) >= 10
        np.testing.assert_array_equal(a.facets, b.facets)
        np.testing.assert_allclose(a.length_m, b.length_m, rtol=1e-12)
        if order == 2:
            assert on.stats["pairs_order2"] < off.stats["pairs_order2"]


def test_visibility_pruning_matches_brute_force_on_open_blocks():
    sc = block_grid(open_walls=True)
    small = rm.Scene(name="sub")
    for o in sc.objects[:6] + [sc.objects[-1]]:
        small.add_mesh(o.name, o.mesh, o.material)
    # devices off the grid's round numbers: no segment grazes a wall edge exactly (float32 and float64 blockage
    # tests may then disagree, with or without pruning)
    small.add_base_station(sc.bs_positions[0] + [0.37, 0.21, 0.13])
    small.add_trajectory(sc.ue_positions[:3] + [0.11, -0.23, 0.07])
    compare_with_reference(small, max_order=2, visibility="on", visibility_resolution=64, visibility_ue_resolution=16)


def test_visibility_config_validation():
    with pytest.raises(ValueError, match="visibility"):
        TraceConfig(visibility="maybe")
    with pytest.raises(ValueError, match="visibility_resolution"):
        TraceConfig(visibility_resolution=100)
    TraceConfig(visibility_ue_resolution=0)
