"""PLY files checked before they are read: the header is parsed in Python and checked against the file size.

:func:`read_ply_header` checks the ``ply`` magic, the format line, element counts, property types and
that the data the header declares fits the file (exactly, for fixed-size binary elements);
:func:`read_ply` then reads the named elements with numpy (binary: one structured ``frombuffer``;
ascii: one split). Used for point clouds (:mod:`radiomap.mapping.cloud`) and, before trimesh reads
a mesh, by :func:`radiomap.io.read_mesh_ply`. A lying header (counts larger than the file, types
that do not match the data, a cut file) gives a ``ValueError`` naming the file, never an
allocation the file cannot back.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["PLY_TYPES", "PlyElement", "PlyHeader", "read_ply_header", "read_ply"]


PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
             "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
             "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}
"""PLY property type names and their numpy dtypes (the PLY 1.0 set and its sized aliases)."""
MAX_PLY_HEADER = 1 << 16


@dataclass
class PlyElement:
    """One element of a PLY header: ``name``, ``count`` and ``properties`` as (name, dtype, list count dtype or None)."""

    name: str
    count: int
    properties: list[tuple[str, str, str | None]] = field(default_factory=list)

    @property
    def fixed(self) -> bool:
        return all(c is None for _, _, c in self.properties)

    def dtype(self, endian: str) -> np.dtype:
        return np.dtype([(n, endian + t) for n, t, _ in self.properties])


@dataclass
class PlyHeader:
    """A checked PLY header: ``format`` (``ascii``, ``binary_little_endian``, ``binary_big_endian``),
    ``elements`` in file order, ``data_offset`` (bytes) and ``file_size`` (bytes)."""

    format: str
    elements: list[PlyElement]
    data_offset: int
    file_size: int

    def element(self, name: str) -> PlyElement | None:
        return next((e for e in self.elements if e.name == name), None)


def read_ply_header(path: str | os.PathLike, max_count: int = 2**31 - 1) -> PlyHeader:
    """Parse and check a PLY header against the file size, without reading the data.

    Checks: the ``ply`` magic, one ``format`` line (ascii or binary, version 1.0), ``element`` counts
    that are integers in [0, ``max_count``], known property types, no repeated property names,
    ``end_header`` within 64 KiB; then for a binary file that the fixed-size elements fill the data
    exactly (a file with list properties must hold at least their count bytes), and for an ascii file
    that it holds at least one character and one separator per value.

    Raises
    ------
    ValueError
        Naming the file, the header line or size, what was expected and what was got.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: PLY file not found")
    size = path.stat().st_size
    with open(path, "rb") as fh:
        head = fh.read(MAX_PLY_HEADER)
    if not head.startswith(b"ply\n") and not head.startswith(b"ply\r\n"):
        raise ValueError(f"{path}: not a PLY file (expected the magic line 'ply'; got {head[:8]!r})")
    end = None
    for marker in (b"\nend_header\n", b"\nend_header\r\n"):
        i = head.find(marker)
        if i >= 0 and (end is None or i < end[0]):
            end = (i, i + len(marker))
    if end is None:
        raise ValueError(f"{path}: PLY header has no 'end_header' line within its first {MAX_PLY_HEADER} bytes")
    try:
        text = head[:end[0]].decode("ascii")
    except UnicodeDecodeError:
        raise ValueError(f"{path}: PLY header is not ASCII text") from None
    fmt = None
    elements: list[PlyElement] = []
    for no, line in enumerate(text.splitlines()[1:], start=2):
        t = line.split()
        if not t or t[0] in ("comment", "obj_info"):
            continue
        where = f"{path}: PLY header line {no} ({line.strip()[:60]!r})"
        if t[0] == "format":
            if fmt is not None:
                raise ValueError(f"{where}: a second format line")
            if len(t) != 3 or t[1] not in ("ascii", "binary_little_endian", "binary_big_endian") or t[2] != "1.0":
                raise ValueError(f"{where}: expected 'format ascii|binary_little_endian|binary_big_endian 1.0'")
            fmt = t[1]
        elif t[0] == "element":
            if len(t) != 3 or not t[2].isdigit():
                raise ValueError(f"{where}: expected 'element NAME COUNT' with a non-negative integer COUNT")
            count = int(t[2])
            if count > max_count:
                raise ValueError(f"{where}: element count {count} exceeds the limit {max_count}")
            if any(e.name == t[1] for e in elements):
                raise ValueError(f"{where}: element {t[1]!r} declared twice")
            elements.append(PlyElement(t[1], count))
        elif t[0] == "property":
            if not elements:
                raise ValueError(f"{where}: property before any element")
            el = elements[-1]
            if len(t) == 3 and t[1] in PLY_TYPES:
                prop = (t[2], PLY_TYPES[t[1]], None)
            elif len(t) == 5 and t[1] == "list" and t[2] in PLY_TYPES and t[3] in PLY_TYPES \
                    and PLY_TYPES[t[2]][0] in "iu":
                prop = (t[4], PLY_TYPES[t[3]], PLY_TYPES[t[2]])
            else:
                raise ValueError(f"{where}: expected 'property TYPE NAME' or 'property list INTTYPE TYPE NAME' with "
                                 f"TYPE one of {sorted(PLY_TYPES)}")
            if any(p[0] == prop[0] for p in el.properties):
                raise ValueError(f"{where}: property {prop[0]!r} declared twice in element {el.name!r}")
            el.properties.append(prop)
        else:
            raise ValueError(f"{where}: unknown header keyword {t[0]!r}")
    if fmt is None:
        raise ValueError(f"{path}: PLY header has no format line")
    for e in elements:
        if not e.properties:
            raise ValueError(f"{path}: PLY element {e.name!r} has no properties")
    hdr = PlyHeader(fmt, elements, end[1], size)
    data = size - end[1]
    if fmt == "ascii":
        need = sum(e.count * len(e.properties) * 2 for e in elements) - 1
        if need > data:
            raise ValueError(f"{path}: PLY header declares {', '.join(f'{e.count} {e.name}' for e in elements)} "
                             f"(at least {need} bytes of ascii data); the file holds {data} bytes after the header")
    else:
        fixed = sum(e.count * e.dtype("<").itemsize for e in elements if e.fixed)
        least = fixed + sum(e.count * sum(np.dtype(c).itemsize if c else np.dtype(t).itemsize
                                          for _, t, c in e.properties) for e in elements if not e.fixed)
        if all(e.fixed for e in elements) and fixed != data:
            raise ValueError(f"{path}: PLY header declares {', '.join(f'{e.count} {e.name}' for e in elements)} "
                             f"({fixed} bytes of {fmt} data); the file holds {data} bytes after the header "
                             f"({'truncated' if data < fixed else 'trailing bytes'})")
        if least > data:
            raise ValueError(f"{path}: PLY header declares {', '.join(f'{e.count} {e.name}' for e in elements)} "
                             f"(at least {least} bytes of {fmt} data); the file holds {data} bytes after the header "
                             "(truncated)")
    return hdr


