import numpy as np
import pytest
from scipy.optimize import brentq

from radiomap.geometry import rotation_from_ypr
from radiomap.mapping import RadioCloud, directions_from_bs_angles, incidence_points


def test_closed_form_matches_root_finding():
    rng = np.random.default_rng(0)
    n = 40
    b = rng.uniform(-50, 50, (n, 3))
    p = rng.uniform(-50, 50, (n, 3))
    u = rng.standard_normal((n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    length = np.linalg.norm(b - p, axis=1) + rng.uniform(0.5, 60, n)
    res = incidence_points(b, p, u, length_m=length)
    assert res.valid.all() and res.n_dropped == 0
    for i in range(n):
        f = lambda s: s + np.linalg.norm(b[i] + s * u[i] - p[i]) - length[i]
        s = brentq(f, 0.0, length[i], xtol=1e-12)
        np.testing.assert_allclose(res.points[i], b[i] + s * u[i], atol=1e-8)
        np.testing.assert_allclose(np.linalg.norm(res.points[i] - b[i]) + np.linalg.norm(res.points[i] - p[i]),
                                   length[i], rtol=1e-12)


def test_true_single_bounce_recovers_reflection_point():
    # BS at origin, wall x = 10, UE at (2, 8, 1.5): mirror the UE through the wall
    bs, ue = np.array([0.0, 0.0, 15.0]), np.array([2.0, 8.0, 1.5])
    img = ue * [1, 1, 1] + [2 * (10 - ue[0]), 0, 0]
    t = (10 - bs[0]) / (img[0] - bs[0])
    rp = bs + t * (img - bs)
    rot = rotation_from_ypr(0.3, 0.05, 0)
    az_el = np.array([[np.nan, np.nan]])
    d_local = rot.T @ (rp - bs)
    az_el[0] = [np.arctan2(d_local[1], d_local[0]), np.arctan2(d_local[2], np.hypot(*d_local[:2]))]
    u = directions_from_bs_angles(az_el[:, 0], az_el[:, 1], rot)
    res = incidence_points(bs, ue, u, delay_s=np.array([np.linalg.norm(img - bs) / 299_792_458.0]))
    np.testing.assert_allclose(res.points[0], rp, atol=1e-9)


def test_invalid_paths_dropped_and_counted():
    b = np.zeros(3)
    p = np.array([10.0, 0, 0])
    u = np.array([[0, 1.0, 0], [0, 1.0, 0], [np.nan, 0, 0], [1.0, 0, 0]])
    length = np.array([9.0, 10.0, 20.0, 12.0])  # shorter, equal, NaN direction, valid (s = 11)
    res = incidence_points(b, p, u, length_m=length)
    assert res.n_dropped == 3
    np.testing.assert_array_equal(res.valid, [False, False, False, True])
    np.testing.assert_allclose(res.points[3], [11.0, 0, 0])
    assert np.isnan(res.points[:3]).all()
    with pytest.raises(ValueError, match="exactly one"):
        incidence_points(b, p, u, length_m=length, delay_s=length)
    e = incidence_points(b, p, np.zeros((0, 3)), length_m=np.zeros(0))
    assert e.points.shape == (0, 3) and e.n_dropped == 0


def _cloud(n=6):
    rng = np.random.default_rng(1)
    return RadioCloud(rng.normal(size=(n, 3)), bs=np.arange(n) % 2, ue=np.arange(n), t=np.linspace(0, 1, n),
                      delay_s=rng.uniform(1e-7, 2e-7, n), power_db=-rng.uniform(60, 90, n),
                      bs_position=rng.normal(size=(n, 3)), ue_position=rng.normal(size=(n, 3)),
                      order=np.arange(n) % 3)


@pytest.mark.parametrize("suffix", [".ply", ".npz", ".pcd"])
def test_cloud_round_trip(tmp_path, suffix):
    c = _cloud()
    f = c.save(tmp_path / f"c{suffix}")
    d = RadioCloud.load(f)
    np.testing.assert_allclose(d.points, c.points)
    if suffix == ".pcd":
        return
    assert d.attributes == c.attributes
    for k in c.attributes:
        np.testing.assert_array_equal(d.attr(k), c.attr(k))
        assert d.attr(k).dtype.kind == c.attr(k).dtype.kind
    assert d.attr("bs_position").shape == (6, 3)


def test_cloud_append_select_and_open3d():
    c = _cloud(4)
    c.append(np.ones((2, 3)), bs=[5, 5], ue=[0, 1], t=0.0, delay_s=[1e-7, 1e-7], power_db=[-1, -2],
             bs_position=np.zeros((2, 3)), ue_position=np.zeros((2, 3)), order=[1, 1])
    assert len(c) == 6 and c.attr("bs")[-1, 0] == 5
    with pytest.raises(ValueError, match="exactly the attributes"):
        c.append(np.ones((1, 3)), bs=[1])
    s = c.select(c.attr("bs")[:, 0] == 5)
    assert len(s) == 2
    pcd = c.to_open3d()
    assert pcd.point["positions"].shape[0] == 6 and tuple(pcd.point["bs"].shape) == (6, 1)
    with pytest.raises(ValueError, match=r"points must be \(N, 3\)"):
        RadioCloud(np.zeros((3, 2)))


def test_empty_cloud_round_trip(tmp_path):
    c = RadioCloud(np.zeros((0, 3)), bs=np.zeros(0, int), delay_s=np.zeros(0), bs_position=np.zeros((0, 3)))
    d = RadioCloud.load(c.save(tmp_path / "e.ply"))
    assert len(d) == 0 and d.attributes == ["bs", "bs_position", "delay_s"]
    assert d.attr("bs_position").shape == (0, 3)
    d2 = RadioCloud.load(c.save(tmp_path / "e.npz"))
    assert len(d2) == 0


def test_bad_cloud_files(tmp_path):
    with pytest.raises(ValueError, match="not found"):
        RadioCloud.load(tmp_path / "missing.ply")
    (tmp_path / "bad.ply").write_text("this is not a ply file")
    with pytest.raises(ValueError, match="not a readable point cloud"):
        RadioCloud.load(tmp_path / "bad.ply")
    (tmp_path / "zero.ply").write_bytes(b"")
    with pytest.raises(ValueError, match="empty"):
        RadioCloud.load(tmp_path / "zero.ply")
    (tmp_path / "x.txt").write_text("1 2 3")
    with pytest.raises(ValueError, match="must end in"):
        RadioCloud.load(tmp_path / "x.txt")
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    with pytest.raises(ValueError):
        RadioCloud.load(tmp_path / "other.npz")


def test_device_positions_sources():
    c = RadioCloud(np.zeros((3, 3)), bs=[0, 1, 1], ue=[2, 0, 1])
    assert c.device_positions() is None
    side = {"bs_positions": [[0, 0, 15], [0, -70, 15]], "ue_positions": [[1, 1, 1.5], [2, 2, 1.5], [3, 3, 1.5]]}
    b, u = c.device_positions(side)
    np.testing.assert_allclose(b[1], [0, -70, 15])
    np.testing.assert_allclose(u[0], [3, 3, 1.5])
    with pytest.raises(ValueError, match="sidecar has"):
        c.device_positions({"bs_positions": [[0, 0, 0]], "ue_positions": [[0, 0, 0]]})
