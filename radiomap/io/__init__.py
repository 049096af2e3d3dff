"""File helpers: atomic writes, output folders that never lose user files, PLY files, npz archives.

* Atomic outputs: :func:`atomic_path`, :func:`atomic_write_bytes` (temporary file, then rename) and
  :func:`atomic_dir`. Temporary files carry the writer's process id; a later write to the same
  target removes those left by processes that no longer run (a killed run leaves nothing for long).
* Output folders of commands (:func:`output_dir`, :func:`claim_output_dir`): a folder radiomap did
  not create (no :data:`MANIFEST` in it) and that is not empty is refused unless ``force``; a folder
  that holds an input, or that is the working directory or one of its parents, is refused always.
  radiomap replaces only the entries its manifest lists; every other entry is left alone.
* Output files (:func:`check_output_file`): never a folder, never one of the inputs.
* PLY meshes (:func:`write_mesh_ply`, :func:`read_mesh_ply`); the header of a PLY file is checked
  against the file size by :mod:`radiomap.ply` before any reader sees the data.
* npz (:func:`load_npz`): members read without pickle, their declared sizes bounded.
"""
from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
import zipfile
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np

def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


__all__ = ["atomic_write_bytes", "atomic_path", "atomic_dir", "preserve_entry", "write_mesh_ply", "read_mesh_ply",
           "save_npz", "load_npz", "jsonable", "OutputError", "MANIFEST", "check_output_dir", "claim_output_dir",
           "output_dir", "check_output_file", "clean_stale_temps", "contained_path", "MAX_NPZ_BYTES", "MAX_COORD_M", "check_finite_array", "TIMING_KEYS", "split_timings",
           "write_json_outputs", "strict_json_bytes"]

TIMING_KEYS = ("seconds", "times_s", "timings_s", "ms_per_step", "train_seconds", "wall_s", "time_s")
"""Keys of result and summary tables that hold wall times: :func:`split_timings` moves them out, so that
the same command with the same seed writes byte-identical results (timings go to ``timings.json``)."""

MAX_NPZ_BYTES = 4 * 2**30
"""Largest total uncompressed size of the members of an npz file that :func:`load_npz` reads [bytes]."""
MAX_COORD_M = 1e7
"""Largest coordinate magnitude [m] a loader accepts for positions (10,000 km: beyond it float64 sums lose
millimetres and squared distances overflow in places)."""
MANIFEST = ".radiomap-manifest.json"
"""The file in an output folder that lists the entries radiomap wrote there."""


class OutputError(ValueError):
    """An output path would overwrite or delete something radiomap did not write."""


def _link_or_copy(src: str, dst: str) -> None:
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def preserve_entry(src: Path, dst: Path) -> None:
    """Hard-link (or copy) ``src`` to ``dst``: files, symlinks and folders.

    Used when a folder is rewritten atomically, to carry over the entries radiomap did not write.
    """
    src, dst = Path(src), Path(dst)
    if src.is_symlink():
        os.symlink(os.readlink(src), dst)
    elif src.is_dir():
        shutil.copytree(src, dst, symlinks=True, copy_function=_link_or_copy)
    else:
        _link_or_copy(str(src), str(dst))


def jsonable(obj, drop: tuple[str, ...] = ()):
    """``obj`` with numpy scalars and arrays as Python values and non-finite floats as ``None``.

    Parameters
    ----------
    obj : nested dict / list / array / scalar
    drop : tuple of str
        Dictionary keys left out at every level.
    """
    if isinstance(obj, dict):
        return {k: jsonable(v, drop) for k, v in obj.items() if k not in drop}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v, drop) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist(), drop)
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        return jsonable(obj.item(), drop)
    if isinstance(obj, complex):
        return jsonable([obj.real, obj.imag], drop)
    return obj


def split_timings(obj):
    """``(obj without timing entries, {dotted key: timing})``: every dict entry named in :data:`TIMING_KEYS`,
    ``seconds_*``, ``*_seconds`` or ``ms_per_*`` (at any depth of nested dicts) is moved to the second dict
    under its dotted path."""
    timings: dict = {}

    def walk(o, prefix: str):
        if not isinstance(o, dict):
            return o
        out = {}
        for k, v in o.items():
            if isinstance(k, str) and (k in TIMING_KEYS or k.startswith("seconds_") or k.endswith("_seconds")
                                       or k.startswith("ms_per_")):
                timings[prefix + k] = v
            else:
                out[k] = walk(v, f"{prefix}{k}.")
        return out

    return walk(obj, ""), timings