def read_ply(path: str | os.PathLike, elements: tuple[str, ...] = ("vertex",)) -> tuple[PlyHeader, dict[str, dict[str, np.ndarray]]]:
    """Read the named elements of a PLY file after :func:`read_ply_header` has checked it.

    Elements must come before any element with variable-length lists; a list property is read
    when every row holds the same number of items (a (N, k) array), else refused.

    Returns
    -------
    header : PlyHeader
    data : dict
        element name -> {property name: (N,) or (N, k) array in the file's dtype}.

    Raises
    ------
    ValueError
        Naming the file: a malformed header, a size that disagrees with it, unparsable ascii data.
    """
    path = Path(path)
    hdr = read_ply_header(path)
    out: dict[str, dict[str, np.ndarray]] = {}
    with open(path, "rb") as fh:
        fh.seek(hdr.data_offset)
        raw = fh.read()
    if hdr.format == "ascii":
        lines = raw.split(b"\n")
        pos = 0
        for e in hdr.elements:
            if e.name not in elements and all(x in out for x in elements):
                break
            rows = lines[pos:pos + e.count]
            pos += e.count
            if len(rows) < e.count:
                raise ValueError(f"{path}: PLY element {e.name!r} declares {e.count} rows; the file has {len(rows)}")
            if e.name not in elements:
                continue
            out[e.name] = _ascii_rows(path, e, rows)
        return hdr, out
    endian = "<" if hdr.format == "binary_little_endian" else ">"
    off = 0
    for e in hdr.elements:
        if e.name not in elements and all(x in out for x in elements):
            break
        if e.fixed:
            dt = e.dtype(endian)
            arr = np.frombuffer(raw, dtype=dt, count=e.count, offset=off)
            off += e.count * dt.itemsize
            if e.name in elements:
                out[e.name] = {n: arr[n].astype(arr[n].dtype.newbyteorder("=")) for n, _, _ in e.properties}
            continue
        cols, off = _binary_lists(path, e, raw, off, endian)
        if e.name in elements:
            out[e.name] = cols
    return hdr, out


