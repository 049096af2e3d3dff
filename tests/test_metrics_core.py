import numpy as np
import pytest

from radiomap.metrics import chamfer_distance, heading_error, mae, nearest_distances, position_errors, rmse, submeter_rate


def test_position_metrics_closed_form():
    est = np.array([[0.0, 0.0], [3.0, 4.0], [np.nan, np.nan]])
    true = np.zeros((3, 2))
    e = position_errors(est, true)
    np.testing.assert_allclose(e[:2], [0.0, 5.0])
    assert np.isnan(e[2])
    assert rmse(e) == pytest.approx(np.sqrt(12.5))
    assert mae(e) == pytest.approx(2.5)
    assert submeter_rate(e) == pytest.approx(1 / 3)  # missing counts as failure
    assert submeter_rate(e, count_missing=False) == pytest.approx(0.5)
    assert np.isnan(rmse([]))
    with pytest.raises(ValueError, match="same shape"):
        position_errors(est, np.zeros((2, 2)))


def test_heading_error_wraps():
    np.testing.assert_allclose(heading_error(np.array([3.1]), np.array([-3.1])), [6.2 - 2 * np.pi])


def test_chamfer_against_brute_force():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(50, 3))
    b = rng.normal(size=(70, 3)) + 0.3
    d = np.linalg.norm(a[:, None] - b[None], axis=2)
    ref = 0.5 * (d.min(1).mean() + d.min(0).mean())
    assert chamfer_distance(a, b) == pytest.approx(ref, rel=1e-9)
    np.testing.assert_allclose(nearest_distances(a, b), d.min(1), rtol=1e-9)
    assert chamfer_distance(a, a) == 0.0
    # 2D input is lifted to z = 0
    assert chamfer_distance(a[:, :2], b[:, :2]) == pytest.approx(
        0.5 * (np.linalg.norm(a[:, None, :2] - b[None, :, :2], axis=2).min(1).mean()
               + np.linalg.norm(a[:, None, :2] - b[None, :, :2], axis=2).min(0).mean()), rel=1e-9)


def test_chamfer_bad_input():
    with pytest.raises(ValueError, match="non-empty"):
        chamfer_distance(np.zeros((0, 3)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match=r"must be \(N, 2\) or \(N, 3\); got \(3,\)"):
        chamfer_distance(np.zeros(3), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="finite"):
        chamfer_distance(np.array([[np.nan, 0, 0]]), np.zeros((2, 3)))
