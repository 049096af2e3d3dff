import numpy as np
import pytest

from radiomap.geometry import (angles_to_directions, directions_to_angles, pose_matrix, rotation_from_ypr,
                               wrap_angle, ypr_from_rotation)


def test_rotation_is_orthonormal_and_inverts():
    rng = np.random.default_rng(0)
    for yaw, pitch, roll in rng.uniform([-np.pi, -1.5, -np.pi], [np.pi, 1.5, np.pi], size=(20, 3)):
        r = rotation_from_ypr(yaw, pitch, roll)
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0)
        np.testing.assert_allclose(ypr_from_rotation(r), (yaw, pitch, roll), atol=1e-10)


def test_yaw_turns_boresight_counter_clockwise_and_pitch_tilts_down():
    r = rotation_from_ypr(np.pi / 2)
    np.testing.assert_allclose(r[:, 0], [0, 1, 0], atol=1e-15)  # +x -> +y
    r = rotation_from_ypr(0.0, 0.1)
    assert r[2, 0] < 0  # boresight points below the horizon


def test_angles_round_trip_and_device_frame():
    rng = np.random.default_rng(1)
    az = rng.uniform(-np.pi, np.pi, 50)
    el = rng.uniform(-1.5, 1.5, 50)
    d = angles_to_directions(az, el)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    np.testing.assert_allclose(directions_to_angles(d), np.stack([az, el], 1), atol=1e-12)
    # A device turned by yaw sees every azimuth reduced by yaw.
    yaw = 0.7
    local = directions_to_angles(d * 3.0, rotation_from_ypr(yaw))
    np.testing.assert_allclose(wrap_angle(local[:, 0] - (az - yaw)), 0.0, atol=1e-12)
    np.testing.assert_allclose(local[:, 1], el, atol=1e-12)
    # batched rotations give the same as one at a time
    rots = np.stack([rotation_from_ypr(a, 0.2, -0.1) for a in az])
    batched = directions_to_angles(d, rots)
    single = np.stack([directions_to_angles(d[i], rots[i]) for i in range(len(d))])
    np.testing.assert_allclose(batched, single, atol=1e-12)


def test_pose_matrix_maps_origin_to_position():
    t = pose_matrix([1.0, 2.0, 3.0], (0.3, 0.0, 0.0))
    np.testing.assert_allclose(t @ [0, 0, 0, 1], [1, 2, 3, 1])
    np.testing.assert_allclose(t @ [1, 0, 0, 1], [1 + np.cos(0.3), 2 + np.sin(0.3), 3, 1])


def test_wrap_angle_range():
    a = wrap_angle(np.array([np.pi, -np.pi, 3 * np.pi + 0.1, -0.1]))
    assert np.all(a >= -np.pi) and np.all(a < np.pi)
    np.testing.assert_allclose(a[2], -np.pi + 0.1)
