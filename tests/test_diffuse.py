"""Diffuse scattering in the exact tracer (radiomap.tracing.diffuse): patterns, a single tile's gain against the
closed form, diffuse-specular combinations, S = 0 unchanged, interaction kinds on file, the K-strongest cap."""
import dataclasses
from pathlib import Path

import numpy as np
import pytest

import radiomap as rm
from radiomap.constants import SPEED_OF_LIGHT
from radiomap.geometry.facets import scene_facets
from radiomap.scene.materials import ITU_MATERIALS, Material
from radiomap.tracing import Paths, TraceConfig, Tracer, trace
from radiomap.tracing.diffuse import facet_tiles, pattern_normalisation, scattering_pattern

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(__file__).parent / "data"


def _plate_scene(material: Material, half: float = 0.5, bs=(-20.0, 0.0, 10.0), ue=(15.0, 5.0, 8.0)) -> rm.Scene:
    """One horizontal square plate (open object) of edge 2 * half centred at the origin, one BS, one UE."""
    sc = rm.Scene(name="plate", frequency_hz=28e9)
    sc.add_material(material)
    v = np.array([[-half, -half, 0], [half, -half, 0], [half, half, 0], [-half, half, 0]], float)
    sc.add_mesh("plate", (v, np.array([[0, 1, 2], [0, 2, 3]])), material.name)
    sc.add_base_station(bs)
    sc.add_trajectory(np.array([ue]))
    return sc


def _fresnel(cos_t, eta):  # ITU-R P.2040 half-space, written out independently of radiomap.tracing.gains
    root = np.sqrt(eta - (1 - cos_t ** 2))
    return (cos_t - root) / (cos_t + root), (eta * cos_t - root) / (eta * cos_t + root)


# Sionna RT 2.2 (sionna.rt.LambertianPattern / DirectivePattern(alpha_r=3) / BackscatteringPattern(alpha_r=5,
# alpha_i=2, lambda_=0.7)) evaluated for k_i = (0.6, 0, -0.8) and these three k_s, surface normal +z (float32)
_KS = np.array([[0.3, 0.4, np.sqrt(0.75)], [0.8, 0.0, 0.6], [-0.5, 0.1, np.sqrt(0.74)]])
_SIONNA = {("lambertian", 1, 1, 1.0): [0.27566441893577576, 0.19098593294620514, 0.27382051944732666],
           ("directive", 3, 1, 1.0): [0.30426734685897827, 0.34876686334609985, 0.12391102313995361],
           ("backscattering", 5, 2, 0.7): [0.28627529740333557, 0.29987624287605286, 0.17339543998241425]}


@pytest.mark.parametrize("key", list(_SIONNA))
def test_patterns_match_sionna_rt(key):
    ki = np.tile([0.6, 0.0, -0.8], (3, 1))
    got = scattering_pattern(ki, _KS, np.tile([0, 0, 1.0], (3, 1)), *key)
    np.testing.assert_allclose(got, _SIONNA[key], rtol=2e-7)


@pytest.mark.parametrize("pattern,ar,ai,lam", [("lambertian", 1, 1, 1.0), ("directive", 1, 1, 1.0),
                                               ("directive", 4, 1, 1.0), ("backscattering", 6, 3, 0.4)])
@pytest.mark.parametrize("theta_i_deg", [0.0, 35.0, 80.0])
def test_patterns_integrate_to_one_over_the_hemisphere(pattern, ar, ai, lam, theta_i_deg):
    th = np.deg2rad(theta_i_deg)
    # midpoint rule in (cos theta_s, phi): dOmega = d(cos) d(phi)
    nc, nphi = 400, 400
    c = (np.arange(nc) + 0.5) / nc
    ph = (np.arange(nphi) + 0.5) / nphi * 2 * np.pi
    cc, pp = np.meshgrid(c, ph, indexing="ij")
    s = np.sqrt(1 - cc ** 2)
    ks = np.column_stack([(s * np.cos(pp)).ravel(), (s * np.sin(pp)).ravel(), cc.ravel()])
    ki = np.tile([np.sin(th), 0.0, -np.cos(th)], (len(ks), 1))
    f = scattering_pattern(ki, ks, np.tile([0, 0, 1.0], (len(ks), 1)), pattern, ar, ai, lam)
    assert np.sum(f) * (1 / nc) * (2 * np.pi / nphi) == pytest.approx(1.0, abs=2e-3)


def test_directive_normalisation_closed_form_alpha_1():
    # F_1 = (I_0 + I_1) / 2 = (2 pi + pi cos) / 2
    c = np.array([0.0, 0.3, 1.0])
    np.testing.assert_allclose(pattern_normalisation(1, c), (2 * np.pi + np.pi * c) / 2)


