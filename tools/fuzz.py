"""Seeded mutation fuzzer over every radiomap loader, each case run through the command a user would run.

Usage::

    python tools/fuzz.py --cases 10000 [--seed 0] [--loaders scene,cloud_ply,...] [--time-limit 60]
                         [--memory-limit-gb 2] [--workdir DIR] [--failures FILE]

For each loader a small valid seed file (or folder) is made once: a scene folder, its Mitsuba export,
a paths file, clouds as binary and ascii PLY, binary and ascii PCD and npz, SLAM measurements as CSV
and npz, TOML configs, a learned checkpoint with its evaluation set, a sweep run record. Each case
copies one seed, mutates it with a seeded operator (bit flips, truncation, deleted / repeated /
random spans, numbers replaced by special values such as ``-1``, ``1e308``, ``inf``, ``nan``,
``2147483648``, lines deleted or repeated, XML entities and encodings, npz members with other dtypes,
shapes or non-finite values, dropped or added members) and runs the matching ``radiomap`` command in a
child process forked from this one (the libraries are imported once), with per-case limits: a
wall-clock limit (``--time-limit``, 60 s) and an address-space limit of ``--memory-limit-gb`` (2 GB)
above this process's, set with ``resource.setrlimit`` in the child.

Each case is classified as

* ``clear error``: exit status 2 and exactly one ``radiomap CMD: error: ...`` line naming the file;
* ``accepted``: exit status 0 and every output finite (NaN only where a format documents it:
  the interaction-point padding and unknown fields of a paths file, points a cloud carried in with
  ``n_nonfinite`` stated in summary.json, SLAM steps without an estimate);
* ``traceback``: an exception radiomap did not turn into a clear error;
* ``unclear error``: exit status 2 whose message does not name the file or is not one line;
* ``garbage``: exit status 0 with a non-finite value in an output, or accepted input of a mutation
  that cannot be valid (a cut binary file);
* ``over limit``: killed by the time limit, a MemoryError or an address-space failure;
* ``abort``: the child died by a signal (SIGABRT, SIGSEGV, ...).

It prints a table (one row per loader, and the total) and exits 1 when a case was not a clear error
or accepted. ``--failures FILE`` writes one JSON line per such case (loader, operator, command, tail of
stderr) and keeps its input under ``--workdir``.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import resource
import shutil
import signal
import sys
import tempfile
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

CHILD_ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MPLBACKEND": "Agg",
             "RADIOMAP_NO_3D": "1"}
"""Environment of every case (set in the forked child, and by :func:`main` for the whole run)."""

SPECIAL_NUMBERS = ["-1", "0", "1", "-0.0", "1e308", "-1e308", "1e-320", "inf", "-inf", "nan", "2147483648",
                   "9223372036854775807", "-2147483649", "1e300", "3.5", "\"x\"", "[]", "true", "1e9", "65536",
                   "4294967296", "100000000"]
CATEGORIES = ["clear error", "accepted", "traceback", "unclear error", "garbage", "over limit", "abort"]


# ------------------------------------------------------------------------------------------------ seeds
def _tiny_scene(folder: Path) -> Path:
    import radiomap as rm

    s = rm.Scene(name="tiny", frequency_hz=28e9)
    s.add_box("b", center=(20, 0, 5), size=(4, 20, 10), material="brick")
    s.add_walls("w", [[[-15, -10], [-15, 10]]], height=8, material="concrete")
    s.add_base_station((0, 5, 1.5), array={"kind": "ura", "nx": 2, "nz": 2})
    s.add_trajectory([[0, -5, 1.5], [0, -3, 1.5], [1, -1, 1.5]], array={"kind": "ue2x2"})
    s.save(folder)
    return folder


def make_seeds(root: Path) -> dict[str, dict]:
    """Valid inputs for every loader: name -> {"path": the file to mutate, "seed": folder to copy, "argv": fn}."""
    import radiomap as rm
    from radiomap.datasets import load_kampusareena, save_measurements
    from radiomap.mapping import RadioCloud

    root.mkdir(parents=True, exist_ok=True)
    scene = _tiny_scene(root / "scene")
    sc = rm.Scene.load(scene)
    sc.to_mitsuba(root / "mitsuba")
    paths = rm.trace(sc, max_order=1)
    paths.save(root / "paths" / "paths.npz")
    rng = np.random.default_rng(0)
    pts = np.vstack([rng.normal((18, y, 5), 0.3, (10, 3)) for y in (-6, 0, 6)])
    n = len(pts)
    cloud = RadioCloud(pts, bs=np.zeros(n, int), ue=rng.integers(0, 3, n), power_db=-rng.uniform(60, 90, n),
                       bs_position=np.tile([0, 5, 1.5], (n, 1)), ue_position=np.tile([0, -5, 1.5], (n, 1)))
    for name in ("cloud_ply", "cloud_pcd", "cloud_npz"):
        (root / name).mkdir()
    cloud.save(root / "cloud_ply" / "c.ply")
    RadioCloud(pts, bs=np.zeros(n, int), power_db=-rng.uniform(60, 90, n)).save(root / "cloud_pcd" / "c.pcd")
    cloud.save(root / "cloud_npz" / "c.npz")
    (root / "cloud_ply_ascii").mkdir()
    hdr = ("ply\nformat ascii 1.0\nelement vertex %d\nproperty double x\nproperty double y\nproperty double z\n"
           "property int bs\nend_header\n" % n)
    (root / "cloud_ply_ascii" / "c.ply").write_text(hdr + "".join(f"{p[0]:.6f} {p[1]:.6f} {p[2]:.6f} 0\n" for p in pts))
    (root / "cloud_pcd_ascii").mkdir()
    (root / "cloud_pcd_ascii" / "c.pcd").write_text(
        "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z bs\nSIZE 8 8 8 4\nTYPE F F F I\nCOUNT 1 1 1 1\nWIDTH %d\nHEIGHT 1\n"
        "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS %d\nDATA ascii\n" % (n, n)
        + "".join(f"{p[0]:.6f} {p[1]:.6f} {p[2]:.6f} 0\n" for p in pts))
    meas = load_kampusareena()
    meas = meas[0] if isinstance(meas, tuple) else meas
    from radiomap.datasets import SlamMeasurements

    keep = meas.step < 6
    small = SlamMeasurements(meas.bs_pose[:6], meas.step[keep], meas.range_m[keep], meas.aod_rad[keep],
                             meas.aoa_rad[keep], meas.power_db[keep], ue_state=meas.ue_state[:6])
    for name, suf in (("slam_csv", "csv"), ("slam_npz", "npz")):
        (root / name).mkdir()
        save_measurements(root / name / f"m.{suf}", small)
    from radiomap.config import dump_configs

    (root / "config_trace").mkdir()
    (root / "config_trace" / "c.toml").write_text(dump_configs(["trace"]))
    (root / "config_slam").mkdir()
    (root / "config_slam" / "c.toml").write_text(dump_configs(["snapshot_filter"]).replace("control = true",
                                                                                           "control = false"))
    _learn_seed(root / "checkpoint")
    _run_record_seed(root / "run_record", scene)
    return {
        "scene": {"seed": "scene", "target": "scene.toml|meshes/b.ply",
                  "argv": lambda d, o: ["trace", str(d), "-o", str(o / "p.npz"), "--max-order", "1"]},
        "mitsuba": {"seed": "mitsuba", "target": "scene.xml|meshes/b.ply|radiomap_devices.toml",
                    "argv": lambda d, o: ["scene", "convert", str(d / "scene.xml"), str(o / "sc")]},
        "paths": {"seed": "paths", "target": "paths.npz", "scene": str(scene),
                  "argv": lambda d, o: ["simulate", str(scene), "--paths", str(d / "paths.npz"), "--kind", "cir",
                                        "-o", str(o / "obs.npz")]},
        "cloud_ply": {"seed": "cloud_ply", "target": "c.ply",
                      "argv": lambda d, o: ["map", str(d / "c.ply"), "-o", str(o / "m"), "--min-points", "3"]},
        "cloud_ply_ascii": {"seed": "cloud_ply_ascii", "target": "c.ply",
                            "argv": lambda d, o: ["map", str(d / "c.ply"), "-o", str(o / "m"), "--min-points", "3"]},
        "cloud_pcd": {"seed": "cloud_pcd", "target": "c.pcd",
                      "argv": lambda d, o: ["map", str(d / "c.pcd"), "-o", str(o / "m"), "--min-points", "3"]},
        "cloud_pcd_ascii": {"seed": "cloud_pcd_ascii", "target": "c.pcd",
                            "argv": lambda d, o: ["map", str(d / "c.pcd"), "-o", str(o / "m"), "--min-points", "3"]},
        "cloud_npz": {"seed": "cloud_npz", "target": "c.npz",
                      "argv": lambda d, o: ["map", str(d / "c.npz"), "-o", str(o / "m"), "--min-points", "3"]},
        "slam_csv": {"seed": "slam_csv", "target": "m.csv",
                     "argv": lambda d, o: ["slam", str(d / "m.csv"), "-o", str(o / "s"), "--no-progress"]},
        "slam_npz": {"seed": "slam_npz", "target": "m.npz",
                     "argv": lambda d, o: ["slam", str(d / "m.npz"), "-o", str(o / "s"), "--no-progress"]},
        "config_trace": {"seed": "config_trace", "target": "c.toml",
                         "argv": lambda d, o: ["trace", str(scene), "--config", str(d / "c.toml"), "-o",
                                               str(o / "p.npz"), "--max-order", "1"]},
        "config_slam": {"seed": "config_slam", "target": "c.toml",
                        "argv": lambda d, o: ["slam", str(root / "slam_csv" / "m.csv"), "--config", str(d / "c.toml"),
                                              "-o", str(o / "s"), "--no-progress"]},
        "checkpoint": {"seed": "checkpoint", "target": "model.pt",
                       "argv": lambda d, o: ["learn", "eval", str(d / "model.pt"), str(d / "eval.npz"), "-o",
                                             str(o / "r.npz"), "--threads", "1"]},
        "run_record": {"seed": "run_record", "target": "runs/run_000000.npz",
                       "argv": lambda d, o: ["reproduce", "pilot-based", "--out", str(d), "--runs", "1",
                                             "--measurements", "true-noisy", "--scheduler", "sync", "--ue-stride", "8",
                                             "--no-progress", "--no-figures", "--scene", str(scene)]},
    }


def _learn_seed(folder: Path) -> None:
    from radiomap.learning import (LearnDataConfig, LearnModelConfig, LearnTrainConfig, generate_dataset, train)
    from radiomap.scenes import load as load_scene

    folder.mkdir(parents=True)
    sc = load_scene("two_buildings")
    ds = generate_dataset(sc, LearnDataConfig(n_examples=12, workers=1, seed=3), progress=False)
    ds.save(folder / "eval.npz")
    mcfg = LearnModelConfig.preset("tiny", n_samples=ds.cir.shape[1], n_directions=ds.bs_mask.shape[1])
    train(ds, mcfg, LearnTrainConfig.preset("tiny", epochs=1, threads=1, val_fraction=0.25), folder / "model.pt",
          progress=False)


def _run_record_seed(folder: Path, scene: Path) -> None:
    import contextlib
    import io

    from radiomap.cli import main

    with contextlib.redirect_stdout(io.StringIO()):
        code = main(["reproduce", "pilot-based", "--out", str(folder), "--runs", "1", "--measurements", "true-noisy",
                     "--scheduler", "sync", "--ue-stride", "8", "--no-progress", "--no-figures", "--scene", str(scene)])
    if code != 0:
        raise RuntimeError("could not make the run-record seed")


# ------------------------------------------------------------------------------------------------ mutations
def _is_text(data: bytes) -> bool:
    try:
        data[:4096].decode("utf-8")
        return True
    except UnicodeDecodeError:
        return False


def mutate_bytes(data: bytes, rng: np.random.Generator) -> tuple[bytes, str, bool]:
    """One byte-level mutation; returns (new bytes, operator name, whether the result cannot be valid)."""
    b = bytearray(data)
    n = len(b)
    op = rng.choice(["bitflip", "truncate", "delete", "insert", "repeat", "overwrite", "empty", "zero_tail"])
    if n == 0 or op == "empty":
        return b"", "empty", not _is_text(data)
    if op == "bitflip":
        for _ in range(int(rng.integers(1, 9))):
            i = int(rng.integers(0, n))
            b[i] ^= 1 << int(rng.integers(0, 8))
        return bytes(b), op, False
    i = int(rng.integers(0, n))
    j = min(n, i + int(rng.integers(1, max(2, n // 4))))
    if op == "truncate":
        return bytes(b[:i]), op, False
    if op == "delete":
        return bytes(b[:i] + b[j:]), op, False
    if op == "insert":
        return bytes(b[:i] + rng.integers(0, 256, int(rng.integers(1, 64)), dtype=np.uint8).tobytes() + b[i:]), op, False
    if op == "repeat":
        return bytes(b[:j] + b[i:j] * int(rng.integers(1, 4)) + b[j:]), op, False
    if op == "overwrite":
        fill = rng.choice([0, 255, -1])
        chunk = rng.integers(0, 256, j - i, dtype=np.uint8).tobytes() if fill < 0 else bytes([int(fill)]) * (j - i)
        return bytes(b[:i] + chunk + b[j:]), op, False
    return bytes(b[:i]) + b"\0" * (n - i), op, False


_NUM = re.compile(rb"(?<![A-Za-z_])-?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?")


def mutate_text(data: bytes, rng: np.random.Generator, kind: str) -> tuple[bytes, str, bool]:
    """One token- or line-level mutation of a text file (TOML, XML, CSV, ascii PLY / PCD headers)."""
    ops = ["number", "number", "number", "line_delete", "line_repeat", "line_swap", "string", "structure"]
    op = rng.choice(ops)
    if op == "number":
        nums = list(_NUM.finditer(data))
        if nums:
            m = nums[int(rng.integers(0, len(nums)))]
            new = SPECIAL_NUMBERS[int(rng.integers(0, len(SPECIAL_NUMBERS)))].encode()
            return data[:m.start()] + new + data[m.end():], "number", False
        op = "line_delete"
    lines = data.split(b"\n")
    if op in ("line_delete", "line_repeat", "line_swap") and len(lines) > 1:
        i = int(rng.integers(0, len(lines)))
        if op == "line_delete":
            del lines[i]
        elif op == "line_repeat":
            lines.insert(i, lines[i])
        else:
            j = int(rng.integers(0, len(lines)))
            lines[i], lines[j] = lines[j], lines[i]
        return b"\n".join(lines), op, False
    if op == "string":
        strs = list(re.finditer(rb'"([^"\n]*)"', data))
        if strs:
            m = strs[int(rng.integers(0, len(strs)))]
            new = rng.choice([b"", b"../../../etc/passwd", b"/etc/passwd", b"x" * 300, b"bogus", b"\xc3\x28",
                              b"meshes/../../x.ply", b"$undefined"])
            return data[:m.start(1)] + new + data[m.end(1):], "string", False
    extra = {"xml": [b'<?xml version="1.0" encoding="latin-9"?>', b'<!DOCTYPE scene [<!ENTITY a "aaaa">]>',
                     b'<!DOCTYPE s [<!ENTITY x SYSTEM "file:///etc/passwd">]>', b"<shape type='sphere'/>",
                     b"<" * 50, b"<transform name='to_world'><scale value='0'/></transform>"],
             "toml": [b"[x]\n[x]", b"nx = 2147483648", b"frequency_hz = inf", b"chunk = 1e400", b"= 1",
                      b"[[objects]]\nname = 'z'\nmesh = '/etc/passwd'"],
             "csv": [b"2147483648,1,0,0,-40,0,0,0", b"0,nan,0,0,-40,0,0,0", b"-1,1,0,0,-40,0,0,0", b",,,,,,,",
                     b"0,1,9,9,-40,0,0,0"],
             "ply": [b"element vertex -1", b"element vertex 100000000", b"property int x", b"format ascii 1.0",
                     b"property list uchar int vertex_indices"],
             "pcd": [b"POINTS 2000000000", b"SIZE 8 8 8 3", b"DATA binary_compressed", b"COUNT 1 1 1 9999"]}
    choices = extra.get(kind, extra["toml"])
    lines.insert(int(rng.integers(0, len(lines) + 1)), choices[int(rng.integers(0, len(choices)))])
    return b"\n".join(lines), "structure", False


def mutate_npz(path: Path, rng: np.random.Generator) -> tuple[bytes, str, bool]:
    """One member-level mutation of an npz: values, dtype, shape, a dropped or added member, a pickled member."""
    import io

    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    names = sorted(arrays)
    k = names[int(rng.integers(0, len(names)))]
    a = arrays[k]
    op = rng.choice(["values", "values", "dtype", "shape", "drop", "add", "empty", "pickle", "scalar"])
    if op == "values" and a.size and a.dtype.kind in "biufc":
        a = a.copy().astype(np.float64 if a.dtype.kind in "biu" and rng.random() < 0.3 else a.dtype)
        v = rng.choice([np.nan, np.inf, -np.inf, 1e308, -1e308, 2**31, -1, 0, 1e-320])
        idx = tuple(rng.integers(0, s) for s in a.shape)
        try:
            a[idx] = v
        except (OverflowError, ValueError):
            a[idx] = -1
        if rng.random() < 0.3:
            a = np.full_like(a, a[idx])
    elif op == "dtype":
        a = a.astype(rng.choice([np.complex128, np.int8, np.float32, np.bool_, np.uint64, np.str_]))
    elif op == "shape":
        a = a.reshape(-1) if a.ndim > 1 else (a[: len(a) // 2] if a.ndim else np.stack([a, a]))
        if rng.random() < 0.5 and a.ndim:
            a = np.concatenate([a, a])
    elif op == "drop":
        arrays.pop(k)
        a = None
    elif op == "add":
        arrays[f"extra_{int(rng.integers(0, 99))}"] = rng.normal(size=int(rng.integers(0, 10)))
    elif op == "empty":
        a = a[:0] if a.ndim else a
    elif op == "scalar":
        a = np.array(rng.choice([np.nan, 0.0, 1e308]))
    buf = io.BytesIO()
    if a is not None:
        arrays[k] = a
    if op == "pickle":
        arrays[k] = np.array([{"x": 1}, None], dtype=object)
        np.savez(buf, **arrays)  # allow_pickle is on for saving: the member is a pickle, which the loaders refuse
    else:
        np.savez(buf, **arrays)
    return buf.getvalue(), f"npz_{op}:{k}", op == "pickle"


def mutate_file(path: Path, rng: np.random.Generator) -> tuple[str, bool]:
    """Mutate ``path`` in place; returns (operator, whether the result cannot be valid)."""
    data = path.read_bytes()
    suf = path.suffix.lower()
    kind = {".xml": "xml", ".toml": "toml", ".csv": "csv", ".ply": "ply", ".pcd": "pcd"}.get(suf, "bin")
    r = rng.random()
    new = None
    if suf in (".npz", ".pt") and r < 0.6:
        try:
            new, op, invalid = mutate_npz(path, rng)
        except Exception:  # an earlier mutation broke the archive: mutate its bytes instead
            new = None
    if new is not None:
        pass
    elif (_is_text(data) or kind in ("ply", "pcd")) and r < 0.7 and kind != "bin":
        if kind in ("ply", "pcd") and not _is_text(data):  # binary body: mutate the header only
            end = data.find(b"end_header\n") + 11 if kind == "ply" else data.find(b"DATA") + data[data.find(b"DATA"):].find(b"\n") + 1
            head, op, invalid = mutate_text(data[:end], rng, kind)
            new = head + data[end:]
        else:
            new, op, invalid = mutate_text(data, rng, kind)
    else:
        new, op, invalid = mutate_bytes(data, rng)
        # a binary file cut short cannot be valid
        invalid = invalid or (op == "truncate" and kind in ("ply", "pcd", "bin") and not _is_text(data))
    path.write_bytes(new)
    return op, invalid


# ------------------------------------------------------------------------------------------------ running
@dataclass
class CaseResult:
    loader: str
    op: str
    category: str
    rc: int | None
    seconds: float
    stderr_tail: str = ""
    argv: list = field(default_factory=list)
    note: str = ""


def _vsz_bytes() -> int:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmSize:"):
                return int(line.split()[1]) * 1024
    return 0


def run_forked(argv: list[str], case_dir: Path, time_limit: float, memory_limit: int) -> tuple[int | None, int, float, bool]:
    """Run ``radiomap argv`` in a forked child with the limits; returns (exit code, signal, seconds, timed out)."""
    out = os.open(case_dir / "stdout.txt", os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    err = os.open(case_dir / "stderr.txt", os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    limit = _vsz_bytes() + memory_limit
    t0 = time.perf_counter()
    pid = os.fork()
    if pid == 0:  # child
        code = 1
        try:
            os.dup2(out, 1)
            os.dup2(err, 2)
            sys.stdout = open(1, "w", closefd=False)  # the parent's sys.stdout may be a capture (pytest)
            sys.stderr = open(2, "w", closefd=False)
            os.chdir(case_dir)
            os.environ.update(CHILD_ENV)
            resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
            resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
            from radiomap.cli import main

            code = int(main(argv) or 0)
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else 1
        except MemoryError:
            traceback.print_exc()
            code = 99
        except BaseException:
            traceback.print_exc()
            code = 1
        finally:
            try:
                sys.stdout.flush()
                sys.stderr.flush()
            finally:
                os._exit(code)
    os.close(out)
    os.close(err)
    deadline = t0 + time_limit
    timed_out = False
    while True:
        wpid, status = os.waitpid(pid, os.WNOHANG)
        if wpid:
            break
        if time.perf_counter() > deadline:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            timed_out = True
            status = signal.SIGKILL
            break
        time.sleep(0.005)
    secs = time.perf_counter() - t0
    if timed_out:
        return None, signal.SIGKILL, secs, True
    if os.WIFSIGNALED(status):
        return None, os.WTERMSIG(status), secs, False
    return os.WEXITSTATUS(status), 0, secs, False


_ALLOWED_NAN = {"points", "image", "length_m", "incidence_points"}


def nonfinite_outputs(out: Path, stdout: str) -> list[str]:
    """Non-finite values written to the outputs under ``out`` (and the printed JSON), minus the documented NaNs."""
    from radiomap.ply import read_ply

    bad = []
    for f in sorted(out.rglob("*")) if out.exists() else []:
        if not f.is_file():
            continue
        suf = f.suffix.lower()
        try:
            if suf == ".npz":
                with np.load(f, allow_pickle=False) as z:
                    for k in z.files:
                        a = z[k]
                        if a.dtype.kind in "fc" and not np.all(np.isfinite(a)):
                            if np.any(np.isinf(a)) or k not in _ALLOWED_NAN and not f.parent.name == "s":
                                bad.append(f"{f.name}:{k}")
            elif suf == ".json":
                if re.search(r"\b(NaN|-?Infinity)\b", f.read_text()):
                    bad.append(f.name)
            elif suf == ".csv":
                if re.search(r"(?i)(?<![a-z])-?inf(?![a-z])", f.read_text()):
                    bad.append(f.name)
            elif suf == ".ply":
                _, data = read_ply(f, elements=("vertex",))
                for k, v in data.get("vertex", {}).items():
                    if v.dtype.kind == "f" and not np.all(np.isfinite(v)):
                        summary = out / "m" / "summary.json"
                        info = json.loads(summary.read_text()) if summary.exists() else {}
                        stated = info.get("n_nonfinite", 0) > 0 if k in "xyz" else k in info.get("nan_attributes", {})
                        if not (f.name == "cloud.ply" and stated) or np.any(np.isinf(v)):
                            bad.append(f"{f.name}:{k}")
                        break
        except Exception as e:  # an output radiomap cannot read back is garbage too
            bad.append(f"{f.name}: unreadable ({type(e).__name__})")
    if re.search(r"\b(NaN|-?Infinity)\b", stdout):
        bad.append("stdout")
    return bad


def classify(rc, sig, timed_out, stderr: str, target_names: list[str], invalid: bool, bad: list[str]) -> tuple[str, str]:
    if timed_out:
        return "over limit", "time"
    if sig:
        return "abort", f"signal {sig}"
    if rc == 99 or "MemoryError" in stderr or "std::bad_alloc" in stderr or "Cannot allocate memory" in stderr:
        return "over limit", "memory"
    if "Traceback (most recent call last)" in stderr:
        return "traceback", stderr.strip().splitlines()[-1][:200]
    if rc == 0:
        if bad:
            return "garbage", "non-finite output: " + ", ".join(bad[:3])
        if invalid:
            return "garbage", "accepted an input that cannot be valid"
        return "accepted", ""
    errs = [ln for ln in stderr.splitlines() if re.match(r"radiomap [\w -]+: error: ", ln)]
    if rc == 2 and len(errs) == 1 and any(t in errs[0] for t in target_names):
        return "clear error", ""
    return "unclear error", (errs[0] if errs else stderr.strip()[-200:])[:200]


def fuzz(cases: int, seed: int = 0, loaders: list[str] | None = None, time_limit: float = 60.0,
         memory_limit_gb: float = 2.0, workdir: Path | None = None, failures: Path | None = None,
         progress: bool = True, only: set[int] | None = None) -> dict[str, dict[str, int]]:
    """Run ``cases`` cases spread evenly over ``loaders`` (or only the case numbers in ``only``, to replay
    cases of an earlier run exactly); returns loader -> category -> count."""
    own = workdir is None
    root = Path(tempfile.mkdtemp(prefix="radiomap-fuzz-")) if own else Path(workdir)
    try:
        seeds = make_seeds(root / "seeds")
        names = loaders or sorted(seeds)
        unknown = sorted(set(names) - set(seeds))
        if unknown:
            raise SystemExit(f"unknown loaders {unknown}; expected some of {sorted(seeds)}")
        table = {n: {c: 0 for c in CATEGORIES} | {"cases": 0, "max_s": 0.0} for n in names}
        fail_fh = open(failures, "w") if failures else None
        t_start = time.perf_counter()
        for i in range(cases):
            if only is not None and i not in only:
                continue
            name = names[i % len(names)]
            spec = seeds[name]
            rng = np.random.default_rng([seed, i])
            case = root / "cases" / f"{i:06d}"
            shutil.copytree(root / "seeds" / spec["seed"], case / "in", symlinks=True)
            (case / "out").mkdir()
            target = spec["target"].split("|")
            tfile = case / "in" / target[int(rng.integers(0, len(target)))]
            ops, invalid = [], False
            for _ in range(int(rng.choice([1, 1, 1, 2, 3]))):
                op, inv = mutate_file(tfile, rng)
                ops.append(op)
                invalid = invalid and inv if ops[:-1] else inv
            if name == "run_record":
                invalid = False  # a damaged record is computed again (documented), so any input may succeed
            argv = spec["argv"](case / "in", case / "out")
            rc, sig, secs, timed_out = run_forked(argv, case, time_limit, int(memory_limit_gb * 2**30))
            stderr = (case / "stderr.txt").read_text(errors="replace")
            stdout = (case / "stdout.txt").read_text(errors="replace")
            bad = nonfinite_outputs(case / "out", stdout) if rc == 0 else []
            if name == "run_record" and rc == 0:
                bad += nonfinite_outputs(case / "in", "")
            names_in_msg = [str(tfile), tfile.name, str(tfile.parent), str(case / "in")]
            cat, note = classify(rc, sig, timed_out, stderr, names_in_msg, invalid, bad)
            row = table[name]
            row[cat] += 1
            row["cases"] += 1
            row["max_s"] = max(row["max_s"], secs)
            if cat not in ("clear error", "accepted") and fail_fh:
                fail_fh.write(json.dumps({"case": i, "loader": name, "ops": ops, "category": cat, "note": note,
                                          "argv": argv, "stderr": stderr[-1500:]}) + "\n")
                fail_fh.flush()
            else:
                shutil.rmtree(case, ignore_errors=True)
            if progress and (i + 1) % 100 == 0:
                el = time.perf_counter() - t_start
                print(f"  {i + 1}/{cases} cases, {el:.0f} s", file=sys.stderr, flush=True)
        if fail_fh:
            fail_fh.close()
        return table
    finally:
        if own:
            shutil.rmtree(root, ignore_errors=True)


def format_table(table: dict[str, dict]) -> str:
    cols = ["cases", "clear error", "accepted", "traceback", "unclear error", "garbage", "over limit", "abort", "max_s"]
    lines = ["| loader | " + " | ".join(c if c != "max_s" else "slowest case [s]" for c in cols) + " |",
             "| --- |" + " --- |" * len(cols)]
    total = {c: 0 for c in cols}
    for name, row in table.items():
        lines.append(f"| {name} | " + " | ".join(f"{row[c]:.2f}" if c == "max_s" else str(row[c]) for c in cols) + " |")
        for c in cols:
            total[c] = max(total[c], row[c]) if c == "max_s" else total[c] + row[c]
    lines.append("| **total** | " + " | ".join(f"{total[c]:.2f}" if c == "max_s" else str(total[c]) for c in cols) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("--cases", type=int, default=10000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--loaders", default=None, help="comma-separated subset (default all)")
    p.add_argument("--time-limit", type=float, default=60.0, help="seconds per case")
    p.add_argument("--memory-limit-gb", type=float, default=2.0, help="address space per case above the parent's")
    p.add_argument("--workdir", default=None, help="keep seeds and failing cases here")
    p.add_argument("--failures", default=None, help="JSON lines of the cases that were not clear errors or accepted")
    p.add_argument("--replay", default=None,
                   help="a --failures file of an earlier run with the same --cases and --seed: run only its cases")
    a = p.parse_args(argv)
    for k, v in CHILD_ENV.items():
        os.environ.setdefault(k, v)
    t0 = time.perf_counter()
    only = {json.loads(ln)["case"] for ln in Path(a.replay).read_text().splitlines() if ln.strip()} if a.replay else None
    table = fuzz(a.cases, a.seed, a.loaders.split(",") if a.loaders else None, a.time_limit, a.memory_limit_gb,
                 Path(a.workdir) if a.workdir else None, Path(a.failures) if a.failures else None, only=only)
    table = {k: v for k, v in table.items() if v["cases"]}
    print(format_table(table))
    print(f"\n{a.cases} cases, seed {a.seed}, {time.perf_counter() - t0:.0f} s, limits {a.time_limit:g} s and "
          f"{a.memory_limit_gb:g} GB per case")
    bad = sum(r[c] for r in table.values() for c in CATEGORIES if c not in ("clear error", "accepted"))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
