"""Tracer acceptance tests: closed forms (shoebox room, two buildings), invariants, blockage, facets, scattering."""
from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

import radiomap as rm
from radiomap.geometry.facets import build_facets, object_is_closed, scene_facets
from radiomap.geometry.mesh import TriMesh
from radiomap.tracing.paths import SPEED_OF_LIGHT
from radiomap.geometry.raycast import RayCaster, points_inside
from radiomap.tracing import TraceConfig, Tracer, fresnel_coefficients, trace

from test_tracing_reference import _box, random_city, seg_blocked

REPO = Path(__file__).resolve().parents[1]


# ---------------------------------------------------------------------- scene helpers (independent of builders)
def quad(p0, eu, ev, nu=1, nv=1):
    """Planar parallelogram p0 + a eu + b ev, (a, b) in [0, 1]^2, as an nu x nv grid of quads (2 triangles each).

    Cell (i, j) is split along its diagonal from (i, j) to (i + 1, j + 1).
    """
    p0, eu, ev = (np.asarray(x, float) for x in (p0, eu, ev))
    a, b = np.meshgrid(np.arange(nu + 1) / nu, np.arange(nv + 1) / nv, indexing="ij")
    v = p0 + a.reshape(-1, 1) * eu + b.reshape(-1, 1) * ev
    idx = np.arange((nu + 1) * (nv + 1)).reshape(nu + 1, nv + 1)
    i00, i10, i11, i01 = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    f = np.concatenate([np.stack([i00, i10, i11], 1), np.stack([i00, i11, i01], 1)])
    return v, f


def room_scene(size=(10.0, 7.0, 4.0)):
    v, f = _box(np.asarray(size) / 2, size)
    sc = rm.Scene(name="room")
    sc.add_mesh("room", (v, f[:, ::-1]), "concrete")  # inward normals
    return sc


def two_buildings_scene(n_ue=40):
    sc = rm.Scene(name="two_buildings", frequency_hz=28e9)
    sc.add_mesh("building1", quad((-45, 0, 0), (0, 110, 0), (0, 0, 30)), "concrete")
    sc.add_mesh("building2", quad((40, 0, 0), (0, 110, 0), (0, 0, 30)), "concrete")
    sc.add_base_station((0, 100, 1.5), orientation=(-np.pi / 2, 0, 0))
    y = np.linspace(50, 10, n_ue)
    sc.add_trajectory(np.stack([np.zeros(n_ue), y, np.full(n_ue, 1.5)], 1))
    return sc


def mirror_images_box(src, size, max_order=2):
    """Closed-form images of a point in a box [0, L]^3 with at most ``max_order`` reflections: (N, 3), orders (N,)."""
    per_axis = []
    for x, L in zip(src, size):
        per_axis.append({0: [x], 1: [-x, 2 * L - x], 2: [x - 2 * L, x + 2 * L], 3: [-x - 2 * L, 4 * L - x]})
    imgs, orders = [], []
    for kx, ky, kz in itertools.product(range(max_order + 1), repeat=3):
        if kx + ky + kz > max_order:
            continue
        for X in per_axis[0][kx]:
            for Y in per_axis[1][ky]:
                for Z in per_axis[2][kz]:
                    imgs.append((X, Y, Z))
                    orders.append(kx + ky + kz)
    return np.array(imgs), np.array(orders)


def reflection_geometry_residuals(paths, fc):
    """Max |angle of incidence - angle of reflection| and max out-of-plane component over all reflections."""
    worst = 0.0
    for k in range(len(paths)):
        o = paths.order[k]
        if o <= 0:
            continue
        chain = [paths.bs_positions[paths.bs[k]], *paths.points[k, :o], paths.ue_positions[paths.ue[k]]]
        for m in range(o):
            n = fc.normal[paths.facets[k, m]]
            a = chain[m + 1] - chain[m]
            b = chain[m + 2] - chain[m + 1]
            a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
            worst = max(worst, abs(np.arccos(np.clip(abs(a @ n), 0, 1)) - np.arccos(np.clip(abs(b @ n), 0, 1))))
            worst = max(worst, float(np.linalg.norm(b - (a - 2 * (a @ n) * n))))  # mirror law, same plane
            # the point lies in the facet's plane
            worst = max(worst, abs(n @ chain[m + 1] - fc.offset[paths.facets[k, m]]))
    return worst


# ---------------------------------------------------------------------- closed forms
def check_shoebox_links(p, sc, rcv, imgs, orders, counts):
    """Every link has ``counts`` paths per order, delays equal to the analytic images', the virtual anchors are
    exactly the analytic images, and every bounce obeys the mirror law on its facet's plane."""
    for u in range(len(rcv)):
        link = p.link(0, u)
        assert np.bincount(link.order).tolist() == counts
        for o in range(len(counts)):
            expected = np.sort(np.linalg.norm(imgs[orders == o] - rcv[u], axis=1)) / SPEED_OF_LIGHT
            np.testing.assert_allclose(np.sort(link.delay_s[link.order == o]), expected, rtol=1e-12)
        for img in link.image:
            assert np.min(np.linalg.norm(imgs - img, axis=1)) < 1e-9
    assert reflection_geometry_residuals(p, scene_facets(sc)) < 1e-9


def test_shoebox_room_gives_25_paths_with_closed_form_delays():
    size = np.array([10.0, 7.0, 4.0])
    sc = room_scene(size)
    src = np.array([2.3, 3.1, 1.7])
    rcv = np.array([[7.2, 5.4, 1.1], [4.4, 1.3, 2.9], [8.9, 6.1, 0.6]])
    sc.add_base_station(src)
    sc.add_trajectory(rcv)
    sc.check_devices_outside()  # a room (inward normals) does not contain its devices
    p = trace(sc, max_order=2)
    imgs, orders = mirror_images_box(src, size)
    assert len(imgs) == 25
    check_shoebox_links(p, sc, rcv, imgs, orders, [1, 6, 18])


def test_shoebox_room_order_3_gives_63_paths_with_closed_form_delays():
    size = np.array([10.0, 7.0, 4.0])
    sc = room_scene(size)
    src = np.array([2.3, 3.1, 1.7])
    rcv = np.array([[7.2, 5.4, 1.1], [4.4, 1.3, 2.9]])
    sc.add_base_station(src)
    sc.add_trajectory(rcv)
    p = trace(sc, max_order=3)
    imgs, orders = mirror_images_box(src, size, max_order=3)
    assert np.bincount(orders).tolist() == [1, 6, 18, 38]
    assert p.width == 3 and p.points.shape == (len(p), 3, 3)
    check_shoebox_links(p, sc, rcv, imgs, orders, [1, 6, 18, 38])
    # orders <= 2 of an order-3 trace are the order-2 trace (same paths, same bytes once the width is cut)
    p2 = trace(sc, max_order=2)
    low = p.select(p.order <= 2)
    np.testing.assert_array_equal(low.points[:, :2], p2.points)
    np.testing.assert_array_equal(low.gain, p2.gain)
    assert np.isnan(low.points[:, 2]).all() and (low.facets[:, 2] == -1).all()


