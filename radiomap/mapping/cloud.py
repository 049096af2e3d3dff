"""``RadioCloud``: incidence points from all BSs, UEs and time steps fused into one point cloud.

The cloud is held as NumPy arrays (exact dtypes, cheap appends) and converted to an Open3D tensor
point cloud (``o3d.t.geometry.PointCloud``) for saving, clustering and rendering
(:meth:`RadioCloud.to_open3d`). Per-point attributes are (N, 1) or (N, C) arrays; the standard ones:

========================  ============  =====================================================
name                      shape, dtype  meaning
========================  ============  =====================================================
``bs``                    (N, 1) int    BS index
``ue``                    (N, 1) int    UE sample index
``t``                     (N, 1) float  time stamp of the UE sample [s]
``delay_s``               (N, 1) float  path delay [s]
``power_db``              (N, 1) float  path power [dB]
``bs_position``           (N, 3) float  BS position [m], world frame
``ue_position``           (N, 3) float  (estimated) UE position [m], world frame
``order``                 (N, 1) int    true bounce order when simulated (-2 unknown)
========================  ============  =====================================================

File formats (:meth:`save` / :meth:`load`, chosen by suffix):

* ``.ply`` / ``.pcd``: Open3D's tensor writer. PLY stores int attributes as int32 and (N, C)
  attributes as C columns ``name_0 .. name_{C-1}``, which :meth:`load` joins back. An empty
  cloud is written as a valid PLY header with ``element vertex 0`` (Open3D refuses to write it).
* ``.npz``: tagged ``radiomap.cloud``; ``points`` and ``attr_<name>`` arrays, exact dtypes.
"""
from __future__ import annotations

import logging
import os
import re
from pathlib import Path

import numpy as np

from ..io import atomic_path, atomic_write_bytes, load_npz, save_npz
from ..ply import read_ply

__all__ = ["RadioCloud", "CloudError"]

log = logging.getLogger(__name__)


class CloudError(ValueError):
    """A cloud file or cloud argument is invalid."""


def _as_attr(v, n: int, name: str) -> np.ndarray:
    a = np.asarray(v)
    if a.ndim == 0:
        a = np.full((n, 1), a)
    elif a.ndim == 1:
        a = a.reshape(-1, 1)
    if a.ndim != 2 or len(a) != n:
        raise CloudError(f"attribute {name!r} must be (N,), (N, 1) or (N, C) with N = {n}; got {np.shape(v)}")
    if a.dtype.kind == "b":
        a = a.astype(np.int64)
    elif a.dtype.kind in "iu":
        a = a.astype(np.int64)
    elif a.dtype.kind == "f":
        a = a.astype(np.float64)
    else:
        raise CloudError(f"attribute {name!r} must be numeric; got dtype {a.dtype}")
    return a


