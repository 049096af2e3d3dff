"""File helpers: atomic writes, PLY meshes, npz archives with a format tag."""
from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path
from typing import Iterator

import numpy as np

def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


__all__ = ["atomic_write_bytes", "atomic_path", "atomic_dir", "preserve_entry", "write_mesh_ply", "read_mesh_ply",
           "save_npz", "load_npz", "jsonable"]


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
    if isinstance(obj, np.ndarray):
        return [None if (isinstance(x, float) and not np.isfinite(x)) else x for x in obj.tolist()]
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    return obj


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
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}", dir=path.parent)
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
    tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", suffix=".tmp", dir=folder.parent))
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

    path = Path(path)
    if not path.exists():
        raise ValueError(f"{path}: mesh file not found")
    if path.stat().st_size == 0:
        raise ValueError(f"{path}: mesh file is empty (0 bytes)")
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


def load_npz(path: str | os.PathLike, format_name: str, required: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """Read an npz written by :func:`save_npz`, checking its format tag and required fields."""
    path = Path(path)
    if not path.exists():
        raise ValueError(f"{path}: file not found")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except Exception as e:
        raise ValueError(f"{path}: not a readable npz file: {e}") from None
    got = str(data.pop("__format__", "none"))
    data.pop("__version__", None)
    if got != format_name:
        raise ValueError(f"{path}: expected a radiomap {format_name!r} file; got format {got!r}")
    missing = [k for k in required if k not in data]
    if missing:
        raise ValueError(f"{path}: missing fields {missing}")
    return data