def test_path_length_is_image_to_receiver_distance_and_reflection_law():
    sc = random_city(1, n_boxes=4, n_ue=3, ground=True, extent=30.0)
    p = trace(sc, max_order=2)
    assert (p.order == 2).any()
    spec = p.order >= 0
    d = np.linalg.norm(p.image[spec] - p.ue_positions[p.ue[spec]], axis=1)
    np.testing.assert_allclose(p.length_m[spec], d, rtol=1e-12)
    np.testing.assert_allclose(p.delay_s, p.length_m / SPEED_OF_LIGHT, rtol=1e-15)
    assert reflection_geometry_residuals(p, scene_facets(sc)) < 1e-9
    # angles: departure towards the first point in the BS frame, arrival from the last point in the UE frame
    bs_rot = sc.base_stations[0].rotation
    ue_rot = sc.ue_rotations
    for k in range(len(p)):
        o = p.order[k]
        u = p.ue[k]
        first = p.points[k, 0] if o != 0 else p.ue_positions[u]
        last = p.points[k, max(o, 1) - 1] if o != 0 else p.bs_positions[0]
        d_bs = bs_rot.T @ (first - p.bs_positions[0])
        d_ue = ue_rot[u].T @ (last - p.ue_positions[u])
        for (az, el), d in ((p.aod[k], d_bs), (p.aoa[k], d_ue)):
            np.testing.assert_allclose([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)],
                                       d / np.linalg.norm(d), atol=1e-12)
    # output order: (bs, ue, delay)
    key = np.lexsort((p.delay_s, p.ue, p.bs))
    assert np.array_equal(key, np.arange(len(p)))


def test_two_buildings_hand_computed_delays():
    sc = two_buildings_scene(40)
    p = trace(sc, max_order=2)
    y = sc.ue_positions[:, 1]
    dy = 100.0 - y
    fc = scene_facets(sc)
    assert len(fc) == 2
    fa, fb = fc.tri_facet[0], fc.tri_facet[2]
    for u in range(40):
        link = p.link(0, u)
        assert link.order.tolist() == [0, 1, 1, 2, 2], (u, link.order)
        expected = np.array([dy[u], np.hypot(80.0, dy[u]), np.hypot(90.0, dy[u]), np.hypot(170.0, dy[u]),
                             np.hypot(170.0, dy[u])]) / SPEED_OF_LIGHT
        np.testing.assert_allclose(link.delay_s, expected, rtol=1e-9)
        assert link.facets[1, 0] == fb and link.facets[2, 0] == fa
        assert {tuple(link.facets[3]), tuple(link.facets[4])} == {(fa, fb), (fb, fa)}
        # all paths horizontal: points at z = 1.5, elevations zero
        assert np.allclose(link.points[1:, 0, 2], 1.5) and np.allclose(link.aod[:, 1], 0) and np.allclose(
            link.aoa[:, 1], 0)
    # LoS departs straight ahead (BS yaw -90 deg looks along -y) and arrives from +y (UE heading -y: ahead)
    los = p.select(p.order == 0)
    np.testing.assert_allclose(los.aod[:, 0], 0.0, atol=1e-12)
    np.testing.assert_allclose(los.aoa[:, 0], np.pi, atol=1e-9)


@pytest.mark.skipif(not (REPO / "scenes" / "two_buildings" / "scene.toml").exists(), reason="scene not shipped")
def test_shipped_two_buildings_scene_matches_hand_computed_delays():
    sc = rm.Scene.load(REPO / "scenes" / "two_buildings")
    sc.check_devices_outside()
    p = trace(sc, max_order=2, scatter=False)
    ue = sc.ue_positions
    b = sc.bs_positions[0]
    for u in range(len(ue)):
        link = p.link(0, u)
        dy = b[1] - ue[u, 1]
        assert link.order.tolist() == [0, 1, 1, 2, 2]
        exp = np.array([dy, np.hypot(80, dy), np.hypot(90, dy), np.hypot(170, dy), np.hypot(170, dy)])
        np.testing.assert_allclose(link.length_m, exp, rtol=1e-9)


# ---------------------------------------------------------------------- blockage
def test_blocker_removes_the_paths_it_cuts():
    sc = two_buildings_scene(40)
    u = int(np.argmin(np.abs(sc.ue_positions[:, 1] - 30.0)))
    ue = sc.ue_positions[u]
    # single bounce on the x = 40 wall for this UE: image (80, 100) -> reflection point at x = 40
    img = np.array([80.0, 100.0, 1.5])
    rp = img + (40 - img[0]) / (ue[0] - img[0]) * (ue - img)
    free = trace(sc)
    fb = scene_facets(sc).tri_facet[2]
    link = free.link(0, u)
    assert np.sum((link.order == 1) & (link.facets[:, 0] == fb)) == 1
    blocked_sc = sc.copy()
    blocked_sc.add_mesh("blocker", _box((rp[0] - 3, rp[1] - 2, 2.5), (2, 2, 5)), "metal")
    p = trace(blocked_sc)
    link = p.link(0, u)
    assert np.sum((link.order == 1) & (link.facets[:, 0] == fb)) == 0
    # LoS and the other wall's bounce survive
    assert (link.order == 0).sum() == 1
    # a box on the LoS removes it
    los_sc = sc.copy()
    los_sc.add_mesh("blocker", _box((0, 75, 2), (2, 2, 4)), "metal")
    q = trace(los_sc, max_order=0)
    assert set(q.ue.tolist()) == set()  # every UE (y <= 50) is behind the box at y = 75


def test_los_blocked_matches_independent_segment_test():
    sc = random_city(4, n_boxes=5, n_ue=6, ground=False, extent=25.0)
    p = trace(sc, max_order=0)
    mesh, _ = sc.merged_mesh()
    tri = [mesh.vertices[mesh.triangles[:, k]] for k in range(3)]
    b = sc.bs_positions[0]
    exp = [u for u, r in enumerate(sc.ue_positions) if not seg_blocked(b, r, *tri)]
    assert p.ue.tolist() == exp


def test_blocked_compiled_rays_equal_numpy_and_an_independent_test(monkeypatch):
    """RayCaster.blocked builds its rays in one compiled pass where numba runs: the same answers and ray counts as its
    numpy steps, segments no longer than 2 eps_m free, and the answers of an independent segment-triangle test away
    from grazing cases."""
    from radiomap.geometry.raycast import RayCaster
    from radiomap.jit import jit_enabled

    if not jit_enabled():
        pytest.skip("numba not installed: only the numpy rays run")
    sc = random_city(7, n_boxes=6, n_ue=2, ground=True, extent=25.0)
    mesh, _ = sc.merged_mesh()
    rng = np.random.default_rng(3)
    a = rng.uniform(-30, 30, (400, 3)) * [1, 1, 0.3] + [0, 0, 4]
    b = rng.uniform(-30, 30, (400, 3)) * [1, 1, 0.3] + [0, 0, 4]
    b[:20] = a[:20] + rng.normal(size=(20, 3)) * 1e-4  # shorter than 2 eps_m: free
    out = {}
    for flag in ("1", "0"):
        monkeypatch.setenv("RADIOMAP_JIT", flag)
        rc = RayCaster(mesh.vertices, mesh.triangles)
        out[flag] = (rc.blocked(a, b, 1e-3), rc.n_rays)
    assert np.array_equal(out["1"][0], out["0"][0]) and out["1"][1] == out["0"][1] == 380
    assert not out["1"][0][:20].any() and 50 < out["1"][0].sum() < 380
    tri = [mesh.vertices[mesh.triangles[:, k]] for k in range(3)]
    exp = np.array([seg_blocked(x, y, *tri) for x, y in zip(a, b)])
    assert (exp != out["1"][0]).sum() <= 2  # float32 casting against the float64 reference: grazing rays only