def strict_json_bytes(obj, indent: int | None = 2, **dump) -> bytes:
    """``obj`` as strict JSON bytes (numpy values as Python values, non-finite floats as ``null``; a value
    that would still be ``NaN`` raises instead of writing a token strict parsers reject)."""
    return (json.dumps(jsonable(obj), indent=indent, allow_nan=False, **dump) + "\n").encode()


def write_json_outputs(folder: str | os.PathLike, name: str, table: dict, **dump) -> dict:
    """Write ``folder/name`` (JSON) without its timing entries and ``folder/timings.json`` with them (merged
    under ``name``'s stem with what is there); returns the timings. Both atomically."""
    from ..results import describe

    folder = Path(folder)
    clean, timings = split_timings(table)
    dump.setdefault("indent", 2)
    atomic_write_bytes(folder / name, strict_json_bytes(describe(jsonable(clean)), **dump))
    tf = folder / "timings.json"
    try:
        old = json.loads(tf.read_text()) if tf.is_file() else {}
        old = old if isinstance(old, dict) else {}
    except (OSError, ValueError):
        old = {}
    old[Path(name).stem] = jsonable(timings)
    atomic_write_bytes(tf, (json.dumps(old, indent=2, default=float) + "\n").encode())
    return timings


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder, then rename."""
    with atomic_path(path) as tmp:
        Path(tmp).write_bytes(data)
    return Path(path)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it is renamed onto ``path``, on error removed.

    The temporary name keeps the final suffix (writers such as Open3D choose the format from it).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    clean_stale_temps(path.parent, f".{path.stem}.")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.{os.getpid()}-", suffix=f".tmp{path.suffix}", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600 files: give the usual permissions
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


@contextlib.contextmanager
def atomic_dir(folder: str | os.PathLike, overwrite: bool = True) -> Iterator[Path]:
    """Yield a temporary folder beside ``folder``; on success it replaces ``folder``, on error it is removed."""
    folder = Path(folder)
    if folder.exists() and not overwrite:
        raise FileExistsError(f"{folder} exists (pass overwrite=True to replace it)")
    folder.parent.mkdir(parents=True, exist_ok=True)
    clean_stale_temps(folder.parent, f".{folder.name}.")
    tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}.{os.getpid()}-", suffix=".tmp", dir=folder.parent))
    try:
        yield tmp
        os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp makes 0700 folders
        if folder.exists():
            old = folder.with_name(f".{folder.name}.old-{os.getpid()}")
            os.replace(folder, old)
            os.replace(tmp, folder)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, folder)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def write_mesh_ply(path: str | os.PathLike, vertices: np.ndarray, triangles: np.ndarray) -> Path:
    """Write a binary little-endian PLY with float64 vertices and int32 triangle indices (exact round trip)."""
    v = np.ascontiguousarray(vertices, dtype="<f8")
    f = np.asarray(triangles, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"need (V, 3) vertices and (F, 3) triangles; got {v.shape} and {f.shape}")
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment written by radiomap\n"
        f"element vertex {len(v)}\nproperty double x\nproperty double y\nproperty double z\n"
        f"element face {len(f)}\nproperty list uchar int vertex_indices\nend_header\n"
    ).encode()
    faces = np.zeros(len(f), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    faces["n"] = 3
    faces["i"] = f
    return atomic_write_bytes(path, header + v.tobytes() + faces.tobytes())


def read_mesh_ply(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a triangle mesh (PLY, OBJ, STL, ... through trimesh, without any processing).

    Raises
    ------
    ValueError
        If the file is missing, unreadable, empty or not made of triangles.
    """
    import trimesh

    from ..ply import read_ply_header

    path = Path(path)
    if not path.exists():
        raise ValueError(f"{path}: mesh file not found")
    if path.is_dir():
        raise ValueError(f"{path}: is a folder; expected a mesh file")
    if path.stat().st_size == 0:
        raise ValueError(f"{path}: mesh file is empty (0 bytes)")
    if path.suffix.lower() == ".ply":
        hdr = read_ply_header(path)  # counts checked against the file size before trimesh allocates
        if hdr.element("vertex") is None or hdr.element("face") is None:
            raise ValueError(f"{path}: not a triangle mesh (a PLY mesh needs 'vertex' and 'face' elements; got "
                             f"{[e.name for e in hdr.elements]})")
    try:
        m = trimesh.load(str(path), process=False, force="mesh")
    except Exception as e:  # trimesh raises many kinds
        raise ValueError(f"{path}: cannot read mesh: {e}") from None
    if not isinstance(m, trimesh.Trimesh):
        raise ValueError(f"{path}: not a triangle mesh; got {type(m).__name__}")
    v = np.asarray(m.vertices, dtype=np.float64)
    f = np.asarray(m.faces, dtype=np.int64)
    if len(f) == 0:
        raise ValueError(f"{path}: mesh has no triangles (a point cloud or an empty mesh)")
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"{path}: faces must be triangles; got shape {f.shape}")
    if f.min() < 0 or f.max() >= len(v):
        raise ValueError(f"{path}: triangle vertex indices must be in [0, {len(v)}); got [{f.min()}, {f.max()}]")
    check_finite_array(v, f"{path}: vertices", MAX_COORD_M)
    return v, f


