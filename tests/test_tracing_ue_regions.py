"""The last order's UE-side regions (tracer step 9) and the geometry-derived results kept between traces."""
from __future__ import annotations

import numpy as np
import pytest

from radiomap.geometry.facets import scene_facets
from radiomap.tracing import TraceConfig, Tracer
from radiomap.tracing import tracer as tracer_mod


def _jit_or_skip():
    from radiomap.jit import jit_enabled

    if not jit_enabled():
        pytest.skip("numba not installed (step 9 runs in the compiled kernels only)")


def _city(seed: int = 4, n_ue: int = 4):
    from radiomap.scene.citygen import irregular_city

    return irregular_city(n_buildings=3, seed=seed, n_ue=n_ue, ue_spacing_m=15.0, ground_cell_m=30.0, block_m=25.0,
                          street_m=12.0, bs_height_m=6.0, jagged_fraction=0.5)


def test_ue_side_regions_hold_every_image_that_reaches_a_ue():
    """For a facet k and a UE sample u on one side of its plane, every image I = p + s (p - u') / |p - u'| (p in k's
    hull, u' = u mirrored in plane k, s >= 0: the images whose last leg p -> u is a reflection on k) lies in k's
    region of that side and in the region of every tree node holding k; points on the far side of the UE's mirror
    (I = p - s d, far) lie outside; a side without UE samples holds nothing."""
    _jit_or_skip()
    sc = _city(n_ue=6)
    fc = scene_facets(sc)
    ue = sc.ue_positions
    cols = np.arange(len(fc))
    tree = tracer_mod._ball_tree(fc.center, fc.radius, 16)
    tr = Tracer(TraceConfig())
    creg, nreg, _, _ = tr._ue_regions(fc, cols, ue, tree)
    _, n_rad, lo, hi, members, _ = tree
    n_ctr = tree[0]
    owner = {}  # facet -> the nodes holding it
    for j in range(len(lo)):
        for k in members[lo[j]:hi[j]]:
            owner.setdefault(int(k), []).append(j)
    rng = np.random.default_rng(2)
    inside = tracer_mod._in_region
    checked = rejected = narrow = 0
    sd = ue @ fc.normal.T - fc.offset  # (U, K)
    for k in range(len(fc)):
        for side, sgn in ((0, 1.0), (1, -1.0)):
            on = np.flatnonzero(sgn * sd[:, k] > 1e-9)
            if len(on) == 0:
                assert creg[k, side, 5] == 0.0 and not inside(creg, k, side, *fc.center[k], *fc.center[k], 1.0, 1e-9)
                continue
            wide = creg[k, side, 3] <= -1.0
            narrow += not wide
            h = fc.hull[k, :fc.hull_count[k]]
            for _ in range(10):
                u = ue[rng.choice(on)]
                up = u - 2.0 * sd[np.flatnonzero((ue == u).all(axis=1))[0], k] * fc.normal[k]
                w = rng.dirichlet(np.ones(len(h)))
                p = w @ h
                d = (p - up) / np.linalg.norm(p - up)
                s = rng.choice([0.0, rng.uniform(0, 5), rng.uniform(5, 500)])
                img = p + s * d
                assert inside(creg, k, side, *img, *fc.center[k], fc.radius[k], 1e-9)
                for j in owner[int(k)]:
                    assert inside(nreg, j, side, *img, *n_ctr[j], n_rad[j] * (1 + 1e-9), 1e-9)
                checked += 1
                if not wide:  # far behind the mirrored UE: outside (the test can fail)
                    far = p - 1e4 * d
                    rejected += not inside(creg, k, side, *far, *fc.center[k], fc.radius[k], 1e-9)
    assert checked > 300 and narrow > 20 and rejected > 0.9 * 10 * narrow


