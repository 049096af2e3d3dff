"""Channel-parameter estimators: exact recovery, resolution, CRLB efficiency, detection, bad input."""
import numpy as np
import pytest

from radiomap.channel.arrays import ue_2x2, ula, ura
from radiomap.bounds import ofdm_crlb
from radiomap.channel import OFDMConfig, paths_from_parameters, synthesise_ofdm
from radiomap.estimation import EspritConfig, PathEstimates, estimate_paths
from radiomap.estimation.common import gains_ls, noise_floor, synthesize, tone_estimate
from radiomap.estimation.ml_refine import refine_ml
from radiomap.estimation.cpd import _residual
from radiomap.estimation.esprit import augment, cp_als, max_identifiable_paths

DF = 1e6
S = 64


def _obs(tau, az, el, g, arr, snr_db=None, seed=0, S_=S):
    cfg = OFDMConfig(bandwidth_hz=DF * S_, subcarrier_spacing_hz=DF, noise="none" if snr_db is None else "snr",
                     snr_db=0.0 if snr_db is None else snr_db)
    o = synthesise_ofdm(paths_from_parameters(tau, az, el, g), arr, cfg, rng=seed)
    return o.Y[0], o.noise_var[0]


@pytest.mark.parametrize("method", ["esprit", "beamspace"])
def test_single_path_noise_free_exact(method):
    arr = ura(4, 4)
    tau, az, el = 123.4e-9, 0.37, -0.21
    y, _ = _obs([tau], [az], [el], [0.8 - 0.3j], arr)
    e = estimate_paths(y, DF, arr, max_paths=3, method=method)
    assert len(e) == 1
    assert abs(e.delay_s[0] - tau) / tau < 1e-6
    assert abs(e.azimuth[0] - az) / abs(az) < 1e-6
    assert abs(e.elevation[0] - el) / abs(el) < 1e-6
    assert abs(e.gain[0] - (0.8 - 0.3j)) < 1e-6


def test_two_paths_closer_than_delay_resolution_separated_in_angle():
    arr = ura(4, 4)
    # delay resolution 1/B = 15.6 ns; these are 4 ns apart, 0.8 rad apart in azimuth
    tau, az, el, g = [100e-9, 104e-9], [0.3, -0.5], [0.1, -0.15], [1.0, 0.6j]
    y, _ = _obs(tau, az, el, g, arr)
    e = estimate_paths(y, DF, arr, max_paths=4)
    assert len(e) == 2
    order = np.argsort(e.delay_s)
    np.testing.assert_allclose(e.delay_s[order], tau, rtol=1e-6)
    np.testing.assert_allclose(e.azimuth[order], az, rtol=1e-6)
    np.testing.assert_allclose(e.elevation[order], el, rtol=1e-6)
    # the paper's estimator without the ML refinement resolves them as well
    e2 = estimate_paths(y, DF, arr, max_paths=4, config=EspritConfig(ml_refine=False))
    o2 = np.argsort(e2.delay_s)
    np.testing.assert_allclose(e2.delay_s[o2], tau, rtol=1e-6)
    np.testing.assert_allclose(e2.azimuth[o2], az, rtol=1e-6)


def test_model_order_and_sorting():
    arr = ura(4, 4)
    tau, az, el, g = [80e-9, 150e-9, 260e-9], [0.2, -0.6, 0.9], [0.0, 0.2, -0.3], [0.3, 1.0, 0.6]
    y, nv = _obs(tau, az, el, g, arr, snr_db=10, seed=2)
    e = estimate_paths(y, DF, arr, max_paths=8, noise_var=nv)
    assert len(e) == 3
    assert np.all(np.diff(np.abs(e.gain)) <= 0)  # sorted by power
    np.testing.assert_allclose(np.sort(e.delay_s), tau, atol=1.5e-9)
    # the SIC reference finds the three (it may add a weak artefact of its imperfect cancellation)
    b = estimate_paths(y, DF, arr, max_paths=8, method="beamspace", noise_var=nv)
    assert 3 <= len(b) <= 4 and np.all(np.diff(np.abs(b.gain)) <= 0)
    np.testing.assert_allclose(np.sort(b.delay_s[:3]), tau, atol=1.5e-9)
    # unknown noise level: estimated from the data, same answer
    assert len(estimate_paths(y, DF, arr, max_paths=8)) == 3
    assert len(estimate_paths(y, DF, arr, max_paths=8, config=EspritConfig(order_rule="mdl"))) == 3


def test_noise_only_few_false_alarms():
    arr = ura(4, 4)
    rng = np.random.default_rng(0)
    n_false = 0
    for _ in range(6):
        y = (rng.standard_normal((4, 4, S)) + 1j * rng.standard_normal((4, 4, S))) / np.sqrt(2)
        for m in ("esprit", "beamspace"):
            n_false += len(estimate_paths(y, DF, arr, max_paths=5, method=m, noise_var=1.0))
    assert n_false <= 2
    assert len(estimate_paths(np.zeros((4, 4, S), complex), DF, arr, max_paths=2)) == 0


