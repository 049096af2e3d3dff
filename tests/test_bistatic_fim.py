"""Bistatic geometric FIM (eqs. 2-5) against numerical Jacobians and dense inversion."""
import numpy as np
import pytest

from radiomap.bounds.bistatic import (bistatic_covariances, bistatic_fim, bistatic_model, default_channel_cov,
                                      los_model)

BS = np.array([2.25, 2.5, -1.6])
UE = np.array([-5.5, -2.3, 0.1, 10.0])
LM = np.array([[4.4, 1.8], [3.2, -4.0], [0.5, -3.9], [-1.3, -4.4], [-4.6, -7.9]])


def _num_jac(f, x, h=1e-6):
    f0 = f(x)
    j = np.zeros(f0.shape + x.shape)
    for i in range(x.size):
        d = np.zeros_like(x)
        d[i] = h
        j[..., i] = (f(x + d) - f(x - d)) / (2 * h)
    return j


def test_jacobians_numerical():
    g, ju, jl = bistatic_model(BS, UE, LM)
    np.testing.assert_allclose(_num_jac(lambda u: bistatic_model(BS, u, LM)[0], UE), ju, atol=1e-6)
    for i in range(len(LM)):
        f = lambda p: bistatic_model(BS, UE, p[None])[0][0]  # noqa: E731
        np.testing.assert_allclose(_num_jac(f, LM[i]), jl[i], atol=1e-6)
    gl, jlos = los_model(BS, UE)
    np.testing.assert_allclose(_num_jac(lambda u: los_model(BS, u)[0], UE), jlos, atol=1e-6)
    # model values: range = |BS - p| + |p - UE| + b, AoD / AoA by atan2 minus headings
    np.testing.assert_allclose(g[0, 0], np.linalg.norm(LM[0] - BS[:2]) + np.linalg.norm(LM[0] - UE[:2]) + UE[3])
    np.testing.assert_allclose(gl[0], np.linalg.norm(UE[:2] - BS[:2]) + UE[3])


@pytest.mark.parametrize("los", [False, True])
def test_covariances_match_dense_inverse(los):
    w = default_channel_cov()
    np.testing.assert_allclose(np.sqrt(np.diag(w)), [0.299792458, np.deg2rad(3), np.deg2rad(3)])
    jfull = bistatic_fim(BS, UE, LM, w, los=los)
    # FIM = G^T W^-1 G with the numerical Jacobian of the stacked model
    def stacked(x):
        out = bistatic_model(BS, x[:4], x[4:].reshape(-1, 2))[0].ravel()
        return np.r_[out, los_model(BS, x[:4])[0]] if los else out
    x = np.r_[UE, LM.ravel()]
    g = _num_jac(stacked, x)
    wi = np.kron(np.eye(len(LM) + los), np.linalg.inv(w))
    np.testing.assert_allclose(jfull, g.T @ wi @ g, rtol=1e-5, atol=1e-3)
    inv = np.linalg.inv(jfull)
    r_ue, r_map = bistatic_covariances(BS, UE, LM, w, los=los)
    np.testing.assert_allclose(r_ue, inv[:4, :4], rtol=1e-8, atol=1e-12)
    for i in range(len(LM)):
        np.testing.assert_allclose(r_map[i], inv[4 + 2 * i:6 + 2 * i, 4 + 2 * i:6 + 2 * i], rtol=1e-8, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(r_ue) > 0)


def test_los_adds_information_and_bad_inputs():
    r0, _ = bistatic_covariances(BS, UE, LM)
    r1, _ = bistatic_covariances(BS, UE, LM, los=True)
    assert np.all(np.linalg.eigvalsh(r0 - r1) > -1e-12)  # LoS never loses information
    with pytest.raises(ValueError, match=r"landmarks must be \(N, 2\)"):
        bistatic_covariances(BS, UE, LM.T)
    with pytest.raises(ValueError, match="ue_state must be"):
        bistatic_fim(BS, UE[:3], LM)
    with pytest.raises(ValueError, match="coincides"):
        bistatic_model(BS, UE, np.array([UE[:2]]))


def test_conditional_landmark_covariances():
    from radiomap.bounds.bistatic import conditional_landmark_covariances

    r_ue, r_map = bistatic_covariances(BS, UE, LM)
    np.testing.assert_allclose(conditional_landmark_covariances(BS, UE, LM, r_ue), r_map, rtol=1e-10, atol=1e-14)
    # a perfectly known UE leaves only the path's own information J_ii^-1 (smaller than eq. 5)
    r0 = conditional_landmark_covariances(BS, UE, LM, np.zeros((4, 4)))
    _, _, jl = bistatic_model(BS, UE, LM)
    jii = np.einsum("nki,kl,nlj->nij", jl, np.linalg.inv(default_channel_cov()), jl)
    np.testing.assert_allclose(r0, np.linalg.inv(jii), rtol=1e-10)
    assert np.all(np.linalg.eigvalsh(r_map - r0) > -1e-12)