def test_ue_side_regions_on_degenerate_ue_sets():
    """No UE sample: no region on either side; a UE sample in the facet's plane is on neither side; one close in front
    sees the hull over more than 90 deg (every direction), one 3 radii in front within atan(1 / 2) of the axis."""
    _jit_or_skip()
    fc = scene_facets(_city())
    k = int(np.argmax(fc.radius))
    cols = np.array([k])
    args = (fc.normal, fc.offset, fc.hull, fc.hull_count, fc.center, 1e-9)
    empty = tracer_mod._ue_side_regions(np.zeros((0, 3)), cols, *args)
    assert empty.shape == (1, 2, 6) and not empty[..., 5].any()
    on_plane = fc.center[k][None, :] + 0.3 * fc.basis_u[k]  # in the plane of k
    assert not tracer_mod._ue_side_regions(on_plane, cols, *args)[..., 5].any()
    near, far = on_plane + 2.0 * fc.normal[k], on_plane + 3.0 * fc.radius[k] * fc.normal[k]
    reg = tracer_mod._ue_side_regions(near, cols, *args)  # the hull seen over more than 90 deg: every direction
    assert reg[0, 0, 5] == 1.0 and reg[0, 1, 5] == 0.0 and reg[0, 0, 3] == -1.0
    reg = tracer_mod._ue_side_regions(far, cols, *args)
    assert reg[0, 0, 5] == 1.0 and reg[0, 1, 5] == 0.0 and np.cos(np.arctan(1 / 2)) < reg[0, 0, 3] < 1.0


@pytest.mark.parametrize("order", [2, 3])
def test_ue_side_regions_keep_the_paths_and_cut_the_candidates(order):
    """With step 9 the last extension joins fewer (chain, facet) pairs and the paths are the same, element for
    element, as without it (and the brute-force reference tests run with it on)."""
    _jit_or_skip()
    sc = _city()
    out, kept = {}, {}
    for on in (False, True):
        tr = Tracer(TraceConfig(max_order=order, visibility="on", visibility_resolution=64, ue_side_regions=on))
        p = tr(sc)
        out[on] = (p.ue.tolist(), p.order.tolist(), p.facets.tolist(), p.delay_s.tolist())
        kept[on] = tr.stats["extend_cone_kept"]
    assert out[True] == out[False]
    assert order in out[True][1]
    assert kept[True] < kept[False]


def test_repeated_trace_keeps_the_bs_hidden_facets_and_the_join_tree():
    """The BS's hidden facets and the facets' join tree are kept with the geometry (tracer._kept): a second trace
    from the same BS reuses them and gives the same paths; a moved BS computes its own; clear_geometry_cache drops them
    (with keep_facets, only them)."""
    _jit_or_skip()
    sc = _city()
    tracer_mod.clear_geometry_cache()
    cfg = TraceConfig(max_order=2, visibility="on", visibility_resolution=64)
    a = Tracer(cfg)(sc)
    keys = set(tracer_mod._DERIVED)
    assert {k[0] for k in keys} >= {"hidden", "join"}
    b = Tracer(cfg)(sc)
    assert set(tracer_mod._DERIVED) == keys
    assert np.array_equal(a.delay_s, b.delay_s) and np.array_equal(a.facets, b.facets)
    hidden = next(v for k, v in tracer_mod._DERIVED.items() if k[0] == "hidden")
    with pytest.raises(ValueError, match="read-only"):
        hidden[0] = not hidden[0]
    sc.base_stations[0].position = sc.base_stations[0].position + np.array([1.0, 0.5, 0.0])
    Tracer(cfg)(sc)
    assert sum(k[0] == "hidden" for k in tracer_mod._DERIVED) == 2
    geometry = dict(tracer_mod._GEOMETRY)
    tracer_mod.clear_geometry_cache(keep_facets=True)  # the derived results only
    assert not tracer_mod._DERIVED and tracer_mod._GEOMETRY == geometry
    tracer_mod.clear_geometry_cache()
    assert not tracer_mod._DERIVED and not tracer_mod._GEOMETRY
    c = Tracer(cfg)(sc)
    sc.base_stations[0].position = sc.base_stations[0].position - np.array([1.0, 0.5, 0.0])
    d = Tracer(cfg)(sc)
    assert np.array_equal(a.delay_s, d.delay_s) and len(c)


def test_last_order_ue_join_loop_is_the_tree_walk(monkeypatch):
    """The last order's UE join loops over the UE samples when they are few (Tracer._UE_LOOP_MAX) and walks their
    ball tree otherwise: the same (chain, UE) candidates (counts), the same paths."""
    _jit_or_skip()
    sc = _city(n_ue=8)
    out = {}
    for cap in (0, 1000):
        monkeypatch.setattr(Tracer, "_UE_LOOP_MAX", cap)
        tr = Tracer(TraceConfig(max_order=3, visibility="on", visibility_resolution=64))
        p = tr(sc)
        out[cap] = (p.ue.tolist(), p.order.tolist(), p.facets.tolist(), p.delay_s.tolist(), tr.stats["chains_order3"],
                    tr.stats["o3_pairs_cone"])
    assert out[0] == out[1000] and out[0][4] > 0 and 3 in out[0][1]
