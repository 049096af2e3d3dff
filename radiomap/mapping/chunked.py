"""Chunked radio point clouds: clouds larger than memory, as a folder of x-y tiles with a JSON manifest.

A chunked cloud is a folder::

    FOLDER/manifest.json        format tag, point count, tile side, attribute names / columns / dtypes, and per
                                tile: its key, point count, bounds, file names, byte sizes and SHA-256 digests
    FOLDER/t00000.xyz.npz       tile 0: ``index`` (n,) int64 (the points' positions in the whole cloud) and
                                ``points`` (n, 3) float64 [m]
    FOLDER/t00000.attr.npz      tile 0: ``attr_<name>`` (n, C) per-point attributes, in the same order
    ...

Points are assigned to the square x-y tile ``floor(x / tile_m), floor(y / tile_m)`` (a fixed grid from the
origin, so a writer needs no bounds in advance); points with a non-finite coordinate go to one tile with key
``null``. Within a tile, points are stored in the order of their ``index``; :meth:`ChunkedCloud.load`
rebuilds the cloud in its original order (the order in which it was appended), so labels computed tile by
tile index the same points as on the whole cloud. Geometry and attributes are separate files, so the tiled
DBSCAN (:func:`radiomap.mapping.tiled.dbscan_chunked`) reads only ``index`` and ``points``.

Every read checks the file's size and SHA-256 against the manifest and its arrays against the counts and
bounds, and raises :class:`~radiomap.mapping.cloud.CloudError` naming the file. The npz members are
written uncompressed with fixed zip timestamps, so the same cloud gives the same bytes (and digests).

Writing (:class:`ChunkedCloudWriter`) happens in a hidden temporary folder beside the target that replaces it
only when the manifest is complete (:func:`radiomap.io.atomic_dir`): an interrupted or failed write leaves no
half folder. Each :meth:`~ChunkedCloudWriter.append` batch is split by tile into part files at once (the
writer holds one batch); closing merges each tile's parts into its two files, one tile at a time. Peak memory
is one batch or the largest tile, whichever is more.
"""
from __future__ import annotations

import contextlib
import hashlib
import io
import json
import logging
import math
import os
import re
import shutil
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..io import atomic_dir, atomic_write_bytes, strict_json_bytes
from .cloud import CloudError, RadioCloud

__all__ = ["ChunkTile", "ChunkedCloud", "ChunkedCloudWriter", "is_chunked_cloud", "read_tile", "write_chunked", "with_attribute",
           "load_tile_members", "MANIFEST", "CHUNKED_FORMAT", "TILE_FORMAT", "TILE_ATTR_NAME"]

log = logging.getLogger(__name__)

MANIFEST = "manifest.json"
CHUNKED_FORMAT = "radiomap.chunked_cloud"
TILE_FORMAT = "radiomap.cloud_tile"
VERSION = 1
_NAME = re.compile(r"t\d{5,9}\.(xyz|attr)\.npz")
TILE_ATTR_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,63}")
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)


def is_chunked_cloud(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a folder holding a chunked cloud's ``manifest.json``."""
    p = Path(path)
    return p.is_dir() and (p / MANIFEST).is_file()


def _npz_bytes(arrays: dict[str, np.ndarray], format_name: str) -> bytes:
    """An uncompressed npz (readable by :func:`radiomap.io.load_npz`) with fixed timestamps: same arrays, same bytes."""
    buf = io.BytesIO()
    members = dict(arrays)
    members["__format__"] = np.array(format_name)
    members["__version__"] = np.array(VERSION)
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
        for name, a in members.items():
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_DATE)
            info.external_attr = 0o644 << 16
            with zf.open(info, "w", force_zip64=True) as fh:
                a = np.asarray(a)
                np.lib.format.write_array(fh, a if a.flags.c_contiguous else a.copy(order="C"), allow_pickle=False)
    return buf.getvalue()