def save_npz(path: str | os.PathLike, format_name: str, arrays: dict[str, np.ndarray], version: int = 1) -> Path:
    """Atomically write an uncompressed npz with ``__format__`` and ``__version__`` entries."""
    path = Path(path)
    data = {k: np.asarray(v) for k, v in arrays.items()}
    data["__format__"] = np.array(format_name)
    data["__version__"] = np.array(version)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **data)
    return path


def load_npz(path: str | os.PathLike, format_name: str, required: tuple[str, ...] = (),
             max_bytes: int = MAX_NPZ_BYTES) -> dict[str, np.ndarray]:
    """Read an npz written by :func:`save_npz`, checking its format tag and required fields.

    Members are read without pickle (object arrays are refused) and only when their declared
    uncompressed sizes add up to at most ``max_bytes``.
    """
    path = Path(path)
    if not path.exists():
        raise ValueError(f"{path}: file not found")
    if path.is_dir():
        raise ValueError(f"{path}: is a folder; expected an npz file")
    try:
        with zipfile.ZipFile(path) as zf:
            infos = zf.infolist()
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as e:
        raise ValueError(f"{path}: not a readable npz file: {str(e) or type(e).__name__}") from None
    total = sum(i.file_size for i in infos)
    if total > max_bytes:
        raise ValueError(f"{path}: npz members hold {total} bytes uncompressed; the limit is {max_bytes}")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except Exception as e:  # numpy and zipfile raise many kinds for corrupt members
        raise ValueError(f"{path}: not a readable npz file: {' '.join(str(e).split()) or type(e).__name__}") from None
    bad = [k for k, v in data.items() if v.dtype.kind not in "biufcUS"]
    if bad:
        raise ValueError(f"{path}: npz fields {bad} are not numeric or text arrays (got dtypes "
                         f"{[str(data[k].dtype) for k in bad]})")
    fmt = data.pop("__format__", np.array("none"))
    got = str(fmt) if fmt.ndim == 0 else repr(fmt.tolist())[:60]
    data.pop("__version__", None)
    if got != format_name:
        raise ValueError(f"{path}: expected a radiomap {format_name!r} file; got format {got!r}")
    missing = [k for k in required if k not in data]
    if missing:
        raise ValueError(f"{path}: missing fields {missing}")
    return data


# ---------------------------------------------------------------------------------------------- temporaries
def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, ValueError):
        return True
    return True


def clean_stale_temps(folder: str | os.PathLike, prefix: str = ".") -> list[Path]:
    """Remove temporary entries ``<prefix>[...]<pid>-<random>.tmp*`` and ``<prefix>[...]old-<pid>`` (the names
    radiomap's atomic writers give them) of processes that are gone.

    Called by the atomic writers before they write, so the temporaries of a killed run disappear on
    the next run. Entries of live processes (another run writing at the same time) are kept.

    Returns
    -------
    list of Path
        The entries removed.
    """
    import re

    folder = Path(folder)
    pat = re.compile(re.escape(prefix) + r"(?:.*\.)?(?:(\d+)-[a-z0-9_]{8}\.tmp.*|old-(\d+))")
    removed = []
    try:
        entries = list(folder.iterdir()) if folder.is_dir() else []
    except OSError:
        return removed
    for e in entries:
        m = pat.fullmatch(e.name)
        if not m or _pid_alive(int(m.group(1) or m.group(2))):
            continue
        if e.is_dir() and not e.is_symlink():
            shutil.rmtree(e, ignore_errors=True)
        else:
            e.unlink(missing_ok=True)
        removed.append(e)
    return removed