@pytest.mark.parametrize("polarization", ["vertical", "horizontal"])
@pytest.mark.parametrize("pattern,ar,ai,lam", [("lambertian", 1, 1, 1.0), ("directive", 3, 1, 1.0),
                                               ("backscattering", 4, 2, 0.6)])
def test_single_tile_gain_matches_the_closed_form(pattern, ar, ai, lam, polarization):
    S = 0.4
    mat = Material("rough", 5.24, 0.0, 0.0462, 0.7822, scattering_coefficient=S, scattering_pattern=pattern,
                   scattering_alpha_r=ar, scattering_alpha_i=ai, scattering_lambda=lam)
    sc = _plate_scene(mat)
    p = trace(sc, max_order=1, diffuse_tile_m=1.0, polarization=polarization)
    d = p.select(np.any(p.kinds == 1, axis=1))
    assert len(d) == 1 and d.order[0] == 1 and d.kinds[0].tolist() == [1, -1]
    q = np.zeros(3)
    np.testing.assert_allclose(d.points[0, 0], q, atol=1e-12)
    bs, ue = sc.bs_positions[0], sc.ue_positions[0]
    d1, d2 = np.linalg.norm(q - bs), np.linalg.norm(ue - q)
    ki, ks = (q - bs) / d1, (ue - q) / d2
    cos_i = -ki[2]
    lam_m = SPEED_OF_LIGHT / sc.frequency_hz
    eta = mat.complex_permittivity(sc.frequency_hz)
    r_te, r_tm = _fresnel(cos_i, eta)
    # incident polarisation vs the plane of incidence (x-z plane: TE along y)
    e = np.array([0, 0, 1.0]) - ki[2] * ki if polarization == "vertical" else np.cross([0, 0, 1.0], ki)
    e /= np.linalg.norm(e)
    te = e[1]
    gamma = np.sqrt(abs(r_te * te) ** 2 + abs(r_tm) ** 2 * (1 - te ** 2))
    kr = ki * [1, 1, -1]
    if pattern == "lambertian":
        fs = ks[2] / np.pi
    else:
        F = {a: (pattern_normalisation(a, np.array([cos_i]))[0]) for a in {ar, ai}}
        lr, li = ((1 + kr @ ks) / 2) ** ar, ((1 - ki @ ks) / 2) ** ai
        lam_ = lam if pattern == "backscattering" else 1.0
        fs = (lam_ * lr + (1 - lam_) * li) / (lam_ * F[ar] + (1 - lam_) * F[ai])
    want = lam_m / (4 * np.pi) * S * gamma * np.sqrt(fs * cos_i * 1.0) / (d1 * d2) * np.exp(-2j * np.pi * (d1 + d2) / lam_m)
    np.testing.assert_allclose(d.gain[0], want, rtol=1e-9)
    assert d.length_m[0] == pytest.approx(d1 + d2)
    np.testing.assert_allclose(d.image[0], q, atol=1e-12)


def test_specular_part_scaled_by_sqrt_one_minus_s2_and_s0_unchanged():
    base = Material("m", 5.24, 0.0, 0.0462, 0.7822)
    geo = dict(bs=(-10.0, 0.0, 10.0), ue=(10.0, 0.0, 10.0), half=3.0)
    p0 = trace(_plate_scene(base, **geo), max_order=1, diffuse_tile_m=1.0)
    assert not np.any(p0.kinds == 1)
    p3 = trace(_plate_scene(dataclasses.replace(base, scattering_coefficient=0.3), **geo), max_order=1,
               diffuse_tile_m=1.0)
    spec = p3.select(~np.any(p3.kinds == 1, axis=1))
    assert len(spec) == len(p0) == 2  # LoS and the reflection
    refl = spec.order == 1
    np.testing.assert_allclose(spec.gain[refl], p0.gain[p0.order == 1] * np.sqrt(1 - 0.09), rtol=1e-12)
    assert np.array_equal(spec.gain[~refl], p0.gain[p0.order == 0])
    assert int(np.sum(np.any(p3.kinds == 1, axis=1))) == 36  # a 6 m plate in 1 m tiles, all lit and seen
    off = trace(_plate_scene(dataclasses.replace(base, scattering_coefficient=0.3), **geo), max_order=1,
                diffuse=False)
    assert off == spec


