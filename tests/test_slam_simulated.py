"""Simulated counterpart: traced indoor hall -> SLAM measurements consistent with the bistatic model."""
import numpy as np

from radiomap.bounds.bistatic import bistatic_model, los_model


def test_simulated_measurements_match_geometry():
    from radiomap import trace
    from radiomap.datasets import simulate_measurements
    from radiomap.pipelines.snapshot_filter import build_indoor_scene

    scene, segs = build_indoor_scene()
    paths = trace(scene, max_order=2)
    m = simulate_measurements(paths, np.random.default_rng(0), range_std_m=0.0, angle_std_deg=0.0, clutter_rate=0.0)
    assert m.n_steps == len(scene.ue_positions)
    assert m.is_single_bounce.sum() > 3 * m.n_steps  # several landmarks per step
    assert 0 < m.is_los.sum() < m.n_steps            # LoS and NLoS positions
    for k in (0, m.n_steps // 2, m.n_steps - 1):
        i = m.indices(k)
        z = np.column_stack([m.range_m[i], m.aod_rad[i], m.aoa_rad[i]])
        sb = m.is_single_bounce[i]
        g = bistatic_model(m.bs_pose[k], m.ue_state[k], m.incidence_points[i][sb])[0]
        g[:, 1:] = np.mod(g[:, 1:] + np.pi, 2 * np.pi) - np.pi
        np.testing.assert_allclose(z[sb], g, atol=1e-6)
        if m.is_los[i].any():
            g0 = los_model(m.bs_pose[k], m.ue_state[k])[0]
            g0[1:] = np.mod(g0[1:] + np.pi, 2 * np.pi) - np.pi
            np.testing.assert_allclose(z[m.is_los[i]][0], g0, atol=1e-6)
        # LoS and double-bounce paths (outliers for the single-bounce model) carry no incidence point
        assert np.all(np.isnan(m.incidence_points[i][~sb]))
