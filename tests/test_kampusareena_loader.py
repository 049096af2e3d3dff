"""Kampusareena loader and the user measurement format (npz / CSV)."""
import numpy as np
import pytest

from radiomap.datasets import (MeasurementFormatError, SlamMeasurements, load_kampusareena, load_kampusareena_floorplan,
                               load_measurements, save_measurements)


def test_readme_check_values_at_k0():
    m = load_kampusareena(clock_bias=False, bs_heading_offset_rad=0.0)
    z, p = m.step_paths(0)
    np.testing.assert_allclose(z[0], [13.06, 1.255, 0.391], atol=5e-3)
    np.testing.assert_allclose(m.incidence_points[m.indices(0)[0]], [4.444, 1.788], atol=1e-3)
    np.testing.assert_allclose(m.bs_pose[0], [2.25, 2.5, -np.pi / 2])
    np.testing.assert_allclose(m.ue_state[0], [-5.5, -2.3, 0.0, 0.0])
    # the README's geometric definitions reproduce the file's values for the labelled path
    ip, bs, ue = m.incidence_points[0], m.bs_pose[0], m.ue_state[0]
    rng = np.linalg.norm(bs[:2] - ip) + np.linalg.norm(ip - ue[:2])
    aod = np.arctan2(*(ip - bs[:2])[::-1]) - bs[2]
    aoa = np.arctan2(*(ip - ue[:2])[::-1]) - ue[2]
    np.testing.assert_allclose([rng, aod, aoa], z[0], atol=5e-3)  # measured: agree to a few mm / mrad


def test_counts_and_preprocessing():
    m = load_kampusareena(seed=3)
    assert m.n_steps == 45 and m.n_paths == 362
    assert m.is_los.sum() == 32 and m.is_single_bounce.sum() == 233
    raw = load_kampusareena(clock_bias=False, bs_heading_offset_rad=0.0)
    # clock bias: random walk from 10 m with unit steps, last two positions equal, added to every range
    clk = m.ue_state[:, 3]
    assert clk[-1] == clk[-2]
    np.testing.assert_allclose(m.range_m - raw.range_m, clk[m.step])
    assert abs(clk[0] - 10.0) < 5.0
    np.testing.assert_allclose(np.diff(np.r_[10.0, clk[:-1]]), np.random.default_rng(3).standard_normal(44))
    np.testing.assert_allclose(m.bs_pose[:, 2] - raw.bs_pose[:, 2], np.deg2rad(-1.6))
    # same seed, same numbers; another seed, another bias
    np.testing.assert_array_equal(load_kampusareena(seed=3).range_m, m.range_m)
    assert not np.allclose(load_kampusareena(seed=4).ue_state[:, 3], clk)


def test_floorplan_extent():
    img, ext = load_kampusareena_floorplan()
    assert img.ndim == 3 and img.shape[0] > 500
    assert ext[0] == pytest.approx(-7.0, abs=0.05) and ext[1] == pytest.approx(11.0, abs=0.05)
    assert ext[2] == pytest.approx(-12.0, abs=0.05) and ext[3] == pytest.approx(4.0, abs=0.05)


def _small():
    return SlamMeasurements(np.array([[0.0, 0.0, 0.1], [0.0, 0.0, 0.1]]), np.array([0, 0, 1]),
                            np.array([5.0, 6.0, 7.0]), np.array([0.1, -0.2, 3.0]), np.array([0.3, 0.4, -3.0]),
                            np.array([-40.0, -45.0, -50.0]))


@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_roundtrip(tmp_path, suffix):
    m = _small()
    f = save_measurements(tmp_path / f"m{suffix}", m)
    r = load_measurements(f)
    for k in ("bs_pose", "step", "range_m", "aod_rad", "aoa_rad", "power_db"):
        np.testing.assert_array_equal(getattr(r, k), getattr(m, k))
    z, p = r.step_paths(1)
    assert z.shape == (1, 3) and p.shape == (1,)
    assert r.step_paths(0)[0].shape == (2, 3)


def test_bad_inputs(tmp_path):
    with pytest.raises(MeasurementFormatError, match=r"aod_rad must be in \[-pi, pi\]"):
        SlamMeasurements(np.zeros((1, 3)), [0], [5.0], [40.0], [0.1], [-40.0])
    with pytest.raises(MeasurementFormatError, match="aoa_rad"):
        SlamMeasurements(np.zeros((1, 3)), [0], [5.0], [0.0], [-3.5], [-40.0])
    with pytest.raises(MeasurementFormatError, match="one value per path"):
        SlamMeasurements(np.zeros((1, 3)), [0, 0], [5.0], [0.0, 0.1], [0.1, 0.2], [-40.0, -41.0])
    with pytest.raises(MeasurementFormatError, match="bs_pose is missing"):
        SlamMeasurements(None, [0], [5.0], [0.0], [0.1], [-40.0])
    with pytest.raises(MeasurementFormatError, match="step indices"):
        SlamMeasurements(np.zeros((1, 3)), [1], [5.0], [0.0], [0.1], [-40.0])
    # malformed files
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(MeasurementFormatError, match="not a readable npz"):
        load_measurements(tmp_path / "bad.npz")
    (tmp_path / "nobs.csv").write_text("step,range_m,aod_rad,aoa_rad,power_db\n0,5,0.1,0.2,-40\n")
    with pytest.raises(MeasurementFormatError, match="missing BS pose columns"):
        load_measurements(tmp_path / "nobs.csv")
    (tmp_path / "short.csv").write_text("step,range_m,aod_rad,aoa_rad,power_db,bs_x,bs_y,bs_heading_rad\n0,5,0.1\n")
    with pytest.raises(MeasurementFormatError, match="expected 8 fields"):
        load_measurements(tmp_path / "short.csv")
    (tmp_path / "txt.csv").write_text("step,range_m,aod_rad,aoa_rad,power_db,bs_x,bs_y,bs_heading_rad\n0,5,x,0,0,0,0,0\n")
    with pytest.raises(MeasurementFormatError, match="not a number"):
        load_measurements(tmp_path / "txt.csv")
    (tmp_path / "deg.csv").write_text("step,range_m,aod_rad,aoa_rad,power_db,bs_x,bs_y,bs_heading_rad\n"
                                      "0,5,45,0,0,0,0,0\n")
    with pytest.raises(MeasurementFormatError, match="degrees given"):
        load_measurements(tmp_path / "deg.csv")
    np.savez(tmp_path / "nopose.npz", __format__=np.array("slam_measurements"), step=[0], range_m=[5.0],
             aod_rad=[0.0], aoa_rad=[0.0], power_db=[0.0])
    with pytest.raises(MeasurementFormatError, match="missing BS pose"):
        load_measurements(tmp_path / "nopose.npz")
    with pytest.raises(MeasurementFormatError, match="not found"):
        load_measurements(tmp_path / "absent.npz")
