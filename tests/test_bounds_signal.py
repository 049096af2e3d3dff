"""Signal-level FIM / CRLB of the OFDM model: numerical Jacobians, closed forms, degenerate cases."""
import numpy as np
import pytest

from radiomap.channel.arrays import ula, ura
from radiomap.bounds import ofdm_crlb, ofdm_fim, ofdm_jacobian
from radiomap.channel import ofdm_tensor


def _mu(theta, arr, df, S):
    """Noiseless signal vec (M S,) from the real parameter vector [tau, az, el, re, im] * R."""
    t = np.asarray(theta).reshape(-1, 5)
    st = arr.steering(t[:, 1], t[:, 2])
    return ofdm_tensor(t[:, 0], t[:, 3] + 1j * t[:, 4], st, df, np.arange(S)).reshape(-1)


def test_jacobian_matches_numerical_and_fim_form():
    arr = ura(3, 2, 0.5)
    df, S = 2e6, 12
    tau, az, el, g = np.array([90e-9, 140e-9]), np.array([0.3, -0.6]), np.array([0.2, -0.1]), np.array([1 + 0.5j, -0.7j])
    theta = np.stack([tau, az, el, g.real, g.imag], 1).reshape(-1)
    D = ofdm_jacobian(tau, az, el, g, arr, df, S)
    num = np.zeros_like(D)
    for k in range(len(theta)):
        h = 1e-15 if k % 5 == 0 else 1e-6
        e = np.zeros_like(theta)
        e[k] = h
        num[:, k] = (_mu(theta + e, arr, df, S) - _mu(theta - e, arr, df, S)) / (2 * h)
    scale = np.abs(num).max(axis=0)
    np.testing.assert_allclose(D / scale, num / scale, atol=1e-6)
    J = ofdm_fim(tau, az, el, g, arr, df, 0.3, S)
    np.testing.assert_allclose(J, 2 / 0.3 * np.real(D.conj().T @ D), rtol=1e-10, atol=1e-10 * np.abs(J).max())
    # subcarrier indices with the base spacing == n_subcarriers with the effective spacing
    J2 = ofdm_fim(tau, az, el, g, arr, df / 3, 0.3, subcarrier_indices=np.arange(0, 3 * S, 3))
    nrm = np.sqrt(np.outer(np.diag(J), np.diag(J)))
    np.testing.assert_allclose(J2 / nrm, J / nrm, atol=1e-9)


def test_single_path_delay_closed_form():
    arr = ura(4, 4)
    df, S, nv, rho = 1e6, 50, 0.5, 0.8
    cr = ofdm_crlb([1e-7], [0.2], [0.1], [rho], arr, df, nv, S)
    k = np.arange(S)
    # delay decouples from the angles; with the gain phase unknown: var = sigma^2 / (2 |rho|^2 M (2 pi df)^2 sum (k - mean)^2)
    var = nv / (2 * rho ** 2 * 16 * (2 * np.pi * df) ** 2 * np.sum((k - k.mean()) ** 2))
    assert np.isclose(cr.delay_std_s[0], np.sqrt(var), rtol=1e-6)
    # the bound scales with the noise
    cr4 = ofdm_crlb([1e-7], [0.2], [0.1], [rho], arr, df, 4 * nv, S)
    np.testing.assert_allclose(cr4.azimuth_std, 2 * cr.azimuth_std, rtol=1e-9)


def test_ula_elevation_not_identifiable_at_horizon():
    cr = ofdm_crlb([1e-7], [0.3], [0.0], [1.0], ula(8), 1e6, 1.0, 16)
    assert np.isinf(cr.elevation_std[0]) and np.isfinite(cr.azimuth_std[0]) and np.isfinite(cr.delay_std_s[0])
    assert ofdm_crlb([], [], [], [], ura(2, 2), 1e6, 1.0, 4).delay_std_s.shape == (0,)


def test_bad_bounds_input():
    with pytest.raises(ValueError):
        ofdm_fim([1e-7], [0.1], [0.1], [1.0], ura(2, 2), 1e6, 0.0, 4)
    with pytest.raises(ValueError):
        ofdm_fim([1e-7, 2e-7], [0.1], [0.1], [1.0], ura(2, 2), 1e6, 1.0, 4)
    with pytest.raises(ValueError):
        ofdm_fim([1e-7], [0.1], [0.1], [1.0], ura(2, 2), 0.0, 1.0, 4)
    with pytest.raises(ValueError):
        ofdm_fim([np.nan], [0.1], [0.1], [1.0], ura(2, 2), 1e6, 1.0, 4)
