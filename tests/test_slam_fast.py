"""The compiled SLAM kernels (radiomap.jit, numba) against the numpy code paths they replace: snapshot
candidates (NLoS grid and LoS pair), per-heading selection, landmark Gauss-Newton, GM-PHD merging."""
import numpy as np
import pytest

from radiomap.datasets import load_kampusareena
from radiomap.jit import jit_enabled
from radiomap.slam import SnapshotConfig, SnapshotSLAM
from radiomap.slam.candidates import _path_terms, path_subsets, snapshot_candidates
from radiomap.slam.gmphd import GaussianMixture, reduce_mixture
from radiomap.slam.refinement import estimate_landmarks

pytestmark = pytest.mark.skipif(not jit_enabled(), reason="numba not installed: only the numpy paths run")


@pytest.fixture(scope="module")
def meas():
    return load_kampusareena(seed=0)


def _both(monkeypatch, fn):
    monkeypatch.setenv("RADIOMAP_JIT", "1")
    fast = fn()
    monkeypatch.setenv("RADIOMAP_JIT", "0")
    ref = fn()
    monkeypatch.delenv("RADIOMAP_JIT")
    return fast, ref


@pytest.mark.parametrize("step", [0, 7, 21, 44])
def test_snapshot_candidates_compiled_equal_numpy(meas, monkeypatch, step):
    z, p = meas.step_paths(step)
    bs = meas.bs_pose[step]
    slam = SnapshotSLAM(SnapshotConfig(mode="nlos"))
    li = int(np.argmin(z[:, 0]))
    los_theta = np.array([np.mod(z[li, 1] + bs[2] + np.pi - z[li, 2] + np.pi, 2 * np.pi) - np.pi])
    pairs = np.column_stack([np.full(len(z) - 1, li), np.delete(np.arange(len(z)), li)])
    for theta, sub, los in ((slam.theta_grid, path_subsets(len(z), 4), -1), (los_theta, pairs, li)):
        fast, ref = _both(monkeypatch, lambda: snapshot_candidates(z, p, bs, theta, sub, los))
        assert fast["g"].size > 0
        for k in ("g", "m", "inliers"):
            np.testing.assert_array_equal(fast[k], ref[k])
        np.testing.assert_allclose(fast["cost"], ref["cost"], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(fast["x"], ref["x"], rtol=0, atol=1e-5)  # metres; ill-conditioned 3x3 solves
        terms = _both(monkeypatch, lambda: _path_terms(z, p, bs, theta, los, 0.1))
        for f in ("coef", "ex", "ey", "e2", "vx", "vy", "ebx", "eby", "ebv"):
            np.testing.assert_allclose(getattr(terms[0], f), getattr(terms[1], f), rtol=0, atol=1e-12)
        np.testing.assert_array_equal(terms[0].gamma_free, terms[1].gamma_free)


def test_snapshot_solution_and_landmarks_compiled_equal_numpy(meas, monkeypatch):
    slam = SnapshotSLAM(SnapshotConfig(mode="auto"))
    for step in range(0, meas.n_steps, 4):
        z, p = meas.step_paths(step)
        fast, ref = _both(monkeypatch, lambda: slam(z, p, meas.bs_pose[step]))
        assert fast.los == ref.los
        np.testing.assert_array_equal(np.isfinite(fast.theta_cost), np.isfinite(ref.theta_cost))
        np.testing.assert_allclose(fast.theta_cost, ref.theta_cost, rtol=1e-9)
        np.testing.assert_allclose(fast.state, ref.state, rtol=0, atol=1e-6)
        np.testing.assert_array_equal(fast.inliers, ref.inliers)
        np.testing.assert_allclose(fast.landmarks, ref.landmarks, rtol=0, atol=1e-6)
        # every path inlier at some heading, except the shortest: its incidence point lies on the BS-UE line,
        # where the Gauss-Newton normal matrix is singular and rounding picks the step
        paths = np.flatnonzero(ref.theta_inliers[np.isfinite(ref.theta_cost)].any(axis=0))
        paths = paths[paths != int(np.argmin(z[:, 0]))]
        g = int(np.flatnonzero(np.isfinite(ref.theta_cost))[0])
        lm = _both(monkeypatch, lambda: estimate_landmarks(z, meas.bs_pose[step], ref.theta_state[g], paths,
                                                           slam.cfg.channel_cov))
        np.testing.assert_allclose(lm[0], lm[1], rtol=0, atol=1e-9)


def test_gmphd_merging_compiled_equals_numpy(monkeypatch):
    rng = np.random.default_rng(0)
    for _ in range(50):
        n = int(rng.integers(1, 40))
        a = rng.standard_normal((n, 2, 2)) * 0.5
        mix = GaussianMixture(rng.uniform(0, 1, n), rng.uniform(0, 5, (n, 2)), a @ a.transpose(0, 2, 1) + 0.1 * np.eye(2))
        fast, ref = _both(monkeypatch, lambda: reduce_mixture(mix, 0.05, 4.0, 10))
        assert len(fast) == len(ref) <= 10
        np.testing.assert_allclose(fast.weights, ref.weights, rtol=1e-12)
        np.testing.assert_allclose(fast.means, ref.means, rtol=0, atol=1e-12)
        np.testing.assert_allclose(fast.covs, ref.covs, rtol=0, atol=1e-12)
