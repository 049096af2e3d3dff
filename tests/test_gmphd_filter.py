"""GM-PHD map filter: hand-computed single-component update, naive reference, reduction; GOSPA."""
import itertools

import numpy as np
import pytest

from radiomap.slam.gmphd import GaussianMixture, GMPHDConfig, GMPHDFilter, gmphd_update, reduce_mixture
from radiomap.metrics.gospa import gospa


def test_single_component_hand_computed():
    cfg = GMPHDConfig(detection_probability=0.9, clutter_intensity=1e-2, gate_probability=0.999)
    mix = GaussianMixture(np.array([0.8]), np.array([[1.0, 2.0]]), np.array([np.eye(2) * 0.5]))
    z = np.array([[1.5, 2.0]])
    r = np.array([np.eye(2) * 0.5])
    out, assoc = gmphd_update(mix, z, r, cfg)
    assert assoc.tolist() == [True]
    # S = 1 I; q = N(0.5, 0; 0, I) = exp(-0.125) / (2 pi)
    q = np.exp(-0.125) / (2 * np.pi)
    w = 0.9 * 0.8 * q / (1e-2 + 0.9 * 0.8 * q)
    np.testing.assert_allclose(out.weights, [0.1 * 0.8, w])
    np.testing.assert_allclose(out.means[1], [1.25, 2.0])          # K = 0.5 I
    np.testing.assert_allclose(out.covs[1], np.eye(2) * 0.25)
    np.testing.assert_allclose(out.means[0], mix.means[0])


def _naive_update(mix, z, r, cfg):
    """Loop-based Vo & Ma update with gating and birth (reference)."""
    pd, lam = cfg.detection_probability, cfg.clutter_intensity
    rr = r.mean(axis=0)
    W, M, P = [(1 - pd) * w for w in mix.weights], list(mix.means), list(mix.covs)
    assoc = []
    upd = []
    for j in range(len(mix)):
        for i in range(len(z)):
            s = mix.covs[j] + rr
            d = z[i] - mix.means[j]
            maha = d @ np.linalg.solve(s, d)
            if maha <= cfg.gate_threshold:
                q = np.exp(-0.5 * maha) / (2 * np.pi * np.sqrt(np.linalg.det(s)))
                k = mix.covs[j] @ np.linalg.inv(s)
                upd.append((j, i, pd * mix.weights[j] * q, mix.means[j] + k @ d, (np.eye(2) - k) @ mix.covs[j]))
    for i in range(len(z)):
        den = lam + sum(u[2] for u in upd if u[1] == i)
        assoc.append(any(u[1] == i for u in upd))
        for u in upd:
            if u[1] == i:
                u_w = u[2] / den
                upd[upd.index(u)] = (u[0], u[1], u[2], u[3], u[4], u_w)
    for u in sorted(upd, key=lambda u: (u[0], u[1])):
        W.append(u[5])
        M.append(u[3])
        P.append(u[4])
    for i in range(len(z)):
        if not assoc[i]:
            q0 = 1 / (2 * np.pi * np.sqrt(np.linalg.det(r[i])))
            W.append(pd * cfg.birth_weight * q0 / (lam + pd * cfg.birth_weight * q0))
            M.append(z[i])
            P.append(r[i])
    return np.array(W), np.array(M), np.array(P), np.array(assoc)


def test_update_matches_naive_reference():
    rng = np.random.default_rng(0)
    cfg = GMPHDConfig(clutter_intensity=1e-3)
    mix = GaussianMixture(rng.uniform(0.2, 1.0, 6), rng.uniform(0, 5, (6, 2)),
                          np.array([np.diag(rng.uniform(0.05, 0.5, 2)) for _ in range(6)]))
    z = np.vstack([mix.means[:4] + rng.normal(0, 0.2, (4, 2)), [[20.0, 20.0]]])
    r = np.array([np.diag(rng.uniform(0.02, 0.2, 2)) for _ in range(5)])
    out, assoc = gmphd_update(mix, z, r, cfg)
    w, m, p, a = _naive_update(mix, z, r, cfg)
    np.testing.assert_array_equal(assoc, a)
    assert not assoc[-1]  # the far measurement is gated out of every component -> birth
    np.testing.assert_allclose(out.weights, w, rtol=1e-10)
    np.testing.assert_allclose(out.means, m, rtol=1e-10)
    np.testing.assert_allclose(out.covs, p, rtol=1e-9, atol=1e-14)
    np.testing.assert_allclose(out.means[-1], z[-1])


