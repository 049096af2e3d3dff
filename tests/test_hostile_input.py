"""Hostile and broken input (issue 12): no code from data files, no deleted user files, clear errors.

Every test here reproduces one case of the issue: a crafted file that would run code (a marker file
shows whether it did), an output folder that holds the user's files, or a loader input that used to
crash, hang, allocate without bound or pass silently.
"""
import hashlib
import json
import os
import pickle
import zipfile
from pathlib import Path

import numpy as np
import pytest

import radiomap as rm
from radiomap.cli import main
from radiomap.io import MANIFEST, atomic_path, check_output_dir, output_dir

MARKER_CODE = "import pathlib; pathlib.Path({path!r}).write_text('ran')"


class _Payload:
    """Unpickling this runs ``exec(code)``: the classic pickle payload."""

    def __init__(self, code):
        self.code = code

    def __reduce__(self):
        return (exec, (self.code,))


def _tiny_scene(folder: Path) -> Path:
    s = rm.Scene(name="tiny", frequency_hz=28e9)
    s.add_box("b", center=(20, 0, 5), size=(4, 20, 10), material="concrete")
    s.add_base_station((0, 5, 1.5))
    s.add_trajectory([[0, -5, 1.5], [0, -3, 1.5]])
    s.save(folder)
    return folder


