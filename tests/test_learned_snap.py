"""Excess-length and path-length RP targets, the joint CIR snap of RP ranges, per-example Chamfer and the SNR cut."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from radiomap.channel.arrays import array_from_dict
from radiomap.learning import (LearnModelConfig, RangeEstimates, SnapConfig, SnapResult, choose_snr_cut, direction_grid,
                               excess_labels, excess_to_range, per_example_chamfer, snap_rp_ranges)
from radiomap.learning.model import path_labels, path_to_range, rp_labels, to_rp_range
from radiomap.learning.training import _targets
from radiomap.tracing.paths import SPEED_OF_LIGHT

M = 36
TH = direction_grid(M)
ARRAY = {"kind": "ue2x2", "spacing_wl": 0.25}


def _geometry():
    """UE at the origin (heading 0), BS at 60 m in bin 5 (50 deg), RPs in bins 14, 20, 27, 33."""
    bs = 60.0 * np.array([np.cos(TH[5]), np.sin(TH[5]), 0.0])
    bins = np.array([14, 20, 27, 33])
    r = np.array([25.0, 41.0, 33.0, 18.0])
    pts = np.full((1, M, 3), np.nan)
    pts[0, bins, 0] = r * np.cos(TH[bins])
    pts[0, bins, 1] = r * np.sin(TH[bins])
    pts[0, bins, 2] = 0.0
    return bs, bins, r, pts


def test_excess_labels_and_range_round_trip():
    bs, bins, r, pts = _geometry()
    ex = excess_labels({"rp_points": pts, "ue_positions": np.zeros((1, 3)), "bs_position": bs})
    p = pts[0, bins, :2]
    naive = np.linalg.norm(p, axis=1) + np.linalg.norm(bs[:2] - p, axis=1) - 60.0
    np.testing.assert_allclose(ex[0, bins], naive, rtol=1e-6)
    assert np.all(ex[0, np.setdiff1d(np.arange(M), bins)] == 0)
    bs_r = np.zeros((1, M))
    bs_r[0, 5] = 60.0
    back = excess_to_range(bs_r, bs_r > 0, ex, TH)
    np.testing.assert_allclose(back[0, bins], r, atol=1e-4)
    # an RP straight behind the UE (away from the BS): excess = 2 r
    assert excess_to_range(bs_r, bs_r > 0, np.full((1, M), 10.0), TH)[0, 23] == pytest.approx(5.0)
    with pytest.raises(ValueError, match="needs the dataset geometry"):
        excess_labels({"rp_points": pts})
    with pytest.raises(ValueError, match="must be"):
        excess_to_range(bs_r, bs_r > 0, ex[:, :5], TH)


def test_path_labels_and_range_round_trip():
    bs, bins, r, pts = _geometry()
    data = {"rp_points": pts, "ue_positions": np.zeros((1, 3)), "bs_position": bs}
    L = path_labels(data)
    p = pts[0, bins, :2]
    np.testing.assert_allclose(L[0, bins], np.linalg.norm(p, axis=1) + np.linalg.norm(bs[:2] - p, axis=1), rtol=1e-6)
    assert np.all(L[0, np.setdiff1d(np.arange(M), bins)] == 0)
    np.testing.assert_allclose(L - excess_labels(data), np.where(L > 0, 60.0, 0.0), atol=1e-4)   # path = excess + |b - u|
    bs_r = np.zeros((1, M))
    bs_r[0, 5] = 60.0
    np.testing.assert_allclose(path_to_range(bs_r, bs_r > 0, L, TH)[0, bins], r, atol=1e-4)
    # an RP in bin 23, straight away from the BS (bin 5): L = 60 + 2 r
    assert path_to_range(bs_r, bs_r > 0, np.full((1, M), 70.0), TH)[0, 23] == pytest.approx(5.0)
    # undetected bins (0) stay 0; the range target passes through
    out = to_rp_range(bs_r, bs_r > 0, L, TH, "path")
    assert np.all(out[0, np.setdiff1d(np.arange(M), bins)] == 0)
    np.testing.assert_allclose(out[0, bins], r, atol=1e-4)
    np.testing.assert_array_equal(to_rp_range(bs_r, bs_r > 0, L, TH, "range"), L)
    np.testing.assert_array_equal(rp_labels(data | {"rp_range_m": L}, "path"), L)
    with pytest.raises(ValueError, match="must be the same"):
        path_to_range(bs_r, bs_r > 0, L[:, :5], TH)


def test_path_target_with_bins_head_and_training_targets():
    cfg = LearnModelConfig.preset("cpu-path")
    assert cfg.rp_target == "path" and cfg.head == "bins"
    assert cfg.n_range_bins == 2 * LearnModelConfig.preset("cpu-mix").n_range_bins   # bins over 2 max_range_m
    bs, bins, r, pts = _geometry()
    data = {"rp_points": pts, "ue_positions": np.zeros((1, 3)), "bs_position": bs, "rp_range_m": np.zeros((1, M)),
            "bs_range_m": np.where(np.arange(M) == 5, 60.0, 0.0)[None], "bs_mask": (np.arange(M) == 5)[None],
            "rp_mask": np.isin(np.arange(M), bins)[None]}
    target, mask = _targets(data, cfg)
    np.testing.assert_allclose(target[0, 1, bins], path_labels(data)[0, bins], rtol=1e-6)
    assert target[0, 0, 5] == pytest.approx(60.0) and mask[0, 1].sum() == len(bins)


def _cir(bins, r, bs, noise=0.0, z=300, seed=0):
    rng = np.random.default_rng(seed)
    arr = array_from_dict(ARRAY)
    fs, bw = 245.76e6, 100e6
    t = np.arange(z) / fs
    b = bs[:2]
    u = np.stack([np.cos(TH[bins]), np.sin(TH[bins])], 1)
    length = np.concatenate([[np.linalg.norm(b)], r + np.linalg.norm(b - r[:, None] * u, axis=1)])
    az = np.concatenate([[np.arctan2(b[1], b[0])], TH[bins]])
    amp = np.concatenate([[1.0], 0.2 * np.exp(2j * np.pi * rng.random(len(bins)))])
    a = arr.steering(az, np.zeros_like(az))                                # (P, A)
    s = np.sinc(bw * (t[None] - length[:, None] / SPEED_OF_LIGHT))       # (P, Z)
    h = np.einsum("p,pz,pa->za", amp, s, a)
    h = h + noise * (rng.standard_normal(h.shape) + 1j * rng.standard_normal(h.shape)) / np.sqrt(2)
    return h[None]


def test_snap_recovers_rp_ranges_from_perturbed_network_output():
    bs, bins, r, _ = _geometry()
    cir = _cir(bins, r, bs, noise=1e-3)
    bs_r = np.zeros((1, M))
    bs_r[0, 5] = 62.5                                           # network's BS range 2.5 m off
    rp_r = np.zeros((1, M))
    rp_r[0, bins] = r + np.array([2.0, -1.5, 1.2, -2.4])        # network's RP ranges off by up to 2.4 m
    rp_r[0, 2] = 30.0                                           # a false alarm (no RP in bin 2)
    est = RangeEstimates.from_ranges(bs_r, rp_r, 1.0)
    out = snap_rp_ranges(est, cir, ARRAY, SnapConfig(rp_window_m=3.0, range_step_m=0.02, min_snr_db=-np.inf))
    assert isinstance(out, SnapResult)
    np.testing.assert_allclose(out.estimates.bs_range_m[0, 5], 60.0, atol=0.03)
    np.testing.assert_allclose(out.estimates.rp_range_m[0, bins], r, atol=0.06)
    assert np.all(out.estimates.rp_valid == est.rp_valid)        # -inf cut keeps every detection
    # the false alarm's fitted path is much weaker than the true RPs'
    assert out.rp_snr_db[0, 2] < out.rp_snr_db[0, bins].min() - 10
    assert np.all(np.isneginf(out.rp_snr_db[0, ~est.rp_valid[0]]))
    cut = snap_rp_ranges(est, cir, ARRAY, SnapConfig(rp_window_m=3.0, range_step_m=0.02,
                                                     min_snr_db=float(out.rp_snr_db[0, 2] + 1)))
    assert not cut.estimates.rp_valid[0, 2] and cut.estimates.rp_valid[0, bins].all()
    with pytest.raises(ValueError, match="cirs must be"):
        snap_rp_ranges(est, cir[:, :, :2], ARRAY)


def test_snap_without_detections_or_bs_leaves_ranges():
    est = RangeEstimates.from_ranges(np.zeros((2, M)), np.zeros((2, M)), 1.0)
    est.bs_valid[:] = False
    cir = np.zeros((2, 50, 4), complex)
    out = snap_rp_ranges(est, cir, ARRAY)
    np.testing.assert_array_equal(out.estimates.rp_range_m, 0)
    assert not out.estimates.rp_valid.any()


def test_per_example_chamfer_matches_kdtree_and_cut_choice():
    rng = np.random.default_rng(3)
    true_r = rng.uniform(5, 40, (6, M))
    true_m = rng.random((6, M)) < 0.4
    est_r = true_r + rng.normal(0, 1, (6, M))
    est_v = true_m.copy()
    est_v[:, 0] = True                                           # false alarms in bin 0
    est_r[:, 0] = 80.0
    ch = per_example_chamfer(est_r, est_v, true_r, true_m, TH)
    u = np.stack([np.cos(TH), np.sin(TH)], 1)
    for k in range(6):
        p = est_r[k, est_v[k], None] * u[est_v[k]]
        q = true_r[k, true_m[k], None] * u[true_m[k]]
        ref = 0.5 * (cKDTree(q).query(p)[0].mean() + cKDTree(p).query(q)[0].mean())
        assert ch[k] == pytest.approx(ref, rel=1e-9)
    assert np.isnan(per_example_chamfer(est_r, np.zeros_like(est_v), true_r, true_m, TH)).all()
    # SNR: the false alarms weak, the true bins strong -> the cut between them wins
    snr = np.where(est_v, 20.0, -np.inf)
    snr[:, 0] = 3.0
    snap = SnapResult(RangeEstimates(np.zeros((6, M)), est_r, np.zeros((6, M), bool), est_v, TH, 1.0), snr)
    cut, table = choose_snr_cut(snap, true_r, true_m, np.array([-np.inf, 5.0, 25.0]))
    assert cut == 5.0 and len(table["mean_chamfer_m"]) == 3
    assert table["mean_chamfer_m"][2] > table["mean_chamfer_m"][1]   # removing everything is penalised