# ---------------------------------------------------------------------------------------------- output folders
def _resolved(p: str | os.PathLike) -> Path:
    return Path(os.path.abspath(p)).resolve()


def _inside(child: Path, parent: Path) -> bool:
    return child == parent or parent in child.parents


def read_manifest(folder: str | os.PathLike) -> list[str] | None:
    """The entry names the manifest of ``folder`` lists, or None if radiomap did not create it."""
    f = Path(folder) / MANIFEST
    if not f.is_file():
        return None
    try:
        d = json.loads(f.read_text())
        names = d["entries"]
        if not isinstance(names, list) or not all(isinstance(n, str) and n and "/" not in n and n not in (".", "..")
                                                  for n in names):
            raise ValueError("entries must be a list of plain names")
    except (OSError, ValueError, KeyError, TypeError, UnicodeDecodeError):
        raise OutputError(f"{f}: unreadable radiomap manifest; remove the folder's radiomap outputs by hand or "
                          "choose another output folder") from None
    return names


def _write_manifest(folder: Path, names: Iterable[str]) -> None:
    from radiomap import __version__

    body = {"format": "radiomap.outputs", "version": 1, "written_by": f"radiomap {__version__}",
            "entries": sorted(set(names) - {MANIFEST})}
    atomic_write_bytes(folder / MANIFEST, (json.dumps(body, indent=1) + "\n").encode())


def check_output_dir(folder: str | os.PathLike, inputs: Iterable[str | os.PathLike] = (), force: bool = False) -> Path:
    """Check that a command may write its outputs into ``folder``; return it.

    Refused always (even with ``force``): a path that is a file; the working directory or one of
    its parents; a folder that holds one of ``inputs`` (or is one). Refused unless ``force``: an
    existing non-empty folder without a radiomap manifest (:data:`MANIFEST`).

    Raises
    ------
    OutputError
        Naming the folder and the reason.
    """
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise OutputError(f"{folder}: output must be a folder; got an existing file")
    r = _resolved(folder)
    cwd = _resolved(os.getcwd())
    if _inside(cwd, r):
        raise OutputError(f"{folder}: refusing to write outputs into the working directory or one of its parents "
                          f"({r}); name a new or radiomap-made folder")
    for inp in inputs:
        if inp is None:
            continue
        ri = _resolved(inp)
        if _inside(ri, r):
            raise OutputError(f"{folder}: refusing to write outputs into a folder that holds the input {inp}; "
                              "choose another output folder")
    if folder.is_dir():
        clean_stale_temps(folder, ".radiomap.")  # what a killed run of radiomap left there
        manifest = read_manifest(folder)
        if manifest is None and not force:
            others = sorted(e.name for e in folder.iterdir())
            if others:
                raise OutputError(f"{folder}: folder exists, is not empty and was not written by radiomap (it holds "
                                  f"{others[:5]}{' ...' if len(others) > 5 else ''}); choose a new folder or pass "
                                  "--force to write beside those files (they are kept)")
    return folder


def claim_output_dir(folder: str | os.PathLike, inputs: Iterable[str | os.PathLike] = (),
                     force: bool = False) -> tuple[Path, set[str]]:
    """:func:`check_output_dir`, then create ``folder`` and give it a manifest.

    For commands that write their outputs one by one; call :func:`record_outputs` when done.

    Returns
    -------
    folder : Path
    before : set of str
        Entry names that were there before and are not radiomap's (kept, never listed).
    """
    folder = check_output_dir(folder, inputs, force)
    folder.mkdir(parents=True, exist_ok=True)
    listed = read_manifest(folder) or []
    before = {e.name for e in folder.iterdir()} - set(listed) - {MANIFEST}
    _write_manifest(folder, [n for n in listed if (folder / n).exists()])
    return folder, before


def record_outputs(folder: str | os.PathLike, before: set[str]) -> None:
    """List in the manifest every entry of ``folder`` except those in ``before`` (the user's)."""
    folder = Path(folder)
    _write_manifest(folder, {e.name for e in folder.iterdir()} - set(before))


