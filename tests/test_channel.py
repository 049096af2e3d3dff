"""Arrays, CIR and OFDM synthesis: closed forms, naive references, invariants, bad input."""
import numpy as np
import pytest

from radiomap.channel.arrays import Array, array_from_dict, steering_x, steering_z, ue_2x2, ula, ura
from radiomap.channel import (CIRConfig, OFDMConfig, link_budget_noise_var, links_of, ofdm_link, paths_from_parameters,
                              synthesise_cir, synthesise_ofdm)
from radiomap.geometry import angles_to_directions, rotation_from_ypr
from radiomap.tracing.paths import Paths

C = 299_792_458.0


def _two_link_paths():
    rng = np.random.default_rng(3)
    P = 7
    bs = np.array([0, 0, 0, 1, 1, 1, 1])
    ue = np.array([2, 2, 0, 0, 0, 2, 2])
    tau = rng.uniform(50e-9, 400e-9, P)
    ang = np.stack([rng.uniform(-1.2, 1.2, P), rng.uniform(-0.6, 0.6, P)], 1)
    ang2 = np.stack([rng.uniform(-3, 3, P), rng.uniform(-0.6, 0.6, P)], 1)
    g = (rng.standard_normal(P) + 1j * rng.standard_normal(P)) * 1e-5
    return Paths(bs=bs, ue=ue, order=np.zeros(P, np.int64), delay_s=tau, length_m=tau * C, aod=ang, aoa=ang2, gain=g,
                 points=np.full((P, 2, 3), np.nan), facets=np.full((P, 2), -1), objects=np.full((P, 2), -1),
                 scatterer=np.full(P, -1), image=np.full((P, 3), np.nan), frequency_hz=27.2e9)


# ------------------------------------------------------------------------------------------- arrays
def test_paper_steering_equals_generic_phase_model():
    rng = np.random.default_rng(0)
    az = rng.uniform(-np.pi, np.pi, 20)
    el = rng.uniform(-np.pi / 2, np.pi / 2, 20)
    a = ura(8, 4, 0.5, 0.7)
    paper = np.stack([np.kron(steering_x(8, 0.5, az[i], el[i]), steering_z(4, 0.7, el[i])) for i in range(20)])
    # generic exp(j k p . u) with positions in metres at 27.2 GHz
    lam = C / 27.2e9
    p_m = a.positions_wl * lam
    u = angles_to_directions(az, el)
    generic = np.exp(1j * 2 * np.pi / lam * (u @ p_m.T))
    np.testing.assert_allclose(a.steering(az, el), paper, atol=1e-12)
    np.testing.assert_allclose(generic, paper, atol=1e-9)
    # grid layout (N_z, N_x): [a_z]_nz [a_x]_nx
    grid = a.steering_grid(az[0], el[0])
    np.testing.assert_allclose(grid, np.outer(steering_z(4, 0.7, el[0]), steering_x(8, 0.5, az[0], el[0])), atol=1e-12)


def test_array_frame_axes():
    a = ura(3, 2, 0.5)
    # horizontal axis +y, vertical +z, boresight +x has zero phase everywhere
    np.testing.assert_allclose(a.steering(0.0, 0.0), np.ones(6))
    np.testing.assert_allclose(a.positions_wl[:, 0], 0)
    assert set(a.positions_wl[:, 1]) == {0.0, 0.5, 1.0} and set(a.positions_wl[:, 2]) == {0.0, 0.5}
    # element m = nx * nz_count + nz
    np.testing.assert_allclose(a.positions_wl[3], [0, 0.5, 0.5])


