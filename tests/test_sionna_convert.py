"""radiomap.io.sionna: Sionna RT 2.2 paths into the path file, checked against radiomap's own trace of the same links.

The fixture (``tests/data/sionna_t_junction.npz``, written by ``tools/record_sionna_fixture.py``) holds the raw
arrays of a real Sionna RT 2.2 run on t_junction (converted with ``radiomap scene convert``; bs0, bs1 x every
9th UE sample, LoS + specular up to 2 bounces, the ground kept), with and without synthetic arrays, and
``sionna_t_junction_radiomap.npz`` radiomap's trace of the same links. The suite needs no ``sionna-rt``; the
last test runs Sionna RT live when it is installed and works.
"""
from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import radiomap as rm
from radiomap.geometry import angles_to_directions
from radiomap.io import load_npz
from radiomap.io.sionna import SionnaConversionError, from_sionna_arrays, write_sionna_paths
from radiomap.tracing.pathfile import read_path_file

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data"


def _arrays(prefix: str, folder: Path = DATA) -> dict:
    z = load_npz(folder / "sionna_t_junction.npz", "radiomap.test.sionna_arrays")
    return {k[len(prefix):]: v for k, v in z.items() if k.startswith(prefix)}


def _devices(mine: rm.Paths) -> dict:
    return {k: getattr(mine, k) for k in ("bs_positions", "bs_rotations", "ue_positions", "ue_rotations",
                                          "frequency_hz")}


def match(theirs: rm.Paths, mine: rm.Paths) -> dict:
    """Each of ``theirs`` against radiomap's path of the same link and order nearest in delay: the worst delay,
    direction, power, phase and interaction-point differences, and the paths of ``mine`` left unmatched."""
    worst = dict(delay_s=0.0, direction_deg=0.0, power_db=0.0, phase_rad=0.0, point_m=0.0)
    used = set()
    for j in range(len(theirs)):
        c = np.flatnonzero((mine.bs == theirs.bs[j]) & (mine.ue == theirs.ue[j]) & (mine.order == theirs.order[j]))
        assert c.size, f"Sionna path {j} (bs {theirs.bs[j]}, ue {theirs.ue[j]}, order {theirs.order[j]}) not in radiomap's"
        c = int(c[np.argmin(np.abs(mine.delay_s[c] - theirs.delay_s[j]))])
        used.add(c)
        worst["delay_s"] = max(worst["delay_s"], abs(mine.delay_s[c] - theirs.delay_s[j]))
        for key in ("aod", "aoa"):
            u = angles_to_directions(*getattr(mine, key)[c])
            v = angles_to_directions(*getattr(theirs, key)[j])
            worst["direction_deg"] = max(worst["direction_deg"], float(np.degrees(np.arccos(min(1.0, u @ v)))))
        worst["power_db"] = max(worst["power_db"], abs(mine.power_db[c] - theirs.power_db[j]))
        worst["phase_rad"] = max(worst["phase_rad"], abs(np.angle(mine.gain[c] / theirs.gain[j])))
        o = theirs.order[j]
        if o > 0:
            worst["point_m"] = max(worst["point_m"], float(np.abs(mine.points[c, :o] - theirs.points[j, :o]).max()))
    worst["unmatched_radiomap"] = sorted(set(range(len(mine))) - used)
    return worst


@pytest.fixture(scope="module")
def mine():
    return rm.Paths.load(DATA / "sionna_t_junction_radiomap.npz")


def test_converter_reproduces_radiomaps_paths(mine):
    theirs = from_sionna_arrays(_arrays("syn_"), devices=_devices(mine))
    assert len(theirs) == 126 and np.bincount(theirs.order).tolist() == [18, 50, 58]
    w = match(theirs, mine)
    assert w["delay_s"] < 1e-12          # delays to a picosecond (measured 0.04 ps: Sionna's float32)
    assert w["direction_deg"] < 2e-3     # AoD and AoA (measured 0.0013 deg: Sionna's float32 vertices)
    assert w["power_db"] < 0.01          # |a| against radiomap's Fresnel gains (measured 0.003 dB)
    assert w["phase_rad"] < 0.02         # with the carrier phase exp(-j 2 pi f tau) added (measured 0.007 rad)
    assert w["point_m"] < 1e-3           # interaction points (measured 0.3 mm)
    # radiomap finds one path Sionna RT's sampling misses (a wall + ground bounce at bs1): nothing else
    assert len(w["unmatched_radiomap"]) == 1 and mine.order[w["unmatched_radiomap"][0]] == 2
    k = rm.tracing.pathfile.path_kinds(theirs)
    assert set(np.unique(k[theirs.order > 0, 0])) == {0} and (k[theirs.order == 0] == -1).all()