@contextlib.contextmanager
def output_dir(folder: str | os.PathLike, inputs: Iterable[str | os.PathLike] = (), force: bool = False) -> Iterator[Path]:
    """Yield a temporary folder; on success its entries replace radiomap's entries of ``folder``.

    ``folder`` is checked by :func:`check_output_dir` first. On success every entry of the temporary
    folder is moved into ``folder`` (each file or sub-folder replaced by a rename), entries listed
    in the old manifest and not written again are removed, and the manifest lists the new entries.
    Entries radiomap did not write are never touched; an entry of the same name that radiomap did
    not write is replaced only with ``force``. On error nothing in ``folder`` changes.
    """
    folder = check_output_dir(folder, inputs, force)
    folder.mkdir(parents=True, exist_ok=True)
    clean_stale_temps(folder, ".radiomap.")
    old = set(read_manifest(folder) or [])
    tmp = Path(tempfile.mkdtemp(prefix=f".radiomap.{os.getpid()}-", suffix=".tmp", dir=folder))
    try:
        yield tmp
        new = sorted(e.name for e in tmp.iterdir() if e.name != MANIFEST)
        clash = [n for n in new if (folder / n).exists() and n not in old]
        if clash and not force:
            raise OutputError(f"{folder}: would replace {clash} which radiomap did not write there; pass --force "
                              "or choose another folder")
        trash = Path(tempfile.mkdtemp(prefix=f".radiomap.{os.getpid()}-", suffix=".tmp.old", dir=folder))
        for n in new:
            dst = folder / n
            if dst.is_dir() and not dst.is_symlink():
                os.replace(dst, trash / n)
            os.replace(tmp / n, dst)
        for n in old - set(new):
            dst = folder / n
            if dst.is_dir() and not dst.is_symlink():
                os.replace(dst, trash / n)
            else:
                dst.unlink(missing_ok=True)
        _write_manifest(folder, new)
        shutil.rmtree(trash, ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def check_output_file(path: str | os.PathLike, inputs: Iterable[str | os.PathLike] = ()) -> Path:
    """Check that ``path`` may be written as an output file: not a folder, not an input, not inside an input folder
    that the command reads whole (e.g. a scene's ``meshes/``).

    Raises
    ------
    OutputError
    """
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{path}: output must be a file; got an existing folder (nothing was written)")
    r = _resolved(path)
    for inp in inputs:
        if inp is None:
            continue
        ri = _resolved(inp)
        if r == ri or (Path(inp).is_dir() and ri in r.parents and Path(inp).name in ("meshes",)):
            raise OutputError(f"{path}: refusing to overwrite the input {inp}; choose another output file")
    return path


def contained_path(folder: str | os.PathLike, rel: str, allow_outside: bool = False, where: str = "") -> Path:
    """``folder / rel`` for a file a data file names; refused when it leaves ``folder`` unless ``allow_outside``.

    Leaving means an absolute path, ``..`` components that climb out, or a symbolic link whose target
    lies outside (the path is resolved).

    Raises
    ------
    ValueError
        ``"{where}: path ... leaves the folder ..."``.
    """
    p = Path(folder) / rel
    if allow_outside:
        return p
    root = _resolved(folder)
    target = _resolved(p)
    if Path(rel).is_absolute() or not _inside(target, root):
        raise ValueError(f"{where}: path {rel!r} leaves the folder {folder} (pass allow_outside_paths=True, or "
                         "--allow-outside-paths, if you trust the file)")
    return p


def check_finite_array(a, where: str, bound: float | None = None, allow_nan: bool = False) -> np.ndarray:
    """``a`` as an array whose values are finite (NaN allowed with ``allow_nan``) and, with ``bound``,
    of magnitude at most ``bound``.

    Raises
    ------
    ValueError
        ``"{where} must be finite ...; got ..."`` with the first offending values.
    """
    a = np.asarray(a)
    if a.dtype.kind not in "fciub":
        raise ValueError(f"{where} must be numbers; got dtype {a.dtype}")
    if a.dtype.kind in "fc":
        bad = ~np.isfinite(a)
        if allow_nan:
            bad &= ~np.isnan(a)
        if np.any(bad):
            raise ValueError(f"{where} is not finite{' (NaN allowed)' if allow_nan else ''}: got "
                             f"{a[bad].ravel()[:3].tolist()} at {np.argwhere(bad)[:3].tolist()}")
    if bound is not None and a.size:
        mag = np.abs(a[np.isfinite(a)] if a.dtype.kind in "fc" else a)
        if mag.size and float(mag.max()) > bound:
            raise ValueError(f"{where} must have magnitude <= {bound:g}; got {float(mag.max()):.6g}")
    return a