def test_ula_ue2x2_and_dicts():
    u = ula(5, 0.5)
    assert (u.nx, u.nz, u.n_elements) == (5, 1, 5)
    np.testing.assert_allclose(u.steering(0.4, 0.0), steering_x(5, 0.5, 0.4, 0.0))
    v = ue_2x2()
    assert v.n_elements == 4 and np.allclose(v.positions_wl.mean(0), 0) and np.allclose(v.positions_wl[:, 2], 0)
    # 2x2 horizontal: az and pi - az are distinguishable (not a y-z array)
    assert not np.allclose(v.steering(0.3, 0), v.steering(np.pi - 0.3, 0))
    for d in ({"kind": "ura", "nx": 8, "nz": 8, "spacing_wl": 0.5}, {"kind": "ula", "n": 4, "spacing_wl": 0.4},
              {"kind": "ue2x2", "spacing_wl": 0.5}, {"kind": "custom", "positions_wl": [[0, 0, 0], [0, 1, 0]]}):
        a = array_from_dict(d)
        b = array_from_dict(a.to_dict())
        np.testing.assert_array_equal(a.positions_wl, b.positions_wl)
    assert array_from_dict(None).n_elements == 1


def test_orientation_frames():
    a = ura(4, 4, 0.5, orientation=(0.3, -0.2, 0.1))
    rng = np.random.default_rng(1)
    az, el = rng.uniform(-2, 2, 10), rng.uniform(-1, 1, 10)
    laz, lel = a.device_to_array_angles(az, el)
    baz, bel = a.array_to_device_angles(laz, lel)
    np.testing.assert_allclose(baz, az, atol=1e-12)
    np.testing.assert_allclose(bel, el, atol=1e-12)
    # steering in the device frame = exp(j 2 pi (R p) . u_device)
    r = rotation_from_ypr(0.3, -0.2, 0.1)
    ref = np.exp(2j * np.pi * angles_to_directions(az, el) @ (a.positions_wl @ r.T).T)
    np.testing.assert_allclose(a.steering(laz, lel), ref, atol=1e-12)


def test_steering_derivatives_match_finite_differences():
    a = ura(4, 3, 0.5, 0.6)
    az, el, h = 0.4, -0.3, 1e-6
    _, daz, delv = a.steering_derivatives(az, el)
    np.testing.assert_allclose(daz, (a.steering(az + h, el) - a.steering(az - h, el)) / (2 * h), atol=1e-7)
    np.testing.assert_allclose(delv, (a.steering(az, el + h) - a.steering(az, el - h)) / (2 * h), atol=1e-7)


@pytest.mark.parametrize("bad", [
    {"kind": "ura", "nx": 8, "nz": 8, "spacing_wl": 0.0},
    {"kind": "ura", "nx": 8, "nz": 8, "spacing_wl": -0.5},
    {"kind": "ura", "nx": 0, "nz": 8},
    {"kind": "ura", "nx": 2.5, "nz": 8},
    {"kind": "ula"},
    {"kind": "hexagon"},
    {"kind": "ura", "nx": 2, "nz": 2, "spacng_wl": 0.5},
    {"kind": "custom", "positions_wl": [[0, 0]]},
])
def test_bad_arrays(bad):
    with pytest.raises(ValueError):
        array_from_dict(bad)


# ------------------------------------------------------------------------------------------- CIR
def test_cir_matches_naive_loop_and_peaks_at_delay():
    p = _two_link_paths()
    arr = ue_2x2()
    cfg = CIRConfig(noise="none", clock_offset_s=3e-9)
    obs = synthesise_cir(p, arr, cfg)
    np.testing.assert_array_equal(obs.links, [[0, 0], [0, 2], [1, 0], [1, 2]])
    ts = np.arange(cfg.n_samples) / cfg.sampling_rate_hz
    for li, (b, u) in enumerate(obs.links):
        ref = np.zeros((4, cfg.n_samples), complex)
        for k in np.flatnonzero((p.bs == b) & (p.ue == u)):
            st = arr.steering(p.aoa[k, 0], p.aoa[k, 1])
            for m in range(4):
                for z in range(cfg.n_samples):
                    x = cfg.bandwidth_hz * (ts[z] - p.delay_s[k] - 3e-9)
                    ref[m, z] += p.gain[k] * st[m] * (1.0 if x == 0 else np.sin(np.pi * x) / (np.pi * x))
        np.testing.assert_allclose(obs.h[li], ref, atol=1e-18, rtol=1e-12)
    assert obs.h.shape == (4, 4, 400) and np.all(obs.noise_var == 0)
    # single path on a sample instant: peak exactly there with the path's amplitude
    q = paths_from_parameters([40 / cfg.sampling_rate_hz], [0.0], [0.0], [2.0])
    h = synthesise_cir(q, arr, CIRConfig(noise="none")).h[0]
    assert np.argmax(np.abs(h[0])) == 40 and np.isclose(abs(h[0, 40]), 2.0)


