"""The tracer's single diffuse bounces against the independent generator of tools/synth_multipath.py (written
before the tracer had diffuse scattering): the same (link, tile) bounces on t_junction, and the same Lambertian
power up to the Fresnel share Gamma^2 that the reference leaves out."""
import dataclasses
import importlib.util
from pathlib import Path

import numpy as np
import pytest

from radiomap.geometry.facets import scene_facets
from radiomap.scene import Scene
from radiomap.scene.materials import ITU_MATERIALS
from radiomap.tracing import trace

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def mod():
    spec = importlib.util.spec_from_file_location("synth_multipath", ROOT / "tools" / "synth_multipath.py")
    m = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(m)
    return m


def test_single_diffuse_bounces_match_the_reference_generator(mod):
    scene = Scene.load(ROOT / "scenes" / "t_junction")
    links = mod._served_links(scene)[::10]
    ref = mod.synth_cloud(scene, links, tile_m=5.0, max_paths=None, ghosts_per_link=0, sigma_delay_s=0.0,
                          sigma_angle_rad=0.0, sigma_ue_m=0.0)
    single = (ref.attr("kind")[:, 0] == 1) & (ref.attr("n_interactions")[:, 0] == 1)
    rs = ref.select(single)
    rough = scene.copy()
    for m in ("brick", "concrete"):
        rough.add_material(dataclasses.replace(ITU_MATERIALS[m], scattering_coefficient=0.3))
    p = trace(rough, max_order=1, diffuse_tile_m=5.0, progress=False)
    p = p.select((p.order == 1) & (p.kinds[:, 0] == 1))
    served = np.zeros((p.n_bs, p.n_ue), bool)
    served[links[:, 0], links[:, 1]] = True
    p = p.select(served[p.bs, p.ue])
    assert len(p) > 1000

    def keys(bs, ue, pts):
        q = np.round(pts, 3)
        return {(int(b), int(u), *map(float, x)): i for i, (b, u, x) in enumerate(zip(bs, ue, q))}

    kt = keys(p.bs, p.ue, p.points[:, 0])
    kr = keys(rs.attr("bs")[:, 0], rs.attr("ue")[:, 0], rs.points)
    assert set(kt) == set(kr)
    it = np.array([kt[k] for k in kr])
    ir = np.array(list(kr.values()))
    # tracer power = reference power * Gamma^2, Gamma^2 = |r_TE e_TE|^2 + |r_TM e_TM|^2 of the vertical field
    fc = scene_facets(rough)
    bs, tile = p.bs_positions[p.bs[it]], p.points[it, 0]
    f = p.facets[it, 0]
    k = (tile - bs) / np.linalg.norm(tile - bs, axis=1)[:, None]
    n = fc.normal[f] * -np.sign(np.einsum("ij,ij->i", k, fc.normal[f]))[:, None]  # towards the BS
    cos_i = -np.einsum("ij,ij->i", k, n)
    e = np.array([0, 0, 1.0]) - k[:, 2:3] * k
    e /= np.linalg.norm(e, axis=1)[:, None]
    sv = np.cross(k, n)
    sv /= np.linalg.norm(sv, axis=1)[:, None]
    te = np.einsum("ij,ij->i", e, sv)
    eta = np.array([rough.material(o.material).complex_permittivity(rough.frequency_hz) for o in rough.objects])[
        fc.object[f]]
    root = np.sqrt(eta - (1 - cos_i ** 2))
    r_te, r_tm = (cos_i - root) / (cos_i + root), (eta * cos_i - root) / (eta * cos_i + root)
    gamma2 = np.abs(r_te * te) ** 2 + np.abs(r_tm) ** 2 * (1 - te ** 2)
    diff_db = p.power_db[it] - rs.attr("power_db")[ir, 0]
    np.testing.assert_allclose(diff_db, 10 * np.log10(gamma2), atol=1e-6)


# tools/diffuse_vs_sionna.py with Sionna RT 2.2 (PathSolver, diffuse_reflection=True, 1e6 samples per source, seeds
# 0-2 agree to 1e-7): total diffuse and specular power per UE on the 20 m plate, S = 0.5, Lambertian
_SIONNA_DIFFUSE = [1.2916401889023765e-12, 4.133962269725622e-12, 1.3872826498673163e-12]
_SIONNA_SPECULAR = [5.374150560330526e-13, 5.280437892496437e-11, 4.082383302933534e-12]


def test_total_diffuse_power_matches_sionna_rt_on_a_plate():
    spec = importlib.util.spec_from_file_location("diffuse_vs_sionna", ROOT / "tools" / "diffuse_vs_sionna.py")
    m = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(m)
    dif, spc = m.radiomap_powers(m.plate_scene(), 0.5)
    np.testing.assert_allclose(dif, _SIONNA_DIFFUSE, rtol=2e-3)  # measured 0.9991 .. 0.9996
    np.testing.assert_allclose(spc, _SIONNA_SPECULAR, rtol=3e-4)  # Sionna RT's float32