@dataclass(frozen=True)
class ChunkTile:
    """One tile of a chunked cloud, as its manifest lists it.

    Attributes
    ----------
    key : tuple of int or None
        ``(ix, iy)``: the tile holds the points with ``floor(x / tile_m) = ix`` and ``floor(y / tile_m) = iy``;
        None for the tile of non-finite points.
    n_points : int
    lo, hi : tuple of float
        Bounds (3,) [m] of its points (NaN for the non-finite tile).
    xyz, attr : str
        File names of its geometry (``index``, ``points``) and attributes.
    xyz_sha256, attr_sha256 : str
        Their SHA-256 digests (hex).
    xyz_bytes, attr_bytes : int
        Their sizes.
    """

    key: tuple[int, int] | None
    n_points: int
    lo: tuple[float, float, float]
    hi: tuple[float, float, float]
    xyz: str
    xyz_sha256: str
    xyz_bytes: int
    attr: str
    attr_sha256: str
    attr_bytes: int

    def to_json(self) -> dict:
        fin = self.key is not None
        return {"key": list(self.key) if fin else None, "n_points": self.n_points,
                "lo": list(self.lo) if fin else None, "hi": list(self.hi) if fin else None,
                "files": {"xyz": {"name": self.xyz, "bytes": self.xyz_bytes, "sha256": self.xyz_sha256},
                          "attr": {"name": self.attr, "bytes": self.attr_bytes, "sha256": self.attr_sha256}}}


def _read_file(folder: Path, name: str, size: int, digest: str, manifest: Path) -> bytes:
    path = folder / name
    if not path.is_file():
        raise CloudError(f"{path}: tile file listed in {manifest} is missing")
    data = path.read_bytes()
    if len(data) != size:
        raise CloudError(f"{path}: tile file holds {len(data)} bytes; {manifest} lists {size} (damaged or changed)")
    got = hashlib.sha256(data).hexdigest()
    if got != digest:
        raise CloudError(f"{path}: SHA-256 {got[:16]}... differs from {manifest}'s {digest[:16]}...: the tile file "
                         "is damaged or was changed")
    return data


def load_tile_members(path: Path, data: bytes) -> dict[str, np.ndarray]:
    """The arrays of a tile npz's bytes (format tag checked; no pickles); CloudError naming ``path``."""
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            out = {k: z[k] for k in z.files}
    except Exception as e:  # numpy and zipfile raise many kinds for corrupt members
        raise CloudError(f"{path}: not a readable tile npz: {' '.join(str(e).split()) or type(e).__name__}") from None
    if str(out.pop("__format__", "")) != TILE_FORMAT:
        raise CloudError(f"{path}: not a radiomap cloud tile (format tag {TILE_FORMAT!r} missing)")
    out.pop("__version__", None)
    return out


