"""Datasets for the learned range network, the CLEAN baseline, and the cov / compressed input features."""
from __future__ import annotations

import numpy as np
import pytest

from radiomap.learning import (LearnDataConfig, LearnDataset, concatenate_datasets, generate_dataset, labels_from_paths,
                               sample_ue_poses)
from radiomap.pipelines.radio_point_cloud import load_scene, randomised_scene, training_dataset, variant_scene


@pytest.fixture(scope="module")
def scene():
    return load_scene("two_buildings")


@pytest.fixture(scope="module")
def small(scene):
    return generate_dataset(scene, LearnDataConfig(n_examples=24, chunk_size=12, workers=1, seed=4), progress=False)


def test_poses_exclude_the_evaluation_strip():
    cfg = LearnDataConfig(n_examples=2000)
    pos, head = sample_ue_poses(cfg, np.random.default_rng(0))
    assert pos.shape == (2000, 3) and head.shape == (2000,)
    assert np.all(np.abs(pos[:, 0]) >= 2.0)
    assert pos[:, 0].min() >= -40 and pos[:, 0].max() <= 35 and pos[:, 1].min() >= 5 and pos[:, 1].max() <= 95
    dev = np.degrees(np.abs(np.abs(head) - np.pi / 2))
    assert dev.max() <= 15.0 + 1e-9
    pos2, _ = sample_ue_poses(cfg, np.random.default_rng(0))
    np.testing.assert_array_equal(pos, pos2)


def test_labels_are_consistent_with_geometry(small):
    ds = small
    assert ds.cir.shape == (24, 400, 4) and ds.cir.dtype == np.complex64
    assert np.all(ds.bs_mask.sum(1) == 1)                     # open street: the LoS always exists
    d = ds.bs_position - ds.ue_positions
    np.testing.assert_allclose(ds.bs_range_m[ds.bs_mask], np.linalg.norm(d, axis=1), rtol=1e-6)
    az_ue = np.arctan2(d[:, 1], d[:, 0]) - ds.headings_rad    # BS azimuth in the UE frame
    b = np.round(az_ue / np.radians(10)).astype(int) % 36
    np.testing.assert_array_equal(np.nonzero(ds.bs_mask)[1], b)
    r = np.linalg.norm(ds.rp_points - ds.ue_positions[:, None], axis=-1)
    np.testing.assert_allclose(ds.rp_range_m[ds.rp_mask], r[ds.rp_mask], rtol=1e-5)
    assert np.all(np.isnan(ds.rp_points[~ds.rp_mask]))
    assert np.all(ds.rp_range_m[~ds.rp_mask] == 0)
    # RPs lie on the walls (x = -45 or x = 40) and exactly on the UE-frame 10-degree grid
    x = ds.rp_points[ds.rp_mask][:, 0]
    assert np.all(np.isclose(x, -45, atol=1e-6) | np.isclose(x, 40, atol=1e-6))
    v = ds.rp_points - ds.ue_positions[:, None]
    ang = np.arctan2(v[..., 1], v[..., 0]) - ds.headings_rad[:, None]
    k = np.nonzero(ds.rp_mask)
    np.testing.assert_allclose(np.angle(np.exp(1j * (ang[k] - np.radians(10) * k[1]))), 0, atol=1e-6)


def test_same_seed_same_bytes_any_worker_count(scene, small, tmp_path):
    again = generate_dataset(scene, LearnDataConfig(n_examples=24, chunk_size=12, workers=2, seed=4), progress=False)
    np.testing.assert_array_equal(small.cir, again.cir)
    other = generate_dataset(scene, LearnDataConfig(n_examples=24, chunk_size=12, workers=1, seed=5), progress=False)
    assert not np.array_equal(small.ue_positions, other.ue_positions)
    small.save(tmp_path / "d.npz")
    back = LearnDataset.load(tmp_path / "d.npz")
    for k, v in small.arrays().items():
        np.testing.assert_array_equal(getattr(back, k), v)
    assert back.config == small.config


def test_bad_dataset_inputs(scene, tmp_path):
    with pytest.raises(ValueError, match="n_examples must be >= 1"):
        generate_dataset(scene, LearnDataConfig(n_examples=0), progress=False)
    with pytest.raises(ValueError, match="sampling"):
        LearnDataConfig(sampling="grid")
    with pytest.raises(ValueError, match="excluded strip"):
        LearnDataConfig(x_range_m=(-1.0, 1.0))
    np.savez(tmp_path / "x.npz", a=np.zeros(2))
    with pytest.raises(ValueError, match="learn_dataset"):
        LearnDataset.load(tmp_path / "x.npz")


def test_trajectory_set_and_variants(scene):
    ev = generate_dataset(scene, LearnDataConfig(sampling="trajectory", workers=1), progress=False)
    assert len(ev) == 40
    np.testing.assert_allclose(ev.ue_positions[[0, -1], :2], [[0, 50], [0, 10]])
    assert np.all(np.nonzero(ev.bs_mask)[1] == 18)           # heading -y: the BS is behind (180 degrees)
    for kind in ("curved", "moved"):
        sc = variant_scene(scene, kind)
        d = generate_dataset(sc, LearnDataConfig(sampling="trajectory", workers=1), progress=False)
        assert d.rp_mask.sum() > 200


