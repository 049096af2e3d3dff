"""What a figure draws, normalised: point clouds and hull meshes given in many forms become labelled
:class:`Layer` objects; paths become line segments BS -> interaction points -> UE.

Shared by the 2D top views (:mod:`radiomap.render.topview`) and the 3D assembly
(:mod:`radiomap.render.scene3d`), so both accept the same inputs and pick the same paths. Frames:
world ENU, z up, metres.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from .style import CLOUD_COLORS, HULL_COLOR, to_rgb

__all__ = ["Layer", "cloud_layers", "hull_layers", "select_display_paths", "path_segments", "device_positions"]

log = logging.getLogger(__name__)


@dataclass
class Layer:
    """A labelled point set or mesh to draw.

    Attributes
    ----------
    label : str
        Legend label.
    points : (N, 3) float64
        Points, or mesh vertices [m], world frame (finite).
    color : (3,) or (N, 3) float64
        RGB in [0, 1], one colour or one per point.
    triangles : (F, 3) int64 or None
        Vertex indices of a mesh layer (None for points).
    """

    label: str
    points: np.ndarray  # (N, 3)
    color: np.ndarray  # (3,) or (N, 3) RGB in [0, 1]
    triangles: np.ndarray | None = None  # (F, 3) for meshes


def _points_of(obj: Any, what: str) -> tuple[np.ndarray, np.ndarray | None]:
    """(N, 3) points and optional (N, 3) colours of an array, RadioCloud or Open3D point cloud."""
    colors = None
    if hasattr(obj, "point") and hasattr(obj.point, "positions"):  # o3d.t.geometry.PointCloud
        pts = obj.point.positions.numpy()
        if "colors" in obj.point:
            colors = obj.point.colors.numpy()
    elif hasattr(obj, "points") and not isinstance(obj, np.ndarray):  # RadioCloud, legacy PointCloud
        pts = np.asarray(obj.points)
        if hasattr(obj, "has_colors") and obj.has_colors():
            colors = np.asarray(obj.colors)
    else:
        pts = obj
    pts = np.asarray(pts, dtype=np.float64)
    if pts.size == 0:
        pts = pts.reshape(0, 3)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"{what} must be (N, 3) points; got shape {pts.shape}")
    if colors is not None:
        colors = np.asarray(colors, dtype=np.float64)
        if colors.max(initial=0.0) > 1.0:
            colors = colors / 255.0
    return pts, colors


def cloud_layers(clouds: Any) -> list[Layer]:
    """Point-cloud layers of ``clouds``: array / cloud, (points, colour) tuple, list of those, or {label: those}.

    Parameters
    ----------
    clouds : (N, 3) array, RadioCloud, Open3D cloud, (points, colour), list or {label: ...}, or None
        A colour is a matplotlib colour, an RGB triple, or (N, 3) per-point RGB (in [0, 1] or
        [0, 255]). Without one, a cloud keeps its own per-point colours, else gets
        :data:`~radiomap.render.style.CLOUD_COLORS` in turn.

    Returns
    -------
    list of Layer
        One per cloud, non-finite points dropped (empty for None).

    Raises
    ------
    ValueError
        If points are not (N, 3) or per-point colours do not match them.
    """
    if clouds is None:
        return []
    if isinstance(clouds, Mapping):
        items = list(clouds.items())
    elif isinstance(clouds, (list, tuple)) and clouds and not _is_points_like(clouds) and not _is_pair(clouds):
        items = [(f"cloud {i}" if len(clouds) > 1 else "points", c) for i, c in enumerate(clouds)]
    else:
        items = [("points", clouds)]
    layers = []
    for i, (label, c) in enumerate(items):
        color = None
        if _is_pair(c):
            c, color = c
        pts, own = _points_of(c, f"cloud {label!r}")
        finite = np.all(np.isfinite(pts), axis=1)
        if color is None and own is not None:
            col = own
        elif color is None:
            col = to_rgb(CLOUD_COLORS[i % len(CLOUD_COLORS)])
        else:
            col = to_rgb(color) if isinstance(color, str) else np.asarray(color, dtype=np.float64)
            if col.ndim == 2:
                if col.shape != (len(pts), 3):
                    raise ValueError(f"cloud {label!r}: per-point colours must be ({len(pts)}, 3); got {col.shape}")
                if col.max(initial=0.0) > 1.0:
                    col = col / 255.0
            else:
                col = to_rgb(col)
        if col.ndim == 2:
            col = col[finite]
        layers.append(Layer(str(label), pts[finite], col))
    return layers


def _is_points_like(x: Any) -> bool:
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        return False
    return a.ndim == 2 and a.shape[1] == 3


def _is_pair(x: Any) -> bool:
    """A (points, colour) tuple: a points-like first item and a colour (string, RGB or (N, 3)) second."""
    if not (isinstance(x, tuple) and len(x) == 2):
        return False
    first, second = x
    if isinstance(second, str):
        return True
    return not _is_points_like(x) and (np.ndim(second) in (1, 2)) and hasattr(first, "__len__")


def _mesh_of(obj: Any, what: str) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) vertices and (F, 3) triangles of a TriMesh, Hull, trimesh, Open3D mesh or (V, F) tuple."""
    if hasattr(obj, "vertex") and hasattr(obj, "triangle"):  # o3d.t.geometry.TriangleMesh
        v, f = obj.vertex.positions.numpy(), obj.triangle.indices.numpy()
    elif hasattr(obj, "vertices") and hasattr(obj, "triangles"):  # TriMesh, Hull, legacy o3d mesh
        v, f = obj.vertices, obj.triangles
    elif hasattr(obj, "vertices") and hasattr(obj, "faces"):  # trimesh
        v, f = obj.vertices, obj.faces
    elif isinstance(obj, tuple) and len(obj) == 2:
        v, f = obj
    else:
        raise ValueError(f"{what} must be a mesh (TriMesh, Hull, Open3D or trimesh mesh, or (vertices, triangles)); "
                         f"got {type(obj).__name__}")
    v = np.asarray(v, dtype=np.float64).reshape(-1, 3) if np.size(v) else np.zeros((0, 3))
    f = np.asarray(f, dtype=np.int64).reshape(-1, 3) if np.size(f) else np.zeros((0, 3), dtype=np.int64)
    if len(f) and (f.min() < 0 or f.max() >= len(v)):
        raise ValueError(f"{what}: triangle indices must lie in [0, {len(v) - 1}]; got [{f.min()}, {f.max()}]")
    return v, f


