import numpy as np
import pytest

from radiomap.io import atomic_dir, atomic_path, read_mesh_ply, write_mesh_ply


def test_atomic_path_keeps_old_file_on_error(tmp_path):
    f = tmp_path / "out.txt"
    f.write_text("good")
    with pytest.raises(RuntimeError):
        with atomic_path(f) as tmp:
            tmp.write_text("half")
            raise RuntimeError("boom")
    assert f.read_text() == "good"
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]


def test_atomic_dir_replaces_only_on_success(tmp_path):
    d = tmp_path / "scene"
    with atomic_dir(d) as tmp:
        (tmp / "a").write_text("1")
    assert (d / "a").read_text() == "1"
    with pytest.raises(ValueError):
        with atomic_dir(d) as tmp:
            (tmp / "b").write_text("2")
            raise ValueError("fail")
    assert sorted(p.name for p in d.iterdir()) == ["a"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene"]
    with pytest.raises(FileExistsError):
        with atomic_dir(d, overwrite=False):
            pass


def test_mesh_ply_exact_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    v = rng.normal(size=(30, 3)) * 1e3
    f = rng.integers(0, 30, size=(40, 3))
    write_mesh_ply(tmp_path / "m.ply", v, f)
    v2, f2 = read_mesh_ply(tmp_path / "m.ply")
    assert np.array_equal(v, v2) and np.array_equal(f, f2)


def test_read_mesh_errors(tmp_path):
    with pytest.raises(ValueError, match="not found"):
        read_mesh_ply(tmp_path / "nope.ply")
    (tmp_path / "empty.ply").write_bytes(b"")
    with pytest.raises(ValueError, match="empty"):
        read_mesh_ply(tmp_path / "empty.ply")
    (tmp_path / "pts.ply").write_text("ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
                                      "property float z\nend_header\n0 0 0\n1 1 1\n")
    with pytest.raises(ValueError, match="pts.ply"):
        read_mesh_ply(tmp_path / "pts.ply")


def test_atomic_outputs_get_normal_permissions(tmp_path):
    import os
    import stat

    mask = os.umask(0o022)
    try:
        with atomic_path(tmp_path / "f.txt") as tmp:
            tmp.write_text("x")
        with atomic_dir(tmp_path / "d"):
            pass
    finally:
        os.umask(mask)
    assert stat.S_IMODE((tmp_path / "f.txt").stat().st_mode) == 0o644
    assert stat.S_IMODE((tmp_path / "d").stat().st_mode) == 0o755
