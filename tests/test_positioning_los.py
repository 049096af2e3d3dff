import numpy as np
import pytest

from radiomap.geometry import rotation_from_ypr
from radiomap.positioning.los import LosConfig, locate_los, los_jacobian, los_measurement, select_los


def _geometry(n=50, seed=0):
    rng = np.random.default_rng(seed)
    ue = np.column_stack([rng.uniform(-60, 60, n), rng.uniform(-60, 60, n), np.full(n, 1.5)])
    bs = np.array([[0.0, 0.0, 15.0], [0.0, -70.0, 15.0], [-70.0, 0.0, 15.0]])[rng.integers(0, 3, n)]
    rot = np.stack([rotation_from_ypr(y, p, r) for y, p, r in rng.uniform(-0.5, 0.5, (n, 3)) * [6, 1, 1]])
    return ue, bs, rot


def test_noise_free_recovers_truth():
    ue, bs, rot = _geometry()
    z = los_measurement(ue, bs, rot)
    res = locate_los(z, bs, rot, ue[:, 2])
    np.testing.assert_allclose(res.position, ue, atol=1e-6)
    assert np.all(res.cost < 1e-8)


def test_wrong_start_converges():
    ue, bs, rot = _geometry(20, seed=3)
    z = los_measurement(ue, bs, rot)
    z_noisy = z.copy()
    z_noisy[:, 0] *= 1.02  # closed-form start off by 2 % in range; ML must still reach the LS optimum
    res = locate_los(z_noisy, bs, rot, ue[:, 2], LosConfig(sigma_delay_s=1e-9))
    # the optimum of a 3-measurement / 2-unknown problem: compare against scipy
    from scipy.optimize import least_squares
    sig = LosConfig(sigma_delay_s=1e-9).sigmas
    for i in range(3):
        def f(xy):
            h = los_measurement(np.array([[xy[0], xy[1], ue[i, 2]]]), bs[i], rot[i])[0]
            e = z_noisy[i] - h
            e[1] = (e[1] + np.pi) % (2 * np.pi) - np.pi
            return e / sig
        ref = least_squares(f, ue[i, :2], xtol=1e-14, ftol=1e-14).x
        np.testing.assert_allclose(res.position[i, :2], ref, atol=1e-5)


def test_jacobian_matches_finite_differences():
    ue, bs, rot = _geometry(10, seed=1)
    j = los_jacobian(ue, bs, rot)
    h = 1e-4
    for k in range(2):
        dp = np.zeros(3)
        dp[k] = h
        num = (los_measurement(ue + dp, bs, rot) - los_measurement(ue - dp, bs, rot)) / (2 * h)
        np.testing.assert_allclose(j[:, :, k], num, rtol=1e-5, atol=1e-12)


def test_covariance_matches_monte_carlo():
    cfg = LosConfig(sigma_delay_s=0.3e-9, sigma_azimuth_rad=np.deg2rad(1.0), sigma_elevation_rad=np.deg2rad(1.0))
    ue = np.array([[20.0, 35.0, 1.5]])
    bs = np.array([0.0, 0.0, 15.0])
    rot = rotation_from_ypr(0.7, 0.1, 0.0)
    z0 = los_measurement(ue, bs, rot)
    m = 4000
    rng = np.random.default_rng(7)
    z = z0 + rng.standard_normal((m, 3)) * cfg.sigmas
    res = locate_los(z, bs, rot, 1.5, cfg)
    emp = np.cov((res.position[:, :2] - ue[0, :2]).T)
    pred = res.covariance.mean(axis=0)
    np.testing.assert_allclose(emp, pred, rtol=0.12, atol=0.02 * np.abs(pred).max())
    assert abs(np.mean(res.position[:, 0] - ue[0, 0])) < 4 * np.sqrt(pred[0, 0] / m) + 1e-3


def test_invalid_rows_nan_and_bad_shapes():
    ue, bs, rot = _geometry(4)
    z = los_measurement(ue, bs, rot)
    z[1, 0] = np.nan
    res = locate_los(z, bs, rot, 1.5)
    assert np.isnan(res.position[1]).all() and np.isfinite(res.position[[0, 2, 3]]).all()
    with pytest.raises(ValueError, match="measurement must be"):
        locate_los(z[:, :2], bs, rot, 1.5)
    empty = locate_los(np.zeros((0, 3)), bs[0], rot[0], 1.5)
    assert empty.position.shape == (0, 3)


def test_select_los_shortest():
    link = np.array([0, 0, 1, 1, 1, 3])
    d = np.array([2.0, 1.0, 5.0, np.nan, 4.0, 1.0])
    np.testing.assert_array_equal(select_los(link, d, 4), [1, 4, -1, 5])
    with pytest.raises(ValueError):
        select_los(link, d[:3])


def test_select_los_dynamic_range_skips_weak_early_false_alarm():
    # link 0: a noise-level false alarm (-133 dB) before the LoS (-91 dB), as seen on t_junction
    link = np.array([0, 0, 0, 1, 1])
    d = np.array([89e-9, 110e-9, 132e-9, 50e-9, 60e-9])
    p = np.array([-133.0, -91.0, -99.0, -100.0, -95.0])
    np.testing.assert_array_equal(select_los(link, d, 2), [0, 3])  # paper rule: the shortest
    np.testing.assert_array_equal(select_los(link, d, 2, power_db=p, dynamic_range_db=20.0), [1, 3])
    np.testing.assert_array_equal(select_los(link, d, 2, power_db=p, dynamic_range_db=4.0), [1, 4])
    with pytest.raises(ValueError, match="needs power_db"):
        select_los(link, d, 2, dynamic_range_db=20.0)
    with pytest.raises(ValueError, match="same length"):
        select_los(link, d, 2, power_db=p[:2], dynamic_range_db=20.0)