def test_cir_noise_snr_and_seed():
    q = paths_from_parameters([100e-9], [0.2], [0.0], [1e-4])
    cfg = CIRConfig(noise="snr", snr_db=10.0, n_samples=4000)
    a = synthesise_cir(q, ue_2x2(), cfg, rng=5)
    b = synthesise_cir(q, ue_2x2(), cfg, rng=5)
    np.testing.assert_array_equal(a.h, b.h)
    assert np.isclose(a.noise_var[0], 1e-8 / 10)
    clean = synthesise_cir(q, ue_2x2(), CIRConfig(noise="none", n_samples=4000)).h
    emp = np.mean(np.abs(a.h - clean) ** 2)
    assert abs(emp / a.noise_var[0] - 1) < 0.05
    lb = CIRConfig().link_budget_noise_var()
    assert np.isclose(10 * np.log10(lb), -174 + 8 + 10 * np.log10(100e6) - 10)


# ------------------------------------------------------------------------------------------- OFDM
def test_ofdm_matches_naive_loop_and_layout():
    p = _two_link_paths()
    arr = ura(4, 3, 0.5)
    cfg = OFDMConfig(bandwidth_hz=120e3 * 40, subcarrier_stride=3, noise="none", clock_offset_s=-2e-9)
    obs = synthesise_ofdm(p, arr, cfg)
    kap = np.arange(0, 40, 3)
    assert obs.Y.shape == (4, 3, 4, len(kap)) and obs.subcarrier_spacing_hz == 360e3
    np.testing.assert_array_equal(obs.subcarrier_indices, kap)
    for li, (b, u) in enumerate(obs.links):
        ref = np.zeros((3, 4, len(kap)), complex)
        for k in np.flatnonzero((p.bs == b) & (p.ue == u)):
            az, el = p.aod[k]
            for nz in range(3):
                for nx in range(4):
                    for s, kk in enumerate(kap):
                        ref[nz, nx, s] += (p.gain[k] * np.exp(2j * np.pi * 0.5 * nx * np.cos(el) * np.sin(az))
                                           * np.exp(2j * np.pi * 0.5 * nz * np.sin(el))
                                           * np.exp(-2j * np.pi * kk * 120e3 * (p.delay_s[k] - 2e-9)))
        np.testing.assert_allclose(obs.Y[li], ref, atol=1e-17, rtol=1e-10)


def test_ofdm_stride_is_subset_and_single_link():
    p = _two_link_paths()
    full = synthesise_ofdm(p, ura(2, 2), OFDMConfig(bandwidth_hz=120e3 * 64, noise="none"))
    sub = synthesise_ofdm(p, ura(2, 2), OFDMConfig(bandwidth_hz=120e3 * 64, subcarrier_stride=4, noise="none"))
    np.testing.assert_allclose(sub.Y, full.Y[..., ::4], atol=1e-18)
    y, nv = ofdm_link(p, 1, 2, ura(2, 2), OFDMConfig(bandwidth_hz=120e3 * 64, noise="none"))
    np.testing.assert_allclose(y, full.Y[3])
    # a link with no path is pure noise (here zero)
    e = synthesise_ofdm(p, ura(2, 2), OFDMConfig(bandwidth_hz=120e3 * 8, noise="none"), links=[[5, 5]])
    assert e.n_paths[0] == 0 and np.all(e.Y == 0)


