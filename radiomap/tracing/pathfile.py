"""The tracer-neutral path file: one row per path, as CSV or npz, read and written with strict checks.

A path file is how paths from another tracer (Sionna RT, Wireless InSite, a measurement campaign) enter
radiomap; ``radiomap map``, ``radiomap simulate`` and ``radiomap reproduce pilot-based --paths`` read it,
and :func:`write_path_file` writes any :class:`~radiomap.tracing.Paths` into one. Frames and units: world
ENU frame, z up, metres, seconds, radians. **Angles are in the world frame** (not in the device frames of
:class:`Paths`): azimuth counter-clockwise from +x, elevation up from the x-y plane; the AoD is the direction
the path leaves the BS in, the AoA the direction at the UE towards where the wave comes from.

Columns (one row per path; ``i`` = 0 .. M-1 pads the interactions up to the largest order M, at least 2):

| column | type | needed | meaning |
| --- | --- | --- | --- |
| ``bs``, ``ue`` | int | yes | BS index and UE sample index (>= 0) |
| ``delay_s`` | float | yes | propagation delay [s], finite, in [0, 1] |
| ``gain_re``, ``gain_im`` | float | one of these two | complex amplitude (both columns or neither), with the carrier phase ``exp(-j 2 pi f tau)`` |
| ``power_db``, ``phase_rad`` | float | (or this) | ``20 log10 abs(gain)`` [dB] and ``arg gain`` [rad] (phase 0 when absent); written beside the gain, which wins (the two must agree to 1e-6 dB) |
| ``order`` | int | no | 0 LoS, n interactions, -1 one point scatterer (derived from the kinds or points when absent) |
| ``aod_az_rad``, ``aod_el_rad`` | float | no | departure direction at the BS, world frame (NaN or absent: unknown) |
| ``aoa_az_rad``, ``aoa_el_rad`` | float | no | arrival direction at the UE, world frame (NaN or absent: unknown) |
| ``bs_x``, ``bs_y``, ``bs_z`` | float | no | BS position [m] (the same on every row of a BS) |
| ``ue_x``, ``ue_y``, ``ue_z`` | float | no | UE position [m] |
| ``kind_i`` | int | no | interaction i: -1 none (padding), 0 specular reflection, 1 diffuse reflection, 2 point scatterer |
| ``point_i_x``, ``point_i_y``, ``point_i_z`` | float | no | interaction point i [m] (NaN padding or unknown) |
| ``length_m``, ``scatterer``, ``image_x/y/z``, ``facet_i``, ``object_i`` | float / int | no | radiomap's own fields (:class:`Paths`), kept so that a radiomap trace round-trips exactly; -1 / NaN when unknown |
| ``aod_bs_az_rad``, ``aod_bs_el_rad``, ``aoa_ue_az_rad``, ``aoa_ue_el_rad`` | float | no | radiomap's own: the AoD / AoA in the device frames (as :class:`Paths` holds them); they must agree with the world-frame columns and the rotations to 1e-9 rad |

Device metadata (optional; what is missing comes from the ``devices`` argument, e.g. the scene, or from the
per-row positions; rotations default to the identity, the frequency to unknown): ``frequency_hz`` (),
``bs_positions`` (B, 3), ``bs_rotations`` (B, 3, 3) ``R_world_bs``, ``ue_positions`` (U, 3),
``ue_rotations`` (U, 3, 3), ``ue_trajectory`` (U,), ``ue_times_s`` (U,).

* **CSV** (``.csv``): optional leading comment lines, the first ``# radiomap.pathfile 1``, then
  ``# key = JSON`` for each metadata entry (``# frequency_hz = 27.2e9``, ``# bs_positions = [[0, 0, 15]]``);
  then a header row of column names and one comma-separated row per path. Empty cells are NaN (floats) or
  -1 (``kind_i``, ``facet_i``, ``object_i``, ``scatterer``). Unknown columns are refused (a misspelt
  ``delay_ns`` would otherwise be ignored).
* **npz** (any other suffix): an uncompressed npz tagged ``__format__ = "radiomap.pathfile"`` holding each
  column as a (P,) array and the metadata arrays under their names; ``numpy.load`` reads it.

Every check names the file, the column (and for CSV the line), what was expected and what was got: missing
or unknown columns, wrong shapes, text in a number column, NaN or negative delays, unknown kinds, kinds
that do not match the points or the order, device indices without a position, rows of one device with
different positions.
"""
from __future__ import annotations

