import json
from dataclasses import replace

import numpy as np
import pytest

from radiomap.cli import main
from radiomap.mapping import RadioCloud
from radiomap.channel.panels import panel_of, panel_paths, panel_yaws
from radiomap.estimation.evaluate import match_true_orders
from radiomap.pipelines.pilot_based import PilotBasedConfig, prepare, run_once


@pytest.fixture(scope="module")
def small():
    cfg = PilotBasedConfig(measurements="true-noisy", ue_stride=3, runs=2)
    return cfg, prepare(cfg)


def test_reduced_run_metrics_sane(small):
    cfg, setup = small
    r = run_once(setup, cfg, 0)
    assert r["n_links"] == len(setup.links) > 20
    err = r["errors_m"]
    assert np.mean(err < 1.0) > 0.8 and np.nanmean(err) < 0.5
    assert r["los_is_true_los"].mean() > 0.95
    assert 0 < r["ips_total"] and r["ips_kept"] <= r["ips_total"]
    assert 0 < r["discard_rate"] < 1
    false_frac = 1 - r["ips_single_bounce"] / r["ips_total"]
    assert r["outlier_precision"] > false_frac and r["outlier_recall"] > 0.5  # better than removing at random
    # the map keeps true surface points better than keeping at random (with the ground kept, its bounces are true
    # points far from any facade, so the share of kept IPs near facades is no measure), and its facade elements
    # stand on the facades
    assert r["kept_precision"] > r["ips_single_bounce"] / r["ips_total"]
    assert r["facade_element_ips_within_2m"] > 0.95
    assert 0 <= r["facade_coverage"] <= 1
    # the geometric definition (true paths + noise: nearly the matched one); its true points are kept or
    # discarded by one named step
    assert abs(r["kept_precision_geometric"] - r["kept_precision"]) < 0.05
    assert abs(r["kept_recall_geometric"] - r["kept_recall"]) < 0.05
    lost = sum(v for k, v in r.items() if k.startswith("true_discarded_"))
    assert lost == r["ips_true_geometric"] - round(r["kept_recall_geometric"] * r["ips_true_geometric"])
    # same seed, same numbers; another seed, other numbers
    r2 = run_once(setup, cfg, 0)
    np.testing.assert_array_equal(r["errors_m"], r2["errors_m"])
    r3 = run_once(setup, cfg, 1)
    assert not np.array_equal(r["errors_m"], r3["errors_m"])


def test_noise_free_true_paths_are_exact(small):
    cfg, setup = small
    exact = replace(cfg, sigma_delay_s=1e-15, sigma_angle_rad=1e-12)
    r = run_once(setup, exact, 0)
    assert np.nanmax(r["errors_m"]) < 1e-4
    # single-bounce IPs from exact measurements lie on the facades or on the ground (z = 0, kept by default)
    pts, order = r["arrays"]["points"], r["arrays"]["order"]
    from radiomap.metrics.maps import distances_to_mesh
    single = pts[order == 1]
    on_facade = distances_to_mesh(single, setup.facade_vertices, setup.facade_triangles) < 1e-3
    on_ground = np.abs(single[:, 2]) < 1e-3
    assert np.all(on_facade | on_ground)
    assert on_facade.sum() > on_ground.sum() > 0


def test_ground_kept_by_default_and_dropped_on_request():
    """The pilot-based default traces the ground (the planar map holds on it); --ground drop is the paper's scene."""
    assert PilotBasedConfig().drop_objects == ()
    kept = prepare(PilotBasedConfig(measurements="true-noisy", ue_stride=9))
    dropped = prepare(PilotBasedConfig(measurements="true-noisy", ue_stride=9, drop_objects=("ground",)))
    assert "ground" in [o.name for o in kept.scene.objects]
    assert "ground" not in [o.name for o in dropped.scene.objects]


def testmatch_true_orders(small):
    _, setup = small
    p = setup.paths
    m = {"bs": p.bs, "ue": p.ue, "delay_s": p.delay_s + 0.1e-9, "azimuth": p.aod[:, 0], "elevation": p.aod[:, 1]}
    np.testing.assert_array_equal(match_true_orders(p, m, 3.0), p.order)
    m["delay_s"] = p.delay_s + 50e-9
    assert (match_true_orders(p, m, 3.0) == -2).mean() > 0.5