def test_ofdm_link_budget_and_noise():
    cfg = OFDMConfig()
    assert cfg.n_subcarriers_total == 3333
    nv = cfg.link_budget_noise_var()
    expect = -174 + 8 + 10 * np.log10(3333 * 120e3) - 10 - 10 * np.log10(12)
    assert np.isclose(10 * np.log10(nv), expect)
    q = paths_from_parameters([100e-9], [0.2], [0.1], [1e-5])
    a = synthesise_ofdm(q, ura(8, 8), OFDMConfig(subcarrier_stride=8), rng=1)
    b = synthesise_ofdm(q, ura(8, 8), OFDMConfig(subcarrier_stride=8), rng=1)
    np.testing.assert_array_equal(a.Y, b.Y)
    clean = synthesise_ofdm(q, ura(8, 8), OFDMConfig(subcarrier_stride=8, noise="none")).Y
    emp = np.mean(np.abs(a.Y - clean) ** 2)
    assert abs(emp / nv - 1) < 0.03
    assert links_of(Paths()).shape == (0, 2)


@pytest.mark.parametrize("kw", [dict(bandwidth_hz=0.0), dict(subcarrier_spacing_hz=-1.0), dict(subcarrier_stride=0),
                                dict(noise="loud"), dict(noise="snr", snr_db=float("nan")), dict(side="left"),
                                dict(bandwidth_hz=1e3)])
def test_bad_ofdm_config(kw):
    with pytest.raises(ValueError):
        OFDMConfig(**kw)


@pytest.mark.parametrize("kw", [dict(bandwidth_hz=0.0), dict(sampling_rate_hz=-1.0), dict(n_samples=0)])
def test_bad_cir_config(kw):
    with pytest.raises(ValueError):
        CIRConfig(**kw)


def test_bad_synthesis_inputs():
    q = paths_from_parameters([100e-9], [0.2], [0.1], [1e-5])
    with pytest.raises(ValueError):
        synthesise_ofdm(q, ura(2, 2), links=[[0, 0, 0]])
    q.gain[0] = np.nan
    with pytest.raises(ValueError):
        synthesise_ofdm(q, ura(2, 2), OFDMConfig(bandwidth_hz=120e3 * 8))
    with pytest.raises(ValueError):
        link_budget_noise_var(10, -174, 8, 0.0)
    with pytest.raises(ValueError):
        synthesise_ofdm(q, [ura(2, 2), ura(3, 3)])
    with pytest.raises(ValueError):
        Array(np.zeros((0, 3)))


def test_complex_noise_is_the_scaled_normal_pairs():
    """complex_noise scales the seeded (re, im) normal pairs in place: the same values as the product of the
    complex numbers they form with sqrt(var / 2), per link; empty shapes give empty arrays."""
    from radiomap.channel.link_budget import complex_noise

    var = np.array([1.0, 4.0, 0.0])
    w = np.random.default_rng(3).standard_normal((3, 5, 7, 2))
    ref = (w[..., 0] + 1j * w[..., 1]) * np.sqrt(var / 2)[:, None, None]
    out = complex_noise(np.random.default_rng(3), (3, 5, 7), var)
    assert out.shape == (3, 5, 7) and out.dtype == np.complex128
    np.testing.assert_array_equal(out, ref)
    assert complex_noise(np.random.default_rng(0), (0, 4), np.zeros(0)).shape == (0, 4)


def test_ofdm_tensors_do_not_depend_on_the_link_chunks(monkeypatch):
    """Links are synthesised in memory-bounded chunks: the tensors (noise included, drawn in link order) are
    the same bytes whatever the chunk size."""
    import radiomap.channel.ofdm as ofdm_mod
    from radiomap.channel.links import link_chunks

    paths = _two_link_paths()
    cfg = OFDMConfig(subcarrier_stride=64)
    whole = synthesise_ofdm(paths, ura(4, 2), cfg, rng=9)
    monkeypatch.setattr(ofdm_mod, "link_chunks", lambda L, per, budget=0: link_chunks(L, per, budget=per))
    chunked = synthesise_ofdm(paths, ura(4, 2), cfg, rng=9)  # one link per chunk
    assert len(whole) >= 3
    np.testing.assert_array_equal(chunked.Y, whole.Y)