def _ascii_rows(path: Path, e: PlyElement, rows: list[bytes]) -> dict[str, np.ndarray]:
    width = None if not e.fixed else len(e.properties)
    try:
        if width is not None:
            vals = np.array(b" ".join(rows).split(), dtype=np.float64)
            if vals.size != e.count * width:
                raise ValueError(f"{e.count} rows of {width} values; got {vals.size} values")
            vals = vals.reshape(e.count, width)
            cols = {}
            for j, (n, t, _) in enumerate(e.properties):
                c = vals[:, j]
                if np.dtype(t).kind in "iu":
                    if np.any(c % 1 != 0):
                        raise ValueError(f"property {n!r} ({t}) holds non-integers")
                    info = np.iinfo(t)
                    if c.size and (c.min() < info.min or c.max() > info.max):
                        raise ValueError(f"property {n!r} ({t}) holds values outside [{info.min}, {info.max}]")
                cols[n] = c.astype(t)
            return cols
        if len(e.properties) != 1:
            raise ValueError("ascii list elements with more than one property are not supported")
        n, t, _ = e.properties[0]
        lists = [np.array(r.split(), dtype=np.float64) for r in rows]
        lens = {len(x) - 1 for x in lists}
        if len(lens) > 1 or any(x[0] != len(x) - 1 for x in lists):
            raise ValueError(f"list {n!r}: rows of different or inconsistent lengths")
        arr = np.array([x[1:] for x in lists]).reshape(e.count, -1)
        return {n: arr.astype(t)}
    except ValueError as err:
        raise ValueError(f"{path}: PLY ascii element {e.name!r}: {str(err)[:160]}") from None


def _binary_lists(path: Path, e: PlyElement, raw: bytes, off: int, endian: str) -> tuple[dict[str, np.ndarray], int]:
    if len(e.properties) != 1:
        raise ValueError(f"{path}: PLY element {e.name!r}: binary list elements with more than one property are not "
                         "supported")
    n, t, c = e.properties[0]
    if e.count == 0:
        return {n: np.zeros((0, 0), dtype=t)}, off
    ct, it = np.dtype(endian + c), np.dtype(endian + t)
    if off + ct.itemsize > len(raw):
        raise ValueError(f"{path}: PLY element {e.name!r} is truncated")
    k = int(np.frombuffer(raw, dtype=ct, count=1, offset=off)[0])
    if k < 0 or k > 64:
        raise ValueError(f"{path}: PLY element {e.name!r}: list length {k} is outside [0, 64]")
    dt = np.dtype([("k", ct), ("v", it, (k,))])
    if off + e.count * dt.itemsize > len(raw):
        raise ValueError(f"{path}: PLY element {e.name!r}: {e.count} lists of {k} need {e.count * dt.itemsize} bytes; "
                         f"the file has {len(raw) - off} left (truncated, or lists of different lengths)")
    arr = np.frombuffer(raw, dtype=dt, count=e.count, offset=off)
    if np.any(arr["k"] != k):
        raise ValueError(f"{path}: PLY element {e.name!r}: lists of different lengths are not supported")
    return {n: arr["v"].astype(it.newbyteorder("="))}, off + e.count * dt.itemsize