def hull_layers(hulls: Any) -> list[Layer]:
    """Mesh layers of ``hulls``: one mesh, a list of meshes (None entries skipped) or {label: mesh or list}.

    Parameters
    ----------
    hulls : mesh, list of meshes, {label: mesh or list of meshes}, or None
        Meshes: TriMesh, Hull, Open3D or trimesh meshes, or (vertices, triangles) tuples.

    Returns
    -------
    list of Layer
        One per group with at least one non-empty mesh, its meshes merged; the first group in
        :data:`~radiomap.render.style.HULL_COLOR`, later ones in cloud colours.

    Raises
    ------
    ValueError
        If an entry is not a mesh or its triangle indices are out of range.
    """
    if hulls is None:
        return []
    if isinstance(hulls, Mapping):
        groups = list(hulls.items())
    elif isinstance(hulls, list):
        groups = [("hulls", hulls)]
    else:
        groups = [("hull", [hulls])]
    layers = []
    for i, (label, group) in enumerate(groups):
        group = group if isinstance(group, list) else [group]
        meshes = [_mesh_of(h, f"hull {label!r}[{k}]") for k, h in enumerate(group) if h is not None]
        meshes = [(v, f) for v, f in meshes if len(f)]
        if not meshes:
            continue
        offs = np.cumsum([0] + [len(v) for v, _ in meshes[:-1]])
        v = np.concatenate([v for v, _ in meshes])
        f = np.concatenate([f + o for (_, f), o in zip(meshes, offs)])
        color = HULL_COLOR if i == 0 else CLOUD_COLORS[(i + 1) % len(CLOUD_COLORS)]
        layers.append(Layer(f"{label} ({len(meshes)})", v, to_rgb(color), f))
    return layers