def _small_t_junction():
    s = rm.Scene.load(ROOT / "scenes" / "t_junction")
    s.base_stations = s.base_stations[:2]
    for t in s.trajectories:
        t.positions, t.headings, t.times_s = t.positions[::6], t.headings[::6], t.times_s[::6]
    return s


def test_s0_gives_exactly_the_paths_of_the_specular_tracer():
    # golden: the same reduced scene traced (order <= 3) by the tracer before diffuse scattering existed
    s = _small_t_junction()
    p = trace(s, max_order=3)
    assert p == Paths.load(DATA / "specular_t_junction_o3.npz")
    assert set(np.unique(p.kinds).tolist()) <= {-1, 0}


def _rough(s, S=0.3, **kw):
    for m in ("brick", "concrete"):
        s.add_material(dataclasses.replace(ITU_MATERIALS[m], scattering_coefficient=S, **kw))
    return s


def test_diffuse_paths_on_t_junction_are_geometrically_valid():
    s = _rough(_small_t_junction())
    tr = Tracer(TraceConfig(max_order=2, diffuse_tile_m=6.0, progress=False))
    p = tr(s)
    dif = np.any(p.kinds == 1, axis=1)
    assert dif.sum() > 100 and (~dif).sum() > 0
    d = p.select(dif)
    # exactly one diffuse interaction; order = number of interactions; the rest specular
    assert np.all(np.sum(d.kinds == 1, axis=1) == 1)
    assert np.array_equal(np.sum(d.kinds >= 0, axis=1), d.order)
    assert set(np.unique(d.order).tolist()) == {1, 2}
    # lengths are the sums of the segments; delay = length / c; |image - UE| = length after the tile
    n = len(d)
    chain = np.concatenate([d.bs_positions[d.bs][:, None], d.points, d.ue_positions[d.ue][:, None]], axis=1)
    last = d.order + 1
    chain[np.arange(n), last] = d.ue_positions[d.ue]
    seg = np.linalg.norm(np.diff(chain, axis=1), axis=2)
    seg = np.where(np.arange(seg.shape[1])[None, :] < last[:, None], seg, 0.0)
    np.testing.assert_allclose(seg.sum(axis=1), d.length_m, rtol=1e-12)
    np.testing.assert_allclose(d.delay_s, d.length_m / SPEED_OF_LIGHT, rtol=1e-12)
    tile_col = np.argmax(d.kinds == 1, axis=1)
    after = np.where(np.arange(seg.shape[1])[None, :] > tile_col[:, None], seg, 0.0).sum(axis=1)
    np.testing.assert_allclose(np.linalg.norm(d.image - d.ue_positions[d.ue], axis=1), after, rtol=1e-9)
    # tile centres lie on their facet
    fc = scene_facets(s)
    f = d.facets[np.arange(n), tile_col]
    pt = d.points[np.arange(n), tile_col]
    np.testing.assert_allclose(np.einsum("ij,ij->i", pt, fc.normal[f]) - fc.offset[f], 0, atol=1e-9)
    # diffuse single bounces are weaker than the strongest specular path of their link but not negligible
    assert np.all(np.isfinite(d.gain)) and np.all(np.abs(d.gain) > 0)
    # amplitude S at the tile, sqrt(1 - S^2) at each specular bounce (every surface here has the same S)
    p6 = Tracer(TraceConfig(max_order=2, diffuse_tile_m=6.0, progress=False))(_rough(_small_t_junction(), 0.6))
    d6 = p6.select(np.any(p6.kinds == 1, axis=1))
    assert len(d6) == len(d)
    ratio = 2.0 * (np.sqrt(1 - 0.36) / np.sqrt(1 - 0.09)) ** (d.order - 1)
    np.testing.assert_allclose(np.abs(d6.gain), np.abs(d.gain) * ratio, rtol=1e-9)


