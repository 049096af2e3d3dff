"""Snapshot + NN + GM-PHD pipeline and the `radiomap slam` command on small synthetic data."""
import json

import numpy as np
import pytest

from radiomap.bounds.bistatic import bistatic_model
from radiomap.datasets import SlamMeasurements, save_measurements
from radiomap.slam import GMPHDConfig, NNFilterConfig, SnapshotFilterConfig, SnapshotFilterSLAM

GRID = -np.pi + 2 * np.pi * np.arange(360) / 360
BS = np.array([0.0, 0.0, 0.3])
SCATTERERS = np.array([[3.0, 4.0], [9.0, 3.0], [10.0, -7.0], [2.0, -8.0], [-3.0, -3.0]])


def _synthetic(k=6, noise=0.0, seed=0):
    rng = np.random.default_rng(seed)
    ue = np.column_stack([np.linspace(4, 6.5, k), np.full(k, -4.0), GRID[200 + np.arange(k)], 5.0 + 0.3 * np.arange(k)])
    step, z = [], []
    for i in range(k):
        g = bistatic_model(BS, ue[i], SCATTERERS)[0]
        g = g + rng.normal(0, noise, g.shape) * [0.3, 0.01, 0.01]
        g[:, 1:] = np.mod(g[:, 1:] + np.pi, 2 * np.pi) - np.pi
        z.append(g)
        step.append(np.full(len(g), i))
    z = np.concatenate(z)
    return SlamMeasurements(np.tile(BS, (k, 1)), np.concatenate(step), z[:, 0], z[:, 1], z[:, 2],
                            np.full(len(z), -45.0), ue_state=ue)


def test_pipeline_noise_free_exact():
    m = _synthetic()
    # per-measurement landmark covariances: the paper's average over the step's landmarks lets distinct
    # landmarks with metre-scale FIM covariances cross-update each other (see the GM-PHD docs)
    cfg = SnapshotFilterConfig(nn=NNFilterConfig.random_walk(), phd=GMPHDConfig(average_covariance=False))
    run = SnapshotFilterSLAM(cfg)(m)
    np.testing.assert_allclose(run.snapshot_state, m.ue_state, atol=1e-6)
    assert np.all(run.association == 0)
    # the filter is a Kalman filter on those measurements with the FIM covariances (eqs. 10-15, H = F = I)
    mean, cov = run.hypotheses[0][0].state, run.hypotheses[0][0].r_ue
    q = NNFilterConfig.random_walk().q
    for k in range(1, m.n_steps):
        h = run.hypotheses[k][0]
        p = cov + q
        gain = p @ np.linalg.inv(p + h.r_ue)
        mean, cov = mean + gain @ (h.state - mean), p - gain @ (p + h.r_ue) @ gain.T
        np.testing.assert_allclose(run.filter_state[k], mean, atol=1e-9)
    assert np.abs(run.filter_state - m.ue_state)[:, :2].max() < 0.5
    # the map holds the scatterers
    est = run.map_estimates[-1]
    d = np.linalg.norm(SCATTERERS[:, None] - est[None], axis=2).min(axis=1)
    assert np.all(d < 1e-3)
    with pytest.raises(ValueError, match="needs controls"):
        SnapshotFilterSLAM(SnapshotFilterConfig())(m)


def test_slam_cli(tmp_path, capsys):
    from radiomap.cli import main

    m = _synthetic(noise=1.0)
    save_measurements(tmp_path / "in.npz", m)
    assert main(["slam", str(tmp_path / "in.npz"), "-o", str(tmp_path / "out"), "--no-progress"]) == 0
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert s["n_steps"] == 6 and s["filter_position_rmse_m"] < 1.0
    traj = np.loadtxt(tmp_path / "out" / "trajectory.csv", delimiter=",", skiprows=1)
    assert traj.shape == (6, 12)
    assert (tmp_path / "out" / "map.png").stat().st_size > 1000
    # bad input: clean error, exit code 2
    (tmp_path / "bad.csv").write_text("step,range_m,aod_rad,aoa_rad,power_db\n0,5,0.1,0.2,-40\n")
    assert main(["slam", str(tmp_path / "bad.csv"), "-o", str(tmp_path / "o2")]) == 2
    assert "missing BS pose" in capsys.readouterr().err
    assert not (tmp_path / "o2").exists()