def test_compiled_ue_crossings_equal_the_numpy_crossing_on_oblique_facets():
    """tracer._ue_crossings_kernel (the last order's side, length and in-facet-coordinate tests, compiled) gives the
    bits of _evaluate's numpy code on facets with oblique normals and bases (every component nonzero: the summation
    order matters there; _dot3 sums as numpy's einsum), with and without a length bound."""
    from radiomap.jit import jit_enabled

    if not jit_enabled():
        pytest.skip("numba not installed")
    from radiomap.tracing import tracer as tracer_mod

    rng = np.random.default_rng(5)
    n_f, n_c, n_u, n_p = 40, 300, 30, 20000
    normal = rng.normal(size=(n_f, 3))
    normal /= np.linalg.norm(normal, axis=1)[:, None]
    bu = np.cross(normal, rng.normal(size=(n_f, 3)))
    bu /= np.linalg.norm(bu, axis=1)[:, None]
    bv = np.cross(normal, bu)
    offset = rng.normal(size=n_f) * 7.3
    last = rng.integers(0, n_f, n_c)
    i_n = rng.normal(size=(n_c, 3)) * 40.0
    a = np.abs(rng.normal(size=n_c)) * 9.0 + 0.1
    sg = rng.choice([-1.0, 1.0], n_c)
    i_u, i_v = np.einsum("ij,ij->i", i_n, bu[last]), np.einsum("ij,ij->i", i_n, bv[last])
    ue = rng.normal(size=(n_u, 3)) * 30.0
    kk, uu = rng.integers(0, n_c, n_p), rng.integers(0, n_u, n_p)
    x = rng.normal(size=(1000, 3)) * 11.1
    y = rng.normal(size=(1000, 3)) * 3.7
    assert np.array_equal([tracer_mod._dot3(*p, *q) for p, q in zip(x, y)], np.einsum("ij,ij->i", x, y))
    for lmax in (np.inf, 60.0):
        got = tracer_mod._ue_crossings_kernel(kk, uu, last, i_n, i_u, i_v, a, sg, ue, normal, offset, bu, bv, 1e-9,
                                              lmax ** 2)
        f = last[kk]
        su = (np.einsum("ij,ij->i", ue[uu], normal[f]) - offset[f]) * sg[kk]
        k2, u2, su = kk[su > 1e-9], uu[su > 1e-9], su[su > 1e-9]
        if np.isfinite(lmax):
            near = np.einsum("ij,ij->i", i_n[k2] - ue[u2], i_n[k2] - ue[u2]) <= lmax ** 2
            k2, u2, su = k2[near], u2[near], su[near]
        t = a[k2] / (a[k2] + su)
        du, dv = np.einsum("ij,ij->i", ue[u2], bu[last[k2]]), np.einsum("ij,ij->i", ue[u2], bv[last[k2]])
        exp = (k2, u2, t, i_u[k2] + t * (du - i_u[k2]), i_v[k2] + t * (dv - i_v[k2]))
        assert 1000 < len(k2) < n_p
        for g, e in zip(got, exp):
            assert np.array_equal(g, e)


def test_node_regions_in_parts_equal_one_call():
    """Step 9's node regions computed by node residue in several parts (as on several threads) equal one call over
    every residue, bit for bit."""
    from radiomap.jit import jit_enabled

    if not jit_enabled():
        pytest.skip("numba not installed")
    from radiomap.tracing import tracer as tracer_mod

    sc = random_city(3, n_boxes=8, n_ue=6, ground=True, extent=30.0)
    fc = scene_facets(sc)
    tree = tracer_mod._ball_tree(fc.center, fc.radius, 4)
    creg = tracer_mod._ue_side_regions(sc.ue_positions, np.arange(len(fc)), fc.normal, fc.offset, fc.hull,
                                       fc.hull_count, fc.center, 1e-9)
    _, n_rad, lo, hi, members, _ = tree
    one = np.zeros((len(lo), 2, 6))
    tracer_mod._node_regions(creg, lo, hi, members, n_rad, 64, 0, 64, one)
    parts = np.zeros_like(one)
    for r0, r1 in ((0, 5), (5, 6), (6, 40), (40, 64)):
        tracer_mod._node_regions(creg, lo, hi, members, n_rad, 64, r0, r1, parts)
    assert np.array_equal(one, parts) and (one[:, :, 5] > 0).sum() > 10


# ---------------------------------------------------------------------- facets
def test_grid_wall_is_one_facet_and_traces_like_one_quad():
    walls = []
    for nu, nv in ((1, 1), (10, 10)):
        sc = rm.Scene(name=f"grid{nu}")
        sc.add_mesh("wall", quad((10, -10, 0), (0, 20, 0), (0, 0, 10), nu, nv), "brick")
        sc.add_mesh("back", quad((-8, -10, 0), (0, 20, 0), (0, 0, 10)), "glass")
        sc.add_base_station((0, -3, 1))
        # reflection points on the wall at a grid vertex (y 2, z 1), on a cell diagonal (y 3, z 1.5) and generic
        sc.add_trajectory([[0, 7, 1], [0, 9, 2], [1.3, 4.2, 3.7], [-5.5, 6.1, 0.4]])
        walls.append((sc, trace(sc, max_order=2)))
    (sc1, p1), (sc2, p2) = walls
    fc2 = scene_facets(sc2)
    assert len(fc2) == 2 and fc2.n_triangles == 202
    assert len(p1) == len(p2) and len(p1) == 4 * 5
    assert np.array_equal(p1.order, p2.order) and np.array_equal(p1.ue, p2.ue)
    np.testing.assert_allclose(p1.delay_s, p2.delay_s, rtol=1e-13)
    np.testing.assert_allclose(p1.points, p2.points, atol=1e-9)
    # the vertex and diagonal cases really hit internal edges of the 10 x 10 grid
    first = p2.select((p2.order == 1) & (p2.objects[:, 0] == 0))
    np.testing.assert_allclose(first.points[:2, 0], [[10, 2, 1], [10, 3, 1.5]], atol=1e-12)


def test_facets_of_boxes_and_closedness():
    v, f = _box((0, 0, 5), (4, 6, 10))
    m = TriMesh(v, f)
    assert object_is_closed(m)
    assert not object_is_closed(TriMesh(*quad((0, 0, 0), (1, 0, 0), (0, 1, 0))))
    fc = build_facets([m, TriMesh(*quad((0, 0, 0), (1, 0, 0), (0, 1, 0), 3, 3))])
    assert len(fc) == 7
    assert fc.two_sided.tolist() == [False] * 6 + [True]
    assert np.all(fc.convex)
    np.testing.assert_allclose(np.sort(fc.area[:6]), np.sort([24, 24, 40, 40, 60, 60]))
    # an L-shaped (non-convex) facet: a point in the notch is outside
    vl = np.array([[0, 0, 0], [2, 0, 0], [2, 1, 0], [1, 1, 0], [1, 2, 0], [0, 2, 0]], float)
    fl = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 5]])
    fcl = build_facets([TriMesh(vl, fl)])
    assert len(fcl) == 1 and not fcl.convex[0]
    inside = fcl.contains(np.array([[0.5, 0.5, 0], [1.5, 1.5, 0], [1.0, 1.5, 0], [1.5, 0.5, 0]]), np.zeros(4, int))
    assert inside.tolist() == [True, False, True, True]