import io
import json
import logging
import os
import re
import warnings
from pathlib import Path

import numpy as np

from ..geometry import angles_to_directions, directions_to_angles
from ..io import MAX_NPZ_BYTES, atomic_write_bytes, load_npz, save_npz
from .pathfile_checks import (KIND_DIFFUSE, KIND_NAMES, KIND_NONE, KIND_SCATTER, KIND_SPECULAR, META_SHAPES,
                              PathFileError, check_column_names, column_kind, columns_to_paths, fail)
from .paths import META_FIELDS, Paths

__all__ = ["FORMAT", "VERSION", "KIND_NONE", "KIND_SPECULAR", "KIND_DIFFUSE", "KIND_SCATTER", "KIND_NAMES",
           "PathFileError", "write_path_file", "read_path_file", "read_path_columns", "paths_to_columns",
           "columns_to_paths", "path_kinds", "is_path_file", "paths_format", "load_paths"]

log = logging.getLogger(__name__)

FORMAT = "radiomap.pathfile"
VERSION = 1
_FILL_INT = ("kind", "facet", "object", "scatterer")  # empty CSV cells mean -1


def paths_to_columns(paths: Paths) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """The columns and metadata of a path file holding ``paths`` (angles turned into the world frame).

    Returns
    -------
    columns : dict of str to (P,) ndarray
        Every column of the module docstring, interactions padded to ``paths.width``.
    meta : dict of str to ndarray
        ``frequency_hz`` and the device tables of ``paths``.
    """
    n, w = len(paths), paths.width
    cols: dict[str, np.ndarray] = {"bs": paths.bs, "ue": paths.ue, "order": paths.order, "delay_s": paths.delay_s,
                                   "gain_re": paths.gain.real.copy(), "gain_im": paths.gain.imag.copy()}
    if n and np.all(paths.gain != 0):
        cols["power_db"] = paths.power_db
        cols["phase_rad"] = np.angle(paths.gain)
    rot_b = paths.bs_rotations[paths.bs] if paths.n_bs else np.broadcast_to(np.eye(3), (n, 3, 3))
    rot_u = paths.ue_rotations[paths.ue] if paths.n_ue else np.broadcast_to(np.eye(3), (n, 3, 3))
    for key, ang, rot in (("aod", paths.aod, rot_b), ("aoa", paths.aoa, rot_u)):
        world = directions_to_angles(np.einsum("nij,nj->ni", rot, angles_to_directions(ang[:, 0], ang[:, 1])))
        world[~np.isfinite(ang).all(axis=1)] = np.nan
        cols[f"{key}_az_rad"], cols[f"{key}_el_rad"] = world[:, 0], world[:, 1]
    local = {"aod_bs_az_rad": paths.aod[:, 0], "aod_bs_el_rad": paths.aod[:, 1], "aoa_ue_az_rad": paths.aoa[:, 0],
             "aoa_ue_el_rad": paths.aoa[:, 1]}  # radiomap's own: the exact angles of Paths (written last)
    for side, table, idx in (("bs", paths.bs_positions, paths.bs), ("ue", paths.ue_positions, paths.ue)):
        if len(table):
            for k, ax in enumerate("xyz"):
                cols[f"{side}_{ax}"] = table[idx, k]
    kinds = path_kinds(paths)
    for i in range(w):
        cols[f"kind_{i}"] = kinds[:, i]
        for k, ax in enumerate("xyz"):
            cols[f"point_{i}_{ax}"] = paths.points[:, i, k]
    cols["length_m"] = paths.length_m
    cols["scatterer"] = paths.scatterer
    for k, ax in enumerate("xyz"):
        cols[f"image_{ax}"] = paths.image[:, k]
    for i in range(w):
        cols[f"facet_{i}"] = paths.facets[:, i]
        cols[f"object_{i}"] = paths.objects[:, i]
    cols.update(local)
    meta = {k: np.asarray(getattr(paths, k)) for k in META_FIELDS}
    return {k: np.ascontiguousarray(v) for k, v in cols.items()}, meta