def test_synthetic_and_per_antenna_arrays_agree(mine):
    """1 x 1 arrays: the per-antenna layout (R, R_ant, T, T_ant, K) gives the synthetic one's paths."""
    a = from_sionna_arrays(_arrays("syn_"), devices=_devices(mine))
    b = from_sionna_arrays(_arrays("ant_"), devices=_devices(mine))
    assert len(a) == len(b) and np.array_equal(a.bs, b.bs) and np.array_equal(a.ue, b.ue)
    assert np.abs(a.delay_s - b.delay_s).max() < 1e-13 and np.array_equal(a.order, b.order)  # two runs: float32 ulps
    assert np.abs(a.points - b.points)[np.isfinite(a.points)].max() < 1e-3


@pytest.mark.parametrize("suffix", ["csv", "npz"])
def test_written_path_file_reads_back(mine, tmp_path, suffix):
    arr = _arrays("syn_")
    f = write_sionna_paths(arr, tmp_path / f"sionna.{suffix}", devices=_devices(mine))
    assert read_path_file(f) == from_sionna_arrays(arr, devices=_devices(mine))
    # without the devices: identity rotations, so the angles of Paths are the world-frame ones
    g = read_path_file(write_sionna_paths(arr, tmp_path / f"bare.{suffix}"))
    assert np.allclose(np.sort(g.aod[:, 1]), np.sort(np.pi / 2 - arr["theta_t"][arr["valid"]].astype(float)))
    assert np.array_equal(g.bs_rotations, np.tile(np.eye(3), (2, 1, 1)))


def test_uplink_swaps_the_sides(mine):
    down = from_sionna_arrays(_arrays("syn_"))
    up = from_sionna_arrays(_arrays("syn_"), bs_side="rx")
    assert up.n_bs == down.n_ue and up.n_ue == down.n_bs
    o = np.lexsort((down.delay_s, down.bs, down.ue))
    assert np.array_equal(up.bs, down.ue[o]) and np.array_equal(up.delay_s, down.delay_s[o])
    assert np.array_equal(up.aod, down.aoa[o]) and np.array_equal(up.aoa, down.aod[o])
    two = down.order[o] == 2
    assert np.array_equal(up.points[two, 0], down.points[o][two, 1])  # interactions in reverse order


def test_hostile_arrays():
    arr = _arrays("syn_")
    with pytest.raises(SionnaConversionError, match=r"missing arrays \['tau'\]"):
        from_sionna_arrays({k: v for k, v in arr.items() if k != "tau"})
    with pytest.raises(SionnaConversionError, match=r"theta_t: expected shape \(10, 2, 11\)"):
        from_sionna_arrays({**arr, "theta_t": arr["theta_t"][:, :1]})
    with pytest.raises(SionnaConversionError, match="carrier frequency is unknown"):
        from_sionna_arrays({k: v for k, v in arr.items() if k != "frequency_hz"})
    with pytest.raises(SionnaConversionError, match="antenna pair"):
        from_sionna_arrays(arr, rx_antenna=1)
    inter = arr["interactions"].copy()
    r, t, k = map(int, np.argwhere(arr["valid"] & (inter[0] == 1))[0])
    inter[0, r, t, k] = 4  # refraction
    bad = {**arr, "interactions": inter}
    with pytest.raises(SionnaConversionError, match=r"1 paths have interactions radiomap has no kind for \(refraction\)"):
        from_sionna_arrays(bad)
    assert len(from_sionna_arrays(bad, drop_unsupported=True)) == int(arr["valid"].sum()) - 1
    tau = arr["tau"].copy()
    tau[r, t, k] = np.nan
    with pytest.raises(ValueError, match="column 'delay_s': expected finite delays"):
        from_sionna_arrays({**arr, "tau": tau})


def _sionna_runs() -> bool:
    if importlib.util.find_spec("sionna") is None:
        return False
    llvm = os.environ.get("DRJIT_LIBLLVM_PATH", "/usr/lib/x86_64-linux-gnu/libLLVM-19.so")
    return Path(llvm).exists()


@pytest.mark.skipif(not _sionna_runs(), reason="sionna-rt (and LLVM 19 for its CPU back end) not available")
def test_live_sionna_on_t_junction(tmp_path, mine):
    """Sionna RT run now (tools/record_sionna_fixture.py into a temporary folder) against radiomap's trace."""
    env = {**os.environ, "DRJIT_LIBLLVM_PATH": os.environ.get("DRJIT_LIBLLVM_PATH",
                                                             "/usr/lib/x86_64-linux-gnu/libLLVM-19.so")}
    cp = subprocess.run([sys.executable, str(ROOT / "tools" / "record_sionna_fixture.py"), "--out", str(tmp_path)],
                        capture_output=True, text=True, timeout=900, env=env)
    if cp.returncode:
        pytest.skip(f"Sionna RT did not run here: {cp.stderr.strip().splitlines()[-1:]}")
    traced = rm.Paths.load(tmp_path / "sionna_t_junction_radiomap.npz")
    assert traced == mine  # radiomap's trace of the fixture's links is reproducible
    theirs = from_sionna_arrays(_arrays("syn_", tmp_path), devices=_devices(traced))
    w = match(theirs, traced)
    assert w["delay_s"] < 1e-12 and w["direction_deg"] < 2e-3 and w["power_db"] < 0.01
    assert len(w["unmatched_radiomap"]) <= 2