def read_tile(folder: str | os.PathLike, tile: ChunkTile, attributes: dict[str, tuple[int, str]] | None = None,
              n_total: int | None = None) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """Read one tile's files, checked against the manifest.

    Parameters
    ----------
    folder : path
        The chunked cloud's folder.
    tile : ChunkTile
        The tile's manifest entry.
    attributes : dict, optional
        ``name -> (columns, dtype)`` of the cloud (:attr:`ChunkedCloud.attributes`): read and check the
        attribute file too. None reads the geometry only.
    n_total : int, optional
        The cloud's point count (bounds the indices).

    Returns
    -------
    index : (n,) int64
        Positions of the points in the whole cloud.
    points : (n, 3) float64
        Points [m].
    attrs : dict
        ``name -> (n, C)`` arrays (empty when ``attributes`` is None).

    Raises
    ------
    CloudError
        Naming the file: missing, of the wrong size or digest, unreadable, or holding other counts, dtypes or
        points outside the tile's bounds.
    """
    folder = Path(folder)
    manifest = folder / MANIFEST
    path = folder / tile.xyz
    d = load_tile_members(path, _read_file(folder, tile.xyz, tile.xyz_bytes, tile.xyz_sha256, manifest))
    index, pts = d.get("index"), d.get("points")
    n = tile.n_points
    if index is None or pts is None or index.shape != (n,) or index.dtype != np.int64 or pts.shape != (n, 3) \
            or pts.dtype != np.float64:
        raise CloudError(f"{path}: expected 'index' ({n},) int64 and 'points' ({n}, 3) float64; got "
                         f"{None if index is None else (index.dtype, index.shape)}, "
                         f"{None if pts is None else (pts.dtype, pts.shape)}")
    if n and (index.min() < 0 or (n_total is not None and index.max() >= n_total)):
        raise CloudError(f"{path}: point indices must lie in [0, {n_total}); got [{index.min()}, {index.max()}]")
    if n and tile.key is not None and (np.any(pts < np.asarray(tile.lo)) or np.any(pts > np.asarray(tile.hi))):
        raise CloudError(f"{path}: points outside the tile's bounds {tile.lo} .. {tile.hi} in {manifest}")
    if n and tile.key is None and np.all(np.isfinite(pts), axis=1).any():
        raise CloudError(f"{path}: the non-finite tile holds finite points")
    attrs: dict[str, np.ndarray] = {}
    if attributes is not None:
        apath = folder / tile.attr
        a = load_tile_members(apath, _read_file(folder, tile.attr, tile.attr_bytes, tile.attr_sha256, manifest))
        for name, (cols, dtype) in attributes.items():
            v = a.get(f"attr_{name}")
            if v is None or v.shape != (n, cols) or v.dtype != np.dtype(dtype):
                raise CloudError(f"{apath}: attribute {name!r} must be ({n}, {cols}) {dtype}; got "
                                 f"{None if v is None else (v.dtype, v.shape)}")
            attrs[name] = v
    return index, pts, attrs