def path_kinds(paths: Paths) -> np.ndarray:
    """(P, M) int64 interaction kinds of ``paths`` (``Paths.kinds``: -1 padding, 0 specular, 1 diffuse,
    2 point scatterer)."""
    return np.asarray(paths.kinds, dtype=np.int64)


def write_path_file(paths: Paths, path: str | os.PathLike) -> Path:
    """Write ``paths`` as a path file, atomically: CSV for a ``.csv`` suffix, npz otherwise.

    Floats are written as their shortest exact decimal (Python's ``repr``), so a CSV round trip is exact.
    """
    path = Path(path)
    cols, meta = paths_to_columns(paths)
    if path.suffix.lower() != ".csv":
        return save_npz(path, FORMAT, {**cols, **meta}, version=VERSION)
    lines = [f"# {FORMAT} {VERSION}"]
    for k, v in meta.items():
        lines.append(f"# {k} = {json.dumps(np.asarray(v).tolist())}")
    names = list(cols)
    lines.append(",".join(names))
    buf = io.StringIO()
    buf.write("\n".join(lines) + "\n")
    if len(paths):  # integers as they are, floats as Python's shortest repr that reads back to the same double
        text = [list(map(str if cols[k].dtype.kind in "iu" else repr, cols[k].tolist())) for k in names]
        buf.write("\n".join(map(",".join, zip(*text))))
        buf.write("\n")
    return atomic_write_bytes(path, buf.getvalue().encode())


# ---------------------------------------------------------------------------------------------- reading
def paths_format(path: str | os.PathLike) -> str | None:
    """``"radiomap.pathfile"`` for a path file (a ``.csv``, or an npz with that tag), ``"radiomap.paths"`` for
    radiomap's own paths npz (``radiomap trace``), None for anything else (e.g. a point cloud)."""
    path = Path(path)
    if path.suffix.lower() == ".csv":
        return FORMAT
    try:
        with np.load(path, allow_pickle=False) as z:
            tag = str(z["__format__"]) if "__format__" in z.files else None
    except Exception:  # not an npz (a PLY, a PCD, a folder, nothing): not a paths file
        return None
    return tag if tag in (FORMAT, "radiomap.paths") else None


