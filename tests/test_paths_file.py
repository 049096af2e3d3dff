import numpy as np
import pytest

from radiomap.io import save_npz
from radiomap.tracing.paths import PATH_FIELDS, Paths


def _random_paths(n=7, seed=0):
    rng = np.random.default_rng(seed)
    fields = {}
    for name, (shape, dtype, _) in PATH_FIELDS.items():
        if name in ("bs", "ue"):  # valid device indices (Paths.load checks them against the device tables)
            fields[name] = rng.integers(0, 2, size=(n, *shape))
        elif name in ("delay_s", "length_m"):
            fields[name] = rng.uniform(1e-8, 1e-6, size=(n, *shape))
        elif name == "kinds":  # interaction kinds: -1 pad, 0 specular, 1 diffuse, 2 point scatterer
            fields[name] = rng.integers(-1, 3, size=(n, *shape))
        elif dtype.startswith("int"):
            fields[name] = rng.integers(-1, 4, size=(n, *shape))
        elif dtype.startswith("complex"):
            fields[name] = rng.normal(size=(n, *shape)) + 1j * rng.normal(size=(n, *shape))
        else:
            fields[name] = rng.normal(size=(n, *shape))
    fields["points"][0, 1] = np.nan
    return Paths(**fields, frequency_hz=27.2e9, bs_positions=rng.normal(size=(2, 3)),
                 bs_rotations=np.tile(np.eye(3), (2, 1, 1)), ue_positions=rng.normal(size=(3, 3)),
                 ue_rotations=np.tile(np.eye(3), (3, 1, 1)), ue_trajectory=[0, 0, 1], ue_times_s=[0, 1, 0])


def test_save_load_exact(tmp_path):
    p = _random_paths()
    f = p.save(tmp_path / "p.npz")
    q = Paths.load(f)
    assert q == p
    assert q.gain.dtype == np.complex128
    # plain numpy can read it
    with np.load(f) as z:
        assert z["delay_s"].shape == (7,)
        assert str(z["__format__"]) == "radiomap.paths"


def test_select_link_sorted_concatenate():
    p = _random_paths(20, seed=3)
    link = p.link(int(p.bs[0]), int(p.ue[0]))
    assert np.all(np.diff(link.delay_s) >= 0)
    assert np.all((link.bs == p.bs[0]) & (link.ue == p.ue[0]))
    s = p.sorted()
    key = np.stack([s.bs, s.ue], 1)
    assert np.all(np.diff(key[:, 0]) >= 0)
    both = Paths.concatenate([p, p])
    assert len(both) == 40 and both.n_bs == 2


def test_shape_errors_name_the_field():
    with pytest.raises(ValueError, match=r"Paths.aod must be \(2, 2\); got \(2,\)"):
        Paths(bs=[0, 0], ue=[0, 0], order=[0, 0], delay_s=[1, 2], length_m=[1, 2], points=np.zeros((2, 2, 3)),
              facets=np.zeros((2, 2)), objects=np.zeros((2, 2)), scatterer=[0, 0], aod=[0, 0],
              aoa=np.zeros((2, 2)), image=np.zeros((2, 3)), gain=[1, 1])


def test_load_rejects_other_files(tmp_path):
    save_npz(tmp_path / "x.npz", "radiomap.cloud", {"a": np.zeros(3)})
    with pytest.raises(ValueError, match="expected a radiomap 'radiomap.paths' file; got format 'radiomap.cloud'"):
        Paths.load(tmp_path / "x.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a readable npz"):
        Paths.load(tmp_path / "junk.npz")
    with pytest.raises(ValueError, match="file not found"):
        Paths.load(tmp_path / "missing.npz")


def test_empty_paths_summary():
    p = Paths()
    assert len(p) == 0
    assert "0 paths" in p.summary()