@pytest.mark.parametrize("method", ["esprit", "beamspace"])
def test_within_factor_two_of_crlb_single_path(method):
    arr = ura(4, 4)
    tau, az, el, g = [100e-9], [0.3], [0.1], [1.0]
    errs = []
    for trial in range(25):
        y, nv = _obs(tau, az, el, g, arr, snr_db=0.0, seed=trial, S_=32)
        e = estimate_paths(y, DF, arr, max_paths=2, method=method, noise_var=nv)
        assert len(e) >= 1
        errs.append([e.delay_s[0] - tau[0], e.azimuth[0] - az[0], e.elevation[0] - el[0]])
    std = np.sqrt(np.mean(np.square(errs), axis=0))
    cr = ofdm_crlb(tau, az, el, g, arr, DF, nv, n_subcarriers=32)
    ratio = std / np.array([cr.delay_std_s[0], cr.azimuth_std[0], cr.elevation_std[0]])
    assert np.all(ratio < 2.0), ratio
    assert np.all(ratio > 0.4), ratio  # not suspiciously below the bound


def test_within_factor_two_of_crlb_two_paths():
    arr = ura(4, 4)
    tau, az, el, g = [100e-9, 130e-9], [0.3, -0.4], [0.1, 0.25], [1.0, 0.7j]
    errs = []
    for trial in range(25):
        y, nv = _obs(tau, az, el, g, arr, snr_db=0.0, seed=trial, S_=32)
        e = estimate_paths(y, DF, arr, max_paths=4, noise_var=nv)
        assert len(e) >= 2
        o = np.argsort(e.delay_s[:2])
        errs.append(np.stack([e.delay_s[:2][o] - tau, e.azimuth[:2][o] - az, e.elevation[:2][o] - el]))
    std = np.sqrt(np.mean(np.square(errs), axis=0))
    cr = ofdm_crlb(tau, az, el, g, arr, DF, nv, n_subcarriers=32)
    ratio = std / np.stack([cr.delay_std_s, cr.azimuth_std, cr.elevation_std])
    assert np.all(ratio < 2.0), ratio


def test_ula_and_stride_and_delay_range():
    arr = ula(6)
    tau = 2.7e-6  # beyond 1 / (k df) for k = 4 at 1 MHz -> aliases into [0, 250 ns)
    y, _ = _obs([tau], [0.4], [0.0], [1.0], arr, S_=64)
    e = estimate_paths(y, DF, arr, max_paths=2)
    assert len(e) == 1 and e.elevation[0] == 0.0 and abs(e.azimuth[0] - 0.4) < 1e-8
    ys = y[..., ::4]
    e4 = estimate_paths(ys, 4 * DF, arr, max_paths=2)
    assert 0 <= e4.delay_s[0] < 1 / (4 * DF)
    assert abs(e4.delay_s[0] - (tau % (1 / (4 * DF)))) < 1e-12


def test_augment_cp_tone_and_ls_building_blocks():
    rng = np.random.default_rng(0)
    Y = rng.standard_normal((2, 3, 9)) + 1j * rng.standard_normal((2, 3, 9))
    T = augment(Y, 1, 2)
    assert T.shape == (4, 9, 6)
    for iz in range(2):
        for kz in range(2):
            for ix in range(3):
                for kx in range(3):
                    np.testing.assert_array_equal(T[iz * 2 + kz, ix * 3 + kx], Y[iz, ix, kz + kx:kz + kx + 6])
    A, B, C = [rng.standard_normal((n, 3)) + 1j * rng.standard_normal((n, 3)) for n in (4, 5, 6)]
    G = np.einsum("ir,jr,kr->ijk", A, B, C)
    a, b, c = cp_als(G[:3, :3, :], 3)
    assert _residual(G[:3, :3, :], a, b, c) < 1e-8 * np.linalg.norm(G[:3, :3, :])
    x = np.exp(2j * np.pi * 0.1234567 * np.arange(16))[None] * 2.0
    assert abs(tone_estimate(x)[0] - 0.1234567) < 1e-12
    nz_, nx_, nd_ = np.array([0.1, -0.2]), np.array([0.3, 0.05]), np.array([-0.01, -0.2])
    g = np.array([1 + 1j, -0.5])
    Yt = synthesize(nz_, nx_, nd_, g, (3, 4, 10))
    g_ls, _ = gains_ls(Yt, nz_, nx_, nd_)
    np.testing.assert_allclose(g_ls, g, atol=1e-12)
    # ML refinement from a perturbed start: converges and never increases the cost
    Yn = Yt + 0.01 * (rng.standard_normal(Yt.shape) + 1j * rng.standard_normal(Yt.shape))
    start = (nz_ + 0.01, nx_ - 0.01, nd_ + 0.002, g * 0.9)
    c0 = np.linalg.norm(Yn - synthesize(*start, Yt.shape))
    out = refine_ml(Yn, *start)
    assert np.linalg.norm(Yn - synthesize(*out, Yt.shape)) <= c0
    np.testing.assert_allclose(out[0], nz_, atol=5e-3)
    # noise floor of pure noise
    w = (rng.standard_normal((8, 8, 256)) + 1j * rng.standard_normal((8, 8, 256))) * np.sqrt(2.0 / 2)
    assert abs(noise_floor(w) / 2.0 - 1) < 0.1
    assert max_identifiable_paths((8, 8, 417)) >= 50 and max_identifiable_paths((1, 1, 1)) == 1


