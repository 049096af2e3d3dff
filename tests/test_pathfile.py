"""The tracer-neutral path file (radiomap.tracing.pathfile): round trips, hand-made and hostile files, and the
commands that read it (map, simulate) giving what they give on the trace itself."""
from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

import radiomap as rm
from radiomap.cli import main
from radiomap.geometry import angles_to_directions
from radiomap.mapping import MapConfig, Mapper, RadioCloud, directions_from_bs_angles, incidence_cloud, incidence_points
from radiomap.tracing.pathfile import (PathFileError, columns_to_paths, paths_to_columns, read_path_file,
                                       write_path_file)

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def tj():
    """t_junction with bs0, bs1 and every 9th UE sample (the Sionna RT fixture's devices), traced (LoS, 1, 2
    bounces, the ground kept)."""
    spec = importlib.util.spec_from_file_location("record_sionna_fixture", ROOT / "tools" / "record_sionna_fixture.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    sc = mod.radiomap_scene()
    return sc, rm.trace(sc, max_order=2)


@pytest.mark.parametrize("suffix", ["csv", "npz"])
def test_round_trip_is_exact(tj, tmp_path, suffix):
    _, p = tj
    assert len(p) > 50 and set(np.unique(p.order)) >= {0, 1, 2}
    f = write_path_file(p, tmp_path / f"paths.{suffix}")
    q = read_path_file(f)
    assert q == p  # every field bit for bit, angles included (the device-frame columns travel along)


def test_diffuse_kinds_round_trip_and_reach_the_cloud(tj, tmp_path):
    """Interaction kinds travel through the file (here every other single bounce marked diffuse) and become the
    cloud's ``kind`` attribute; a kind that contradicts the order is refused."""
    _, p = tj
    q = p.select(np.arange(len(p)))
    single = np.flatnonzero(q.order == 1)[::2]
    q.kinds[single, 0] = 1
    for suffix in ("csv", "npz"):
        back = read_path_file(write_path_file(q, tmp_path / f"d.{suffix}"))
        assert back == q
    cloud = incidence_cloud(back)
    kind = cloud.attr("kind")[:, 0]
    assert (kind == 1).sum() == len(single) and set(np.unique(kind)) == {0, 1}
    cols, meta = paths_to_columns(q)
    cols["kind_0"] = np.where(q.order == 0, 0, cols["kind_0"])  # a LoS path with an interaction
    with pytest.raises(PathFileError, match=r"has order 0 but 1 interaction"):
        columns_to_paths(cols, meta)


def test_world_frame_columns(tj):
    """The file's angles are world-frame: the AoD column is R_bs @ (local AoD), the AoA the direction from the UE
    towards the last interaction (or the BS for LoS)."""
    _, p = tj
    cols, meta = paths_to_columns(p)
    u = angles_to_directions(cols["aod_az_rad"], cols["aod_el_rad"])
    want = directions_from_bs_angles(p.aod[:, 0], p.aod[:, 1], p.bs_rotations[p.bs])
    assert np.abs(u - want).max() < 1e-12
    last = np.where((p.order == 0)[:, None], p.bs_positions[p.bs],
                    p.points[np.arange(len(p)), np.maximum(p.order, 1) - 1])
    d = last - p.ue_positions[p.ue]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    v = angles_to_directions(cols["aoa_az_rad"], cols["aoa_el_rad"])
    assert np.abs(v - d).max() < 1e-9
    # without the device-frame columns (another tracer), the frame change gives the same angles to 1e-12 rad
    q = columns_to_paths({k: v for k, v in cols.items() if "_bs_" not in k and "_ue_" not in k}, meta)
    assert np.abs(q.aod - p.aod).max() < 1e-12 and np.abs(q.aoa - p.aoa).max() < 1e-12
    assert np.array_equal(q.delay_s, p.delay_s) and np.array_equal(q.points, p.points, equal_nan=True)


def test_empty_paths_round_trip(tmp_path):
    p = rm.Paths(frequency_hz=28e9, bs_positions=np.zeros((1, 3)), bs_rotations=np.eye(3)[None],
                 ue_positions=np.ones((2, 3)), ue_rotations=np.tile(np.eye(3), (2, 1, 1)), ue_trajectory=[0, 0],
                 ue_times_s=[0.0, 1.0])
    for suffix in ("csv", "npz"):
        assert read_path_file(write_path_file(p, tmp_path / f"e.{suffix}")) == p


HAND = """# frequency_hz = 28e9
bs,ue,delay_s,power_db,phase_rad,aod_az_rad,aod_el_rad,bs_x,bs_y,bs_z,ue_x,ue_y,ue_z,kind_0,point_0_x,point_0_y,point_0_z
0,0,{los},-80,0.5,{az_los},0,0,0,10,30,0,10,-1,,,
0,0,{refl},-86,,{az_refl},0,0,0,10,30,0,10,0,15,10,10
"""


def _hand_csv(tmp_path: Path, **over) -> Path:
    """Two paths of one link, written by hand: LoS and a wall bounce at (15, 10, 10) (all at z = 10 m)."""
    bs, ue, ip = np.array([0, 0, 10.0]), np.array([30, 0, 10.0]), np.array([15, 10, 10.0])
    c = rm.tracing.SPEED_OF_LIGHT
    v = dict(los=np.linalg.norm(ue - bs) / c, refl=(np.linalg.norm(ip - bs) + np.linalg.norm(ue - ip)) / c,
             az_los=0.0, az_refl=np.arctan2(10, 15))
    v.update(over)
    text = HAND.format(**{k: repr(float(x)) if not isinstance(x, str) else x for k, x in v.items()})
    f = tmp_path / "hand.csv"
    f.write_text(text.replace(",,\n", ",,\n").replace("-86,,", "-86,0,"))
    return f


def test_hand_made_csv(tmp_path):
    p = read_path_file(_hand_csv(tmp_path))
    assert p.order.tolist() == [0, 1] and p.frequency_hz == 28e9
    assert np.allclose(p.power_db, [-80, -86]) and np.isclose(np.angle(p.gain[0]), 0.5)
    assert np.isnan(p.aoa).all()  # not given: unknown
    cloud = incidence_cloud(p)
    assert len(cloud) == 1 and np.allclose(cloud.points[0], [15, 10, 10], atol=1e-9)  # the bounce's IP is its point
    assert cloud.attr("kind")[0, 0] == 0 and cloud.attr("n_interactions")[0, 0] == 1


def _write(tmp_path, text: str, name="bad.csv") -> Path:
    f = tmp_path / name
    f.write_text(text)
    return f


GOOD = "bs,ue,delay_s,power_db,order,bs_x,bs_y,bs_z,ue_x,ue_y,ue_z\n0,0,1e-7,-80,0,0,0,10,30,0,10\n"


@pytest.mark.parametrize("text, match", [
    (GOOD.replace("delay_s,", "delay_ns,"), r"unknown columns \['delay_ns'\]"),
    (GOOD.replace("bs,ue,delay_s,", "bs,ue,"), r"line 2: expected 10 fields \(as the header\); got 11"),
    ("bs,ue,power_db,order,bs_x,bs_y,bs_z,ue_x,ue_y,ue_z\n0,0,-80,0,0,0,10,30,0,10\n", r"missing column 'delay_s'"),
    (GOOD.replace("1e-7", "nan"), r"column 'delay_s': expected finite delays in \[0, 1\] s; got nan at row 0"),
    (GOOD.replace("1e-7", "-1e-9"), r"column 'delay_s': expected finite delays .* got -1e-09 at row 0"),
    (GOOD.replace("1e-7", "1e-7x"), r"line 2: column 'delay_s': expected a number; got '1e-7x'"),
    (GOOD.replace("-80,0,", "-80,0.5,"), r"line 2: column 'order': expected an integer; got '0.5'"),
    (GOOD.replace("order,", "kind_0,").replace("-80,0,", "-80,5,"), r"column 'kind_0': expected -1 \(none\), 0 "
     r"\(specular\), 1 \(diffuse\) or 2 \(point scatterer\); got 5 at row 0"),
    (GOOD.replace("order,", "kind_0,").replace("-80,0,", "-80,0,").replace("bs,ue,delay_s,power_db,kind_0,",
                                                                           "bs,ue,delay_s,power_db,kind_0,order,")
     .replace("-80,0,0,", "-80,0,0,0,"), r"row 0 has order 0 but 1 interaction"),
    (GOOD.replace("power_db,", "gain_re,"), r"expected both columns gain_re and gain_im or neither"),
    (GOOD.replace("power_db,order", "order,phase_rad").replace("-80,0,", "0,0.1,"),
     r"'phase_rad' needs a 'power_db' column"),
    (GOOD.replace(",power_db", "").replace("-80,", ""), r"missing gain: expected columns gain_re and gain_im"),
    (GOOD.replace(",order", "").replace("-80,0,", "-80,"), r"missing column 'order' and no kind_i"),
    (GOOD.replace(",bs_x,bs_y,bs_z", "").replace("0,0,10,30", "30"), r"bs positions unknown"),
    (GOOD.replace("ue_z\n", "ue_z\n0,0,1e-7,-80,0,0,0,11,30,0,10\n"), r"one position per bs index; bs 0 is at"),
    (GOOD.replace("0,0,1e-7", "0,-1,1e-7"), r"column 'ue': expected indices >= 0; got -1 at row 0"),
    (GOOD.replace("1e-7,-80", "1e-7,inf"), r"column 'power_db': expected finite values"),
    ("# bs_positions = [[0, 0]]\n" + GOOD, r"metadata 'bs_positions': expected shape \(B, 3\); got \(1, 2\)"),
    ("# bogus = 1\n" + GOOD, r"line 1: expected a metadata key"),
    ("# frequency_hz = [1, \n" + GOOD, r"line 1: frequency_hz: expected a JSON number"),
    ("", r"expected a header row"),
])
def test_hostile_csv(tmp_path, text, match):
    with pytest.raises(PathFileError, match=match) as e:
        read_path_file(_write(tmp_path, text))
    assert "bad.csv" in str(e.value)  # every message names the file


def test_good_csv_reference(tmp_path):
    """The base of the hostile cases reads."""
    p = read_path_file(_write(tmp_path, GOOD))
    assert len(p) == 1 and p.order[0] == 0 and np.isnan(p.frequency_hz)


def test_hostile_npz(tj, tmp_path):
    from radiomap.io import save_npz

    _, p = tj
    cols, meta = paths_to_columns(p.select(np.arange(5)))
    cases = [({**cols, "delay_s": cols["delay_s"][:, None]}, r"column 'delay_s': expected shape \(P,\)"),
             ({**cols, "bs": cols["bs"].astype(float)}, r"column 'bs': expected integers; got dtype float64"),
             ({**cols, "ue": cols["ue"][:3]}, r"column 'ue': expected 5 rows \(as delay_s\); got shape \(3,\)"),
             ({k: v for k, v in cols.items() if k != "ue"}, r"missing column 'ue'"),
             ({**cols, "kind_1": np.full(5, 3)}, r"column 'kind_1': expected -1 \(none\)"),
             ({**cols, "point_0_y": np.full(5, np.nan)}, r"point_0: expected x, y, z all finite or all NaN"),
             ({**cols, "aod_bs_az_rad": cols["aod_bs_az_rad"] + 0.1}, r"columns \['aod_bs_az_rad', 'aod_bs_el_rad'\]: "
                                                                     r"expected the aod of the world-frame columns")]
    for i, (c, match) in enumerate(cases):
        f = save_npz(tmp_path / f"bad{i}.npz", "radiomap.pathfile", {**c, **meta})
        with pytest.raises(PathFileError, match=match):
            read_path_file(f)
    f = save_npz(tmp_path / "other.npz", "radiomap.paths", {**cols, **meta})
    with pytest.raises(ValueError, match="expected a radiomap 'radiomap.pathfile' file; got format 'radiomap.paths'"):
        read_path_file(f)


def test_devices_fill_what_the_file_lacks(tj, tmp_path):
    """A file without device metadata takes rotations, frequency and trajectories from the scene; per-row
    positions that disagree with the scene are refused."""
    sc, p = tj
    cols, _ = paths_to_columns(p)
    bare = {k: v for k, v in cols.items() if "_bs_" not in k and "_ue_" not in k}
    q = columns_to_paths(bare, {}, devices=sc)
    assert np.abs(q.aod - p.aod).max() < 1e-12 and q.frequency_hz == sc.frequency_hz
    assert np.array_equal(q.bs_rotations, p.bs_rotations) and np.array_equal(q.ue_positions, p.ue_positions)
    moved = {**bare, "bs_z": bare["bs_z"] + 1.0}
    with pytest.raises(PathFileError, match="in the rows but at"):
        columns_to_paths(moved, {}, devices=sc)


def test_map_from_a_path_file_equals_the_cloud_of_the_trace(tj, tmp_path):
    """``radiomap map PATHS.csv`` maps the incidence points of the trace: the same cloud, the same map."""
    sc, p = tj
    csv = write_path_file(p, tmp_path / "paths.csv")
    assert main(["map", str(csv), "-o", str(tmp_path / "from_file"), "--no-figure", "--method", "hulls"]) == 0
    # the same cloud built directly from the trace, as a user would (incidence_points on the non-LoS paths)
    k = np.flatnonzero(p.order != 0)
    rot = np.stack([b.rotation for b in sc.base_stations])[p.bs[k]]
    ips = incidence_points(sc.bs_positions[p.bs[k]], sc.ue_positions[p.ue[k]],
                           directions_from_bs_angles(p.aod[k, 0], p.aod[k, 1], rot), delay_s=p.delay_s[k])
    mine = RadioCloud.load(tmp_path / "from_file" / "cloud.ply")
    assert np.array_equal(mine.points, ips.points[ips.valid])
    assert np.array_equal(mine.attr("order")[:, 0], p.order[k][ips.valid])
    ref = Mapper(MapConfig(method="hulls"))(RadioCloud(ips.points[ips.valid], bs_position=sc.bs_positions[p.bs[k]][ips.valid],
                                                       ue_position=sc.ue_positions[p.ue[k]][ips.valid]))
    assert np.array_equal(mine.attr("kept")[:, 0].astype(bool), ref.kept)
    summary = json.loads((tmp_path / "from_file" / "summary.json").read_text())
    assert summary["n_kept"] == int(ref.kept.sum())


def test_simulate_from_a_path_file_equals_the_trace(tj, tmp_path):
    """``radiomap simulate --paths PATHS.csv`` gives the observations of ``--paths trace.npz``, byte for byte; a
    path file without device metadata takes the scene's rotations and gives the same to float rounding."""
    from radiomap.io import load_npz

    sc, p = tj
    sc.save(tmp_path / "scene")
    p.save(tmp_path / "trace.npz")
    csv = write_path_file(p, tmp_path / "paths.csv")
    bare = tmp_path / "bare.csv"
    lines = [ln for ln in csv.read_text().splitlines() if not ln.startswith("#")]
    head = lines[0].split(",")
    keep = [i for i, c in enumerate(head) if "_bs_" not in c and "_ue_" not in c]
    bare.write_text(f"# frequency_hz = {sc.frequency_hz!r}\n" + "\n".join(",".join(ln.split(",")[i] for i in keep)
                                                                       for ln in lines) + "\n")
    out = {}
    for name, f in (("trace", tmp_path / "trace.npz"), ("csv", csv), ("bare", bare)):
        assert main(["simulate", str(tmp_path / "scene"), "--paths", str(f), "--kind", "ofdm", "--stride", "64",
                     "-o", str(tmp_path / f"obs_{name}.npz"), "-q", "--dtype", "complex128"]) == 0
        out[name] = load_npz(tmp_path / f"obs_{name}.npz", "radiomap.observations")
    assert np.array_equal(out["trace"]["Y"], out["csv"]["Y"])
    y, z = out["trace"]["Y"], out["bare"]["Y"]
    assert y.shape == z.shape and np.abs(y - z).max() <= 1e-9 * np.abs(y).max()