# ---------------------------------------------------------------------- scattering
def test_explicit_scatterer_paths():
    sc = rm.Scene(name="scat")
    sc.add_mesh("wall", quad((10, -10, 0), (0, 20, 0), (0, 0, 10)), "concrete")
    sc.add_base_station((0, 0, 2))
    sc.add_trajectory([[2, 5, 1.5], [3, -6, 1.5]])
    s = np.array([[5.0, 1.0, 2.0], [12.0, 0.0, 2.0]])  # the second one is behind the wall
    sc.add_scatterers(s)
    p = trace(sc, max_order=0)
    sp = p.select(p.order == -1)
    assert sp.scatterer.tolist() == [0, 0]
    b, ue = sc.bs_positions[0], sc.ue_positions
    np.testing.assert_allclose(sp.length_m, np.linalg.norm(s[0] - b) + np.linalg.norm(ue - s[0], axis=1), rtol=1e-13)
    np.testing.assert_allclose(sp.points[:, 0], s[[0, 0]])
    lam = SPEED_OF_LIGHT / sc.frequency_hz
    d1, d2 = np.linalg.norm(s[0] - b), np.linalg.norm(ue - s[0], axis=1)
    np.testing.assert_allclose(np.abs(sp.gain), lam / ((4 * np.pi) ** 1.5 * d1 * d2), rtol=1e-12)
    assert len(trace(sc, max_order=0, scatter=False)) == 2  # LoS only


def test_generated_scatterers_on_grid_lie_on_visible_surfaces():
    sc = two_buildings_scene(5)
    tr = Tracer(TraceConfig(max_order=0, generate_scatterers=True, scatter_azimuths=36))
    p = tr(sc)
    sp = p.select(p.order == -1)
    ue = sc.ue_positions
    b = sc.bs_positions[0]
    mesh, _ = sc.merged_mesh()
    tri = [mesh.vertices[mesh.triangles[:, k]] for k in range(3)]
    az_grid = np.arange(36) * 2 * np.pi / 36
    for u in range(len(ue)):
        link = sp.select(sp.ue == u)
        # closed form: horizontal rays from (0, y) hit a wall where 0 <= y_hit <= 110
        exp = []
        for az in az_grid:
            c, s = np.cos(az), np.sin(az)
            if abs(c) < 1e-12:
                continue
            xw = 40.0 if c > 0 else -45.0
            yh = ue[u, 1] + xw / c * s
            if 0 <= yh <= 110:
                exp.append((xw, yh))
        assert len(link) == len(exp)
        got = link.points[:, 0]
        np.testing.assert_allclose(np.sort(got[:, 0] * 1000 + got[:, 1]), np.sort([x * 1000 + y for x, y in exp]),
                                   atol=1e-6 * 1000)
        np.testing.assert_allclose(got[:, 2], 1.5, atol=1e-9)
        az = np.arctan2(got[:, 1] - ue[u, 1], got[:, 0] - ue[u, 0]) % (2 * np.pi)
        bins = np.round(az / (2 * np.pi / 36)).astype(int) % 36
        assert len(set(bins.tolist())) == len(bins)  # one per angular bin at most
        np.testing.assert_allclose(az, bins * 2 * np.pi / 36, atol=1e-6)
        for q in got:
            assert not seg_blocked(b, q, *tri) and not seg_blocked(ue[u], q, *tri)
    assert len(tr.generated_scatterers) == len(sp)
    np.testing.assert_allclose(sp.length_m, np.linalg.norm(sp.points[:, 0] - b, axis=1)
                               + np.linalg.norm(ue[sp.ue] - sp.points[:, 0], axis=1), rtol=1e-12)


def test_generated_scatterers_need_bs_visibility():
    sc = two_buildings_scene(3)
    # a wall between the BS and the x = 40 facade hides it from the BS: no scatterer there
    sc.add_mesh("screen", quad((20, 60, 0), (0, 50, 0), (0, 0, 30)), "metal")
    p = trace(sc, max_order=0, generate_scatterers=True)
    sp = p.select(p.order == -1)
    mesh, _ = sc.merged_mesh()
    tri = [mesh.vertices[mesh.triangles[:, k]] for k in range(3)]
    for q in sp.points[:, 0]:
        assert not seg_blocked(sc.bs_positions[0], q, *tri)
    assert (sp.objects[:, 0] == 2).any()  # the screen itself scatters


# ---------------------------------------------------------------------- gains and angles
def test_los_gain_and_angles_in_device_frames():
    sc = rm.Scene(name="empty", frequency_hz=10e9)
    sc.add_base_station((0, 0, 10), orientation=(np.pi / 2, 0, 0))  # looks along +y
    sc.add_trajectory([[30, 0, 10], [0, 40, 0]], headings=[np.pi, 0.0])
    p = trace(sc)
    assert p.order.tolist() == [0, 0]
    d = np.array([30.0, np.hypot(40, 10)])
    lam = SPEED_OF_LIGHT / 10e9
    np.testing.assert_allclose(p.gain, lam / (4 * np.pi * d) * np.exp(-2j * np.pi * d / lam), rtol=1e-9)
    np.testing.assert_allclose(p.aod[0], [-np.pi / 2, 0], atol=1e-12)  # +x world = right of a +y boresight
    np.testing.assert_allclose(p.aoa[0], [0, 0], atol=1e-12)  # UE heading -x sees the BS straight ahead
    np.testing.assert_allclose(p.aod[1], [0, -np.arctan2(10, 40)], atol=1e-12)
    np.testing.assert_allclose(p.aoa[1], [-np.pi / 2, np.arctan2(10, 40)], atol=1e-12)


