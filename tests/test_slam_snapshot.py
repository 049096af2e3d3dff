"""Robust snapshot SLAM: exact on noise-free synthetic data, RANSAC outlier rejection, degenerate steps."""
import numpy as np
import pytest

from radiomap.bounds.bistatic import bistatic_model, los_model
from radiomap.slam import (SnapshotConfig, SnapshotSLAM, estimate_landmarks, los_pathloss_test,
                           snapshot_candidates)

BS = np.array([0.0, 0.0, 0.3])
GRID = -np.pi + 2 * np.pi * np.arange(360) / 360
UE = np.array([6.0, -4.0, GRID[200], 7.5])  # heading on the grid: the noise-free solution is exact
LM = np.array([[3.0, 4.0], [9.0, 3.0], [10.0, -7.0], [2.0, -8.0], [-3.0, -3.0], [7.0, 2.5]])


def _wrap(a):
    return np.mod(a + np.pi, 2 * np.pi) - np.pi


def _paths(lm=LM, ue=UE, los=False):
    z = bistatic_model(BS, ue, lm)[0]
    if los:
        z = np.vstack([los_model(BS, ue)[0], z])
    z[:, 1:] = _wrap(z[:, 1:])
    power = -40.0 - 2.0 * np.arange(len(z))
    return z, power


def test_nlos_exact_noise_free():
    z, p = _paths()
    res = SnapshotSLAM(SnapshotConfig(mode="nlos"))(z, p, BS)
    assert res.ok and not res.los
    np.testing.assert_allclose(res.state, UE, atol=1e-8)
    assert res.cost == pytest.approx(0.0, abs=1e-12)
    assert res.inliers.all()
    np.testing.assert_allclose(res.landmarks, LM[res.landmark_paths], atol=1e-6)
    assert res.theta_cost.shape == (360,) and np.argmin(res.theta_cost) == 200


def test_los_exact_and_auto_mode():
    ue = np.array([6.0, -4.0, 1.234, 7.5])  # any heading: the LoS path fixes it in closed form
    z, p = _paths(ue=ue, los=True)
    # the shortest path is the LoS one; its power fits the path-loss model
    d = np.hypot(*(ue[:2] - BS[:2]))
    p[0] = -13.0 - 17.0 * np.log10(d)
    assert los_pathloss_test(d, p[0])
    res = SnapshotSLAM(SnapshotConfig(mode="auto"))(z, p, BS)
    assert res.los and res.los_index == 0
    np.testing.assert_allclose(res.state, ue, atol=1e-8)
    assert 0 not in res.landmark_paths and len(res.landmark_paths) == len(LM)
    np.testing.assert_allclose(res.landmarks, LM[res.landmark_paths - 1], atol=1e-6)
    # a LoS power far off the model: LoS rejected, NLoS solve (the LoS path then fits a degenerate IP)
    p[0] = -90.0
    res2 = SnapshotSLAM(SnapshotConfig(mode="auto"))(z, p, BS)
    assert not res2.los


def test_ransac_rejects_outliers():
    z, p = _paths()
    rng = np.random.default_rng(1)
    # multi-bounce-like outliers: longer ranges, random angles, weaker power (two bounces lose more)
    out = np.column_stack([z[:, 0].max() + rng.uniform(2, 8, 2), rng.uniform(-np.pi, np.pi, (2, 2))])
    zz = np.vstack([z[:3], out[:1], z[3:], out[1:]])
    pp = np.r_[p[:3], -52.0, p[3:], -55.0]
    res = SnapshotSLAM(SnapshotConfig(mode="nlos"))(zz, pp, BS)
    np.testing.assert_allclose(res.state, UE, atol=1e-8)
    assert not res.inliers[3] and not res.inliers[-1]
    assert res.inliers.sum() == len(LM)
    # a plain least-squares fit on all paths (no consensus) is biased by the outliers
    cand = snapshot_candidates(zz, pp, BS, GRID[200:201], np.arange(len(zz))[None, :])
    assert cand["g"].size == 0 or np.linalg.norm(cand["x"][0, :2] - UE[:2]) > 1e-3


