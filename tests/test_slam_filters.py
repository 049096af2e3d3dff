"""Multi-hypothesis detector and nearest-neighbour UE filter."""
import numpy as np
import pytest

from radiomap.slam import (DetectorConfig, MultiHypothesisDetector, NearestNeighbourFilter, NNFilterConfig,
                           local_minima_circular)


def test_local_minima_circular():
    c = np.array([3.0, 1.0, 2.0, 5.0, 0.5, 4.0, np.inf, 2.5])
    assert local_minima_circular(c).tolist() == [1, 4, 7]   # 7 wraps around to 0 (3.0)
    assert local_minima_circular(np.full(5, np.inf)).size == 0
    assert local_minima_circular(np.array([2.0])).tolist() == [0]


class _Res:  # a SnapshotResult stand-in for the detector's threshold logic
    def __init__(self, cost):
        self.theta_cost = np.asarray(cost, float)


def test_detector_threshold():
    det = MultiHypothesisDetector(DetectorConfig(beta=0.1))
    res = _Res([3.0, 1.0, 2.0, 5.0, 1.05, 4.0, 9.0, 2.5])
    assert det.minima(res).tolist() == [1, 4]                # 1.05 <= 1.1 * 1.0; 2.5 is not
    assert det.minima(res, beta=0.0).tolist() == [1]
    assert det.minima(res, beta=np.inf).tolist() == [1, 4, 7]
    with pytest.raises(ValueError, match="beta"):
        DetectorConfig(beta=-1)


def test_nn_filter_kalman_and_association():
    cfg = NNFilterConfig(control=False, process_noise=(1.0, 1.0, 0.01, 0.0), detection_probability=0.9,
                         clutter_intensity=1e-6)
    f = NearestNeighbourFilter(cfg)
    r = np.eye(4) * 0.25
    # initialisation with the lowest-cost measurement
    s0 = f.step([(np.array([0.0, 0.0, 0.0, 1.0]), r, 2.0), (np.array([5.0, 5.0, 0.0, 1.0]), r, 1.0)])
    np.testing.assert_allclose(s0.mean, [5.0, 5.0, 0.0, 1.0])
    assert s0.association == 1
    # next step: the measurement near the prediction wins over the far one, Kalman update by hand
    near, far = np.array([5.5, 5.0, 0.1, 1.0]), np.array([-3.0, 0.0, 2.0, 1.0])
    s1 = f.step([(far, r, 0.5), (near, r, 1.0)])
    assert s1.association == 1
    p = r + cfg.q
    k = p @ np.linalg.inv(p + r)
    np.testing.assert_allclose(s1.mean, np.array([5.0, 5.0, 0.0, 1.0]) + k @ (near - [5.0, 5.0, 0.0, 1.0]))
    np.testing.assert_allclose(s1.cov, p - k @ (p + r) @ k.T)
    np.testing.assert_allclose(s1.weights.sum(), 1.0)
    # only a far measurement: misdetection (prediction kept)
    m_before = s1.mean.copy()
    s2 = f.step([(far, r, 0.1)])
    assert s2.association == -1
    np.testing.assert_allclose(s2.mean, m_before)
    # heading innovation wraps: pi - 0.01 vs -pi + 0.01 are 0.02 apart
    g = NearestNeighbourFilter(NNFilterConfig(control=False, process_noise=(0, 0, 0, 0)))
    g.step([(np.array([0.0, 0.0, np.pi - 0.01, 0.0]), r, 1.0)])
    s = g.step([(np.array([0.0, 0.0, -np.pi + 0.01, 0.0]), r, 1.0)])
    assert s.association == 0 and abs(abs(s.mean[2]) - np.pi) < 0.011


def test_nn_filter_control_and_errors():
    f = NearestNeighbourFilter(NNFilterConfig.random_walk_control())
    r = np.eye(4) * 0.1
    f.step([(np.zeros(4), r, 1.0)], control=np.array([1.0, 0.0]))
    f.predict(np.array([0.5, -0.5]))
    np.testing.assert_allclose(f.mean[:2], [0.5, -0.5])
    np.testing.assert_allclose(np.diag(f.cfg.q)[3], 33 * 0.299792458 ** 2)
    with pytest.raises(ValueError, match="control input"):
        f.predict(None)
    with pytest.raises(ValueError, match="process_noise"):
        NNFilterConfig(process_noise=(1.0, 1.0))
    # no measurement before initialisation: NaN state
    s = NearestNeighbourFilter(NNFilterConfig.random_walk()).step([])
    assert np.all(np.isnan(s.mean)) and s.association == -1


def test_rts_smoother_equals_batch_least_squares():
    from radiomap.slam import rts_smooth

    rng = np.random.default_rng(3)
    k_n = 5
    cfg = NNFilterConfig(control=True, process_noise=(0.2, 0.3, 0.01, 5.0), detection_probability=0.999,
                         clutter_intensity=1e-12)
    q = cfg.q
    u = rng.normal(0, 0.5, (k_n, 2))
    y = rng.normal(0, 0.3, (k_n, 4)) * [1, 1, 0.05, 1] + np.cumsum(np.c_[u, np.zeros((k_n, 2))], axis=0)
    rs = [np.diag(rng.uniform(0.05, 0.5, 4)) for _ in range(k_n)]
    f = NearestNeighbourFilter(cfg)
    steps = [f.step([(y[k], rs[k], 1.0)], control=u[k]) for k in range(k_n)]
    assert all(s.association == 0 for s in steps)
    ms, _ = rts_smooth(steps)
    # batch: min sum |y_k - x_k|^2_{R_k^-1} + sum_{k>0} |x_k - x_{k-1} - u_k|^2_{Q^-1}
    n = 4 * k_n
    a = np.zeros((n, n))
    b = np.zeros(n)
    qi = np.linalg.inv(q)
    for k in range(k_n):
        ri = np.linalg.inv(rs[k])
        a[4 * k:4 * k + 4, 4 * k:4 * k + 4] += ri
        b[4 * k:4 * k + 4] += ri @ y[k]
        if k:
            uk = np.r_[u[k], 0.0, 0.0]
            i, j = slice(4 * k, 4 * k + 4), slice(4 * k - 4, 4 * k)
            a[i, i] += qi
            a[j, j] += qi
            a[i, j] -= qi
            a[j, i] -= qi
            b[i] += qi @ uk
            b[j] -= qi @ uk
    np.testing.assert_allclose(ms, np.linalg.solve(a, b).reshape(k_n, 4), atol=1e-9)