def test_reflection_gains_follow_fresnel_te_on_walls_and_tm_on_ground():
    sc = rm.Scene(name="g", frequency_hz=28e9)
    sc.add_mesh("wall", quad((10, -50, 0), (0, 100, 0), (0, 0, 30)), "concrete")
    sc.add_mesh("ground", quad((-50, -50, 0), (100, 0, 0), (0, 100, 0)), "medium_dry_ground")
    sc.add_base_station((0, 0, 5))
    sc.add_trajectory([[0, 20, 5], [3, -14, 5]])
    p = trace(sc, max_order=1)
    lam = SPEED_OF_LIGHT / 28e9
    for k in np.flatnonzero(p.order == 1):
        mat = sc.material(sc.objects[p.objects[k, 0]].material)
        eta = mat.complex_permittivity(28e9)
        b, q, r = p.bs_positions[0], p.points[k, 0], p.ue_positions[p.ue[k]]
        n = np.array([1.0, 0, 0]) if p.objects[k, 0] == 0 else np.array([0, 0, 1.0])
        cos_t = abs((q - b) @ n) / np.linalg.norm(q - b)
        te, tm = fresnel_coefficients(np.array([cos_t]), np.array([eta]))
        g = (te if p.objects[k, 0] == 0 else tm)[0]
        L = p.length_m[k]
        np.testing.assert_allclose(p.gain[k], g * lam / (4 * np.pi * L) * np.exp(-2j * np.pi * L / lam), rtol=1e-9)
    # horizontal polarisation: the field lies in the (horizontal) plane of incidence of the wall: TM
    q = trace(sc, max_order=1, polarization="horizontal")
    k = int(np.flatnonzero((q.order == 1) & (q.objects[:, 0] == 0))[0])
    b, pt = q.bs_positions[0], q.points[k, 0]
    cos_t = abs(pt[0] - b[0]) / np.linalg.norm(pt - b)
    eta = sc.material("concrete").complex_permittivity(28e9)
    tm = fresnel_coefficients(np.array([cos_t]), np.array([eta]))[1][0]
    L = q.length_m[k]
    np.testing.assert_allclose(q.gain[k], tm * lam / (4 * np.pi * L) * np.exp(-2j * np.pi * L / lam), rtol=1e-9)
    # metal: |Gamma| -> 1
    te, tm = fresnel_coefficients(np.array([0.3]), np.array([rm.ITU_MATERIALS["metal"].complex_permittivity(28e9)]))
    assert abs(te[0] + 1) < 1e-2 and abs(tm[0] - 1) < 1e-2


def test_reciprocity_swapping_bs_and_ue_keeps_lengths():
    sc = random_city(0, n_boxes=4, n_ue=1, ground=True, extent=30.0)
    a = trace(sc)
    sw = sc.copy()
    sw.base_stations[0].position, sw.trajectories[0].positions = (sc.ue_positions[0].copy(),
                                                                  sc.bs_positions[0][None].copy())
    b = trace(sw)
    np.testing.assert_allclose(np.sort(a.length_m), np.sort(b.length_m), rtol=1e-12)
    assert np.bincount(a.order) .tolist() == np.bincount(b.order).tolist()


# ---------------------------------------------------------------------- degenerate inputs, files
def test_empty_scene_gives_los_only_and_no_devices_give_empty_paths():
    sc = rm.Scene(name="empty")
    sc.add_base_station((0, 0, 1))
    sc.add_trajectory([[5, 0, 1], [0, 7, 3]])
    p = trace(sc, generate_scatterers=True)
    assert p.order.tolist() == [0, 0]
    no_ue = rm.Scene()
    no_ue.add_base_station((0, 0, 0))
    no_ue.add_mesh("w", quad((10, -1, 0), (0, 2, 0), (0, 0, 2)))
    assert len(trace(no_ue)) == 0
    no_bs = rm.Scene()
    no_bs.add_trajectory([[1, 2, 3]])
    e = trace(no_bs)
    assert len(e) == 0 and e.n_ue == 1 and e.n_bs == 0


def test_ue_inside_closed_box_raises_scene_error():
    sc = rm.Scene()
    sc.add_mesh("house", _box((0, 0, 5), (10, 10, 10)))
    sc.add_mesh("wall", quad((20, -5, 0), (0, 10, 0), (0, 0, 5)))
    sc.add_base_station((30, 0, 2))
    sc.add_trajectory([[25, 0, 1], [1, 2, 3]])
    with pytest.raises(rm.SceneError, match="UE sample 1 .* inside object 'house'"):
        sc.check_devices_outside()
    inside, obj = points_inside(sc, np.array([[1, 2, 3], [20, 0, 1], [0, 0, 11], [4.9, -4.9, 0.1]]))
    assert inside.tolist() == [True, False, False, True] and obj.tolist() == [0, -1, -1, 0]


def test_traced_paths_round_trip_exactly(tmp_path):
    sc = random_city(1, n_boxes=3, n_ue=2, ground=True, extent=30.0)
    sc.add_scatterers([[0.5, 0.5, 3.0]])
    p = trace(sc, generate_scatterers=True)
    f = p.save(tmp_path / "paths.npz")
    q = rm.Paths.load(f)
    assert q == p and len(q) > 0


def test_config_validation_and_overrides():
    with pytest.raises(ValueError, match="max_order"):
        TraceConfig(max_order=4)
    with pytest.raises(ValueError, match="unknown trace option"):
        trace(rm.Scene(), bogus=1)
    with pytest.raises(ValueError, match="scatter_frame"):
        TraceConfig(scatter_frame="bs")


def test_raycaster_counts_rays_and_first_hit():
    v, f = _box((0, 0, 0), (2, 2, 2))
    rc = RayCaster(v, f)
    d, tri = rc.first_hit(np.array([[-5.0, 0.1, 0.2], [-5.0, 5.0, 0.0]]), np.array([[1.0, 0, 0], [1.0, 0, 0]]))
    assert abs(d[0] - 4.0) < 1e-5 and np.isinf(d[1]) and tri[1] == -1 and tri[0] >= 0
    assert rc.blocked(np.array([[-5.0, 0, 0]]), np.array([[5.0, 0, 0]])).tolist() == [True]
    assert rc.n_rays == 3


def test_cli_trace_writes_paths_and_nothing_on_error(tmp_path, capsys):
    from radiomap.cli import main

    sc = two_buildings_scene(4)
    sc.save(tmp_path / "scene")
    out = tmp_path / "p.npz"
    assert main(["trace", str(tmp_path / "scene"), "-o", str(out), "--max-order", "1"]) == 0
    p = rm.Paths.load(out)
    assert np.bincount(p.order).tolist() == [4, 8]
    assert "LoS" in capsys.readouterr().out
    bad = tmp_path / "bad.npz"
    sc.add_mesh("house", _box((0, 30, 5), (20, 40, 10)))
    sc.save(tmp_path / "scene2")
    assert main(["trace", str(tmp_path / "scene2"), "-o", str(bad)]) == 2
    assert not bad.exists() and "inside object" in capsys.readouterr().err


def test_shadow_pruning_is_exact_on_a_dense_block_grid():
    sc = rm.Scene(name="grid")
    k = 0
    for i in range(4):
        for j in range(4):
            sc.add_mesh(f"b{k}", _box((i * 20.0, j * 20.0, 6 + 2 * ((i + j) % 3)), (12, 12, 12 + 4 * ((i + j) % 3))),
                        "concrete")
            k += 1
    sc.add_mesh("ground", quad((-20, -20, 0), (100, 0, 0), (0, 100, 0)), "medium_dry_ground")
    sc.add_base_station((10.0, 3.0, 8.0))
    sc.add_trajectory([[10, 25, 1.5], [10, 50, 1.5], [30, 10, 1.5], [50, 10.5, 1.5], [10, 70, 1.5]])
    on, off = Tracer(TraceConfig(shadow_prune=True)), Tracer(TraceConfig(shadow_prune=False))
    a, b = on(sc), off(sc)
    assert on.stats["facets_shadowed"] >= 10
    assert a == b and len(a) > 10