class _Tensor:
    """Stands in for a Dr.Jit / Mitsuba tensor: only ``.numpy()``."""

    def __init__(self, a):
        self.a = np.asarray(a)

    def numpy(self):
        return self.a


def test_from_a_sionna_like_object_and_no_valid_paths(mine):
    """``from_sionna`` reads the object's tensors through ``.numpy()`` (sources / targets as Mitsuba's (3, N)
    Point3f, also for 3 devices); a run without a valid path gives empty Paths on the same devices."""
    arr = _arrays("syn_")

    class FakePaths:
        a = (_Tensor(arr["a_real"]), _Tensor(arr["a_imag"]))
        synthetic_array = True

    for k in ("tau", "theta_t", "phi_t", "theta_r", "phi_r", "interactions", "vertices", "valid"):
        setattr(FakePaths, k, _Tensor(arr[k]))
    FakePaths.sources, FakePaths.targets = _Tensor(arr["sources"].T), _Tensor(arr["targets"].T)
    from radiomap.io.sionna import from_sionna, sionna_arrays

    p = from_sionna(FakePaths(), devices=_devices(mine))
    assert p == from_sionna_arrays(arr, devices=_devices(mine))
    three = type("Three", (), {"sources": _Tensor(np.arange(9.0).reshape(3, 3)), "targets": _Tensor(np.zeros((3, 1))),
                               "a": FakePaths.a, **{k: getattr(FakePaths, k) for k in ("tau", "theta_t", "phi_t",
                                                                                       "theta_r", "phi_r",
                                                                                       "interactions", "vertices",
                                                                                       "valid")}})()
    assert np.array_equal(sionna_arrays(three)["sources"], np.arange(9.0).reshape(3, 3).T)
    empty = from_sionna_arrays({**arr, "valid": np.zeros_like(arr["valid"])}, devices=_devices(mine))
    assert len(empty) == 0 and empty.n_bs == 2 and empty.n_ue == 10


DIFFUSE_RUN = """
import dataclasses, sys, tempfile
from pathlib import Path
sys.path.insert(0, {tools!r})
from sionna_paths import export, solve
from record_sionna_fixture import radiomap_scene
from radiomap.io.sionna import write_sionna_paths
sc = radiomap_scene()
sc.add_material(dataclasses.replace(sc.material("brick"), scattering_coefficient=0.3))
with tempfile.TemporaryDirectory() as tmp:
    sp = solve(export(sc, Path(tmp)), sc, 2, diffuse=True, samples=3000)
write_sionna_paths(sp, {out!r}, devices=sc)
"""


@pytest.mark.skipif(not _sionna_runs(), reason="sionna-rt (and LLVM 19 for its CPU back end) not available")
def test_live_sionna_diffuse_paths_are_consistent(tmp_path):
    """Sionna RT's diffuse reflections (S = 0.3 on brick) convert into kind-1 interactions whose points lie on the
    facades and whose segment lengths add up to c * delay; the AoD points at the first interaction."""
    from radiomap.mapping import directions_from_bs_angles
    from radiomap.metrics.maps import distances_to_mesh, facade_mesh

    env = {**os.environ, "DRJIT_LIBLLVM_PATH": os.environ.get("DRJIT_LIBLLVM_PATH",
                                                             "/usr/lib/x86_64-linux-gnu/libLLVM-19.so")}
    out = tmp_path / "diffuse.npz"
    cp = subprocess.run([sys.executable, "-c", DIFFUSE_RUN.format(tools=str(ROOT / "tools"), out=str(out))],
                        capture_output=True, text=True, timeout=900, env=env, cwd=ROOT)
    if cp.returncode:
        pytest.skip(f"Sionna RT did not run here: {cp.stderr.strip().splitlines()[-1:]}")
    p = read_path_file(out)
    k = p.kinds
    n = (k >= 0).sum(axis=1)
    assert (k == 1).sum() > 100 and (k == 0).sum() > 0
    seg_from = p.bs_positions[p.bs].copy()
    length = np.zeros(len(p))
    for i in range(k.shape[1]):
        m = i < n
        length[m] += np.linalg.norm(p.points[m, i] - seg_from[m], axis=1)
        seg_from[m] = p.points[m, i]
    length += np.linalg.norm(p.ue_positions[p.ue] - seg_from, axis=1)
    assert np.abs(length - p.delay_s * rm.tracing.SPEED_OF_LIGHT).max() < 1e-3
    sc_fv, sc_ft = facade_mesh(rm.Scene.load(ROOT / "scenes" / "t_junction"))
    assert distances_to_mesh(p.points[k == 1], sc_fv, sc_ft).max() < 1e-3
    first = np.where((n > 0)[:, None], p.points[:, 0], p.ue_positions[p.ue]) - p.bs_positions[p.bs]
    first /= np.linalg.norm(first, axis=1, keepdims=True)
    w = directions_from_bs_angles(p.aod[:, 0], p.aod[:, 1], p.bs_rotations[p.bs])
    assert np.degrees(np.arccos(np.clip((w * first).sum(axis=1), -1, 1))).max() < 2e-3