def _tree(folder: Path) -> dict:
    """Relative path -> sha256 of every file under ``folder`` (radiomap's own outputs excluded by the caller)."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


# --------------------------------------------------------------------------------------- no code from data
def test_crafted_checkpoint_never_runs_code(tmp_path, capsys):
    marker = tmp_path / "marker"
    ck = tmp_path / "model.pt"
    ck.write_bytes(pickle.dumps({"format": "radiomap.learned", "x": _Payload(MARKER_CODE.format(path=str(marker)))}))
    data = tmp_path / "eval.npz"
    data.write_bytes(b"")
    assert main(["learn", "eval", str(ck), str(data)]) == 2
    err = capsys.readouterr().err
    assert "old pickled checkpoint" in err and "radiomap learn convert" in err and str(ck) in err
    assert len(err.strip().splitlines()) == 1
    # the torch.save flavour (a zip holding data.pkl) is refused as well, also on resume
    import torch

    torch.save({"format": "radiomap.learned", "x": _Payload(MARKER_CODE.format(path=str(marker)))}, ck)
    assert main(["learn", "eval", str(ck), str(data)]) == 2
    assert main(["learn", "train", str(data), "-o", str(ck), "--resume"]) == 2
    assert not marker.exists()


def test_crafted_run_record_never_runs_code(tmp_path, capsys):
    marker = tmp_path / "marker"
    out = tmp_path / "pb"
    (out / "runs").mkdir(parents=True)
    (out / MANIFEST).write_text(json.dumps({"entries": ["runs"]}))
    (out / "runs" / "run_000000.pkl").write_bytes(pickle.dumps(_Payload(MARKER_CODE.format(path=str(marker)))))
    args = ["reproduce", "pilot-based", "--out", str(out), "--runs", "1", "--measurements", "true-noisy",
            "--scheduler", "sync", "--ue-stride", "8", "--no-progress", "--no-figures"]
    assert main(args) == 2
    assert "old pickled run record" in capsys.readouterr().err
    assert not marker.exists()


def test_scene_scripts_run_only_when_named(tmp_path, capsys):
    marker = tmp_path / "marker"
    d = tmp_path / "scene"
    d.mkdir()
    (d / "build.py").write_text(MARKER_CODE.format(path=str(marker)) + "\n")
    assert main(["learn", "dataset", str(d), "-o", str(tmp_path / "ds.npz"), "-n", "4"]) == 2
    err = capsys.readouterr().err
    assert "never run implicitly" in err and "radiomap scene build" in err
    for cmd in (["trace", str(d), "-o", str(tmp_path / "p.npz")], ["scene", "info", str(d)]):
        main(cmd)
    assert not marker.exists()
    # a scene folder with scene.toml and build.py: the script is not run either
    _tiny_scene(d)
    assert main(["trace", str(d), "-o", str(tmp_path / "p.npz"), "--max-order", "0"]) == 0
    assert not marker.exists()


# --------------------------------------------------------------------------------------- outputs never destroy inputs
@pytest.fixture()
def inputs(tmp_path):
    scene = _tiny_scene(tmp_path / "scene")
    paths = rm.trace(rm.Scene.load(scene), max_order=1)
    from radiomap.mapping import RadioCloud

    rng = np.random.default_rng(0)
    pts = np.vstack([rng.normal((18, y, 5), 0.2, (8, 3)) for y in (-5, 0, 5)])
    cloud = RadioCloud(pts, bs=np.zeros(len(pts), int), ue=np.zeros(len(pts), int),
                       bs_position=np.tile([0, 5, 1.5], (len(pts), 1)), ue_position=np.tile([0, -5, 1.5], (len(pts), 1)))
    from radiomap.datasets import load_kampusareena, save_measurements

    meas = load_kampusareena()
    meas = meas[0] if isinstance(meas, tuple) else meas
    return {"scene": scene, "paths": paths, "cloud": cloud, "meas": meas, "save_meas": save_measurements}


def _commands(kind: str, input_path: Path, out: Path) -> list[str]:
    return {"map": ["map", str(input_path), "-o", str(out), "--min-points", "3"],
            "slam": ["slam", str(input_path), "-o", str(out), "--no-progress"],
            "trace": ["trace", str(input_path), "-o", str(out), "--max-order", "0"],
            "reproduce": ["reproduce", "pilot-based", "--out", str(out), "--runs", "1", "--measurements", "true-noisy",
                          "--scheduler", "sync", "--ue-stride", "8", "--no-progress", "--no-figures",
                          "--scene", str(input_path)]}[kind]


def _input_for(kind: str, folder: Path, inputs: dict) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    if kind == "map":
        return inputs["cloud"].save(folder / "ips.ply")
    if kind == "slam":
        return inputs["save_meas"](folder / "in.csv", inputs["meas"])
    import shutil

    dst = folder / "scn"
    shutil.copytree(inputs["scene"], dst)
    return dst


@pytest.mark.parametrize("kind", ["map", "slam", "trace", "reproduce"])
def test_output_on_user_folder_input_folder_and_parent(kind, inputs, tmp_path, monkeypatch, capsys):
    user = tmp_path / "user"
    user.mkdir()
    (user / "thesis.tex").write_text("years of work")
    (user / "data").mkdir()
    (user / "data" / "raw.bin").write_bytes(os.urandom(64))
    inp = _input_for(kind, tmp_path / "in", inputs)
    before_user, before_in = _tree(user), _tree(tmp_path / "in")
    # 1. a folder holding the user's files (for trace: the folder itself as -o, which is not a file)
    assert main(_commands(kind, inp, user)) == 2
    assert "error" in capsys.readouterr().err
    # 2. the input's own folder (and, for trace, the input's scene.toml)
    target = inp.parent if kind in ("map", "slam") else inp
    assert main(_commands(kind, inp, target)) == 2
    if kind == "trace":
        assert main(_commands(kind, inp, inp / "scene.toml")) == 2
    # 3. '..' seen from a working directory inside the user's folder
    monkeypatch.chdir(user / "data")
    assert main(_commands(kind, inp, Path(".."))) == 2
    assert main(_commands(kind, inp, Path("."))) == 2
    assert _tree(user) == before_user and _tree(tmp_path / "in") == before_in
    monkeypatch.chdir(tmp_path)
    # --force writes beside the user's files and keeps them (never for the input's folder or '..')
    if kind != "trace":
        assert main(_commands(kind, inp, user) + ["--force"]) == 0
        assert all(_tree(user)[k] == v for k, v in before_user.items())
        assert main(_commands(kind, inp, target) + ["--force"]) == 2
        monkeypatch.chdir(user / "data")
        assert main(_commands(kind, inp, Path("..")) + ["--force"]) == 2
        monkeypatch.chdir(tmp_path)
        # a second run replaces radiomap's own entries only
        listed = json.loads((user / MANIFEST).read_text())["entries"]
        assert "thesis.tex" not in listed and "data" not in listed and listed
        assert main(_commands(kind, inp, user)) == 0
        assert all(_tree(user)[k] == v for k, v in before_user.items())
    assert _tree(tmp_path / "in") == before_in


def test_output_dir_replaces_only_listed_entries(tmp_path):
    out = tmp_path / "o"
    with output_dir(out) as tmp:
        (tmp / "a.txt").write_text("1")
        (tmp / "sub").mkdir()
        (tmp / "sub" / "x").write_text("x")
    (out / "mine.txt").write_text("user")
    with output_dir(out) as tmp:  # a manifest: allowed; the user's file is kept, 'sub' is dropped
        (tmp / "a.txt").write_text("2")
    assert sorted(p.name for p in out.iterdir()) == [MANIFEST, "a.txt", "mine.txt"]
    assert (out / "a.txt").read_text() == "2"
    with pytest.raises(ValueError, match="mine.txt.*radiomap did not write"):
        with output_dir(out) as tmp:
            (tmp / "mine.txt").write_text("overwrite?")
    assert (out / "mine.txt").read_text() == "user"
    with pytest.raises(RuntimeError):
        with output_dir(out) as tmp:
            (tmp / "a.txt").write_text("3")
            raise RuntimeError("fail")
    assert (out / "a.txt").read_text() == "2"
    assert not [p for p in out.iterdir() if ".tmp" in p.name]
    with pytest.raises(ValueError, match="not empty and was not written by radiomap"):
        check_output_dir(tmp_path)


def test_killed_writer_temporaries_are_cleaned_on_the_next_run(tmp_path):
    import subprocess
    import sys

    f = tmp_path / "paths.npz"
    code = (f"from radiomap.io import atomic_path; import os, signal\n"
            f"with atomic_path({str(f)!r}) as t:\n    t.write_bytes(b'half'); os.kill(os.getpid(), signal.SIGKILL)\n")
    subprocess.run([sys.executable, "-c", code], check=False)
    assert [p.name for p in tmp_path.iterdir() if ".tmp" in p.name]  # left behind by the killed run
    with atomic_path(f) as t:
        t.write_bytes(b"good")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["paths.npz"]


# --------------------------------------------------------------------------------------- clouds before Open3D
def _ply_header(n, props, fmt="binary_little_endian"):
    return (f"ply\nformat {fmt} 1.0\nelement vertex {n}\n" + "".join(f"property {t} {p}\n" for t, p in props)
            + "end_header\n").encode()


@pytest.mark.parametrize("case", ["int_over_double", "huge_count", "cut", "negative", "trailing", "no_xyz"])
def test_lying_ply_headers_are_refused_before_reading(tmp_path, case, capsys):
    pts = np.random.default_rng(0).normal(size=(100, 3))
    body = pts.astype("<f8").tobytes()
    header = {"int_over_double": _ply_header(100, [("int", "x"), ("int", "y"), ("int", "z")]),
              "huge_count": _ply_header(100_000_000, [("double", c) for c in "xyz"]),
              "cut": _ply_header(100, [("double", c) for c in "xyz"]),
              "negative": _ply_header(-1, [("double", c) for c in "xyz"]),
              "trailing": _ply_header(99, [("double", c) for c in "xyz"]),
              "no_xyz": _ply_header(100, [("double", c) for c in "abc"])}[case]
    f = tmp_path / "c.ply"
    f.write_bytes(header + (body[: len(body) * 3 // 4] if case == "cut" else body))
    with pytest.raises(ValueError, match=str(f)):
        rm.mapping.RadioCloud.load(f)
    assert main(["map", str(f), "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert str(f) in err and len(err.strip().splitlines()) == 1 and not (tmp_path / "out").exists()


def test_pcd_header_cut_and_lying_counts(tmp_path):
    from radiomap.mapping import RadioCloud

    c = RadioCloud(np.random.default_rng(1).normal(size=(20, 3)), bs=np.arange(20))
    good = c.save(tmp_path / "c.pcd").read_bytes()
    i = good.index(b"SIZE") + 3
    for name, data in (("cut", good[:i]), ("points", good.replace(b"POINTS 20", b"POINTS 2000000000")),
                       ("size", good.replace(b"SIZE 8 8 8 4", b"SIZE 8 8 8 3")), ("short", good[:-10])):
        f = tmp_path / f"{name}.pcd"
        f.write_bytes(data)
        for _ in range(3):  # the same outcome every time
            with pytest.raises(ValueError, match=str(f)):
                RadioCloud.load(f)
    np.testing.assert_array_equal(RadioCloud.load(tmp_path / "c.pcd").points, c.points)


def test_ascii_ply_and_nonfinite_points_are_carried(tmp_path):
    from radiomap.mapping import RadioCloud

    f = tmp_path / "a.ply"
    f.write_bytes(_ply_header(3, [("float", "x"), ("float", "y"), ("float", "z"), ("int", "bs")], "ascii")
                  + b"0 0 0 1\n1 2 3 0\nnan 1 1 2\n")
    c = RadioCloud.load(f)
    assert len(c) == 3 and np.isnan(c.points[2, 0]) and c.attr("bs")[:, 0].tolist() == [1, 0, 2]


# --------------------------------------------------------------------------------------- scenes and Mitsuba
def test_scene_files_checked_at_load(tmp_path):
    d = _tiny_scene(tmp_path / "s")
    text = (d / "scene.toml").read_text()
    cases = {"frequency_hz = 28000000000.0": ["frequency_hz = inf", "frequency_hz = 1e-320", 'frequency_hz = "x"'],
             "-5.0,": ["1e300,"],
             'kind = "ura"': ['kind = "bogus"']}
    bad = []
    for old, news in cases.items():
        assert old in text, old
        bad += [text.replace(old, new, 1) for new in news]
    bad.append(text.replace('kind = "ura"', 'kind = "ura"\nnx = 2147483648', 1))
    bad.append(text.replace('mesh = "meshes/b.ply"', 'mesh = "../../x.ply"'))
    bad.append(text.replace('mesh = "meshes/b.ply"', 'mesh = "/etc/passwd"'))
    bad.append("")
    for t in bad:
        (d / "scene.toml").write_text(t)
        with pytest.raises(rm.scene.SceneError, match=str(d)):
            rm.Scene.load(d)
    (d / "scene.toml").write_text(text)
    outside = tmp_path / "elsewhere.ply"
    (d / "meshes" / "b.ply").rename(outside)
    (d / "scene.toml").write_text(text.replace('mesh = "meshes/b.ply"', f'mesh = "{outside}"'))
    with pytest.raises(rm.scene.SceneError, match="leaves the folder"):
        rm.Scene.load(d)
    assert len(rm.Scene.load(d, allow_outside_paths=True).objects) == 1


def test_scene_without_devices_is_not_traced(tmp_path, capsys):
    s = rm.Scene(name="empty")
    s.add_box("b", center=(0, 0, 5), size=(2, 2, 10))
    s.save(tmp_path / "s")
    assert main(["trace", str(tmp_path / "s"), "-o", str(tmp_path / "p.npz")]) == 2
    assert "nothing to trace" in capsys.readouterr().err and not (tmp_path / "p.npz").exists()


def test_scene_array_kinds_match_the_channel():
    from radiomap.channel import arrays
    from radiomap.scene.validation import ARRAY_KINDS

    for kind in ARRAY_KINDS:
        arrays.array_from_dict({"kind": kind, **({"n": 2} if kind == "ula" else {}),
                                **({"positions_wl": [[0, 0, 0]]} if kind == "custom" else {})})
    with pytest.raises(ValueError):
        arrays.array_from_dict({"kind": "not-a-kind"})


@pytest.mark.parametrize("xml", [
    '<?xml version="1.0" encoding="latin-9"?><scene version="2.1.0"/>',
    '<?xml version="1.0"?><!DOCTYPE s [<!ENTITY a "aaaaaaaaaa"><!ENTITY b "&a;&a;&a;&a;">]><scene>&b;</scene>',
    '<?xml version="1.0"?><!DOCTYPE s [<!ENTITY x SYSTEM "file:///etc/passwd">]><scene>&x;</scene>',
    '<scene version="2.1.0"><shape type="ply"><string name="filename" value="../../outside.ply"/></shape></scene>',
])
def test_mitsuba_reader_refuses_hostile_xml(tmp_path, xml):
    f = tmp_path / "scene.xml"
    f.write_text(xml, encoding="latin-1")
    with pytest.raises(rm.scene.SceneError, match=str(f)):
        rm.Scene.from_mitsuba(f)


# --------------------------------------------------------------------------------------- paths files
def _paths_file(tmp_path, **change):
    from radiomap.io import save_npz
    from radiomap.tracing.paths import META_FIELDS, PATH_FIELDS

    s = rm.Scene.load(_tiny_scene(tmp_path / "s"))
    p = rm.trace(s, max_order=1)
    arrays = {k: getattr(p, k) for k in PATH_FIELDS}
    arrays.update({k: np.asarray(getattr(p, k)) for k in META_FIELDS})
    arrays.update(change)
    return save_npz(tmp_path / "p.npz", "radiomap.paths", arrays), s


@pytest.mark.parametrize("change", [
    {"frequency_hz": np.array([28e9, 28e9])}, {"frequency_hz": np.array(np.inf)}, {"frequency_hz": np.array(1e-320)},
    {"ue_trajectory": np.zeros(0, np.int64)}, {"delay_s": "big"}, {"gain": "nan"}, {"bs": "oob"},
    {"aod": "complex"}, {"bs_rotations": "garbage"},
])
def test_paths_file_checks(tmp_path, change, capsys):
    f, _ = _paths_file(tmp_path)
    with np.load(f) as z:
        a = {k: z[k] for k in z.files if not k.startswith("__")}
    key, v = next(iter(change.items()))
    if isinstance(v, str):
        x = a[key].copy()
        x = {"big": lambda: np.full_like(x, 1e308), "nan": lambda: np.where(np.arange(len(x)) == 0, np.nan, x),
             "oob": lambda: x + 5, "complex": lambda: x + 1j,
             "garbage": lambda: x * 3.0}[v]()
        v = x
    f, _ = _paths_file(tmp_path, **{key: v})
    with pytest.raises(ValueError, match=f"{f}: field '{key}'"):
        rm.Paths.load(f)
    assert main(["simulate", str(tmp_path / "s"), "--paths", str(f), "--kind", "cir", "-o",
                 str(tmp_path / "o.npz")]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


# --------------------------------------------------------------------------------------- configs
@pytest.mark.parametrize("body, match", [
    ("[trace]\nchunk = inf\n", "expected an integer"),
    ("[trace]\nmin_gain_db = \"x\"\n", "min_gain_db"),
    ("[trace]\nmax_length_m = nan\n", "finite"),
    ("[trace]\nscatter = 1\n", "true or false"),
    ("[trace]\nchunk = 9223372036854775807\n", r"integer in \["),
])
def test_config_values_typed_at_load(tmp_path, body, match):
    from radiomap.config import load_config
    from radiomap.tracing import TraceConfig

    f = tmp_path / "c.toml"
    f.write_text(body)
    with pytest.raises(ValueError, match=match):
        load_config(TraceConfig, f)


def test_snapshot_config_bounds_and_candidate_limit():
    from radiomap.config import config_from_dict
    from radiomap.slam import SnapshotConfig
    from radiomap.slam.candidates import SnapshotLimitError, path_subsets, snapshot_candidates

    with pytest.raises(ValueError, match="n_orientations"):
        config_from_dict(SnapshotConfig, {"n_orientations": 10**9})
    with pytest.raises(SnapshotLimitError, match="MAX_SNAPSHOT_CANDIDATES"):
        path_subsets(2500, 4)
    z = np.column_stack([np.linspace(5, 50, 30), np.zeros(30), np.zeros(30)])
    with pytest.raises(SnapshotLimitError):
        snapshot_candidates(z, np.zeros(30), np.zeros(3), np.linspace(-3, 3, 360), path_subsets(30, 4))


def test_measurement_files_bounded(tmp_path):
    from radiomap.datasets import load_measurements

    f = tmp_path / "m.csv"
    f.write_text("step,range_m,aod_rad,aoa_rad,power_db,bs_x,bs_y,bs_heading_rad\n"
                 "2147483648,10,0.1,0.2,-40,0,0,0\n")
    with pytest.raises(ValueError, match=str(f)):
        load_measurements(f)
    f.write_text("step,range_m,aod_rad,aoa_rad,power_db,bs_x,bs_y,bs_heading_rad\n0,1e308,0.1,0.2,-40,0,0,0\n")
    with pytest.raises(ValueError, match="range_m"):
        load_measurements(f)


# --------------------------------------------------------------------------------------- checkpoints
@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    from radiomap.learning import LearnModelConfig, LearnTrainConfig, train

    d = tmp_path_factory.mktemp("ck")
    rng = np.random.default_rng(0)
    n, z, m = 8, 16, 4
    data = {"cir": (rng.normal(size=(n, z, 4)) + 1j * rng.normal(size=(n, z, 4))).astype(np.complex64),
            "bs_range_m": rng.uniform(5, 50, (n, m)), "bs_mask": np.eye(m, dtype=bool)[rng.integers(0, m, n)],
            "rp_range_m": rng.uniform(5, 50, (n, m)), "rp_mask": rng.random((n, m)) < 0.3}
    mcfg = LearnModelConfig.preset("tiny", n_samples=z, n_directions=m, patch=4, max_range_m=60.0)
    train(data, mcfg, LearnTrainConfig.preset("tiny", epochs=1, threads=1), d / "m.pt", progress=False)
    return d / "m.pt", mcfg


def _rewrite(src, dst, fn):
    with np.load(src) as z:
        a = {k: z[k] for k in z.files}
    fn(a)
    with open(dst, "wb") as fh:
        np.savez(fh, **a)
    return dst


def test_checkpoint_checks(checkpoint, tmp_path):
    from radiomap.learning import CheckpointError, load_checkpoint

    ck, mcfg = checkpoint
    load_checkpoint(ck, mcfg)
    first = next(k for k in np.load(ck).files if k.startswith("model:"))

    def nan_weight(a):
        a[first] = a[first].copy()
        a[first].flat[0] = np.nan

    def header(key, value):
        def fn(a):
            h = json.loads(str(a["header"]))
            h["model_config"][key] = value
            a["header"] = np.array(json.dumps(h))
        return fn

    cases = {"nan": (nan_weight, "non-finite"), "missing": (lambda a: a.pop(first), "missing"),
             "layers": (header("n_encoder_layers", 10**9), "n_encoder_layers"),
             "float": (header("d_model", 16.5), "expected an integer"),
             "shape": (header("ff_dim", 64), "must have shape")}
    for name, (fn, match) in cases.items():
        f = _rewrite(ck, tmp_path / f"{name}.pt", fn)
        with pytest.raises(CheckpointError, match=match):
            load_checkpoint(f)
    raw = bytearray(ck.read_bytes())
    with zipfile.ZipFile(ck) as zf:
        info = zf.getinfo(first + ".npy")
    raw[info.header_offset + 30 + len(info.filename) + info.extra.__len__() + 200] ^= 0x10  # flip one bit
    (tmp_path / "flip.pt").write_bytes(bytes(raw))
    with pytest.raises(CheckpointError, match="flip.pt"):
        load_checkpoint(tmp_path / "flip.pt")


def test_same_command_same_bytes_apart_from_timings(inputs, tmp_path):
    csv = inputs["save_meas"](tmp_path / "in.csv", inputs["meas"])
    cloud = inputs["cloud"].save(tmp_path / "ips.ply")
    for cmd in (["slam", str(csv), "--no-progress"], ["map", str(cloud), "--min-points", "3"]):
        outs = []
        out = tmp_path / cmd[0]  # the same command twice: the same output folder (its path is in the provenance)
        for k in range(2):
            assert main(cmd[:2] + ["-o", str(out)] + cmd[2:]) == 0
            outs.append(_tree(out))
            assert (out / "timings.json").exists()
        for o in outs:
            o.pop("timings.json")
        assert outs[0] == outs[1], cmd[0]


def test_killed_output_dir_run_does_not_block_the_next(tmp_path):
    import subprocess
    import sys

    out = tmp_path / "o"
    code = (f"from radiomap.io import output_dir; import os, signal\n"
            f"with output_dir({str(out)!r}) as t:\n    (t / 'a').write_text('1'); os.kill(os.getpid(), signal.SIGKILL)\n")
    subprocess.run([sys.executable, "-c", code], check=False)
    assert [p.name for p in out.iterdir()] and not (out / MANIFEST).exists()
    with output_dir(out) as t:
        (t / "a").write_text("2")
    assert sorted(p.name for p in out.iterdir()) == [MANIFEST, "a"]


def test_cloud_attributes_inf_refused_nan_carried_and_stated(tmp_path, capsys):
    from radiomap.io import save_npz
    from radiomap.mapping import RadioCloud

    pts = np.vstack([np.random.default_rng(2).normal((18, y, 5), 0.2, (8, 3)) for y in (-5, 0, 5)])
    p = np.full(len(pts), -60.0)
    for name, arrays, ok in (("inf", {"attr_power_db": np.where(np.arange(len(p)) == 3, np.inf, p)}, False),
                             ("big", {"attr_ue": np.full(len(p), 2**40)}, False),
                             ("nan", {"attr_power_db": np.where(np.arange(len(p)) == 3, np.nan, p)}, True)):
        f = save_npz(tmp_path / f"{name}.npz", "radiomap.cloud", {"points": pts, **arrays})
        out = tmp_path / f"out_{name}"
        assert main(["map", str(f), "-o", str(out), "--min-points", "3", "--no-occlusion"]) == (0 if ok else 2)
        err = capsys.readouterr().err
        if ok:
            assert json.loads((out / "summary.json").read_text())["nan_attributes"] == {"power_db": 1}
        else:
            assert str(f) in err and not out.exists()
    assert len(RadioCloud.load(tmp_path / "nan.npz")) == len(pts)


def test_slam_step_over_the_candidate_limit_names_the_file(tmp_path, capsys):
    rows = ["step,range_m,aod_rad,aoa_rad,power_db,bs_x,bs_y,bs_heading_rad"]
    rows += [f"0,{10 + i},{0.1 * i - 1},{0.05 * i},-50,0,0,0" for i in range(30)]
    f = tmp_path / "m.csv"
    f.write_text("\n".join(rows) + "\n")
    assert main(["slam", str(f), "-o", str(tmp_path / "o"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert str(f) in err and "MAX_SNAPSHOT_CANDIDATES" in err and len(err.strip().splitlines()) == 1


def test_infinite_process_noise_is_refused():
    """Regression (long fuzz run, seed 2027 case 3464): an inf in [snapshot_filter.nn] process_noise wrote a
    non-finite filter covariance."""
    from radiomap.slam import GMPHDConfig, NNFilterConfig

    with pytest.raises(ValueError, match="process_noise must be 4 finite non-negative variances"):
        NNFilterConfig(process_noise=(0.1, float("inf"), 0.01, 33.0))
    with pytest.raises(ValueError, match="process_noise_m2 must be 2 finite"):
        GMPHDConfig(process_noise_m2=(float("nan"), 0.1))