def test_facet_contains_equals_union_of_triangles():
    rng = np.random.default_rng(3)
    v, f = quad((0, 0, 0), (4, 1, 0), (-1, 3, 2), 3, 2)  # a tilted parallelogram grid (convex, not a rectangle)
    vl = np.array([[0, 0, 0], [2, 0, 0], [2, 1, 0], [1, 1, 0], [1, 2, 0], [0, 2, 0]], float) + [0, 0, 5]
    fl = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 5]])
    fc = build_facets([TriMesh(v, f), TriMesh(vl, fl)])
    assert len(fc) == 2
    for k, (vv, ff) in enumerate(((v, f), (vl, fl))):
        n = fc.normal[k]
        a = rng.uniform(-0.2, 1.2, (400, 2))
        lo, hi = vv.min(0), vv.max(0)
        pts = lo + rng.uniform(-0.2, 1.2, (400, 3)) * (hi - lo)
        pts -= ((pts @ n) - fc.offset[k])[:, None] * n  # into the plane
        got = fc.contains(pts, np.full(len(pts), k))
        exp = np.zeros(len(pts), bool)
        for t in ff:
            p0, p1, p2 = vv[t]
            for i, q in enumerate(pts):
                m = np.array([p1 - p0, p2 - p0]).T
                uv = np.linalg.lstsq(m, q - p0, rcond=None)[0]
                exp[i] |= uv[0] >= -1e-12 and uv[1] >= -1e-12 and uv.sum() <= 1 + 1e-12
        assert np.array_equal(got, exp) and 0 < exp.sum() < len(exp)