def test_degenerate_steps():
    z, p = _paths()
    slam = SnapshotSLAM(SnapshotConfig(mode="auto"))
    for n in (0, 1, 3):  # fewer than four paths: no NLoS solution
        res = slam(z[:n], p[:n], BS)
        assert not res.ok and np.all(np.isnan(res.state)) and res.landmarks.shape == (0, 2)
    res = slam(z[:4], p[:4], BS)  # exactly four: solvable
    assert res.ok
    np.testing.assert_allclose(res.state, UE, atol=1e-8)
    with pytest.raises(ValueError, match=r"z must be \(N, 3\)"):
        slam(z[:, :2], p, BS)
    with pytest.raises(ValueError, match="power_db must be"):
        slam(z, p[:-1], BS)
    with pytest.raises(ValueError, match="bs_pose must be"):
        slam(z, p, BS[:2])
    with pytest.raises(ValueError, match="mode must be"):
        SnapshotConfig(mode="los")


def test_landmark_gauss_newton_improves_noisy_init():
    z, p = _paths()
    zn = z + np.random.default_rng(0).normal(0, [0.05, 0.01, 0.01], z.shape)
    cov = np.diag([0.3, np.deg2rad(3), np.deg2rad(3)]) ** 2
    one = estimate_landmarks(zn, BS, UE, np.arange(len(LM)), cov, max_iterations=1)
    gn = estimate_landmarks(zn, BS, UE, np.arange(len(LM)), cov, max_iterations=10)
    assert np.mean(np.linalg.norm(gn - LM, axis=1)) <= np.mean(np.linalg.norm(one - LM, axis=1)) + 1e-9
    assert np.all(np.linalg.norm(gn - LM, axis=1) < 0.5)


def test_kampusareena_matches_published_snapshot():
    """The original implementation's README: LoS 32/45 0.2882 m, NLoS 0.4886 m, all 0.3578 m."""
    from radiomap.datasets import load_kampusareena

    m = load_kampusareena()
    slam = SnapshotSLAM()
    est, los = [], []
    for k in range(m.n_steps):
        r = slam(*m.step_paths(k), m.bs_pose[k])
        est.append(r.state)
        los.append(r.los)
    est, los = np.array(est), np.array(los)
    e = np.linalg.norm(est[:, :2] - m.ue_state[:, :2], axis=1)
    assert los.sum() == 32
    assert np.sqrt(np.mean(e[los] ** 2)) == pytest.approx(0.2882, abs=5e-4)
    assert np.sqrt(np.mean(e[~los] ** 2)) == pytest.approx(0.4886, abs=5e-4)
    assert np.sqrt(np.mean(e ** 2)) == pytest.approx(0.3578, abs=5e-4)


def test_result_save(tmp_path):
    from radiomap.io import load_npz

    z, p = _paths()
    res = SnapshotSLAM(SnapshotConfig(mode="nlos"))(z, p, BS)
    d = load_npz(res.save(tmp_path / "r.npz"), "snapshot_result")
    np.testing.assert_array_equal(d["state"], res.state)
    np.testing.assert_array_equal(d["theta_cost"], res.theta_cost)


def test_los_only_steps():
    ue = np.array([6.0, -4.0, 1.0, 2.0])
    z, p = _paths(lm=LM[:2], ue=ue, los=True)        # LoS + two single-bounce paths
    p[0] = -13.0 - 17.0 * np.log10(np.hypot(*(ue[:2] - BS[:2])))
    slam = SnapshotSLAM(SnapshotConfig(mode="auto"))
    res = slam(z, p, BS)
    assert res.los and res.inliers.sum() == 3
    np.testing.assert_allclose(res.state, ue, atol=1e-8)
    # LoS + one path: the minimal pair has no redundancy, so the original's rule rejects it (and NLoS
    # needs four paths): no solution
    res2 = slam(z[:2], p[:2], BS)
    assert not res2.ok
    # the LoS path alone: nothing to solve
    assert not slam(z[:1], p[:1], BS).ok
