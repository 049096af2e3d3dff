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


def test_last_join_kept_per_bs_gives_the_pairs_of_the_join_with_regions(monkeypatch):
    """The last extension's join made without step 9 and kept (tracer._PAIRS), then step 9 on its pairs
    (_region_pairs_kernel), gives the pairs of the join with step 9 in the tree walk: the same counts and paths on the
    trace that makes it, on a later trace that reuses it, and on a later trace from the same BS with other UE samples;
    a moved BS makes its own, and clear_geometry_cache drops them."""
    _jit_or_skip()
    sc = _city(n_ue=6)
    cfg = TraceConfig(max_order=2, visibility="on", visibility_resolution=64)
    names = ("extend_cone_kept", "chains_order2_joined", "chains_order2", "o2_pairs_cone", "lit_empty_order1")

    def run(scene):
        tr = Tracer(cfg)
        p = tr(scene)
        return (p.ue.tolist(), p.order.tolist(), p.facets.tolist(), p.delay_s.tolist()), tr.stats

    tracer_mod.clear_geometry_cache()
    monkeypatch.setattr(tracer_mod, "_PAIRS_MAX_ROWS", 0)  # every join with step 9 in the tree walk, nothing kept
    ref, st_ref = run(sc)
    assert not tracer_mod._PAIRS and "join_pairs_made" not in st_ref
    monkeypatch.setattr(tracer_mod, "_PAIRS_MAX_ROWS", 1 << 16)
    made, st_made = run(sc)
    assert st_made["join_pairs_made"] == 1 and len(tracer_mod._PAIRS) == 1
    again, st_again = run(sc)
    assert st_again["join_pairs_kept"] == 1 and "join_pairs_made" not in st_again
    assert ref == made == again and 2 in ref[1]
    assert [st_ref[k] for k in names] == [st_made[k] for k in names] == [st_again[k] for k in names]
    assert st_ref["extend_cone_kept"] > 0
    batch = next(iter(tracer_mod._PAIRS.values()))[0]
    with pytest.raises(ValueError, match="read-only"):
        batch[0][:1] = 0

    ue = sc.ue_positions
    other = ue[::2] + np.array([0.3, -0.2, 0.0])  # other UE samples, the same BS
    sc.trajectories = []
    sc.add_trajectory(other)
    tracer_mod.clear_geometry_cache(keep_facets=True)
    monkeypatch.setattr(tracer_mod, "_PAIRS_MAX_ROWS", 0)
    ref2, st_ref2 = run(sc)
    tracer_mod.clear_geometry_cache(keep_facets=True)
    monkeypatch.setattr(tracer_mod, "_PAIRS_MAX_ROWS", 1 << 16)
    sc.trajectories = []
    sc.add_trajectory(ue)
    assert run(sc)[1]["join_pairs_made"] == 1
    sc.trajectories = []
    sc.add_trajectory(other)
    new, st_new = run(sc)
    assert st_new["join_pairs_kept"] == 1  # made by the trace with the first UE samples
    assert new == ref2 and [st_new[k] for k in names] == [st_ref2[k] for k in names] and new != ref

    sc.base_stations[0].position = sc.base_stations[0].position + np.array([1.0, 0.5, 0.0])
    assert run(sc)[1]["join_pairs_made"] == 1 and len(tracer_mod._PAIRS) == 2
    tracer_mod.clear_geometry_cache(keep_facets=True)
    assert not tracer_mod._PAIRS


def test_kept_joins_stay_within_their_byte_budget(monkeypatch):
    """tracer._keep_pairs drops the least recently kept joins first and never keeps one larger than the budget."""
    tracer_mod.clear_geometry_cache()
    monkeypatch.setattr(tracer_mod, "_PAIRS_MAX_BYTES", 1000)
    batch = [(np.zeros(50, np.int32), np.zeros(50, np.int32), np.zeros((2, 1, 3)), np.zeros(2, np.int64), 1)]
    size = tracer_mod._nbytes(batch[0])
    assert size == 400 + 48 + 16
    tracer_mod._keep_pairs(("a",), batch)
    tracer_mod._keep_pairs(("b",), batch)
    assert list(tracer_mod._PAIRS) == [("a",), ("b",)]
    tracer_mod._keep_pairs(("c",), batch)  # three would hold 1392 bytes: the oldest goes
    assert list(tracer_mod._PAIRS) == [("b",), ("c",)]
    big = [(np.zeros(600, np.int32),)]
    tracer_mod._keep_pairs(("d",), big)  # larger than the budget: not kept, the others stay
    assert list(tracer_mod._PAIRS) == [("b",), ("c",)]
    tracer_mod.clear_geometry_cache()
    assert not tracer_mod._PAIRS


def test_kept_joins_are_dropped_least_recently_used_first(monkeypatch):
    """A kept join that is used again (tracer._kept_pairs) outlives one kept later but not used since."""
    tracer_mod.clear_geometry_cache()
    monkeypatch.setattr(tracer_mod, "_PAIRS_MAX_BYTES", 1000)
    batch = [(np.zeros(100, np.int32),)]
    tracer_mod._keep_pairs(("a",), batch)
    tracer_mod._keep_pairs(("b",), batch)
    assert tracer_mod._kept_pairs(("a",)) is batch and tracer_mod._kept_pairs(("x",)) is None
    tracer_mod._keep_pairs(("c",), batch)
    assert list(tracer_mod._PAIRS) == [("a",), ("c",)]
    tracer_mod.clear_geometry_cache()


def test_kept_join_is_not_reused_under_another_length_bound():
    """The length bound (from min_gain_db and the scene's frequency) is part of the kept join's key: at 200 m and at
    90 m the city's first-order chains are the same (every facet is within 78.5 m of the BS), so without the bound
    in the key the second trace would reuse the first one's join; it makes its own (regression) and gives the paths
    of a trace without any kept join."""
    _jit_or_skip()
    from radiomap.constants import SPEED_OF_LIGHT

    sc = _city(n_ue=6)
    f0 = sc.frequency_hz
    gain_db = 20.0 * np.log10(SPEED_OF_LIGHT / f0 / (4.0 * np.pi * 200.0))  # a 200 m bound at f0
    cfg = TraceConfig(max_order=2, visibility="on", visibility_resolution=64, min_gain_db=gain_db)

    def run():
        tr = Tracer(cfg)
        p = tr(sc)
        return (p.ue.tolist(), p.order.tolist(), p.facets.tolist(), p.delay_s.tolist()), tr.stats, tr

    tracer_mod.clear_geometry_cache()
    first, st_first, tr = run()
    assert tr.specular_length_bound(f0) == pytest.approx(200.0)
    sc.frequency_hz = f0 * 200.0 / 90.0  # a 90 m bound
    tracer_mod.clear_geometry_cache(keep_facets=True)
    cold, st_cold, tr = run()
    assert tr.specular_length_bound(sc.frequency_hz) == pytest.approx(90.0)
    assert st_cold["o1_pairs_cone"] == st_first["o1_pairs_cone"] and first != cold
    sc.frequency_hz = f0
    tracer_mod.clear_geometry_cache(keep_facets=True)
    run()
    sc.frequency_hz = f0 * 200.0 / 90.0
    again, st_again, _ = run()
    assert st_again["join_pairs_made"] == 1 and again == cold