def select_display_paths(paths, max_paths: int | None) -> "Any":
    """A legible subset of at most ``max_paths`` paths: every path of every k-th UE sample.

    The UE-sample stride k is the smallest one that keeps the count within ``max_paths``, so the
    figure shows complete multipath fans at evenly spread UE positions. If one UE sample alone has
    more paths, its strongest ``max_paths`` are kept.

    Parameters
    ----------
    paths : radiomap.Paths
    max_paths : int or None
        Upper bound (None: all paths).

    Returns
    -------
    radiomap.Paths
    """
    if max_paths is None or len(paths) <= max_paths:
        return paths
    if int(max_paths) < 0:
        raise ValueError(f"max_paths must be >= 0; got {max_paths}")
    if max_paths == 0:
        return paths.select(np.zeros(len(paths), dtype=bool))
    ues, counts = np.unique(paths.ue, return_counts=True)
    csum = np.concatenate([[0], np.cumsum(counts)])
    for stride in range(1, len(ues) + 1):
        start = (len(ues) - 1) % stride // 2  # centre the picked samples
        pick = np.arange(start, len(ues), stride)
        if (csum[pick + 1] - csum[pick]).sum() <= max_paths:
            mask = np.isin(paths.ue, ues[pick])
            log.info("showing %d of %d paths (every %d-th UE sample)", int(mask.sum()), len(paths), stride)
            return paths.select(mask)
    mid = ues[len(ues) // 2]
    idx = np.flatnonzero(paths.ue == mid)
    idx = idx[np.argsort(-np.abs(paths.gain[idx]), kind="stable")[:max_paths]]
    return paths.select(np.sort(idx))


def path_segments(paths, bs_positions: np.ndarray | None = None, ue_positions: np.ndarray | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Line segments of every path polyline BS -> interaction points -> UE.

    Parameters
    ----------
    paths : radiomap.Paths
    bs_positions, ue_positions : (B, 3), (U, 3) float, optional
        Device positions [m]; default the ones stored in ``paths`` (its metadata).

    Returns
    -------
    segments : (S, 2, 3) float64
        Segment end points [m], world frame (zero-length segments dropped).
    path_index : (S,) int64
        Path of each segment.
    """
    bs_pos = np.asarray(paths.bs_positions if bs_positions is None else bs_positions, dtype=np.float64).reshape(-1, 3)
    ue_pos = np.asarray(paths.ue_positions if ue_positions is None else ue_positions, dtype=np.float64).reshape(-1, 3)
    n = len(paths)
    if n == 0:
        return np.zeros((0, 2, 3)), np.zeros(0, dtype=np.int64)
    if paths.bs.min() < 0 or paths.bs.max() >= len(bs_pos):
        raise ValueError(f"paths refer to BS indices {paths.bs.min()}..{paths.bs.max()}; got {len(bs_pos)} BS positions")
    if paths.ue.min() < 0 or paths.ue.max() >= len(ue_pos):
        raise ValueError(f"paths refer to UE indices {paths.ue.min()}..{paths.ue.max()}; "
                         f"got {len(ue_pos)} UE positions")
    a, b = bs_pos[paths.bs], ue_pos[paths.ue]
    pts = paths.points.copy()
    missing = ~np.all(np.isfinite(pts), axis=2)  # NaN padding: collapse onto the UE (zero-length segments)
    w = pts.shape[1]  # interactions per path (2, or 3 for order-3 traces)
    pts[missing] = np.repeat(b[:, None, :], w, axis=1)[missing]
    verts = np.concatenate([a[:, None], pts, b[:, None]], axis=1)  # (P, W + 2, 3)
    seg = np.stack([verts[:, :-1], verts[:, 1:]], axis=2).reshape(-1, 2, 3)  # ((W + 1) P, 2, 3)
    idx = np.repeat(np.arange(n), w + 1)
    keep = np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1) > 0
    return seg[keep], idx[keep]


def device_positions(scene, paths) -> tuple[np.ndarray, np.ndarray]:
    """BS and UE positions for path polylines: the ones stored in ``paths``, else the scene's.

    Returns
    -------
    bs_positions : (B, 3) float64
    ue_positions : (U, 3) float64
        World frame [m].
    """
    bs = paths.bs_positions if len(paths.bs_positions) else scene.bs_positions
    ue = paths.ue_positions if len(paths.ue_positions) else scene.ue_positions
    return bs, ue