class RadioCloud:
    """A radio point cloud with per-point attributes.

    Parameters
    ----------
    points : (N, 3) float, optional
        Points [m], world frame.
    **attrs : (N,), (N, 1) or (N, C) arrays
        Per-point attributes (see the module docstring for the standard names).

    Examples
    --------
    >>> cloud = RadioCloud()
    >>> cloud.append([[1.0, 2.0, 3.0]], bs=[0], ue=[4], delay_s=[1e-7])
    >>> len(cloud), cloud.attr("bs").ravel().tolist()
    (1, [0])
    """

    def __init__(self, points: np.ndarray | None = None, **attrs) -> None:
        self._points = np.zeros((0, 3))
        self._attrs: dict[str, np.ndarray] = {}
        if points is not None:
            self.append(points, **attrs)
        elif attrs:
            raise CloudError(f"attributes without points; got {sorted(attrs)}")

    # ---------------------------------------------------------------- content
    def __len__(self) -> int:
        return int(len(self._points))

    def __repr__(self) -> str:
        return f"RadioCloud({len(self)} points, attributes {sorted(self._attrs)})"

    @property
    def points(self) -> np.ndarray:
        """(N, 3) float64 points [m] (a copy: Open3D needs writeable arrays, and the cloud stays intact)."""
        return self._points.copy()

    @property
    def attributes(self) -> list[str]:
        """Names of the per-point attributes."""
        return sorted(self._attrs)

    def has(self, name: str) -> bool:
        return name in self._attrs

    def attr(self, name: str) -> np.ndarray:
        """Attribute ``name`` as an (N, C) array (raises ValueError naming the available ones)."""
        if name not in self._attrs:
            raise CloudError(f"cloud has no attribute {name!r}; got {sorted(self._attrs)}")
        return self._attrs[name]

    def append(self, points: np.ndarray, **attrs) -> None:
        """Add points with their attributes.

        Every existing attribute must be given (a new cloud takes the first call's set); a first
        append onto a non-empty cloud with new attribute names raises.

        Parameters
        ----------
        points : (M, 3) float
            Points [m]; non-finite rows are accepted (post-processing treats them as noise).
        **attrs : (M,), (M, 1) or (M, C) arrays or scalars
        """
        p = np.asarray(points, dtype=np.float64)
        if p.ndim == 1 and p.size == 0:
            p = p.reshape(0, 3)
        if p.ndim != 2 or p.shape[1] != 3:
            raise CloudError(f"points must be (N, 3); got {p.shape}")
        m = len(p)
        new = {k: _as_attr(v, m, k) for k, v in attrs.items()}
        if len(self) == 0 and not self._attrs:
            self._points = p.copy()
            self._attrs = new
            return
        if set(new) != set(self._attrs):
            raise CloudError(f"append needs exactly the attributes {sorted(self._attrs)}; got {sorted(new)}")
        for k, v in new.items():
            if v.shape[1] != self._attrs[k].shape[1]:
                raise CloudError(f"attribute {k!r} has {self._attrs[k].shape[1]} columns; got {v.shape[1]}")
        self._points = np.concatenate([self._points, p])
        for k, v in new.items():
            self._attrs[k] = np.concatenate([self._attrs[k], v.astype(self._attrs[k].dtype)])

    def set_attr(self, name: str, value) -> None:
        """Add or replace one attribute for all N points."""
        self._attrs[name] = _as_attr(value, len(self), name)

    def select(self, mask: np.ndarray) -> "RadioCloud":
        """A new cloud of the points selected by a boolean mask or index array."""
        mask = np.asarray(mask)
        if mask.dtype == bool and mask.shape != (len(self),):
            raise CloudError(f"mask must be ({len(self)},) bool; got {mask.shape}")
        out = RadioCloud()
        out._points = self._points[mask].reshape(-1, 3)
        out._attrs = {k: v[mask].reshape(-1, v.shape[1]) for k, v in self._attrs.items()}
        return out

    @classmethod
    def concatenate(cls, clouds: list["RadioCloud"]) -> "RadioCloud":
        out = cls()
        for c in clouds:
            if len(c) or c._attrs:
                out.append(c._points, **c._attrs)
        return out

    def device_positions(self, sidecar: dict | None = None) -> tuple[np.ndarray, np.ndarray] | None:
        """Per-point BS and UE positions (N, 3) each, or None when the cloud does not carry them.

        Looked up in this order: attributes ``bs_position`` and ``ue_position`` (N, 3); attributes
        ``bs_x, bs_y, bs_z`` and ``ue_x, ue_y, ue_z``; a sidecar mapping ``{"bs_positions": (B, 3),
        "ue_positions": (U, 3)}`` indexed by the ``bs`` and ``ue`` attributes.
        """
        a = self._attrs
        if "bs_position" in a and "ue_position" in a:
            return a["bs_position"].astype(float), a["ue_position"].astype(float)
        xyz = [f"{d}_{c}" for d in ("bs", "ue") for c in "xyz"]
        if all(k in a for k in xyz):
            return (np.column_stack([a[f"bs_{c}"][:, 0] for c in "xyz"]).astype(float),
                    np.column_stack([a[f"ue_{c}"][:, 0] for c in "xyz"]).astype(float))
        if sidecar is not None:
            if "bs" not in a or "ue" not in a:
                raise CloudError(f"a device sidecar needs per-point 'bs' and 'ue' index attributes; got {sorted(a)}")
            bsp = np.asarray(sidecar.get("bs_positions"), dtype=float).reshape(-1, 3)
            uep = np.asarray(sidecar.get("ue_positions"), dtype=float).reshape(-1, 3)
            bi, ui = a["bs"][:, 0], a["ue"][:, 0]
            if len(self) and (bi.min() < 0 or bi.max() >= len(bsp) or ui.min() < 0 or ui.max() >= len(uep)):
                raise CloudError(f"sidecar has {len(bsp)} BS and {len(uep)} UE positions; cloud indices reach "
                                 f"bs {int(bi.max())} and ue {int(ui.max())}")
            return bsp[bi], uep[ui]
        return None

    # ---------------------------------------------------------------- Open3D
    def to_open3d(self):
        """The cloud as an ``open3d.t.geometry.PointCloud`` (float64 positions, attributes as tensors)."""
        import open3d as o3d

        pcd = o3d.t.geometry.PointCloud(o3d.core.Tensor(np.ascontiguousarray(self._points)))
        for k, v in self._attrs.items():
            pcd.point[k] = o3d.core.Tensor(np.ascontiguousarray(v))
        return pcd

    @classmethod
    def from_open3d(cls, pcd) -> "RadioCloud":
        """Build from an Open3D tensor or legacy point cloud (split PLY columns ``name_i`` joined back)."""
        import open3d as o3d

        if isinstance(pcd, o3d.geometry.PointCloud):
            pcd = o3d.t.geometry.PointCloud.from_legacy(pcd, o3d.core.float64)
        names = [k for k in pcd.point if k != "positions"]
        arrays = {k: pcd.point[k].numpy() for k in names}
        pts = pcd.point["positions"].numpy().astype(np.float64) if "positions" in pcd.point else np.zeros((0, 3))
        return cls(pts, **_join_columns(arrays, len(pts)))

    # ---------------------------------------------------------------- files
    def save(self, path: str | os.PathLike) -> Path:
        """Write ``.ply``, ``.pcd`` or ``.npz`` atomically (see the module docstring)."""
        path = Path(path)
        suf = path.suffix.lower()
        if suf == ".npz":
            arrays = {"points": self._points}
            arrays.update({f"attr_{k}": v for k, v in self._attrs.items()})
            return save_npz(path, "radiomap.cloud", arrays)
        if suf not in (".ply", ".pcd"):
            raise CloudError(f"cloud files must end in .ply, .pcd or .npz; got {path.name!r}")
        if len(self) == 0:
            if suf == ".pcd":
                raise CloudError(f"{path}: cannot write an empty cloud as PCD (use .ply or .npz)")
            return atomic_write_bytes(path, self._empty_ply_header())
        import open3d as o3d

        pcd = o3d.t.geometry.PointCloud(o3d.core.Tensor(np.ascontiguousarray(self._points)))
        for k, v in self._attrs.items():
            # the PLY writer takes UInt8, UInt16, Int32, Float32, Float64 only
            vv = v.astype(np.int32) if v.dtype.kind in "iu" else v
            if v.dtype.kind in "iu" and np.any(vv != v):
                raise CloudError(f"{path}: attribute {k!r} does not fit int32 for {suf}")
            pcd.point[k] = o3d.core.Tensor(np.ascontiguousarray(vv))
        with atomic_path(path) as tmp:
            ok = o3d.t.io.write_point_cloud(str(tmp), pcd)
            if not ok:
                raise CloudError(f"{path}: Open3D could not write the cloud (attributes {sorted(self._attrs)})")
        return path

    def _empty_ply_header(self) -> bytes:
        props = ["property double x", "property double y", "property double z"]
        for k, v in self._attrs.items():
            typ = "int" if v.dtype.kind in "iu" else "double"
            cols = [k] if v.shape[1] == 1 else [f"{k}_{i}" for i in range(v.shape[1])]
            props += [f"property {typ} {c}" for c in cols]
        return ("ply\nformat binary_little_endian 1.0\ncomment radiomap empty cloud\nelement vertex 0\n"
                + "\n".join(props) + "\nend_header\n").encode()

    @classmethod
    def from_columns(cls, columns: dict[str, np.ndarray], path: str | os.PathLike = "<columns>") -> "RadioCloud":
        """Build from file columns (``x, y, z`` and per-point columns, PLY-style ``name_i`` / ``nx..`` joined back),
        with the checks :meth:`load` applies; ``path`` names the source in errors (CloudError)."""
        path = Path(path)
        pts, cols = _columns_to_cloud(path, dict(columns))
        try:
            return _check_standard(path, cls(pts, **_join_columns(cols, len(pts))))
        except ValueError as e:
            raise CloudError(str(e) if str(path) in str(e) else f"{path}: {e}") from None

    @classmethod
    def load(cls, path: str | os.PathLike) -> "RadioCloud":
        """Read a cloud written by :meth:`save`, or any PLY / PCD point cloud.

        Raises
        ------
        ValueError (CloudError)
            If the file is missing, empty, unreadable or not a point cloud.
        """
        path = Path(path)
        if not path.exists():
            raise CloudError(f"{path}: cloud file not found")
        if path.is_dir():
            raise CloudError(f"{path}: is a folder; expected a .ply, .pcd or .npz cloud file")
        suf = path.suffix.lower()
        if suf == ".npz":
            d = load_npz(path, "radiomap.cloud", required=("points",))
            pts = d.pop("points")
            if pts.ndim != 2 or pts.shape[1] != 3 or pts.dtype.kind not in "iuf":
                raise CloudError(f"{path}: points must be (N, 3) numbers; got {pts.dtype} {pts.shape}")
            _check_points(path, np.asarray(pts, dtype=np.float64))
            attrs = {k[5:]: v for k, v in d.items() if k.startswith("attr_")}
            bad = [k for k, v in attrs.items() if v.dtype.kind not in "biuf" or v.ndim not in (1, 2) or
                   not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]{0,63}", k)]
            if bad:
                raise CloudError(f"{path}: attributes {bad[:5]} must be numeric arrays with identifier names")
            try:
                return _check_standard(path, cls(pts, **attrs))
            except ValueError as e:
                raise CloudError(str(e) if str(path) in str(e) else f"{path}: {e}") from None
        if suf not in (".ply", ".pcd"):
            raise CloudError(f"{path}: cloud files must end in .ply, .pcd or .npz; got {path.suffix!r}")
        if path.stat().st_size == 0:
            raise CloudError(f"{path}: cloud file is empty (0 bytes)")
        try:
            pts, cols = _read_ply(path) if suf == ".ply" else _read_pcd(path)
        except CloudError:
            raise
        except ValueError as e:
            msg = str(e)
            raise CloudError(msg if str(path) in msg else f"{path}: {msg}") from None
        try:
            return _check_standard(path, cls(pts, **_join_columns(cols, len(pts))))
        except ValueError as e:
            raise CloudError(str(e) if str(path) in str(e) else f"{path}: {e}") from None