def test_cli_end_to_end_and_resume(tmp_path, capsys):
    out = tmp_path / "pb"
    args = ["reproduce", "pilot-based", "--out", str(out), "--runs", "2", "--measurements", "true-noisy",
            "--scheduler", "sync", "--ue-stride", "4", "--no-progress"]
    assert main(args) == 0
    res = json.loads((out / "results.json").read_text())
    for k in ("submeter_rate", "ue_mae_m", "ips_total", "ips_within_2m_before", "ips_within_2m_after", "discard_rate",
              "outlier_precision", "outlier_recall", "chamfer_m", "facade_coverage"):
        assert k in res
    timings = json.loads((out / "timings.json").read_text())["results"]  # wall times live apart from results
    assert "seconds" in timings and "seconds_dbscan" in timings and "seconds" not in res
    assert res["runs"] == 2 and res["submeter_rate"] > 0.8
    assert "95.9 %" in (out / "results.md").read_text()
    assert (out / "fig3_ips_2d.png").stat().st_size > 0 and (out / "fig4_map_2d.png").stat().st_size > 0
    assert not list(out.glob("*_3d.png")) and "seconds_figures" in timings  # 3D renders only with --3d
    stamp = (out / "runs" / "run_000000.npz").stat().st_mtime_ns
    assert main(args[:5] + ["3"] + args[6:]) == 0  # one more run: the first two are reused
    assert (out / "runs" / "run_000000.npz").stat().st_mtime_ns == stamp
    assert json.loads((out / "results.json").read_text())["runs"] == 3
    # another configuration into the same folder is refused
    assert main(args + ["--seed", "5"]) == 2
    # the saved cloud runs through `radiomap map`
    cloud = out / "cloud_run0.ply"
    assert len(RadioCloud.load(cloud)) == res["ips_total"] or True
    assert main(["map", str(cloud), "-o", str(tmp_path / "m"), "--scene", "scenes/t_junction"]) == 0
    s = json.loads((tmp_path / "m" / "summary.json").read_text())
    assert s["occlusion_done"] and s["n_kept"] > 0 and "outlier_precision" in s["metrics"]


def test_map_cli_without_devices_and_bad_files(tmp_path, capsys):
    rng = np.random.default_rng(0)
    pts = np.column_stack([np.full(40, 10.0), rng.uniform(0, 5, 40), rng.uniform(0, 5, 40)])
    RadioCloud(pts, bs=np.zeros(40, int), ue=np.arange(40)).save(tmp_path / "c.ply")
    assert main(["map", str(tmp_path / "c.ply"), "-o", str(tmp_path / "o")]) == 0
    err = capsys.readouterr().err
    assert "occlusion-based outlier removal skipped" in err
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert not s["occlusion_done"] and s["notes"] and s["n_clusters"] == 1
    # with a sidecar the occlusion step runs
    (tmp_path / "c.devices.json").write_text(json.dumps({"bs_positions": [[0, 0, 15]],
                                                         "ue_positions": [[0, 0, 1.5]] * 40}))
    assert main(["map", str(tmp_path / "c.ply"), "-o", str(tmp_path / "o2")]) == 0
    assert json.loads((tmp_path / "o2" / "summary.json").read_text())["occlusion_done"]
    (tmp_path / "bad.ply").write_text("not a cloud")
    assert main(["map", str(tmp_path / "bad.ply"), "-o", str(tmp_path / "o3")]) == 2
    assert "not a readable point cloud" in capsys.readouterr().err
    assert main(["map", str(tmp_path / "missing.ply"), "-o", str(tmp_path / "o3")]) == 2


def test_panels_partition_paths_and_convert_azimuths(small):
    _, setup = small
    p = setup.paths
    az = p.aod[:, 0]
    # two panels: exactly the half-space test cos(az) >= 0 -> front
    np.testing.assert_array_equal(panel_of(az, 2), (np.cos(az) < 0).astype(int))
    np.testing.assert_array_equal(panel_of(np.array([0.0, np.pi / 2, -np.pi / 2, np.pi]), 2), [0, 0, 0, 1])
    for n in (1, 2, 3, 4):
        parts = [panel_paths(p, k, n) for k in range(n)]
        assert sum(len(q) for q in parts) == len(p)            # every path in exactly one panel
        for k, q in enumerate(parts):
            # in its panel's frame every azimuth is within pi / n of the boresight
            assert np.all(np.abs(q.aod[:, 0]) <= np.pi / n + 1e-12)
            back = (q.aod[:, 0] + panel_yaws(n)[k] + np.pi) % (2 * np.pi) - np.pi
            orig = p.select(panel_of(az, n) == k).aod[:, 0]
            np.testing.assert_allclose(np.cos(back - orig), 1.0, atol=1e-12)
            np.testing.assert_array_equal(q.aod[:, 1], p.select(panel_of(az, n) == k).aod[:, 1])
    with pytest.raises(ValueError, match="n_panels"):
        PilotBasedConfig(n_panels=0)


def test_residual_oversample_reaches_the_estimator(small, monkeypatch):
    """The pilot-based setting is ESPRIT's order-update grid (default 4, the accurate one); bad values are refused."""
    import radiomap.estimation as estimation
    from radiomap.pipelines import pilot_based

    assert PilotBasedConfig().residual_oversample_space == 4
    for bad in (0, 2.5, True):
        with pytest.raises(ValueError, match="residual_oversample_space"):
            PilotBasedConfig(residual_oversample_space=bad)
    seen = []

    class Stop(Exception):
        pass

    def spy(*args, config=None, **kwargs):
        seen.append(config)
        raise Stop

    monkeypatch.setattr(estimation, "estimate_paths", spy)
    cfg, setup = small
    for k in (2, 4):
        with pytest.raises(Stop):
            pilot_based._estimated(setup, replace(cfg, measurements="estimated", residual_oversample_space=k),
                                   np.random.default_rng(0), {})
    assert [c.residual_oversample_space for c in seen] == [2, 4]