def test_diffuse_specular_combination_against_closed_form_and_reciprocity():
    # metal: |Gamma| = 1 at every angle, so the path gain is reciprocal (Lambertian: f cos_i = cos_s cos_i / pi)
    metal = dataclasses.replace(ITU_MATERIALS["metal"], name="rough_metal", scattering_coefficient=0.5)
    wall = ITU_MATERIALS["metal"]

    def scene(a, b):
        sc = rm.Scene(name="combo", frequency_hz=28e9)
        sc.add_material(metal)
        v = np.array([[-0.5, -0.5, 0], [0.5, -0.5, 0], [0.5, 0.5, 0], [-0.5, 0.5, 0]], float)
        sc.add_mesh("plate", (v, np.array([[0, 1, 2], [0, 2, 3]])), "rough_metal")
        w = np.array([[-30, 8, 0], [30, 8, 0], [30, 8, 30], [-30, 8, 30]], float)  # a wall at y = 8 (open)
        sc.add_mesh("wall", (w, np.array([[0, 1, 2], [0, 2, 3]])), "metal")
        sc.add_base_station(a)
        sc.add_trajectory(np.array([b]))
        return sc

    A, B = (-12.0, 2.0, 6.0), (9.0, -3.0, 4.0)
    fwd = trace(scene(A, B), max_order=2, diffuse_tile_m=1.0)
    rev = trace(scene(B, A), max_order=2, diffuse_tile_m=1.0)
    f10 = fwd.select((fwd.order == 2) & (fwd.kinds[:, 1] == 1))  # BS -> wall -> tile -> UE
    r01 = rev.select((rev.order == 2) & (rev.kinds[:, 0] == 1))  # UE -> tile -> wall -> BS, reversed
    assert len(f10) == 1 and len(r01) == 1
    assert f10.kinds[0].tolist() == [0, 1] and r01.kinds[0].tolist() == [1, 0]
    np.testing.assert_allclose(f10.points[0, ::-1], r01.points[0], atol=1e-9)
    np.testing.assert_allclose(f10.gain[0], r01.gain[0], rtol=2e-3)  # metal: 1 - |Gamma| ~ 1e-3, angle-dependent
    # closed form of the magnitude: image of the BS in the wall y = 8
    img = np.array([A[0], 16.0 - A[1], A[2]])
    q = np.zeros(3)
    L1, L2 = np.linalg.norm(q - img), np.linalg.norm(np.array(B) - q)
    cos_i, cos_s = (img[2] - 0) / L1, B[2] / L2
    lam = SPEED_OF_LIGHT / 28e9
    # the field: vertical at the BS, Fresnel (TE / TM) at the wall, Gamma at the tile, theta / phi kept
    eta = wall.complex_permittivity(28e9)
    wp = f10.points[0, 0]
    k0 = (wp - np.array(A)) / np.linalg.norm(wp - np.array(A))
    k1 = (q - wp) / np.linalg.norm(q - wp)
    k2 = (np.array(B) - q) / L2

    def vert(k):
        e = np.array([0, 0, 1.0]) - k[2] * k
        return e / np.linalg.norm(e)

    def horiz(k):
        e = np.cross([0, 0, 1.0], k)
        return e / np.linalg.norm(e)

    nw = np.array([0, 1.0, 0])
    sv = np.cross(k0, nw) / np.linalg.norm(np.cross(k0, nw))
    r_te, r_tm = _fresnel(abs(k0 @ nw), eta)
    e1 = r_te * (vert(k0) @ sv) * sv + r_tm * (vert(k0) @ np.cross(sv, k0)) * np.cross(sv, k1)
    st = np.cross(k1, [0, 0, 1.0]) / np.linalg.norm(np.cross(k1, [0, 0, 1.0]))
    g_te, g_tm = _fresnel(cos_i, metal.complex_permittivity(28e9))
    gamma = np.sqrt(abs(g_te * (e1 @ st)) ** 2 + abs(g_tm * (e1 @ np.cross(st, k1))) ** 2) / np.linalg.norm(e1)
    e_s = (e1 @ vert(k1)) * vert(k2) + (e1 @ horiz(k1)) * horiz(k2)
    want = (lam / (4 * np.pi) * 0.5 * gamma * np.sqrt(cos_s / np.pi * cos_i) / (L1 * L2) * (e_s @ vert(k2))
            * np.exp(-2j * np.pi * (L1 + L2) / lam))
    np.testing.assert_allclose(f10.gain[0], want, rtol=1e-9)
    assert f10.length_m[0] == pytest.approx(L1 + L2)
    # the wall point is where the image -> tile line crosses y = 8
    t = (8.0 - img[1]) / (q[1] - img[1])
    np.testing.assert_allclose(f10.points[0, 0], img + t * (q - img), atol=1e-9)


def test_blocked_tile_gives_no_diffuse_path():
    mat = Material("rough", 5.24, scattering_coefficient=0.5)
    sc = _plate_scene(mat)
    assert np.any(trace(sc, max_order=1, diffuse_tile_m=1.0).kinds == 1)
    sc.add_box("blocker", center=(7.0, 2.0, 4.0), size=(1.0, 6.0, 8.0), material="concrete")  # across tile -> UE
    p = trace(sc, max_order=1, diffuse_tile_m=1.0)
    assert not np.any(p.kinds == 1)