def test_reduction_and_filter_tracks_static_landmarks():
    mix = GaussianMixture(np.array([0.5, 0.4, 1e-5, 0.7]), np.array([[0.0, 0.0], [0.1, 0.0], [5.0, 5.0], [3.0, 0.0]]),
                          np.array([np.eye(2) * 0.1] * 4))
    red = reduce_mixture(mix, 1e-3, 4.0, 10)
    assert len(red) == 2  # pruned the light one, merged the two close ones
    np.testing.assert_allclose(sorted(red.weights), [0.7, 0.9])
    i = int(np.argmax(np.isclose(red.weights, 0.9)))
    np.testing.assert_allclose(red.means[i], [(0.5 * 0.0 + 0.4 * 0.1) / 0.9, 0.0])
    assert len(reduce_mixture(mix, 1e-3, 4.0, 1)) == 1
    assert len(reduce_mixture(GaussianMixture.empty(), 1e-3, 4.0, 10)) == 0
    # a static map seen with noise and one clutter point per step: the estimate converges to it
    rng = np.random.default_rng(1)
    truth = np.array([[0.0, 0.0], [4.0, 1.0], [2.0, -3.0]])
    f = GMPHDFilter(GMPHDConfig(process_noise_m2=(0.001, 0.001)))
    for _ in range(15):
        z = np.vstack([truth + rng.normal(0, 0.1, truth.shape), rng.uniform(-10, 10, (1, 2))])
        f.step(z, np.array([np.eye(2) * 0.01] * 4))
    est = f.estimate()
    g = gospa(est, truth, c=1.0)
    assert g.assigned == 3 and g.localization / 3 < 0.05 ** 2 * 4
    # no measurements: weights decay by 1 - P_D
    out, assoc = gmphd_update(f.mixture, np.zeros((0, 2)), np.zeros((0, 2, 2)), f.cfg)
    np.testing.assert_allclose(out.weights, 0.1 * f.mixture.weights)
    assert assoc.size == 0


def test_gospa_brute_force_and_edges():
    rng = np.random.default_rng(2)
    x, y = rng.uniform(0, 3, (4, 2)), rng.uniform(0, 3, (3, 2))
    c, p = 1.0, 2.0
    best = np.inf
    for perm in itertools.permutations(range(4), 3):  # brute force over assignments (alpha = 2)
        tot, k = 0.0, 0
        for j, i in enumerate(perm):
            d = np.linalg.norm(x[i] - y[j])
            if d < c:
                tot += d ** p
                k += 1
        tot += c ** p / 2 * (4 + 3 - 2 * k)
        best = min(best, tot)
    assert gospa(x, y, c, p).distance == pytest.approx(best ** (1 / p))
    assert gospa(np.zeros((0, 2)), y, c).distance == pytest.approx(np.sqrt(0.5 * 3))
    assert gospa(x, x, c).distance == 0.0
    g = gospa(np.zeros((0, 2)), np.zeros((0, 2)))
    assert g.distance == 0.0 and g.missed == 0
    with pytest.raises(ValueError, match="c must be > 0"):
        gospa(x, y, c=0)
    with pytest.raises(ValueError, match=r"\(N, D\)"):
        gospa(x, np.zeros((2, 3)))


def test_reduce_mixture_matches_naive_vo_ma():
    rng = np.random.default_rng(5)
    n = 25
    mix = GaussianMixture(rng.uniform(1e-4, 1.0, n), rng.uniform(0, 4, (n, 2)),
                          np.array([np.diag(rng.uniform(0.05, 0.4, 2)) for _ in range(n)]))
    t, u = 1e-2, 2.0
    # Vo & Ma Table II, written as plain loops
    idx = [i for i in range(n) if mix.weights[i] > t]
    out = []
    while idx:
        j = max(idx, key=lambda i: mix.weights[i])
        grp = [i for i in idx if (mix.means[i] - mix.means[j]) @ np.linalg.solve(mix.covs[i], mix.means[i] - mix.means[j]) <= u]
        w = sum(mix.weights[i] for i in grp)
        mu = sum(mix.weights[i] * mix.means[i] for i in grp) / w
        p = sum(mix.weights[i] * (mix.covs[i] + np.outer(mix.means[i] - mu, mix.means[i] - mu)) for i in grp) / w
        out.append((w, mu, p))
        idx = [i for i in idx if i not in grp]
    red = reduce_mixture(mix, t, u, 100)
    assert len(red) == len(out)
    np.testing.assert_allclose(red.weights, [o[0] for o in out])
    np.testing.assert_allclose(red.means, [o[1] for o in out])
    np.testing.assert_allclose(red.covs, [o[2] for o in out])
