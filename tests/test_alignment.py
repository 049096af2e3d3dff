"""Alignment to the known BS (eqs. 11-15) and the ICP heading variant, on exact synthetic ranges."""
from __future__ import annotations

import numpy as np
import pytest

from radiomap.learning import RangeEstimates, direction_grid
from radiomap.positioning.alignment import (AlignConfig, align_known_heading, align_unknown_heading, to_world,
                                            ue_centric_bs, ue_centric_points, ue_positions_from_bs, yaw_rotations)


def _synthetic(rng, t=12, m=36):
    """Steps whose BS and RPs lie exactly on grid directions (BS fixed, UE placed from it)."""
    theta = direction_grid(m)
    bs = np.array([3.0, 100.0, 1.5])
    heading = rng.uniform(-np.pi, np.pi, t)
    bs_bin = rng.integers(0, m, t)
    bs_r = rng.uniform(10, 80, t)
    rot = yaw_rotations(heading)
    b_ue = np.stack([bs_r * np.cos(theta[bs_bin]), bs_r * np.sin(theta[bs_bin]), np.zeros(t)], 1)
    ue = bs - np.einsum("nij,nj->ni", rot, b_ue)
    bs_range = np.zeros((t, m))
    bs_range[np.arange(t), bs_bin] = bs_r
    rp_valid = rng.random((t, m)) < 0.5
    rp_range = np.where(rp_valid, rng.uniform(5, 60, (t, m)), 0.0)
    rp_world = ue[:, None, :] + np.einsum("nij,nkj->nki", rot, np.stack(
        [rp_range * np.cos(theta), rp_range * np.sin(theta), np.zeros((t, m))], -1))
    est = RangeEstimates(bs_range, rp_range, bs_range > 0, rp_valid, theta, 0.0)
    return est, bs, heading, ue, rp_world, rp_valid


def test_known_heading_is_exact():
    rng = np.random.default_rng(3)
    est, bs, heading, ue, rp_world, rp_valid = _synthetic(rng)
    al = align_known_heading(est, bs, heading)
    np.testing.assert_allclose(al.ue_positions, ue, atol=1e-9)
    np.testing.assert_allclose(al.rp_points[rp_valid], rp_world[rp_valid], atol=1e-9)
    assert np.all(np.isnan(al.rp_points[~rp_valid]))
    np.testing.assert_array_equal(al.rp_valid, rp_valid)
    np.testing.assert_allclose(al.map_points(), rp_world[rp_valid], atol=1e-9)  # eq. 15 union, in step order
    assert len(al.map_points(1)) == rp_valid[0].sum()


def test_eq11_to_eq14_closed_forms():
    theta = direction_grid(4)  # 0, 90, 180, 270 degrees
    r = np.array([[2.0, 0.0, 0.0, 5.0]])
    v = np.array([[True, False, False, True]])
    p = ue_centric_points(r, v, theta)
    np.testing.assert_allclose(p[0, 0], [2, 0, 0], atol=1e-12)
    np.testing.assert_allclose(p[0, 3], [0, -5, 0], atol=1e-12)
    assert np.isnan(p[0, 1]).all()
    b = ue_centric_bs(np.array([[0, 7.0, 0, 0]]), np.array([[False, True, False, False]]), theta)
    np.testing.assert_allclose(b, [[0, 7, 0]], atol=1e-12)
    # UE heading 90 deg: the BS straight ahead in the UE frame is north of the UE in the world
    rot = yaw_rotations([np.pi / 2])
    np.testing.assert_allclose(ue_positions_from_bs(np.array([0, 100.0, 0]), rot, np.array([[7.0, 0, 0]])),
                               [[0, 93, 0]], atol=1e-12)
    np.testing.assert_allclose(to_world(rot, np.array([[1.0, 2, 0]]), np.array([[[0, 3.0, 0]]])), [[[-2, 2, 0]]],
                               atol=1e-12)


def test_no_bs_direction_gives_nan_position():
    theta = direction_grid(36)
    b = ue_centric_bs(np.zeros((2, 36)), np.zeros((2, 36), bool), theta)
    assert np.isnan(b).all()


def test_bad_shapes_raise():
    theta = direction_grid(36)
    with pytest.raises(ValueError, match="directions"):
        ue_centric_points(np.zeros((2, 35)), np.zeros((2, 35), bool), theta)
    with pytest.raises(ValueError, match="bs_position"):
        ue_positions_from_bs(np.zeros(2), yaw_rotations([0.0]), np.zeros((1, 3)))
    est = RangeEstimates.from_ranges(np.ones((3, 36)), np.ones((3, 36)), 0.5)
    with pytest.raises(ValueError, match="one yaw per step"):
        align_known_heading(est, np.zeros(3), np.zeros(2))
    with pytest.raises(ValueError, match="icp_max_distance_m"):
        AlignConfig(icp_max_distance_m=0.0)


def test_icp_recovers_turning_heading_exactly():
    """UE turns in place by one bin per step (1 degree grid): every observation is exact, ICP from the
    previous heading (1 degree off) must land on the true heading."""
    m, t = 360, 8
    theta = direction_grid(m)
    p = np.array([5.0, 20.0, 1.5])
    rng = np.random.default_rng(0)
    lm_bins = np.sort(rng.choice(m, 40, replace=False))          # landmark bins at heading 0
    lm_r = rng.uniform(8, 30, len(lm_bins))
    bs_bin, bs_r = 100, 60.0
    bs = p + bs_r * np.array([np.cos(theta[bs_bin]), np.sin(theta[bs_bin]), 0.0])
    heading = np.radians(np.arange(t) * 1.0)
    bs_range = np.zeros((t, m))
    rp_range = np.zeros((t, m))
    for k in range(t):  # turning left by k bins shifts every UE-frame direction k bins to the right
        bs_range[k, (bs_bin - k) % m] = bs_r
        rp_range[k, (lm_bins - k) % m] = lm_r
    est = RangeEstimates(bs_range, rp_range, bs_range > 0, rp_range > 0, theta, 0.0)
    al = align_unknown_heading(est, bs, heading[0], AlignConfig(icp_max_distance_m=2.0))
    np.testing.assert_allclose(np.degrees(al.headings_rad), np.degrees(heading), atol=1e-4)
    np.testing.assert_allclose(al.ue_positions, np.repeat(p[None], t, 0), atol=1e-4)
    assert not al.heading_known


def test_icp_without_map_keeps_initial_heading():
    rng = np.random.default_rng(5)
    est, bs, heading, ue, _, _ = _synthetic(rng, t=1)
    al = align_unknown_heading(est, bs, heading[0])
    np.testing.assert_allclose(al.ue_positions, ue, atol=1e-9)
    assert al.headings_rad[0] == heading[0]


def test_cloud_attributes():
    rng = np.random.default_rng(7)
    est, bs, heading, ue, rp_world, rp_valid = _synthetic(rng, t=4)
    cloud = align_known_heading(est, bs, heading).cloud(times_s=np.arange(4.0))
    assert len(cloud) == rp_valid.sum()
    np.testing.assert_allclose(cloud.points, rp_world[rp_valid], atol=1e-9)
    np.testing.assert_array_equal(cloud.attr("t").ravel(), np.nonzero(rp_valid)[0])
    np.testing.assert_array_equal(cloud.attr("direction").ravel(), np.nonzero(rp_valid)[1])