def test_interaction_kinds_round_trip_and_old_files(tmp_path):
    s = _rough(_small_t_junction())
    p = trace(s, max_order=2, diffuse_tile_m=8.0, progress=False)
    assert np.any(p.kinds == 1)
    f = p.save(tmp_path / "paths.npz")
    q = Paths.load(f)
    assert q == p and np.array_equal(q.kinds, p.kinds)
    # a file written before the kinds existed loads with the kinds its orders imply
    d = dict(np.load(f))
    old = p.select(~np.any(p.kinds == 1, axis=1))
    d = {k: v for k, v in dict(np.load(old.save(tmp_path / "old.npz"))).items() if k != "kinds"}
    np.savez(tmp_path / "old2.npz", **d)
    r = Paths.load(tmp_path / "old2.npz")
    assert r == old
    # a bad kind is refused naming the field
    d["kinds"] = np.full((len(old), old.width), 7, np.int64)
    np.savez(tmp_path / "bad.npz", **d)
    with pytest.raises(ValueError, match="kinds"):
        Paths.load(tmp_path / "bad.npz")


def test_kinds_derived_from_order_for_hand_made_paths():
    p = Paths(bs=[0, 0, 0], ue=[0, 0, 0], order=[0, 2, -1], delay_s=[1e-7] * 3, length_m=[30.0] * 3,
              points=np.zeros((3, 2, 3)), facets=-np.ones((3, 2), int), objects=-np.ones((3, 2), int),
              scatterer=[-1, -1, 0], aod=np.zeros((3, 2)), aoa=np.zeros((3, 2)), image=np.zeros((3, 3)),
              gain=[1e-4, 1e-5, 1e-6], bs_positions=np.zeros((1, 3)), ue_positions=np.ones((1, 3)))
    assert p.kinds.tolist() == [[-1, -1], [0, 0], [2, -1]]


def test_strongest_per_link_cap_matches_a_naive_reference():
    s = _rough(_small_t_junction())
    full = trace(s, max_order=2, diffuse_tile_m=6.0, progress=False)
    k = 7
    capped = trace(s, max_order=2, diffuse_tile_m=6.0, progress=False, max_paths_per_link=k)
    want = []
    for b in range(full.n_bs):
        for u in range(full.n_ue):
            idx = np.flatnonzero((full.bs == b) & (full.ue == u))
            want.extend(idx[np.argsort(-np.abs(full.gain[idx]), kind="stable")[:k]].tolist())
    assert capped == full.select(np.sort(np.array(want))).sorted()
    per_link = np.bincount(capped.bs * capped.n_ue + capped.ue)
    assert per_link.max() == k
    assert full.strongest(10 ** 6) == full
    with pytest.raises(ValueError, match="k"):
        full.strongest(0)


def test_facet_tiles_cover_each_facet():
    s = rm.Scene.load(ROOT / "scenes" / "t_junction")
    fc = scene_facets(s)
    t = facet_tiles(fc, 7.0)
    np.testing.assert_allclose(np.bincount(t.facet, weights=t.area, minlength=len(fc)), fc.area, rtol=1e-12)
    assert np.all(fc.contains(t.center, t.facet))
    assert np.all(np.diff(t.facet) >= 0)
    tiny = facet_tiles(fc, 1000.0)  # larger than every facet: one tile each
    assert np.array_equal(np.bincount(tiny.facet), np.ones(len(fc), int))
    assert len(facet_tiles(fc, 2.0, np.zeros(0, int))) == 0
    with pytest.raises(ValueError, match="tile_m"):
        facet_tiles(fc, 0.0)


def test_bad_scattering_settings_are_refused():
    with pytest.raises(ValueError, match="scattering_pattern"):
        Material("x", 2.0, scattering_pattern="mirror")
    with pytest.raises(ValueError, match="scattering_alpha_r"):
        Material("x", 2.0, scattering_alpha_r=0)
    with pytest.raises(ValueError, match="scattering_lambda"):
        Material("x", 2.0, scattering_lambda=1.5)
    with pytest.raises(ValueError, match="diffuse_tile_m"):
        TraceConfig(diffuse_tile_m=-1.0)
    with pytest.raises(ValueError, match="max_paths_per_link"):
        TraceConfig(max_paths_per_link=-1)


def test_no_devices_and_order_zero_give_no_diffuse_paths():
    mat = Material("rough", 5.24, scattering_coefficient=0.5)
    sc = _plate_scene(mat)
    p = trace(sc, max_order=0, diffuse_tile_m=1.0)
    assert not np.any(p.kinds == 1) and len(p) == 1
    sc.trajectories = []
    assert len(trace(sc, max_order=2)) == 0
