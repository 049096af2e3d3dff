"""Cloud files read in batches and converted into chunked clouds (:mod:`.chunked`) without holding them whole.

Binary PLY clouds (a fixed-size ``vertex`` element first) are read ``batch_points`` rows at a time; radiomap ``.npz`` clouds are read
member by member as streams (``points`` and every ``attr_<name>``, side by side, ``batch_points`` rows at a
time); ASCII PLY and PCD files are read whole (a log line says so) and then cut into batches.
"""
from __future__ import annotations

import io
import logging
import os
import zipfile
from pathlib import Path
from typing import Iterator

import numpy as np

from ..ply import read_ply_header
from .chunked import TILE_ATTR_NAME, ChunkedCloud, ChunkedCloudWriter
from .cloud import CloudError, RadioCloud

__all__ = ["iter_cloud_batches", "convert_to_chunks"]

log = logging.getLogger(__name__)


def _npy_stream(zf: zipfile.ZipFile, name: str, where: Path):
    """An open npz member positioned at its data, with its shape and dtype (no pickles, C order only)."""
    fh = zf.open(name)
    try:
        version = np.lib.format.read_magic(fh)
        shape, fortran, dtype = (np.lib.format.read_array_header_1_0(fh) if version == (1, 0)
                                 else np.lib.format.read_array_header_2_0(fh))
    except ValueError as e:
        fh.close()
        raise CloudError(f"{where}: member {name!r} is not a readable npy array: {e}") from None
    if dtype.kind not in "biuf" or dtype.hasobject or (fortran and len(shape) > 1):
        fh.close()
        raise CloudError(f"{where}: member {name!r} must be a numeric C-order array; got {dtype} "
                         f"{'(Fortran order)' if fortran else ''}")
    return fh, shape, dtype


def _npz_batches(path: Path, batch_points: int) -> Iterator[RadioCloud]:
    try:
        zf = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as e:
        raise CloudError(f"{path}: not a readable npz file: {e}") from None
    with zf:
        names = set(zf.namelist())
        try:
            tag = str(np.load(io.BytesIO(zf.read("__format__.npy")), allow_pickle=False))
        except (KeyError, ValueError):
            tag = None
        if tag != "radiomap.cloud" or "points.npy" not in names:
            raise CloudError(f"{path}: not a radiomap cloud npz (format tag 'radiomap.cloud' and 'points' needed)")
        members = {"points": "points.npy"}
        members.update({n[5:-4]: n for n in sorted(names) if n.startswith("attr_") and n.endswith(".npy")})
        streams = {}
        try:
            for k, n in members.items():
                streams[k] = _npy_stream(zf, n, path)
            n_pts = streams["points"][1][0] if streams["points"][1] else 0
            if streams["points"][1] not in ((n_pts, 3),):
                raise CloudError(f"{path}: points must be (N, 3); got {streams['points'][1]}")
            for k, (_, shape, _) in streams.items():
                if not shape or shape[0] != n_pts or len(shape) > 2 or not (k == "points" or TILE_ATTR_NAME.fullmatch(k)):
                    raise CloudError(f"{path}: attribute {k!r} must be ({n_pts},) or ({n_pts}, C); got {shape}")
            for s in range(0, n_pts, batch_points):
                m = min(batch_points, n_pts - s)
                arrays = {}
                for k, (fh, shape, dt) in streams.items():
                    row = int(np.prod(shape[1:], dtype=np.int64)) * dt.itemsize
                    raw = fh.read(m * row)
                    if len(raw) != m * row:
                        raise CloudError(f"{path}: member {k!r} is truncated")
                    arrays[k] = np.frombuffer(raw, dtype=dt).reshape((m,) + tuple(shape[1:]))
                pts = arrays.pop("points").astype(np.float64)
                yield RadioCloud(pts, **arrays)
        finally:
            for fh, _, _ in streams.values():
                fh.close()


def _ply_batches(path: Path, batch_points: int) -> Iterator[RadioCloud] | None:
    """Batches of a binary PLY whose first element is a fixed-size ``vertex`` (read ``batch_points`` rows at a time
    from their offset, so only one batch is ever in memory); None otherwise."""
    hdr = read_ply_header(path)  # checked against the file size: every batch below is there
    if hdr.format == "ascii" or not hdr.elements or hdr.elements[0].name != "vertex" or not hdr.elements[0].fixed:
        return None
    e = hdr.elements[0]
    dt = e.dtype("<" if hdr.format == "binary_little_endian" else ">")

    def gen() -> Iterator[RadioCloud]:
        with open(path, "rb") as fh:
            fh.seek(hdr.data_offset)
            for s in range(0, e.count, batch_points):
                m = min(batch_points, e.count - s)
                rows = np.fromfile(fh, dtype=dt, count=m)
                if len(rows) != m:
                    raise CloudError(f"{path}: PLY vertex data ends after {s + len(rows)} of {e.count} rows")
                yield RadioCloud.from_columns({n: rows[n].astype(rows[n].dtype.newbyteorder("="))
                                               for n in rows.dtype.names}, path)

    return gen()


def iter_cloud_batches(path: str | os.PathLike, batch_points: int = 2_000_000) -> Iterator[RadioCloud]:
    """A cloud file as batches of at most ``batch_points`` points, in file order.

    Binary PLY (a fixed-size ``vertex`` element first) is read a batch at a time and radiomap ``.npz`` clouds are read
    member by member as streams, so neither is ever whole in memory; ASCII PLY and PCD files are read whole (a
    log line says so) and then cut into batches.
    """
    path = Path(path)
    b = int(batch_points)
    if b < 1:
        raise CloudError(f"batch_points must be >= 1; got {batch_points}")
    if not path.is_file():
        raise CloudError(f"{path}: cloud file not found")
    suf = path.suffix.lower()
    gen = _npz_batches(path, b) if suf == ".npz" else _ply_batches(path, b) if suf == ".ply" else None
    if gen is None:
        log.info("%s: read whole (only binary PLY and radiomap npz clouds stream in batches)", path)
        c = RadioCloud.load(path)
        gen = (c.select(np.arange(s, min(s + b, len(c)))) for s in range(0, len(c), b))
    yield from gen


def convert_to_chunks(source: str | os.PathLike, folder: str | os.PathLike, tile_m: float = 100.0,
                      batch_points: int = 2_000_000, overwrite: bool = False, progress: bool = False) -> ChunkedCloud:
    """Convert a cloud file (.ply, .pcd, .npz) into a chunked cloud, ``batch_points`` points at a time.

    Parameters
    ----------
    source : path
        The cloud file (see :func:`iter_cloud_batches` for which formats stream).
    folder : path
        The chunked cloud folder to write (atomically).
    tile_m : float
        Tile side [m].
    batch_points : int
        Points read and split at a time (bounds the memory with the largest tile).
    overwrite : bool
        Replace an existing ``folder``.
    progress : bool
        Show a tqdm bar of the points read.
    """
    from tqdm.auto import tqdm

    src = Path(source)
    with ChunkedCloudWriter(folder, tile_m, overwrite) as w, tqdm(desc="chunking", unit="pt", unit_scale=True,
                                                                  disable=not progress, leave=False) as bar:
        for batch in iter_cloud_batches(src, batch_points):
            w.append(batch.points, **{k: batch.attr(k) for k in batch.attributes})
            bar.update(len(batch))
    return ChunkedCloud(folder)