def is_path_file(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a path file (a ``.csv``, or an npz tagged ``radiomap.pathfile``)."""
    return paths_format(path) == FORMAT


def _parse_csv(path: Path) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    if not path.exists() or path.is_dir():
        fail(path, "file not found" if not path.exists() else "is a folder; expected a CSV path file")
    size = path.stat().st_size
    if size > MAX_NPZ_BYTES:
        fail(path, f"{size} bytes; the limit is {MAX_NPZ_BYTES}")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        fail(path, f"expected UTF-8 text; got undecodable bytes at offset {e.start}")
    lines = text.splitlines()
    meta: dict[str, np.ndarray] = {}
    k = 0
    while k < len(lines) and (lines[k].startswith("#") or not lines[k].strip()):
        body = lines[k][1:].strip()
        if "=" in body:
            key, _, val = body.partition("=")
            key = key.strip()
            if key not in META_SHAPES:
                fail(f"{path}: line {k + 1}", f"expected a metadata key of {sorted(META_SHAPES)}; got {key!r}")
            try:
                meta[key] = np.asarray(json.loads(val), dtype=np.float64)
            except (json.JSONDecodeError, ValueError, TypeError) as e:
                fail(f"{path}: line {k + 1}", f"{key}: expected a JSON number or array of numbers; got "
                                               f"{val.strip()[:40]!r} ({e})")
        elif body and not body.startswith(FORMAT):
            log.debug("%s: line %d: comment %r ignored", path, k + 1, body[:60])
        k += 1
    if k == len(lines):
        fail(path, "expected a header row of column names; got none")
    header = [c.strip() for c in lines[k].split(",")]
    for j, name in enumerate(header):
        if name in header[:j]:
            fail(path, f"column {name!r}: expected unique column names; got it twice")
    check_column_names(path, header)
    data = [(k + 2 + j, ln) for j, ln in enumerate(lines[k + 1:]) if ln.strip()]
    table = _fast_table([ln for _, ln in data], len(header))
    if table is None:  # something does not parse: find and name it
        table = _slow_table(path, header, data)
    cols = {}
    for j, name in enumerate(header):
        v = table[:, j]
        if column_kind(name) == "f":
            cols[name] = v
            continue
        fill = name.split("_")[0] in _FILL_INT
        bad = ~np.isfinite(v) & ~(np.isnan(v) & fill) | (np.isfinite(v) & ((v != np.round(v)) | (np.abs(v) > 2 ** 53)))
        if bad.any():
            r = int(np.flatnonzero(bad)[0])
            cell = data[r][1].split(",")[j].strip()
            fail(f"{path}: line {data[r][0]}", f"column {name!r}: expected an integer; got {cell!r}")
        cols[name] = np.where(np.isnan(v), -1, v).astype(np.int64)
    check_column_names(path, header)
    return cols, meta


_EMPTY_CELL = re.compile(r"(^|,)[ \t]*(?=,|$)", re.M)


def _fast_table(rows: list[str], width: int) -> np.ndarray | None:
    """(P, width) float64 of the data rows by numpy's C parser (empty cells NaN), or None when a row has the wrong
    number of fields or a cell does not parse (then :func:`_slow_table` finds and names it)."""
    if not rows:
        return np.zeros((0, width))
    text = "\n".join(rows)
    if ",," in text or ",\n" in text or "\n," in text or text.startswith(",") or text.endswith(","):
        text = _EMPTY_CELL.sub(r"\1nan", text)  # empty cells (radiomap writes none: it writes nan)
    if any(ln.count(",") != width - 1 for ln in rows):
        return None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)  # a cell that does not parse ends the parse early
            flat = np.fromstring(text.replace("\n", ","), dtype=np.float64, sep=",")
    except ValueError:
        return None
    return flat.reshape(len(rows), width) if flat.size == len(rows) * width else None


def _slow_table(path: Path, header: list[str], data: list[tuple[int, str]]) -> np.ndarray:
    """The data rows cell by cell, failing at the first row with the wrong number of fields or cell that is not a
    number (naming the line, the column and the cell)."""
    out = np.full((len(data), len(header)), np.nan)
    for r, (line, text) in enumerate(data):
        cells = text.split(",")
        if len(cells) != len(header):
            fail(f"{path}: line {line}", f"expected {len(header)} fields (as the header); got {len(cells)}")
        for j, c in enumerate(cells):
            c = c.strip()
            if not c:
                continue
            try:
                out[r, j] = float(c)
            except ValueError:
                what = "a number" if column_kind(header[j]) == "f" else "an integer"
                fail(f"{path}: line {line}", f"column {header[j]!r}: expected {what}; got {c!r}")
    return out


def _read_npz(path: Path) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    d = load_npz(path, FORMAT)
    meta = {k: d.pop(k) for k in list(d) if k in META_SHAPES}
    check_column_names(path, list(d))
    cols = {}
    for name, a in d.items():
        kind = column_kind(name)
        if a.ndim != 1:
            fail(path, f"column {name!r}: expected shape (P,) (one value per path); got {a.shape}")
        if a.dtype.kind not in ("iu" if kind == "i" else "iuf"):
            fail(path, f"column {name!r}: expected {'integers' if kind == 'i' else 'real numbers'}; got dtype "
                        f"{a.dtype}")
        cols[name] = a.astype(np.int64 if kind == "i" else np.float64)
    return cols, meta


def read_path_columns(path: str | os.PathLike) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """The raw columns and metadata of a CSV or npz path file (parsed and typed, not yet checked)."""
    path = Path(path)
    if path.suffix.lower() == ".csv":
        return _parse_csv(path)
    return _read_npz(path)


def read_path_file(path: str | os.PathLike, devices=None) -> Paths:
    """Read a CSV or npz path file into :class:`Paths` (see the module docstring).

    Parameters
    ----------
    path : str or PathLike
        ``.csv``, or an npz tagged ``radiomap.pathfile``.
    devices : Scene or dict, optional
        Device positions, rotations and frequency for what the file does not hold (the file wins).

    Raises
    ------
    PathFileError
        Naming the file, the column or line, what was expected and what was got.
    """
    cols, meta = read_path_columns(path)
    return columns_to_paths(cols, meta, where=str(path), devices=devices)


def load_paths(path: str | os.PathLike, devices=None) -> Paths:
    """Paths from either radiomap's own paths npz (``radiomap trace``) or a path file (CSV or npz)."""
    if is_path_file(path):
        return read_path_file(path, devices)
    return Paths.load(path)