def test_length_and_gain_bounds_prune_exactly():
    sc = random_city(0, n_boxes=4, n_ue=3, ground=True, extent=30.0)
    sc.add_scatterers([[1.0, 2.0, 3.0]])
    full = trace(sc)
    assert len(full) > 10
    ls = np.sort(full.length_m)
    L = float(ls[len(ls) // 2])  # exactly one path's length: kept (<=)
    cut = trace(sc, max_length_m=L)
    assert cut == full.select(full.length_m <= L) and 0 < len(cut) < len(full)
    g = float(np.median(full.power_db))
    weak = trace(sc, min_gain_db=g)
    assert weak == full.select(full.power_db >= g) and 0 < len(weak) < len(full)
    tr = Tracer(TraceConfig(min_gain_db=-60.0))
    lam = SPEED_OF_LIGHT / sc.frequency_hz
    np.testing.assert_allclose(tr.specular_length_bound(sc.frequency_hz), lam / (4 * np.pi * 1e-3))


def test_open_wall_with_mixed_triangle_windings_reflects_once():
    v, f = quad((10, -10, 0), (0, 20, 0), (0, 0, 10), 10, 10)
    f = f.copy()
    f[::3] = f[::3, ::-1]  # flip every third triangle: one facet still
    res = []
    for mesh in ((v, f), quad((10, -10, 0), (0, 20, 0), (0, 0, 10))):
        sc = rm.Scene()
        sc.add_mesh("wall", mesh, "brick")
        sc.add_base_station((0, -3, 1))
        sc.add_trajectory([[0, 7, 1], [0, 9, 2], [1.3, 4.2, 3.7]])
        res.append((scene_facets(sc), trace(sc)))
    (fa, pa), (fb, pb) = res
    assert len(fa) == 1 and fa.two_sided[0]
    assert len(pa) == len(pb) == 6
    np.testing.assert_allclose(pa.delay_s, pb.delay_s, rtol=1e-13)
    # the union-of-triangles test honours each triangle's own winding
    pts = np.array([[10, 2, 1], [10, 3, 1.5], [10, -9.9, 0.1], [10, 10.5, 5]], float)
    assert fa._in_triangles(pts, np.zeros(4, int), 1e-9).tolist() == [True, True, True, False]


def test_compiled_cone_join_gives_the_numpy_pairs(monkeypatch):
    """The numba cone join down a ball tree (tracer._tree_pairs_kernel) returns the numpy two-level join's (row,
    column) pairs, in the same order, on random beams and balls, narrow and wide cones, with and without side
    planes, and on flat point sets (UE samples at one height: the tree and the groups must not degenerate)."""
    from radiomap.jit import jit_enabled

    if not jit_enabled():
        pytest.skip("numba not installed")
    rng = np.random.default_rng(3)
    for flat in (False, True):
        ctr = rng.uniform(-50, 50, (400, 3))
        rad = rng.uniform(0.0, 4.0, 400)
        if flat:
            ctr[:, 2], rad[:] = 1.5, 0.0
        ap = rng.uniform(-60, 60, (30, 3))
        axis = rng.normal(size=(30, 3))
        axis /= np.linalg.norm(axis, axis=1, keepdims=True)
        half = rng.uniform(0.01, 1.7, 30)
        wide = half >= 0.5 * np.pi
        pl = rng.normal(size=(30, 2, 3))
        pl /= np.linalg.norm(pl, axis=2, keepdims=True)
        planes = (pl, np.einsum("rmk,rk->rm", pl, ap) - 5.0, rng.integers(0, 3, 30))
        for pln in (None, planes):
            out = {}
            for flag in ("0", "1"):
                monkeypatch.setenv("RADIOMAP_JIT", flag)
                tr = Tracer(TraceConfig())
                groups = tr._join_index(ctr, rad)
                assert groups[0] == ("tree" if flag == "1" else "groups")
                rr, kk = tr._cone_pairs(ap, axis, half, wide, ctr, rad, groups, pln)
                out[flag] = (rr.tolist(), kk.tolist(), tr.stats["cone_member_tests"])
            assert out["0"][:2] == out["1"][:2]
            assert 0 < len(out["0"][0]) < 30 * 400
            assert out["1"][2] <= out["0"][2]  # the tree opens no more members than the groups


def test_compiled_extension_gives_the_numpy_chains_and_paths(monkeypatch):
    """With numba, _extend's steps 2-5 and 8 run in tracer._extend_tests_kernel: the second-order candidate pairs
    are a strict subset of the numpy path's (the lit-polygon cut) and the order-3 paths (visibility on) are the numpy
    path's, element for element."""
    from radiomap.jit import jit_enabled
    from radiomap.scene.citygen import irregular_city

    if not jit_enabled():
        pytest.skip("numba not installed")
    sc = irregular_city(n_buildings=3, seed=4, n_ue=4, ue_spacing_m=15.0, ground_cell_m=30.0, block_m=25.0,
                        street_m=12.0, bs_height_m=6.0, jagged_fraction=0.5)
    fc = scene_facets(sc)
    p = sc.bs_positions[0]
    sd = fc.normal @ p - fc.offset
    ok = (np.abs(sd) > 1e-9) & (fc.two_sided | (sd > 0))
    img = p - 2.0 * sd[:, None] * fc.normal
    out = {}
    for flag in ("0", "1"):
        monkeypatch.setenv("RADIOMAP_JIT", flag)
        ii, jj = Tracer(TraceConfig()).order2_pairs(p, fc, sd, ok, img)
        paths = trace(sc, max_order=3, visibility="on", visibility_resolution=64)
        out[flag] = (ii.tolist(), jj.tolist(), paths.ue.tolist(), paths.facets.tolist(), paths.delay_s.tolist())
    # the compiled extension also cuts each candidate's hull to the whole beam (the lit polygon, step 8): a subset
    # of the numpy pairs, and the same paths
    numpy_pairs, compiled_pairs = set(zip(out["0"][0], out["0"][1])), set(zip(out["1"][0], out["1"][1]))
    assert compiled_pairs <= numpy_pairs and len(compiled_pairs) < len(numpy_pairs)
    assert out["0"][2:] == out["1"][2:]
    assert len(out["0"][0]) > 100 and 3 in set(np.asarray(trace(sc, max_order=3).order).tolist())


def test_compiled_beam_cone_is_the_numpy_cone(monkeypatch):
    """tracer._beam_cone_kernel gives the numpy axes and half-angles (to rounding) on a city's facets seen from
    random apexes, narrow and wide beams alike."""
    from radiomap.jit import jit_enabled
    from radiomap.scene.citygen import irregular_city
    from radiomap.tracing.tracer import _beam_cone

    if not jit_enabled():
        pytest.skip("numba not installed")
    fc = scene_facets(irregular_city(n_buildings=3, seed=4, n_ue=2, ground_cell_m=30.0, block_m=25.0))
    rng = np.random.default_rng(0)
    facet = rng.integers(0, len(fc), 500)
    apex = fc.center[facet] + rng.normal(scale=20.0, size=(500, 3))
    out = {}
    for flag in ("0", "1"):
        monkeypatch.setenv("RADIOMAP_JIT", flag)
        out[flag] = _beam_cone(fc, facet, apex)
    np.testing.assert_allclose(out["1"][0], out["0"][0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(out["1"][1], out["0"][1], rtol=0, atol=1e-12)
    assert np.array_equal(out["1"][2], out["0"][2]) and out["0"][2].any() and not out["0"][2].all()


def test_lit_polygons_hold_every_path(monkeypatch):
    """Step 8's claim (tracer._lit_rows_kernel): the lit polygon of every order-2 and order-3 path's facet chain is not
    empty, and the path's last point and its UE lie inside the beam through it (every side plane, to 1e-9 m). The
    paths come from the numpy tracer (RADIOMAP_JIT=0), which never uses the lit polygons."""
    from radiomap.jit import jit_enabled
    from radiomap.scene.citygen import irregular_city
    from radiomap.tracing.tracer import _lit_rows_kernel

    if not jit_enabled():
        pytest.skip("numba not installed")
    sc = irregular_city(n_buildings=4, seed=4, n_ue=40, ue_spacing_m=2.0, ground_cell_m=30.0, block_m=25.0,
                        street_m=12.0, bs_height_m=6.0, jagged_fraction=0.5)
    monkeypatch.setenv("RADIOMAP_JIT", "0")
    paths = trace(sc, max_order=3)
    monkeypatch.setenv("RADIOMAP_JIT", "1")
    fc = scene_facets(sc)
    checked = 0
    for n in (2, 3):
        sel = np.flatnonzero(paths.order == n)
        assert len(sel) > 5
        fac = paths.facets[sel, :n]
        src = paths.bs_positions[paths.bs[sel]]
        img, sg, a = np.zeros((len(sel), n, 3)), np.zeros((len(sel), n)), np.zeros((len(sel), n))
        for m in range(n):  # the images of the BS along the chain, as the tracer builds them
            d = np.einsum("ij,ij->i", src, fc.normal[fac[:, m]]) - fc.offset[fac[:, m]]
            sg[:, m], a[:, m] = np.sign(d), np.abs(d)
            src = src - 2.0 * d[:, None] * fc.normal[fac[:, m]]
            img[:, m] = src
        poly, cnt, planes, _ = _lit_rows_kernel(fac.astype(np.int64), img, sg, a, fc.hull,
                                                fc.hull_count.astype(np.int64), fc.normal, fc.offset, 1e-9,
                                                int(fc.hull.shape[1]) + 12)
        assert np.all(cnt > 0)
        for who in (paths.points[sel, n - 1], paths.ue_positions[paths.ue[sel]]):
            vals = np.einsum("pek,pk->pe", planes, who - img[:, -1])
            assert vals.min() > -1e-9
        checked += len(sel)
    assert checked > 20


def test_ball_tree_nodes_hold_their_members():
    """tracer._ball_tree: every node's ball holds the balls of the members in its range, ranges halve down to
    leaves of at most `leaf` balls, and every ball is listed once (also for one ball and for none)."""
    from radiomap.tracing.tracer import _ball_tree

    rng = np.random.default_rng(5)
    for k in (0, 1, 7, 300):
        ctr = rng.uniform(-100, 100, (k, 3))
        ctr[:, 2] *= 0.01
        rad = rng.uniform(0.0, 5.0, k)
        n_ctr, n_rad, lo, hi, members, depth = _ball_tree(ctr, rad, leaf=4)
        assert sorted(members.tolist()) == list(range(k))
        assert np.all(hi[(1 << depth) - 1:] - lo[(1 << depth) - 1:] <= 4)
        for j in range(len(lo)):
            m = members[lo[j]:hi[j]]
            if len(m) == 0:
                assert n_rad[j] < 0
                continue
            assert np.all(np.linalg.norm(ctr[m] - n_ctr[j], axis=1) + rad[m] <= n_rad[j])


def test_repeated_trace_reuses_the_facets_until_a_mesh_changes():
    """The facet grouping and the Open3D scene are kept for the next trace of the same meshes (tracer._scene_geometry):
    a second trace gives the same paths and ray count (not accumulated); a mesh edited in place is grouped again and
    traced as edited (a wall moved by 5 m moves its first-order path's delay)."""
    sc = two_buildings_scene(10)
    tr = Tracer(TraceConfig(max_order=2))
    a = tr(sc)
    fc_a, rays_a = tr.facets, tr.n_rays
    b = tr(sc)
    assert tr.facets is fc_a and tr.n_rays == rays_a > 0
    assert np.array_equal(a.delay_s, b.delay_s) and np.array_equal(a.facets, b.facets)
    other = Tracer(TraceConfig(max_order=2))
    other(sc)
    assert other.facets is fc_a  # shared across tracers too
    with pytest.raises(ValueError, match="read-only"):  # so a caller's write cannot change the next trace's paths
        fc_a.offset[0] += 1.0
    sc.objects[1].mesh.vertices[:, 0] += 5.0  # building2 from x = 40 to x = 45, in place
    c = tr(sc)
    assert tr.facets is not fc_a and np.isclose(tr.facets.center[tr.facets.object == 1, 0], 45.0).all()
    first = lambda p: np.sort(p.delay_s[(p.order == 1) & (p.objects[:, 0] == 1)])  # noqa: E731
    assert len(first(c)) == len(first(a)) > 0 and np.all(first(c) > first(a))


def test_each_object_reflects_with_its_own_material_when_materials_repeat_out_of_order():
    """The permittivities are looked up once per distinct material and spread back to the objects: with materials in
    an order that is not the sorted one, and repeated, every first-order gain follows its own object's material."""
    sc = rm.Scene(name="m", frequency_hz=28e9)
    mats = ["metal", "concrete", "metal", "glass"]
    for i, m in enumerate(mats):  # four walls at x = 10, 20, -10, -20 (normals along x)
        x = (10.0, 20.0, -10.0, -20.0)[i]
        sc.add_mesh(f"w{i}", quad((x, -50, 0), (0, 100, 0), (0, 0, 30)), m)
    sc.add_base_station((0, 0, 5))
    sc.add_trajectory([[0, 20, 5], [3, -14, 5]])
    p = trace(sc, max_order=1)
    lam = SPEED_OF_LIGHT / 28e9
    ks = np.flatnonzero(p.order == 1)
    assert set(p.objects[ks, 0]) == {0, 2}  # the walls in front hide the ones behind them
    sc2 = rm.Scene(name="m2", frequency_hz=28e9)  # the same walls but the front ones of other materials
    for i, m in enumerate(["brick", "concrete", "wood", "glass"]):
        x = (10.0, 20.0, -10.0, -20.0)[i]
        sc2.add_mesh(f"w{i}", quad((x, -50, 0), (0, 100, 0), (0, 0, 30)), m)
    sc2.add_base_station((0, 0, 5))
    sc2.add_trajectory([[0, 20, 5], [3, -14, 5]])
    for scene in (sc, sc2):
        q = trace(scene, max_order=1)
        for k in np.flatnonzero(q.order == 1):
            eta = scene.material(scene.objects[q.objects[k, 0]].material).complex_permittivity(28e9)
            b, pt = q.bs_positions[0], q.points[k, 0]
            cos_t = abs(pt[0] - b[0]) / np.linalg.norm(pt - b)
            te = fresnel_coefficients(np.array([cos_t]), np.array([eta]))[0][0]
            L = q.length_m[k]
            np.testing.assert_allclose(q.gain[k], te * lam / (4 * np.pi * L) * np.exp(-2j * np.pi * L / lam), rtol=1e-9)


def test_concurrent_traces_count_their_own_rays():
    """The Open3D caster is shared by traces of the same meshes (tracer._scene_geometry); traces running in several
    threads at once each report the rays they cast themselves (before: the other threads' rays were mixed in)."""
    import sys
    import threading

    sc = two_buildings_scene(10)
    alone = Tracer(TraceConfig(max_order=2))
    alone(sc)
    want = alone.n_rays
    assert want > 0
    tracers = [Tracer(TraceConfig(max_order=2)) for _ in range(3)]
    start = threading.Barrier(len(tracers))

    def run(t):
        start.wait()
        for _ in range(3):
            t(sc)

    threads = [threading.Thread(target=run, args=(t,)) for t in tracers]
    switch = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # interleave the threads often
    try:
        for th in threads:
            th.start()
        for th in threads:
            th.join()
    finally:
        sys.setswitchinterval(switch)
    assert [t.n_rays for t in tracers] == [want] * len(tracers)
    assert [t.stats["n_rays"] for t in tracers] == [want] * len(tracers)


def test_compiled_in_facet_test_is_the_numpy_test(monkeypatch):
    """Facets.contains_uv compiled (geometry.facets._in_hulls_kernel, each facet's own hull edges) gives the numpy
    test's answer on an irregular city (rectangles, convex and non-convex facets, many hull sizes) for points near
    every facet's boundary, at tolerance 0 and 1e-3 m."""
    from radiomap.jit import jit_enabled
    from radiomap.scene.citygen import irregular_city

    if not jit_enabled():
        pytest.skip("numba not installed")
    fc = scene_facets(irregular_city(n_buildings=4, seed=1, n_ue=2, jagged_fraction=0.5))
    assert fc.rect.any() and (fc.convex & ~fc.rect).any() and (~fc.convex).any()
    assert len(np.unique(fc.hull_count)) >= 3 and (fc.hull_count < fc.hull.shape[1]).any()
    rng = np.random.default_rng(5)
    f = rng.integers(0, len(fc), 20000)
    j = rng.integers(0, fc.hull.shape[1], len(f)) % fc.hull_count[f]
    pts = fc.hull[f, j] + rng.normal(scale=0.5, size=(len(f), 3))  # about half inside, some on the edges
    pts[::7] = fc.hull[f[::7], j[::7]]
    u, v = np.einsum("ij,ij->i", pts, fc.basis_u[f]), np.einsum("ij,ij->i", pts, fc.basis_v[f])
    for tol in (0.0, 1e-3):
        out = {}
        for flag in ("0", "1"):
            monkeypatch.setenv("RADIOMAP_JIT", flag)
            out[flag] = fc.contains_uv(u, v, f, tol)
        assert np.array_equal(out["0"], out["1"])
        assert 0.2 < out["0"].mean() < 0.9 and out["0"][~fc.convex[f]].any()


def test_compiled_joins_in_thread_parts_give_the_serial_paths(monkeypatch):
    """The compiled cone joins and extension tests split into contiguous parts run on threads (tracer._in_parts; here
    forced to 3 threads, parts of any size) give the serial trace's paths, element for element (order 3, visibility on)."""
    from radiomap.jit import jit_enabled
    from radiomap.scene.citygen import irregular_city
    from radiomap.tracing import tracer as tracer_mod

    if not jit_enabled():
        pytest.skip("numba not installed")
    sc = irregular_city(n_buildings=3, seed=4, n_ue=8, ue_spacing_m=6.0, ground_cell_m=30.0, block_m=25.0,
                        street_m=12.0, bs_height_m=6.0, jagged_fraction=0.5)
    cfg = dict(max_order=3, visibility="on", visibility_resolution=64)
    serial = trace(sc, nthreads=1, **cfg)
    orig, parts = tracer_mod._in_parts, []

    def forced(fn, n, threads, min_part, call):
        out = orig(fn, n, 3, 1, call)
        parts.append(len(out[0]))
        return out

    monkeypatch.setattr(tracer_mod, "_in_parts", forced)
    split = trace(sc, **cfg)
    assert max(parts) == 3 * tracer_mod._PARTS_PER_THREAD and len(serial) >= 15
    assert set(serial.order.tolist()) >= {0, 1, 2, 3}
    for k in ("ue", "order", "facets", "delay_s", "points"):
        np.testing.assert_array_equal(getattr(serial, k), getattr(split, k))


def test_split_trace_in_a_forked_child_does_not_wait_on_the_parents_pool():
    """Regression: the thread pool of the split kernels (tracer._POOL) was kept across os.fork, where the child's
    copy has no worker threads, so the child's first split call waited forever; the child now makes its own."""
    import os
    import signal

    from radiomap.tracing import tracer as tracer_mod

    if not hasattr(os, "fork"):
        pytest.skip("no fork")
    kernel = tracer_mod._extend_tests_kernel
    twice = lambda sl: np.arange(sl.start, sl.stop) * 2  # noqa: E731
    assert np.array_equal(np.concatenate(tracer_mod._in_parts(kernel, 40, 4, 1, twice)[0]), np.arange(40) * 2)
    assert tracer_mod._POOL  # the parent's pool exists
    pid = os.fork()
    if pid == 0:  # the child: exit 0 if the split call returns the right answer
        signal.alarm(30)
        try:
            ok = np.array_equal(np.concatenate(tracer_mod._in_parts(kernel, 40, 4, 1, twice)[0]), np.arange(40) * 2)
        finally:
            os._exit(0 if ok else 1)
    _, status = os.waitpid(pid, 0)
    assert os.WIFEXITED(status) and os.WEXITSTATUS(status) == 0, status