class ChunkedCloud:
    """A chunked cloud folder, opened through its manifest (no tile is read until asked for).

    Parameters
    ----------
    folder : path
        A folder written by :class:`ChunkedCloudWriter` (or :func:`write_chunked`, :func:`convert_to_chunks`).

    Raises
    ------
    CloudError
        When the folder or its manifest is missing or malformed (naming the file and the field).

    Examples
    --------
    >>> import tempfile, numpy as np
    >>> from radiomap.mapping import RadioCloud
    >>> folder = Path(tempfile.mkdtemp()) / "cloud"
    >>> _ = write_chunked(RadioCloud(np.array([[0.5, 0.5, 0], [30.0, 1, 0]]), bs=[0, 1]), folder, tile_m=25.0)
    >>> cc = ChunkedCloud(folder)
    >>> len(cc), len(cc.tiles), cc.load().attr("bs").ravel().tolist()
    (2, 2, [0, 1])
    """

    def __init__(self, folder: str | os.PathLike) -> None:
        self.folder = Path(folder)
        m = self.folder / MANIFEST
        if not self.folder.is_dir():
            raise CloudError(f"{self.folder}: chunked cloud folder not found")
        if not m.is_file():
            raise CloudError(f"{m}: chunked cloud manifest not found (a chunked cloud is a folder with {MANIFEST})")
        try:
            d = json.loads(m.read_bytes())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise CloudError(f"{m}: malformed JSON: {e}") from None
        self.manifest = m
        if not isinstance(d, dict) or d.get("format") != CHUNKED_FORMAT:
            raise CloudError(f"{m}: expected format {CHUNKED_FORMAT!r}; got "
                             f"{d.get('format') if isinstance(d, dict) else type(d).__name__!r}")
        if d.get("version") != VERSION:
            raise CloudError(f"{m}: expected version {VERSION}; got {d.get('version')!r}")
        self.n_points = self._int(d, "n_points")
        self.tile_m = d.get("tile_m")
        if not (isinstance(self.tile_m, (int, float)) and math.isfinite(self.tile_m) and self.tile_m > 0):
            raise CloudError(f"{m}: 'tile_m' must be a number > 0; got {self.tile_m!r}")
        self.tile_m = float(self.tile_m)
        attrs = d.get("attributes")
        if not isinstance(attrs, dict):
            raise CloudError(f"{m}: 'attributes' must be an object; got {type(attrs).__name__}")
        self.attributes: dict[str, tuple[int, str]] = {}
        for k, v in attrs.items():
            ok = (isinstance(v, dict) and TILE_ATTR_NAME.fullmatch(k) and isinstance(v.get("columns"), int)
                  and 1 <= v["columns"] <= 1024 and v.get("dtype") in ("int64", "float64"))
            if not ok:
                raise CloudError(f"{m}: attribute {k[:40]!r} needs an identifier name, 'columns' in [1, 1024] and "
                                 f"'dtype' int64 or float64; got {str(v)[:80]}")
            self.attributes[k] = (v["columns"], v["dtype"])
        tiles = d.get("tiles")
        if not isinstance(tiles, list):
            raise CloudError(f"{m}: 'tiles' must be a list; got {type(tiles).__name__}")
        self.tiles = [self._tile(t, i) for i, t in enumerate(tiles)]
        total = sum(t.n_points for t in self.tiles)
        if total != self.n_points:
            raise CloudError(f"{m}: the tiles hold {total} points; 'n_points' is {self.n_points}")
        keys = [t.key for t in self.tiles]
        if len(set(keys)) != len(keys):
            raise CloudError(f"{m}: a tile key is listed twice")
        names = [t.xyz for t in self.tiles] + [t.attr for t in self.tiles]
        if len(set(names)) != len(names):
            raise CloudError(f"{m}: a tile file is listed twice")

    def _int(self, d: dict, key: str, where: str = "") -> int:
        v = d.get(key)
        if not isinstance(v, int) or isinstance(v, bool) or v < 0:
            raise CloudError(f"{self.manifest}: {where}{key!r} must be an integer >= 0; got {v!r}")
        return v

    def _tile(self, t, i: int) -> ChunkTile:
        where = f"tiles[{i}]: "
        if not isinstance(t, dict):
            raise CloudError(f"{self.manifest}: {where}expected an object; got {type(t).__name__}")
        key = t.get("key")
        if key is not None and not (isinstance(key, list) and len(key) == 2 and all(isinstance(x, int) for x in key)):
            raise CloudError(f"{self.manifest}: {where}'key' must be [ix, iy] integers or null; got {key!r}")
        n = self._int(t, "n_points", where)
        lo, hi = t.get("lo"), t.get("hi")
        if key is None:
            lo = hi = (math.nan,) * 3
        elif not all(isinstance(b, list) and len(b) == 3 and all(isinstance(x, (int, float)) and math.isfinite(x)
                                                                 for x in b) for b in (lo, hi)):
            raise CloudError(f"{self.manifest}: {where}'lo' and 'hi' must be 3 finite numbers each; got {lo!r}, {hi!r}")
        files = t.get("files")
        out = {}
        for part in ("xyz", "attr"):
            f = files.get(part) if isinstance(files, dict) else None
            if not (isinstance(f, dict) and isinstance(f.get("name"), str) and _NAME.fullmatch(f["name"])
                    and isinstance(f.get("sha256"), str) and re.fullmatch(r"[0-9a-f]{64}", f["sha256"])):
                raise CloudError(f"{self.manifest}: {where}files.{part} needs a tile file 'name' (tNNNNN.{part}.npz) "
                                 f"and a hex 'sha256'; got {str(f)[:80]}")
            out[part] = (f["name"], f["sha256"], self._int(f, "bytes", f"{where}files.{part}."))
        return ChunkTile(None if key is None else (key[0], key[1]), n, tuple(float(x) for x in lo),
                         tuple(float(x) for x in hi), out["xyz"][0], out["xyz"][1], out["xyz"][2], out["attr"][0],
                         out["attr"][1], out["attr"][2])

    def __len__(self) -> int:
        return self.n_points

    def __repr__(self) -> str:
        return f"ChunkedCloud({self.folder}, {self.n_points} points in {len(self.tiles)} tiles of {self.tile_m:g} m)"

    def read(self, k: int, attributes: bool = True) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """Tile ``k``: ``(index, points, attrs)`` (see :func:`read_tile`)."""
        return read_tile(self.folder, self.tiles[k], self.attributes if attributes else None, self.n_points)

    def load(self) -> RadioCloud:
        """The whole cloud in memory, in its original point order (every tile checked; every index once)."""
        pts = np.full((self.n_points, 3), np.nan)
        attrs = {k: np.zeros((self.n_points, c), dtype=dt) for k, (c, dt) in self.attributes.items()}
        seen = np.zeros(self.n_points, dtype=bool)
        for k in range(len(self.tiles)):
            idx, p, a = self.read(k)
            if seen[idx].any() or len(np.unique(idx)) != len(idx):
                raise CloudError(f"{self.folder / self.tiles[k].xyz}: point indices repeat those of another tile")
            seen[idx] = True
            pts[idx] = p
            for name, v in a.items():
                attrs[name][idx] = v
        return RadioCloud(pts, **attrs)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(3,) lower and upper bounds [m] of the finite points (NaN when there are none)."""
        fin = [t for t in self.tiles if t.key is not None and t.n_points]
        if not fin:
            return np.full(3, np.nan), np.full(3, np.nan)
        return np.min([t.lo for t in fin], axis=0), np.max([t.hi for t in fin], axis=0)


class ChunkedCloudWriter:
    """Write a chunked cloud batch by batch (a context manager; see the module docstring).

    Parameters
    ----------
    folder : path
        The folder to create (replaced when it exists and ``overwrite``).
    tile_m : float
        Side [m] of the square x-y tiles. The tiled DBSCAN clusters one tile (plus a ``2 eps`` halo read from its
        neighbours) per task, so a tile should hold what one worker can cluster: about 1e4 to 1e6 points (smaller
        tiles cost more halo and per-task overhead: on ``tools/bench_map.py``'s city, 25 m tiles took twice the
        time of 100 m ones).
    overwrite : bool
        Replace an existing ``folder``.

    Examples
    --------
    >>> import tempfile, numpy as np
    >>> folder = Path(tempfile.mkdtemp()) / "cloud"
    >>> with ChunkedCloudWriter(folder, tile_m=10.0) as w:
    ...     w.append(np.array([[1.0, 2, 0], [15, 2, 0]]), bs=[0, 1])
    ...     w.append(np.array([[3.0, 4, 0]]), bs=[2])
    >>> ChunkedCloud(folder).load().attr("bs").ravel().tolist()
    [0, 1, 2]
    """

    def __init__(self, folder: str | os.PathLike, tile_m: float = 100.0, overwrite: bool = False) -> None:
        if not (isinstance(tile_m, (int, float)) and math.isfinite(tile_m) and tile_m > 0):
            raise CloudError(f"tile_m must be a finite number > 0; got {tile_m!r}")
        self.folder = Path(folder)
        self.tile_m = float(tile_m)
        self.overwrite = overwrite
        self.n_points = 0
        self._schema: dict[str, tuple[int, str]] | None = None
        self._parts: dict[tuple[int, int] | None, list[Path]] = {}
        self._n_parts = 0
        self._stack: contextlib.ExitStack | None = None
        self._tmp: Path | None = None

    def __enter__(self) -> "ChunkedCloudWriter":
        if self.folder.exists() and not self.overwrite:
            raise CloudError(f"{self.folder}: exists (pass overwrite=True to replace it)")
        self._stack = contextlib.ExitStack()
        self._tmp = self._stack.enter_context(atomic_dir(self.folder))
        (self._tmp / "parts").mkdir()
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is None:
            try:
                self._finish()
            except BaseException as e:  # the temporary folder goes, the error propagates
                self._stack.__exit__(type(e), e, e.__traceback__)
                raise
        return bool(self._stack.__exit__(exc_type, exc, tb))

    def append(self, points: np.ndarray, **attrs) -> None:
        """Add a batch of points with their attributes (the first batch fixes the attribute set).

        Parameters
        ----------
        points : (M, 3) float
            Points [m], world frame; rows with a non-finite coordinate go to the non-finite tile.
        **attrs : (M,), (M, 1) or (M, C) arrays
            Per-point attributes (as :meth:`RadioCloud.append`).
        """
        if self._tmp is None:
            raise CloudError("ChunkedCloudWriter.append outside its 'with' block")
        batch = RadioCloud(points, **attrs)
        schema = {k: (batch.attr(k).shape[1], str(batch.attr(k).dtype)) for k in batch.attributes}
        if self._schema is None:
            self._schema = schema
        elif schema != self._schema:
            raise CloudError(f"every batch needs the attributes (columns, dtype) {self._schema}; got {schema}")
        m = len(batch)
        if not m:
            return
        p = batch.points
        fin = np.all(np.isfinite(p), axis=1)
        key = np.zeros((m, 2), dtype=np.int64)
        with np.errstate(invalid="ignore"):
            key[fin] = np.floor(p[fin, :2] / self.tile_m).astype(np.int64)
        code = np.where(fin, 0, 1)  # the non-finite points sort last
        order = np.lexsort((key[:, 1], key[:, 0], code))
        ks = np.column_stack([code, key])[order]
        new = np.concatenate([[True], np.any(ks[1:] != ks[:-1], axis=1)])
        starts = np.flatnonzero(new)
        ends = np.append(starts[1:], m)
        index = np.arange(self.n_points, self.n_points + m, dtype=np.int64)
        for s, e in zip(starts, ends):
            sel = order[s:e]
            tkey = None if ks[s, 0] else (int(ks[s, 1]), int(ks[s, 2]))
            parts = self._parts.setdefault(tkey, [])
            path = self._tmp / "parts" / f"{self._n_parts:08d}.npz"
            self._n_parts += 1
            arrays = {"index": index[sel], "points": p[sel]}
            arrays.update({f"attr_{k}": batch.attr(k)[sel] for k in batch.attributes})
            path.write_bytes(_npz_bytes(arrays, TILE_FORMAT))
            parts.append(path)
        self.n_points += m

    def _finish(self) -> None:
        schema = self._schema or {}
        tiles = []
        keys = sorted((k for k in self._parts if k is not None)) + ([None] if None in self._parts else [])
        for i, key in enumerate(keys):
            parts = [load_tile_members(p, p.read_bytes()) for p in self._parts[key]]
            index = np.concatenate([d["index"] for d in parts])
            order = np.argsort(index, kind="stable")
            pts = np.concatenate([d["points"] for d in parts])[order]
            xyz = _npz_bytes({"index": index[order], "points": pts}, TILE_FORMAT)
            attr = _npz_bytes({f"attr_{k}": np.concatenate([d[f"attr_{k}"] for d in parts])[order] for k in schema},
                              TILE_FORMAT)
            names = (f"t{i:05d}.xyz.npz", f"t{i:05d}.attr.npz")
            for name, data in zip(names, (xyz, attr)):
                (self._tmp / name).write_bytes(data)
            fin = key is not None
            lo = tuple(float(x) for x in pts.min(axis=0)) if fin else (math.nan,) * 3
            hi = tuple(float(x) for x in pts.max(axis=0)) if fin else (math.nan,) * 3
            tiles.append(ChunkTile(key, len(index), lo, hi, names[0], hashlib.sha256(xyz).hexdigest(), len(xyz),
                                   names[1], hashlib.sha256(attr).hexdigest(), len(attr)))
            for p in self._parts[key]:
                p.unlink()
            del parts, index, pts, xyz, attr
        shutil.rmtree(self._tmp / "parts")
        _write_manifest(self._tmp, self.n_points, self.tile_m, schema, tiles)
        log.info("chunked cloud %s: %d points in %d tiles of %g m", self.folder, self.n_points, len(tiles), self.tile_m)


def with_attribute(cloud: ChunkedCloud, name: str, values: np.ndarray, folder: str | os.PathLike,
                   overwrite: bool = False) -> ChunkedCloud:
    """A copy of ``cloud`` in ``folder`` (written atomically) with one more per-point attribute, tile by tile.

    Parameters
    ----------
    cloud : ChunkedCloud
    name : str
        The attribute (an identifier; an existing one is replaced).
    values : (N,) or (N, C) int or float array
        Its values in the cloud's original point order (e.g. :func:`~.tiled.dbscan_chunked` labels).
    folder : path
        The new chunked cloud (never ``cloud``'s own folder).
    overwrite : bool
        Replace an existing ``folder``.
    """
    folder = Path(folder)
    if folder.resolve() == cloud.folder.resolve():
        raise CloudError(f"{folder}: is the source cloud's folder; write the copy elsewhere")
    if folder.exists() and not overwrite:
        raise CloudError(f"{folder}: exists (pass overwrite=True to replace it)")
    if not TILE_ATTR_NAME.fullmatch(name):
        raise CloudError(f"attribute name must be an identifier; got {name[:40]!r}")
    v = RadioCloud(np.zeros((len(cloud), 3)), **{name: values}).attr(name)
    schema = dict(cloud.attributes)
    schema[name] = (v.shape[1], str(v.dtype))
    tiles = []
    with atomic_dir(folder) as tmp:
        for k, t in enumerate(cloud.tiles):
            idx, pts, attrs = cloud.read(k)
            attrs[name] = v[idx]
            xyz = _npz_bytes({"index": idx, "points": pts}, TILE_FORMAT)
            attr = _npz_bytes({f"attr_{a}": attrs[a] for a in schema}, TILE_FORMAT)
            (tmp / t.xyz).write_bytes(xyz)
            (tmp / t.attr).write_bytes(attr)
            tiles.append(ChunkTile(t.key, t.n_points, t.lo, t.hi, t.xyz, hashlib.sha256(xyz).hexdigest(), len(xyz),
                                   t.attr, hashlib.sha256(attr).hexdigest(), len(attr)))
        _write_manifest(tmp, len(cloud), cloud.tile_m, schema, tiles)
    return ChunkedCloud(folder)


def _write_manifest(folder: Path, n: int, tile_m: float, schema: dict, tiles: list[ChunkTile]) -> None:
    manifest = {"format": CHUNKED_FORMAT, "version": VERSION, "n_points": n, "tile_m": tile_m,
                "attributes": {k: {"columns": c, "dtype": dt} for k, (c, dt) in schema.items()},
                "tiles": [t.to_json() for t in tiles]}
    atomic_write_bytes(folder / MANIFEST, strict_json_bytes(manifest))


def write_chunked(cloud: RadioCloud, folder: str | os.PathLike, tile_m: float = 100.0, batch_points: int = 2_000_000,
                  overwrite: bool = False) -> ChunkedCloud:
    """Write an in-memory cloud as a chunked cloud (batches of ``batch_points``); returns it opened."""
    pts = cloud.points
    with ChunkedCloudWriter(folder, tile_m, overwrite) as w:
        for s in range(0, max(len(cloud), 1), int(batch_points)):
            sel = slice(s, s + int(batch_points))
            w.append(pts[sel], **{k: cloud.attr(k)[sel] for k in cloud.attributes})
    return ChunkedCloud(folder)