def test_randomised_scenes_and_the_mixed_training_set(scene, small):
    a = [randomised_scene(scene, np.random.default_rng([0, 14])) for _ in range(2)]
    rng = np.random.default_rng([0, 14])
    many = [randomised_scene(scene, rng) for _ in range(16)]
    np.testing.assert_array_equal(a[0][0].objects[0].mesh.vertices, a[1][0].objects[0].mesh.vertices)  # seeded
    assert a[0][1] == a[1][1]
    n_cyl = 0
    for sc, (lo, hi) in many:
        assert [o.name for o in sc.objects] == ["building1", "building2"]
        x1 = sc.objects[0].mesh.vertices[:, 0].max()          # building 1's face, building 2's face
        x2 = sc.objects[1].mesh.vertices[:, 0].min()
        assert -56 - 1e-6 <= x1 <= -38 + 0.2 and 32 - 0.2 <= x2 <= 52 + 1e-6
        assert lo >= max(-40.0, x1 + 3.0 - 0.2) and hi <= min(35.0, x2 - 3.0 + 0.2) and lo < hi
        n_cyl += sum(len(o.mesh.vertices) > 8 for o in sc.objects)
        np.testing.assert_array_equal(sc.base_stations[0].position, scene.base_stations[0].position)
    assert 0 < n_cyl < 32                                     # both walls and cylinders occur
    cfg = LearnDataConfig(n_examples=40, chunk_size=20, workers=1, seed=3)
    ds = training_dataset(scene, cfg, "randomised", n_scenes=4, progress=False)
    assert len(ds) == 40 and ds.config.n_examples == 40
    base = generate_dataset(scene, LearnDataConfig(n_examples=20, chunk_size=20, workers=1, seed=3), progress=False)
    np.testing.assert_array_equal(ds.cir[:20], base.cir)      # the first half is the scene itself, same seed
    assert ds.rp_mask[20:].sum() > 0 and np.isfinite(ds.rp_points[ds.rp_mask]).all()
    with pytest.raises(ValueError, match="train geometry"):
        training_dataset(scene, cfg, "city", progress=False)
    with pytest.raises(ValueError, match="at least 5"):
        training_dataset(scene, LearnDataConfig(n_examples=6, workers=1), "randomised", n_scenes=4, progress=False)


def test_concatenate_datasets(small):
    both = concatenate_datasets([small, small.subset(slice(0, 5))])
    assert len(both) == 29 and both.config.n_examples == 29
    np.testing.assert_array_equal(both.rp_range_m[24:], small.rp_range_m[:5])
    other = small.subset(slice(0, 3))
    other.bs_position = small.bs_position + 1.0
    with pytest.raises(ValueError, match="bs_position"):
        concatenate_datasets([small, other])
    with pytest.raises(ValueError, match="at least one"):
        concatenate_datasets([])


def test_labels_from_empty_paths():
    from radiomap.tracing.paths import Paths

    lab = labels_from_paths(Paths(), 3, 0, 36)
    assert lab["bs_mask"].shape == (3, 36) and not lab["bs_mask"].any() and not lab["rp_mask"].any()


def test_clean_baseline_on_noise_free_trajectory(scene):
    from radiomap.learning import CleanEstimator
    from radiomap.positioning.alignment import align_known_heading

    ev = generate_dataset(scene, LearnDataConfig(sampling="trajectory", workers=1, snr_db=60.0), progress=False)
    sub = ev.subset(slice(0, 40, 8))
    est = CleanEstimator(ev.config.ue_array)(sub.cir)
    al = align_known_heading(est, sub.bs_position, sub.headings_rad)
    assert np.max(np.linalg.norm(al.ue_positions - sub.ue_positions, axis=1)) < 0.1
    hit = est.rp_valid & sub.rp_mask
    assert hit.sum() >= 10
    assert np.median(np.abs(est.rp_range_m[hit] - sub.rp_range_m[hit])) < 3.0  # overlapping pulses bias CLEAN
    with pytest.raises(ValueError, match="CIRs must be"):
        CleanEstimator(ev.config.ue_array)(sub.cir[:, :, :2])


def test_cov_features_ignore_the_common_phase():
    from radiomap.learning import LearnModelConfig, cir_features

    cfg = LearnModelConfig(n_samples=8, input_mode="cov", input_gamma=0.5, patch=2, d_model=8, n_heads=2)
    rng = np.random.default_rng(0)
    c = rng.standard_normal((2, 8, 4)) + 1j * rng.standard_normal((2, 8, 4))
    x = cir_features(c, cfg)
    assert x.shape == (2, 4, 32)
    np.testing.assert_allclose(cir_features(c * np.exp(0.7j), cfg), x, atol=1e-6)
    # gamma = 0.5 on a sample of relative magnitude 0.01 gives power 0.01 (not 1e-4)
    one = np.zeros((1, 8, 4), complex)
    one[0, 0, 0], one[0, 2, 0] = 1.0, 0.01
    f = cir_features(one, cfg)
    assert f[0, 1, 0] == pytest.approx(0.01, rel=1e-5)


def test_oracle_ranges_give_exact_map_and_paper_first_step_chamfer(scene):
    """With the true ranges the pipeline is exact (UE error 0, final Chamfer 0); the map after step 1
    against all 40 steps' RPs is about 1.3 m, the paper's starting value."""
    from radiomap.learning import RangeEstimates, evaluate_sequence

    ev = generate_dataset(scene, LearnDataConfig(sampling="trajectory", workers=1), progress=False)
    est = RangeEstimates.from_ranges(ev.bs_range_m, ev.rp_range_m, 1.0)
    r = evaluate_sequence(est, ev, with_icp=True)
    assert r["ue_rmse_m"] < 1e-4
    assert r["chamfer_final_m"] < 1e-4
    assert 1.1 < r["chamfer_first_m"] < 1.6
    assert np.all(np.diff(r["chamfer_m"]) <= 1e-9) or r["chamfer_m"][-1] < r["chamfer_m"][0]
    assert r["icp"]["heading_rmse_deg"] < 1.0
