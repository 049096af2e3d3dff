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
                raise CloudError(f"attribute {k!r} does not fit int32 for {suf}")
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
            if pts.ndim != 2 or pts.shape[1] != 3:
                raise CloudError(f"{path}: points must be (N, 3); got {pts.shape}")
            return cls(pts, **{k[5:]: v for k, v in d.items() if k.startswith("attr_")})
        if suf not in (".ply", ".pcd"):
            raise CloudError(f"{path}: cloud files must end in .ply, .pcd or .npz; got {path.suffix!r}")
        if path.stat().st_size == 0:
            raise CloudError(f"{path}: cloud file is empty (0 bytes)")
        import open3d as o3d

        pcd = o3d.t.io.read_point_cloud(str(path))
        n = int(pcd.point["positions"].shape[0]) if "positions" in pcd.point else 0
        if n == 0:
            empty = _parse_empty_ply(path) if suf == ".ply" else None
            if empty is None:
                raise CloudError(f"{path}: not a readable point cloud (Open3D read 0 points)")
            return cls(np.zeros((0, 3)), **empty)
        return cls.from_open3d(pcd)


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


def _parse_empty_ply(path: Path) -> dict[str, np.ndarray] | None:
    """Attributes (with 0 rows) of a PLY holding ``element vertex 0``; None if it is not such a file."""
    with open(path, "rb") as fh:
        head = fh.read(65536)
    if not head.startswith(b"ply"):
        return None
    end = head.find(b"end_header")
    if end < 0:
        return None
    lines = head[:end].decode("ascii", "replace").splitlines()
    if not any(ln.split()[:3] == ["element", "vertex", "0"] for ln in lines if ln.strip()):
        return None
    cols = {}
    in_vertex = False
    for ln in lines:
        t = ln.split()
        if t[:1] == ["element"]:
            in_vertex = t[1:2] == ["vertex"]
        elif t[:1] == ["property"] and in_vertex and len(t) == 3 and t[2] not in ("x", "y", "z"):
            cols[t[2]] = np.zeros(0, dtype=np.int64 if t[1] in ("int", "uint", "int32", "uchar", "short",
                                                                   "ushort", "uint8", "int16", "uint16") else np.float64)
    return _join_columns(cols, 0)