def test_path_estimates_io(tmp_path):
    e = PathEstimates([2e-7, 1e-7], [0.1, 0.2], [0.0, -0.1], [0.5, 1j], bs=[0, 0], ue=[3, 3], noise_var=0.1)
    assert len(e) == 2 and np.allclose(e.range_m, np.array([2e-7, 1e-7]) * 299_792_458.0)
    s = e.sorted()
    np.testing.assert_allclose(s.gain, [1j, 0.5])
    f = e.save(tmp_path / "est.npz")
    r = PathEstimates.load(f)
    for k in ("delay_s", "azimuth", "elevation", "gain", "bs", "ue"):
        np.testing.assert_array_equal(getattr(r, k), getattr(e, k))
    assert r.noise_var == 0.1
    assert len(PathEstimates.concatenate([e, PathEstimates()])) == 2 and len(PathEstimates()) == 0
    with pytest.raises(ValueError):
        PathEstimates([1.0], [0.1, 0.2], [0.0], [1.0])


def test_bad_input():
    arr = ura(4, 4)
    y, _ = _obs([1e-7], [0.1], [0.1], [1.0], arr)
    with pytest.raises(ValueError, match="N_z, N_x, S"):
        estimate_paths(y[:3], DF, arr)
    with pytest.raises(ValueError, match="N_z, N_x, S"):
        estimate_paths(y[0], DF, arr)
    bad = y.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        estimate_paths(bad, DF, arr)
    with pytest.raises(ValueError, match="subcarrier_spacing_hz"):
        estimate_paths(y, 0.0, arr)
    with pytest.raises(ValueError, match="subcarrier_spacing_hz"):
        estimate_paths(y, -1e6, arr, method="beamspace")
    with pytest.raises(ValueError, match="identifies"):
        estimate_paths(y[:, :, :6], DF, arr, max_paths=20)
    with pytest.raises(ValueError, match="identifies"):
        estimate_paths(y[:, :, :6], DF, arr, max_paths=20, method="beamspace")
    with pytest.raises(ValueError, match="method"):
        estimate_paths(y, DF, arr, method="music")
    with pytest.raises(ValueError, match="URA or ULA"):
        estimate_paths(np.zeros((1, 4, 8), complex), DF, ue_2x2())
    with pytest.raises(ValueError):
        estimate_paths(y, DF, arr, noise_var=-1.0)
    with pytest.raises(ValueError):
        EspritConfig(pfa=0.0)
    # the default max_paths is capped silently on a small tensor
    assert len(estimate_paths(y[:, :, :6], DF, arr)) >= 1


@pytest.mark.parametrize("shape, mz, mx", [((8, 5, 40), 0, 0), ((8, 5, 40), 1, 2), ((8, 5, 40), 3, 0),
                                           ((8, 5, 40), 6, 6), ((3, 2, 12), 3, 5), ((2, 2, 5), 1, 1),
                                           ((1, 4, 9), 0, 3), ((4, 1, 7), 2, 0), ((2, 3, 4), 0, 0)])
@pytest.mark.parametrize("jit", ["1", "0"])
def test_structured_covariance_and_projection_equal_the_augmented_tensor(shape, mz, mx, jit, monkeypatch):
    """The estimator never forms the augmented tensor: its mode covariances and Tucker projection, computed
    from Y shift by shift, equal the naive products on augment(Y); the short tensors make the edge
    subcarriers of the covariance's trapezoid weights overlap or cover every subcarrier (the edge
    correction compiled and in numpy)."""
    from radiomap.estimation.esprit import mode_covariance, project_augmented

    monkeypatch.setenv("RADIOMAP_JIT", jit)

    rng = np.random.default_rng(mz * 10 + mx + sum(shape))
    Y = rng.standard_normal(shape) + 1j * rng.standard_normal(shape)
    T = augment(Y, mz, mx)
    for mode in (0, 1):
        M = np.moveaxis(T, mode, 0).reshape(T.shape[mode], -1)
        R, n = mode_covariance(Y, mz, mx, mode)
        assert n == M.shape[1]
        np.testing.assert_allclose(R, M @ M.conj().T / n, rtol=0, atol=1e-13)
    U1 = np.linalg.qr(rng.standard_normal((T.shape[0], 4)) + 1j * rng.standard_normal((T.shape[0], 4)))[0]
    U2 = np.linalg.qr(rng.standard_normal((T.shape[1], 3)) + 1j * rng.standard_normal((T.shape[1], 3)))[0]
    naive = np.einsum("pa,qb,pqv->abv", U1.conj(), U2.conj(), T)
    np.testing.assert_allclose(project_augmented(Y, mz, mx, U1, U2), naive, rtol=0, atol=1e-12)