STANDARD_COLUMNS = {"bs": 1, "ue": 1, "t": 1, "delay_s": 1, "power_db": 1, "bs_position": 3, "ue_position": 3,
                    "order": 1, "normals": 3, "colors": 3}
"""Columns of the standard per-point attributes (a file giving another count is refused)."""


def _check_standard(path: Path, c: "RadioCloud") -> "RadioCloud":
    """Refuse standard attributes of the wrong width, device indices that are not integers >= 0, positions that are
    not finite."""
    for k, w in STANDARD_COLUMNS.items():
        if c.has(k) and c.attr(k).shape[1] != w:
            raise CloudError(f"{path}: attribute {k!r} must have {w} column(s); got {c.attr(k).shape[1]}")
    for k in ("bs", "ue"):
        if c.has(k) and len(c) and (c.attr(k).dtype.kind not in "iu" or c.attr(k).min() < 0):
            raise CloudError(f"{path}: attribute {k!r} must hold device indices (integers >= 0)")
    for k in ("bs_position", "ue_position"):
        if c.has(k) and len(c) and not np.all(np.isfinite(c.attr(k))):
            raise CloudError(f"{path}: attribute {k!r} must be finite")
    for k in c.attributes:
        a = c.attr(k)
        if not len(a):
            continue
        if a.dtype.kind in "iu" and (a.min() < -2**31 or a.max() > 2**31 - 1):
            raise CloudError(f"{path}: integer attribute {k!r} holds values outside int32 (PLY and PCD cannot store "
                             f"them); got [{a.min()}, {a.max()}]")
        if a.dtype.kind == "f" and np.any(np.isinf(a)):
            raise CloudError(f"{path}: attribute {k!r} holds inf (NaN may mark a missing value; inf never)")
    return c


