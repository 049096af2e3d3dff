"""The grid DBSCAN backend against Open3D's DBSCAN (the reference): the same core points, the same partition
of them, the same noise; border points join a cluster with a core point within eps."""
from __future__ import annotations

import math

import numpy as np
import pytest

from radiomap.mapping.clustering import cell_offsets, dbscan, dbscan_grid, dbscan_open3d, neighbour_counts


def _same_dbscan(p, eps, mp, a, b):
    core = neighbour_counts(p, eps) >= mp if len(p) else np.zeros(0, bool)
    assert np.array_equal(a < 0, b < 0), "noise differs"
    pairs = set(zip(a[core].tolist(), b[core].tolist()))
    assert len(pairs) == len(set(a[core].tolist())) == len(set(b[core].tolist())), "core partitions differ"
    # each border point of b sits within eps of a core point of its cluster
    border = np.flatnonzero(~core & (b >= 0))
    for i in border[:200]:
        d = np.linalg.norm(p[core] - p[i], axis=1)
        assert np.any((d <= eps) & (b[core] == b[i]))


@pytest.mark.parametrize("seed", range(12))
def test_matches_open3d_on_random_clouds(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(50, 2500))
    k = int(rng.integers(1, 8))
    centres = rng.uniform(-30, 30, (k, 3))
    p = np.concatenate([centres[rng.integers(0, k, n)] + rng.normal(0, rng.uniform(0.3, 3), (n, 3)),
                        rng.uniform(-40, 40, (n // 5, 3))])
    eps, mp = float(rng.uniform(0.5, 4.0)), int(rng.integers(1, 12))
    _same_dbscan(p, eps, mp, dbscan_open3d(p, eps, mp), dbscan_grid(p, eps, mp))


def test_thin_chains_need_the_exact_cell_test():
    # points 0.99 eps apart along a diagonal: every cell is sparse, representatives rarely link, and the
    # chain is one cluster only through exact closest-pair tests
    eps = 1.0
    t = np.arange(200)[:, None] * 0.99 * eps / math.sqrt(3)
    p = np.hstack([t, t, t]) + 0.123
    lab = dbscan_grid(p, eps, 2)
    assert lab.max() == 0 and np.all(lab == 0)
    _same_dbscan(p, eps, 2, dbscan_open3d(p, eps, 2), lab)
    far = np.hstack([t, t, t]) * 1.02  # 1.0098 eps apart: all noise for min_points 2
    assert np.all(dbscan_grid(far, eps, 2) == -1)


def test_tiny_exact_chunks_and_large_cells_give_the_same_labels():
    rng = np.random.default_rng(5)
    p = np.concatenate([rng.normal(0, 0.3, (3000, 3)), rng.normal(2.6, 0.3, (3000, 3)), rng.uniform(-5, 8, (500, 3))])
    ref = dbscan_grid(p, 1.0, 5)
    assert np.array_equal(dbscan_grid(p, 1.0, 5, max_pairs_per_chunk=7), ref)
    _same_dbscan(p, 1.0, 5, dbscan_open3d(p, 1.0, 5), ref)


def test_degenerate_inputs():
    assert dbscan_grid(np.zeros((0, 3)), 1.0, 5).shape == (0,)
    assert np.all(dbscan_grid(np.full((4, 3), np.nan), 1.0, 1) == -1)
    assert dbscan_grid(np.array([[1.0, 2, 3]]), 1.0, 1).tolist() == [0]
    assert dbscan_grid(np.array([[1.0, 2, 3]]), 1.0, 2).tolist() == [-1]
    same = np.ones((10, 3))
    assert np.all(dbscan_grid(same, 0.1, 10) == 0)
    mixed = np.vstack([np.ones((6, 3)), [[np.inf, 0, 0]], [[50.0, 50, 50]]])
    assert dbscan_grid(mixed, 1.0, 5).tolist() == [0] * 6 + [-1, -1]
    with pytest.raises(ValueError, match=r"points must be \(N, 3\)"):
        dbscan_grid(np.zeros((3, 2)), 1.0, 5)
    with pytest.raises(ValueError, match="eps must be"):
        dbscan_grid(np.zeros((3, 3)), 0.0, 5)


def test_cell_offsets_are_exactly_the_cells_within_eps():
    # brute force: offsets whose cells of side eps / sqrt(3) come within eps of each other
    r = range(-4, 5)
    want = {(a, b, c) for a in r for b in r for c in r if (a, b, c) != (0, 0, 0)
            and sum(max(abs(x) - 1, 0) ** 2 for x in (a, b, c)) / 3.0 <= 1.0 + 1e-12}
    full = {tuple(o) for o in cell_offsets(half=False)}
    assert full == want
    half = {tuple(o) for o in cell_offsets(half=True)}
    assert len(half) * 2 == len(full) and all(tuple(-np.array(o)) not in half for o in half)


def test_auto_picks_grid_for_large_clouds_and_open3d_for_small():
    rng = np.random.default_rng(0)
    small = rng.normal(0, 1, (500, 3))
    assert dbscan(small, 0.5, 5)[1] == "open3d"
    assert dbscan(small, 0.5, 5, grid_min_points=100)[1] == "grid"
    with pytest.raises(ValueError, match="backend must be"):
        dbscan(small, 0.5, 5, backend="nope")


@pytest.mark.parametrize("max_pairs", [4_000_000, 10])
def test_cells_joined_only_by_their_closest_pair(max_pairs, monkeypatch):
    """Two dense cells two apart along x: their representatives are far (about 2.9 cells), one point of each
    is near the gap (1.02 cells apart, within eps = sqrt(3) cells). Only the exact closest-pair test (chunked,
    or the KD-tree path for cells too large for a chunk) joins them."""
    import radiomap.mapping.clustering as cl

    calls = []
    real = cl._exact_links
    monkeypatch.setattr(cl, "_exact_links", lambda *a: calls.append(len(a[3])) or real(*a))
    eps = 1.0
    s = eps / math.sqrt(3) * (1 - 1e-9)
    rng = np.random.default_rng(0)
    a = np.column_stack([rng.uniform(0.01, 0.1, 20) * s, rng.uniform(0.4, 0.6, (20, 2)) * s])
    b = np.column_stack([rng.uniform(2.9, 2.99, 20) * s, rng.uniform(0.4, 0.6, (20, 2)) * s])
    bridge = np.array([[0.99 * s, 0.5 * s, 0.5 * s], [2.01 * s, 0.5 * s, 0.5 * s]])
    p = np.vstack([a, b, bridge])
    lab = cl.dbscan_grid(p, eps, 5, max_pairs_per_chunk=max_pairs)
    assert calls and np.all(lab == 0)
    _same_dbscan(p, eps, 5, dbscan_open3d(p, eps, 5), lab)
    apart = np.array([[0.5 * s, 0.5 * s, 0.5 * s], [2.5 * s, 0.5 * s, 0.5 * s]])  # 2 cells = 1.15 eps apart
    p2 = np.vstack([a, b, apart])
    lab2 = cl.dbscan_grid(p2, eps, 5, max_pairs_per_chunk=max_pairs)
    assert lab2.max() == 1  # the bridge pulled apart: two clusters
    _same_dbscan(p2, eps, 5, dbscan_open3d(p2, eps, 5), lab2)


@pytest.mark.parametrize("scheduler, tile_m", [("sync", 12.0), ("sync", 40.0), ("sync", None)])
def test_tiled_labels_equal_the_single_machine_labels(scheduler, tile_m):
    from radiomap.mapping.tiled import dbscan_tiled

    rng = np.random.default_rng(3)
    centres = rng.uniform(-60, 60, (12, 3)) * [1, 1, 0.2]
    p = np.concatenate([centres[rng.integers(0, 12, 6000)] + rng.normal(0, 2.0, (6000, 3)),
                        rng.uniform(-70, 70, (1500, 3)) * [1, 1, 0.2], [[np.nan, 0, 0]]])
    ref = dbscan_grid(p, 2.5, 5)
    got = dbscan_tiled(p, 2.5, 5, tile_m=tile_m, scheduler=scheduler)
    assert np.array_equal(got, ref)
    assert ref.max() >= 3  # several clusters, some across tile borders


def test_tiled_on_a_local_dask_cluster_of_two_workers():
    from radiomap.mapping.tiled import dbscan_tiled

    rng = np.random.default_rng(4)
    p = np.concatenate([rng.normal(0, 6, (4000, 3)) * [3, 3, 0.3], rng.uniform(-60, 60, (1000, 3))])
    ref = dbscan_grid(p, 2.0, 5)
    assert np.array_equal(dbscan_tiled(p, 2.0, 5, tile_m=15.0, scheduler=None, n_workers=2), ref)
    with pytest.raises(ValueError, match="tile_m must be at least"):
        dbscan_tiled(p, 2.0, 5, tile_m=1.0, scheduler="sync")