_RENAMES = {("nx", "ny", "nz"): "normals", ("red", "green", "blue"): "colors",
            ("normal_x", "normal_y", "normal_z"): "normals"}


MAX_CLOUD_COORD_M = 1e9
"""Largest coordinate magnitude [m] of a cloud file's points (beyond it squared distances lose all precision)."""


def _check_points(path: Path, pts: np.ndarray) -> None:
    """Coordinates finite or NaN (missing), never inf, and within :data:`MAX_CLOUD_COORD_M`."""
    if np.any(np.isinf(pts)):
        raise CloudError(f"{path}: coordinates must be finite numbers (or NaN for missing points); got inf in "
                         f"{int(np.isinf(pts).any(axis=1).sum())} points")
    fin = np.abs(pts[np.isfinite(pts)])
    if fin.size and fin.max() > MAX_CLOUD_COORD_M:
        raise CloudError(f"{path}: coordinates must have magnitude <= {MAX_CLOUD_COORD_M:g} m; got {fin.max():.3g}")


def _columns_to_cloud(path: Path, cols: dict[str, np.ndarray]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Positions (N, 3) float64 from ``x, y, z`` and the other columns as attributes (normals, colors joined)."""
    missing = [c for c in ("x", "y", "z") if c not in cols]
    if missing:
        raise CloudError(f"{path}: not a readable point cloud: no {missing} coordinates; got columns {sorted(cols)[:10]}")
    pts = np.column_stack([np.asarray(cols.pop(c), dtype=np.float64).reshape(-1) for c in ("x", "y", "z")])
    _check_points(path, pts)
    for names, joined in _RENAMES.items():
        if all(n in cols for n in names) and joined not in cols:
            cols[joined] = np.column_stack([np.asarray(cols.pop(n)).reshape(-1) for n in names])
    out = {}
    for k, v in cols.items():
        if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]{0,63}", k):
            raise CloudError(f"{path}: attribute name {k[:40]!r} is not a plain identifier")
        out[k] = v
    return pts, out


def _read_ply(path: Path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """A PLY point cloud read by :func:`radiomap.ply.read_ply` (header checked against the file size first)."""
    try:
        hdr, data = read_ply(path, elements=("vertex",))
    except ValueError as e:
        msg = str(e)
        if "not a PLY file" in msg:
            msg = f"{path}: not a readable point cloud: {msg.split(': ', 1)[-1]}"
        raise CloudError(msg) from None
    if "vertex" not in data:
        raise CloudError(f"{path}: not a readable point cloud: no 'vertex' element; got "
                         f"{[e.name for e in hdr.elements]}")
    return _columns_to_cloud(path, dict(data["vertex"]))


_PCD_TYPES = {("F", 4): "f4", ("F", 8): "f8", ("I", 1): "i1", ("I", 2): "i2", ("I", 4): "i4", ("I", 8): "i8",
              ("U", 1): "u1", ("U", 2): "u2", ("U", 4): "u4", ("U", 8): "u8"}
_PCD_KEYS = ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS", "DATA")


def _pcd_header(path: Path) -> tuple[dict[str, list[str]], int, int]:
    """The PCD header fields, the data offset and the file size, checked (counts, types, sizes)."""
    size = path.stat().st_size
    with open(path, "rb") as fh:
        head = fh.read(65536)
    fields: dict[str, list[str]] = {}
    pos = 0
    while "DATA" not in fields:
        nl = head.find(b"\n", pos)
        if nl < 0:
            raise CloudError(f"{path}: not a readable point cloud: PCD header has no DATA line within 64 KiB")
        try:
            line = head[pos:nl].decode("ascii").strip()
        except UnicodeDecodeError:
            raise CloudError(f"{path}: not a readable point cloud: PCD header is not ASCII") from None
        pos = nl + 1
        if not line or line.startswith("#"):
            continue
        t = line.split()
        if t[0] not in _PCD_KEYS or t[0] in fields:
            raise CloudError(f"{path}: PCD header line {line[:60]!r}: expected one of {list(_PCD_KEYS)}, once each")
        fields[t[0]] = t[1:]
    need = [k for k in ("FIELDS", "SIZE", "TYPE", "POINTS", "DATA") if k not in fields]
    if need:
        raise CloudError(f"{path}: PCD header lacks {need}")
    n = len(fields["FIELDS"])
    count = fields.get("COUNT", ["1"] * n)
    if not (n and len(fields["SIZE"]) == n and len(fields["TYPE"]) == n and len(count) == n):
        raise CloudError(f"{path}: PCD header: FIELDS, SIZE, TYPE and COUNT must have the same length; got "
                         f"{n}, {len(fields['SIZE'])}, {len(fields['TYPE'])}, {len(count)}")
    for key in ("SIZE", "COUNT", "POINTS", "WIDTH", "HEIGHT"):
        vals = fields.get(key, ["1"])
        if not all(v.isdigit() and len(v) <= 12 for v in vals):
            raise CloudError(f"{path}: PCD header {key} must hold non-negative integers; got {' '.join(vals)[:60]!r}")
    for f, t, sz in zip(fields["FIELDS"], fields["TYPE"], fields["SIZE"]):
        if (t, int(sz)) not in _PCD_TYPES:
            raise CloudError(f"{path}: PCD field {f!r}: TYPE {t} with SIZE {sz} is not a known type")
    if len(fields["POINTS"]) != 1 or len(fields["DATA"]) != 1:
        raise CloudError(f"{path}: PCD header POINTS and DATA take one value each")
    pts = int(fields["POINTS"][0])
    if "WIDTH" in fields and "HEIGHT" in fields and int(fields["WIDTH"][0]) * int(fields["HEIGHT"][0]) != pts:
        raise CloudError(f"{path}: PCD header: WIDTH x HEIGHT = {fields['WIDTH'][0]} x {fields['HEIGHT'][0]} differs "
                         f"from POINTS {pts}")
    if any(int(c) < 1 or int(c) > 1024 for c in count):
        raise CloudError(f"{path}: PCD header COUNT values must be in [1, 1024]; got {count}")
    fields["COUNT"] = count
    data = fields["DATA"][0]
    row = sum(int(s_) * int(c) for s_, c in zip(fields["SIZE"], count))
    left = size - pos
    if data == "binary" and pts * row != left:
        raise CloudError(f"{path}: PCD header declares {pts} points of {row} bytes ({pts * row} bytes); the file holds "
                         f"{left} bytes after the header ({'truncated' if left < pts * row else 'trailing bytes'})")
    if data == "ascii" and pts * sum(int(c) for c in count) * 2 - 1 > left:
        raise CloudError(f"{path}: PCD header declares {pts} points; the file holds only {left} bytes of ascii data")
    if data == "binary_compressed":
        if left < 8:
            raise CloudError(f"{path}: PCD binary_compressed data is truncated (no size words)")
        comp, raw = (int(x) for x in np.frombuffer(head[pos:pos + 8] if pos + 8 <= len(head) else
                                                     open(path, "rb").read()[pos:pos + 8], dtype="<u4"))
        if raw != pts * row or comp > left - 8:
            raise CloudError(f"{path}: PCD binary_compressed sizes disagree with the header: {raw} bytes uncompressed "
                             f"for {pts} x {row}, {comp} compressed of {left - 8} available")
    if data not in ("ascii", "binary", "binary_compressed"):
        raise CloudError(f"{path}: PCD DATA must be ascii, binary or binary_compressed; got {data!r}")
    return fields, pos, size


def _read_pcd(path: Path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """A PCD point cloud: header checked in Python; ascii and binary data read with numpy, compressed data by
    Open3D only after its sizes agree with the header."""
    fields, pos, _ = _pcd_header(path)
    names, count = fields["FIELDS"], [int(c) for c in fields["COUNT"]]
    dts = [_PCD_TYPES[(t, int(s_))] for t, s_ in zip(fields["TYPE"], fields["SIZE"])]
    n = int(fields["POINTS"][0])
    if len(set(names)) != len(names):
        raise CloudError(f"{path}: PCD FIELDS repeat a name: {names}")
    data = fields["DATA"][0]
    with open(path, "rb") as fh:
        fh.seek(pos)
        raw = fh.read()
    cols: dict[str, np.ndarray] = {}
    if data == "binary":
        dt = np.dtype([(f, "<" + d, (c,)) if c > 1 else (f, "<" + d) for f, d, c in zip(names, dts, count)])
        arr = np.frombuffer(raw, dtype=dt, count=n)
        cols = {f: np.array(arr[f]) for f in names}
    elif data == "ascii":
        try:
            vals = np.array(raw.split(), dtype=np.float64)
        except ValueError as e:
            raise CloudError(f"{path}: PCD ascii data is not numeric: {str(e)[:100]}") from None
        width = sum(count)
        if vals.size != n * width:
            raise CloudError(f"{path}: PCD ascii data holds {vals.size} values; the header declares {n} x {width}")
        vals = vals.reshape(n, width)
        j = 0
        for f, d, c in zip(names, dts, count):
            v = vals[:, j:j + c]
            j += c
            cols[f] = v.astype(d) if np.dtype(d).kind == "f" else _int_col(path, f, v, d)
            if c == 1:
                cols[f] = cols[f][:, 0]
    else:
        import open3d as o3d

        pcd = o3d.t.io.read_point_cloud(str(path))
        got = int(pcd.point["positions"].shape[0]) if "positions" in pcd.point else 0
        if got != n:
            raise CloudError(f"{path}: PCD binary_compressed data decoded to {got} points; the header declares {n}")
        c = RadioCloud.from_open3d(pcd)
        return c.points, {k: c.attr(k) for k in c.attributes}
    if "padding" in cols or "_" in cols:
        cols.pop("padding", None)
        cols.pop("_", None)
    return _columns_to_cloud(path, cols)


def _int_col(path: Path, name: str, v: np.ndarray, dtype: str) -> np.ndarray:
    info = np.iinfo(dtype)
    if np.any(v % 1 != 0) or (v.size and (v.min() < info.min or v.max() > info.max)):
        raise CloudError(f"{path}: PCD field {name!r} ({dtype}) holds non-integer or out-of-range values")
    return v.astype(dtype)


def _join_columns(arrays: dict[str, np.ndarray], n: int) -> dict[str, np.ndarray]:
    """Join PLY columns ``name_0 .. name_{C-1}`` (C >= 2) back into (N, C) attributes."""
    out: dict[str, np.ndarray] = {}
    groups: dict[str, dict[int, str]] = {}
    for k in arrays:
        m = re.fullmatch(r"(.+)_(\d+)", k)
        if m:
            groups.setdefault(m.group(1), {})[int(m.group(2))] = k
    used = set()
    for base, cols in groups.items():
        c = len(cols)
        if c >= 2 and sorted(cols) == list(range(c)) and base not in arrays:
            out[base] = np.concatenate([_col(arrays[cols[i]], n) for i in range(c)], axis=1)
            used.update(cols.values())
    for k, v in arrays.items():
        if k not in used:
            out[k] = _col(v, n)
    return out


def _col(v, n: int) -> np.ndarray:
    a = np.asarray(v)
    return a.reshape(n, -1) if a.size else a.reshape(n, 1)
