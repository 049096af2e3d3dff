"""Figures of scenes, paths, clouds and hulls: 2D top-down maps (matplotlib) and 3D off-screen renders (Open3D).

Two entry points draw everything a pipeline produces:

* :func:`plot_top_view` draws on a matplotlib ``Axes`` in world metres: building footprints (each
  object's triangles projected onto z = 0 and merged with shapely, filled by material), walls seen
  edge-on as lines, base stations, UE trajectories, path polylines coloured by order, point clouds
  and hull outlines. :func:`figure_top_view` wraps it in a ready figure with title and legend.
* :func:`render_scene_3d` renders the same content in 3D with Open3D's
  ``OffscreenRenderer`` (Filament; headless, on the CPU through Mesa llvmpipe) and returns the
  image; :func:`figure_3d` composes that image with a legend, a title and a scale note into a
  matplotlib figure (the renderer cannot draw text).

Save figures with :func:`save_figure` (atomic PNG). The colours are module constants
(:data:`ORDER_COLORS`, :data:`MATERIAL_COLORS`, ...) so every figure of radiomap uses the same ones.

Frames: world ENU, z up, metres. All figures are produced without a display (matplotlib's Agg
canvas; Open3D's headless mode).

Notes
-----
The first 3D render on a machine compiles Filament's shaders in Mesa (one to two minutes on a slow
CPU); Mesa caches them (``~/.cache/mesa_shader_cache``) and later renders take about a second.
If the 3D renderer cannot start, :class:`RendererUnavailable` (a ``RuntimeError``) names the
missing Debian packages; ``radiomap render`` then falls back to the 2D map.
"""
from __future__ import annotations

import ctypes
import glob
import hashlib
import logging
import os
import threading
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from .io import atomic_path

__all__ = [
    "ORDER_NAMES", "ORDER_COLORS", "MATERIAL_COLORS", "BS_COLOR", "TRAJECTORY_COLORS", "CLOUD_COLORS", "HULL_COLOR",
    "BACKGROUND_COLOR", "order_color", "order_name", "material_color", "to_rgb", "select_display_paths",
    "path_segments", "object_footprints", "Footprint", "plot_top_view", "figure_top_view", "save_figure",
    "RendererUnavailable", "RENDER_PACKAGES", "check_renderer", "Render3D", "render_3d", "render_scene_3d",
    "figure_3d", "figure_to_array", "feature_edges", "shade_faces", "LIGHT_DIRECTION",
]

log = logging.getLogger(__name__)

# ---------------------------------------------------------------------------------------------- styles
ORDER_NAMES: dict[int, str] = {0: "LoS", 1: "1 bounce", 2: "2 bounces", -1: "scatter"}
"""Label of each path order (``Paths.order``: 0 LoS, 1 and 2 specular bounces, -1 point scattering)."""

ORDER_COLORS: dict[int, str] = {0: "#d62728", 1: "#1f77b4", 2: "#2ca02c", -1: "#9467bd"}
"""Colour of each path order: LoS red, 1 bounce blue, 2 bounces green, scatter purple."""

MATERIAL_COLORS: dict[str, str] = {
    "concrete": "#a3a3a3", "brick": "#c98b6b", "plasterboard": "#e4dccb", "wood": "#8d6a3f", "glass": "#9ccfe3",
    "ceiling_board": "#ece6d6", "chipboard": "#c9b27c", "floorboard": "#b08d57", "metal": "#5f7286",
    "very_dry_ground": "#e1d2a6", "medium_dry_ground": "#c7b98c", "wet_ground": "#8f8468", "vacuum": "#ffffff",
}
"""Fill colour of each ITU-R P.2040 material (custom materials get a stable colour from their name)."""

BS_COLOR = "#111111"
TRAJECTORY_COLORS: tuple[str, ...] = ("#ff7f0e", "#17becf", "#e377c2", "#bcbd22", "#8c564b", "#7f7f7f")
CLOUD_COLORS: tuple[str, ...] = ("#000000", "#ff00ff", "#8c564b", "#00a0a0", "#ffbf00", "#7f7f7f")
HULL_COLOR = "#ff00aa"
BACKGROUND_COLOR = "#ffffff"
EDGE_COLOR = "#3a3a3a"
_CUSTOM_PALETTE = ("#b07aa1", "#59a14f", "#edc948", "#76b7b2", "#ff9da7", "#9c755f", "#bab0ac", "#4e79a7")


def to_rgb(color: Any) -> np.ndarray:
    """(3,) float RGB in [0, 1] of a matplotlib colour (name, hex, or RGB(A) tuple)."""
    from matplotlib.colors import to_rgb as _to_rgb

    try:
        return np.array(_to_rgb(color), dtype=np.float64)
    except ValueError as e:
        raise ValueError(f"not a colour: {e}; got {color!r}") from None


def order_name(order: int) -> str:
    """Label of a path order (``"LoS"``, ``"1 bounce"``, ``"2 bounces"``, ``"scatter"``, else ``"order k"``)."""
    return ORDER_NAMES.get(int(order), f"order {int(order)}")


def order_color(order: int) -> str:
    """Colour of a path order (:data:`ORDER_COLORS`; higher orders grey)."""
    return ORDER_COLORS.get(int(order), "#555555")


def _material_key(name: str) -> str:
    key = str(name).lower()
    return key[4:] if key.startswith("itu_") else key


def material_color(name: str) -> str:
    """Fill colour of a material name (:data:`MATERIAL_COLORS`, or a stable hash colour for custom ones)."""
    key = _material_key(name)
    if key in MATERIAL_COLORS:
        return MATERIAL_COLORS[key]
    h = int(hashlib.sha1(key.encode()).hexdigest(), 16)
    return _CUSTOM_PALETTE[h % len(_CUSTOM_PALETTE)]


def _lighten(color: Any, amount: float) -> np.ndarray:
    c = to_rgb(color)
    return c + (1.0 - c) * amount


# ---------------------------------------------------------------------------------------------- inputs
@dataclass
class _Layer:
    """A labelled point set or mesh to draw."""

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


def _as_cloud_layers(clouds: Any) -> list[_Layer]:
    """Normalise ``clouds``: array / cloud, (points, colour) tuple, list of those, or {label: those}."""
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
        layers.append(_Layer(str(label), pts[finite], col))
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


def _as_hull_layers(hulls: Any) -> list[_Layer]:
    """Normalise ``hulls``: one mesh, a list of meshes (None entries skipped) or {label: mesh or list}."""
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
        layers.append(_Layer(f"{label} ({len(meshes)})", v, to_rgb(color), f))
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
    pts[missing] = np.repeat(b[:, None, :], 2, axis=1)[missing]
    verts = np.concatenate([a[:, None], pts, b[:, None]], axis=1)  # (P, 4, 3)
    seg = np.stack([verts[:, :-1], verts[:, 1:]], axis=2).reshape(-1, 2, 3)  # (3P, 2, 3)
    idx = np.repeat(np.arange(n), 3)
    keep = np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1) > 0
    return seg[keep], idx[keep]


# ---------------------------------------------------------------------------------------------- 2D footprints
@dataclass
class Footprint:
    """The top-down outline of one scene object.

    Attributes
    ----------
    name, material : str
        Object name and material.
    polygon : shapely geometry
        Union of the object's triangles projected onto z = 0 (empty for walls seen edge-on).
    lines : shapely geometry
        Projected edges of vertical faces not covered by ``polygon`` (thin walls), possibly empty.
    z_min, z_max : float
        Height range [m].
    is_ground : bool
        Flat object at the bottom of the scene (a ground plane): drawn under everything, lightly.
    """

    name: str
    material: str
    polygon: Any
    lines: Any
    z_min: float
    z_max: float
    is_ground: bool = False


def _footprint(vertices: np.ndarray, triangles: np.ndarray, scale: float):
    import shapely

    tri = vertices[triangles]  # (F, 3, 3)
    xy = tri[:, :, :2]
    cross_z = ((xy[:, 1, 0] - xy[:, 0, 0]) * (xy[:, 2, 1] - xy[:, 0, 1])
               - (xy[:, 1, 1] - xy[:, 0, 1]) * (xy[:, 2, 0] - xy[:, 0, 0]))
    tol = 1e-9 * scale * scale
    up, down = cross_z > tol, cross_z < -tol
    # For closed solids the up- and down-facing triangles cover the same footprint: use one side.
    side = up if cross_z[up].sum() >= -cross_z[down].sum() else down
    if side.any():
        rings = np.concatenate([xy[side], xy[side][:, :1]], axis=1)
        polys = shapely.polygons(rings)
        poly = shapely.union_all(polys, grid_size=max(scale * 1e-7, 1e-9))
    else:
        poly = shapely.Polygon()
    edge_on = ~(up | down)
    if edge_on.any():
        e = xy[edge_on]
        seg = np.stack([e, np.roll(e, -1, axis=1)], axis=2).reshape(-1, 2, 2)
        seg = seg[np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1) > scale * 1e-9]
        lines = shapely.line_merge(shapely.union_all(shapely.linestrings(seg))) if len(seg) else shapely.LineString()
        if not poly.is_empty and not lines.is_empty:
            lines = lines.difference(poly.buffer(scale * 1e-6))
    else:
        lines = shapely.LineString()
    return poly, lines


def object_footprints(scene) -> list[Footprint]:
    """Top-down outline of every object of a scene, lowest objects first (the drawing order).

    Parameters
    ----------
    scene : radiomap.Scene

    Returns
    -------
    list of Footprint
    """
    if not scene.objects:
        return []
    lo, hi = scene.bounds()
    scale = max(float(np.max(hi - lo)), 1.0)
    out = []
    for o in scene.objects:
        v, f = o.mesh.vertices, o.mesh.triangles
        poly, lines = _footprint(v, f, scale)
        z0, z1 = float(v[:, 2].min()), float(v[:, 2].max())
        ground = (z1 - z0) <= 1e-3 * scale and z0 <= lo[2] + 1e-6 * scale and len(scene.objects) > 1
        out.append(Footprint(o.name, o.material, poly, lines, z0, z1, bool(ground)))
    out.sort(key=lambda fp: (not fp.is_ground, fp.z_max))
    return out


def _geom_patch(geom, **kw):
    """A matplotlib PathPatch of a shapely (Multi)Polygon, holes included."""
    from matplotlib.patches import PathPatch
    from matplotlib.path import Path as MplPath
    from shapely.geometry.polygon import orient

    polys = [g for g in getattr(geom, "geoms", [geom]) if g.geom_type == "Polygon" and not g.is_empty]
    verts, codes = [], []
    for p in polys:
        p = orient(p, 1.0)  # exterior counter-clockwise, holes clockwise (non-zero fill rule)
        for ring in [p.exterior, *p.interiors]:
            c = np.asarray(ring.coords)[:, :2]
            verts.append(c)
            codes.append(np.r_[MplPath.MOVETO, np.full(len(c) - 2, MplPath.LINETO), MplPath.CLOSEPOLY])
    if not verts:
        return None
    return PathPatch(MplPath(np.concatenate(verts), np.concatenate(codes).astype(np.uint8)), **kw)


def _geom_lines(geom) -> list[np.ndarray]:
    parts = getattr(geom, "geoms", [geom])
    out = []
    for g in parts:
        if g.is_empty:
            continue
        if g.geom_type in ("LineString", "LinearRing"):
            out.append(np.asarray(g.coords)[:, :2])
        elif hasattr(g, "geoms"):
            out.extend(_geom_lines(g))
    return out


def _nice_length(x: float) -> float:
    """1, 2 or 5 times a power of ten, at most ``x``."""
    if not x > 0:
        return 1.0
    e = 10.0 ** np.floor(np.log10(x))
    for m in (5.0, 2.0, 1.0):
        if m * e <= x:
            return m * e
    return e


def plot_top_view(ax, scene, paths=None, clouds=None, hulls=None, max_paths: int | None = 400,
                  show_devices: bool = True, show_labels: bool = True, legend: bool = True, title: str | None = None,
                  path_width: float = 0.8, point_size: float = 6.0, margin: float = 0.05):
    """Draw a top-down map of a scene on a matplotlib ``Axes`` (world x, y in metres).

    Parameters
    ----------
    ax : matplotlib.axes.Axes
    scene : radiomap.Scene
        Objects are drawn as footprints filled with :func:`material_color` (ground planes lightly,
        underneath); base stations as black triangles with a boresight tick; trajectories as
        coloured polylines with sample dots.
    paths : radiomap.Paths, optional
        Path polylines BS -> interaction points -> UE, coloured by order (:data:`ORDER_COLORS`).
    clouds : (N, 3) array, RadioCloud, Open3D cloud, (points, colour), list or {label: ...}, optional
        Points to scatter (their x, y), one legend entry per cloud.
    hulls : mesh, list of meshes or {label: meshes}, optional
        Hull meshes (Hull, TriMesh, Open3D, trimesh, (V, F)) drawn as dashed projected outlines.
    max_paths : int or None
        Show at most this many paths (see :func:`select_display_paths`); None shows all.
    show_devices, show_labels, legend : bool
        Draw BSs and trajectories; their names; a legend (outside the axes, right).
    title : str, optional
        Axes title (default: the scene name and what is shown).
    path_width, point_size : float
        Line width [pt] of paths; marker size [pt^2] of cloud points.
    margin : float
        Relative margin around the drawn content.

    Returns
    -------
    list of matplotlib artists
        Legend handles (also drawn when ``legend``).
    """
    from matplotlib.collections import LineCollection
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles: list = []
    xy_all = []
    lo, hi = scene.bounds()
    scale = max(float(np.max(hi - lo)), 1.0)
    seen_mat: dict[str, Any] = {}
    for fp in object_footprints(scene):
        col = material_color(fp.material)
        face = _lighten(col, 0.55) if fp.is_ground else to_rgb(col)
        patch = _geom_patch(fp.polygon, facecolor=face, edgecolor=_lighten(EDGE_COLOR, 0.4) if fp.is_ground else
                            EDGE_COLOR, linewidth=0.6 if fp.is_ground else 0.9, zorder=0.5 if fp.is_ground else 1.0)
        if patch is not None:
            ax.add_patch(patch)
            xy_all.append(np.asarray(patch.get_path().vertices))
        lines = _geom_lines(fp.lines)
        if lines:
            ax.add_collection(LineCollection(lines, colors=[col], linewidths=3.0, zorder=1.1, capstyle="butt"))
            ax.add_collection(LineCollection(lines, colors=[EDGE_COLOR], linewidths=0.5, zorder=1.2))
            xy_all.extend(lines)
        key = ("ground: " if fp.is_ground else "") + fp.material
        if key not in seen_mat:
            seen_mat[key] = Patch(facecolor=face, edgecolor=EDGE_COLOR, label=key)
    handles.extend(seen_mat.values())

    if paths is not None and len(paths):
        shown = select_display_paths(paths, max_paths)
        seg, pidx = path_segments(shown, *(_device_positions(scene, shown)))
        orders = shown.order[pidx]
        alpha = float(np.clip(12.0 / np.sqrt(max(len(shown), 1)), 0.25, 0.9))
        for o in sorted(set(shown.order.tolist()), key=lambda k: (k < 0, k)):
            m = orders == o
            if m.any():
                ax.add_collection(LineCollection(seg[m][:, :, :2], colors=[order_color(o)], linewidths=path_width,
                                                 alpha=alpha, zorder=2.0 + 0.01 * (2 - o)))
            n_o = int((shown.order == o).sum())
            handles.append(Line2D([], [], color=order_color(o), lw=1.8, label=f"{order_name(o)} ({n_o} paths)"))
        if len(shown) < len(paths):
            handles.append(Line2D([], [], color="none", label=f"showing {len(shown)} of {len(paths)} paths"))
        pts = shown.points.reshape(-1, 3)
        xy_all.append(pts[np.all(np.isfinite(pts), axis=1)][:, :2])

    for i, layer in enumerate(_as_cloud_layers(clouds)):
        c = layer.color if layer.color.ndim == 2 else [layer.color]
        ax.scatter(layer.points[:, 0], layer.points[:, 1], s=point_size, c=c, marker="o", linewidths=0, zorder=4.0)
        handles.append(Line2D([], [], ls="none", marker="o", ms=4, color=c[0] if layer.color.ndim == 1 else "#444444",
                              label=f"{layer.label} ({len(layer.points)} points)"))
        xy_all.append(layer.points[:, :2])

    for layer in _as_hull_layers(hulls):
        import shapely

        tri = layer.points[layer.triangles][:, :, :2]
        poly, lines = _footprint(layer.points, layer.triangles, scale)
        geom = poly if not poly.is_empty else lines
        rings = _geom_lines(shapely.boundary(geom) if not poly.is_empty else geom)
        if rings:
            ax.add_collection(LineCollection(rings, colors=[layer.color], linewidths=1.4, linestyles="--", zorder=4.5))
        if not poly.is_empty:
            p = _geom_patch(poly, facecolor=(*layer.color, 0.15), edgecolor="none", zorder=4.4)
            if p is not None:
                ax.add_patch(p)
        handles.append(Line2D([], [], color=layer.color, ls="--", lw=1.4, label=layer.label))
        xy_all.append(tri.reshape(-1, 2))

    if show_devices:
        bs = scene.bs_positions
        if len(bs):
            ax.scatter(bs[:, 0], bs[:, 1], s=70, marker="^", c=BS_COLOR, edgecolors="white", linewidths=0.8,
                       zorder=6.0)
            tick = 0.035 * scale
            yaw = np.array([b.orientation[0] for b in scene.base_stations])
            ax.add_collection(LineCollection(np.stack([bs[:, :2], bs[:, :2] + tick * np.column_stack(
                [np.cos(yaw), np.sin(yaw)])], axis=1), colors=[BS_COLOR], linewidths=1.5, zorder=5.9))
            if show_labels:
                for b in scene.base_stations:
                    ax.annotate(b.name, b.position[:2], xytext=(5, 5), textcoords="offset points", fontsize=8,
                                zorder=7.0, bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.75))
            handles.append(Line2D([], [], ls="none", marker="^", ms=8, color=BS_COLOR, label="base station (tick: "
                                  "boresight)"))
            xy_all.append(bs[:, :2])
        for i, t in enumerate(scene.trajectories):
            col = TRAJECTORY_COLORS[i % len(TRAJECTORY_COLORS)]
            p = t.positions
            ax.plot(p[:, 0], p[:, 1], "-", color=col, lw=1.6, zorder=5.0)
            ax.plot(p[:, 0], p[:, 1], "o", color=col, ms=2.5, zorder=5.1)
            ax.plot(p[:1, 0], p[:1, 1], "s", color=col, ms=5, mec="black", mew=0.5, zorder=5.2)
            if show_labels:
                ax.annotate(t.name, p[0, :2], xytext=(4, -11), textcoords="offset points", fontsize=8, color="black",
                            zorder=7.0, bbox=dict(boxstyle="round,pad=0.15", fc=col, ec="none", alpha=0.6))
            handles.append(Line2D([], [], color=col, marker="o", ms=3, lw=1.6,
                                  label=f"UE {t.name} ({len(t)} samples, square = start)"))
            xy_all.append(p[:, :2])

    xy = np.concatenate([a.reshape(-1, 2) for a in xy_all if len(a)]) if any(len(a) for a in xy_all) else None
    if xy is not None:
        xy = xy[np.all(np.isfinite(xy), axis=1)]
    if xy is not None and len(xy):
        lo2, hi2 = xy.min(axis=0), xy.max(axis=0)
        pad = margin * max(float(np.max(hi2 - lo2)), 1.0)
        ax.set_xlim(lo2[0] - pad, hi2[0] + pad)
        ax.set_ylim(lo2[1] - pad, hi2[1] + pad)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x (east) [m]")
    ax.set_ylabel("y (north) [m]")
    ax.grid(True, color="#dddddd", lw=0.5, zorder=0)
    ax.set_axisbelow(True)
    ax.set_facecolor(BACKGROUND_COLOR)
    if title is None:
        title = f"{scene.name}: top view" + (f", {len(paths)} paths" if paths is not None else "")
    if title:
        ax.set_title(title)
    if legend and handles:
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8, frameon=False,
                  borderaxespad=0.0)
    return handles


def _device_positions(scene, paths) -> tuple[np.ndarray, np.ndarray]:
    """BS and UE positions for path polylines: the ones stored in ``paths``, else the scene's."""
    bs = paths.bs_positions if len(paths.bs_positions) else scene.bs_positions
    ue = paths.ue_positions if len(paths.ue_positions) else scene.ue_positions
    return bs, ue


def _new_figure(size: tuple[int, int], dpi: float = 100.0):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    w, h = _check_size(size)
    fig = Figure(figsize=(w / dpi, h / dpi), dpi=dpi, facecolor="white")
    FigureCanvasAgg(fig)
    return fig


def _check_size(size) -> tuple[int, int]:
    try:
        w, h = (int(s) for s in size)
    except (TypeError, ValueError):
        raise ValueError(f"size must be (width, height) in pixels; got {size!r}") from None
    if not (64 <= w <= 8192 and 64 <= h <= 8192):
        raise ValueError(f"size must be 64..8192 pixels per side; got {w}x{h}")
    return w, h


def figure_top_view(scene, paths=None, clouds=None, hulls=None, size: tuple[int, int] = (1280, 960),
                    title: str | None = None, subtitle: str | None = None, **kwargs):
    """A ready figure (``size`` pixels at 100 dpi) with :func:`plot_top_view` and its legend on the right.

    Returns
    -------
    matplotlib.figure.Figure
        Save it with :func:`save_figure`.
    """
    fig = _new_figure(size)
    ax = fig.add_axes((0.07, 0.08, 0.64, 0.84))
    plot_top_view(ax, scene, paths=paths, clouds=clouds, hulls=hulls, title=title, **kwargs)
    if subtitle:
        fig.text(0.01, 0.01, subtitle, fontsize=8, color="#444444")
    return fig


def save_figure(fig, path: str | os.PathLike, dpi: float | None = None,
                bbox_inches: str | None = None) -> os.PathLike:
    """Write a matplotlib figure as PNG atomically (temporary file, then rename).

    The image has exactly the figure's size in pixels unless ``bbox_inches = "tight"`` (crop to the
    drawn content, as matplotlib's ``savefig``).
    """
    from pathlib import Path

    path = Path(path)
    if path.suffix.lower() != ".png":
        raise ValueError(f"figures are written as PNG; the file name must end in .png; got {str(path)!r}")
    if fig.canvas is None or not hasattr(fig.canvas, "print_png"):
        from matplotlib.backends.backend_agg import FigureCanvasAgg

        FigureCanvasAgg(fig)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=dpi or fig.dpi, facecolor=fig.get_facecolor(), bbox_inches=bbox_inches)
    return path


def figure_to_array(fig) -> np.ndarray:
    """(H, W, 3) uint8 RGB pixels of a figure (Agg canvas)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = fig.canvas if isinstance(fig.canvas, FigureCanvasAgg) else FigureCanvasAgg(fig)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[:, :, :3].copy()


# ---------------------------------------------------------------------------------------------- 3D
RENDER_PACKAGES = "libvulkan1 mesa-vulkan-drivers (or libegl1 libgl1-mesa-dri for the EGL/OpenGL route)"


class RendererUnavailable(RuntimeError):
    """Open3D's off-screen renderer cannot start (no Vulkan or EGL driver); names the packages to install."""


def _load_library(name: str) -> None:
    """Load a shared library by name (``OSError`` if missing); tests replace this to simulate a bare system."""
    ctypes.CDLL(name)


def _vulkan_icds() -> list[str]:
    env = os.environ.get("VK_ICD_FILENAMES") or os.environ.get("VK_DRIVER_FILES")
    if env:
        return [p for p in env.split(os.pathsep) if os.path.exists(p)]
    dirs = ["/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d", "/usr/local/share/vulkan/icd.d"]
    return [p for d in dirs for p in glob.glob(os.path.join(d, "*.json"))]


def check_renderer() -> str:
    """Check that a driver for Open3D's off-screen renderer is present, without starting it.

    Returns
    -------
    str
        ``"vulkan"`` or ``"egl"``: the driver route found.

    Raises
    ------
    RendererUnavailable
        With the Debian packages to install, if neither a Vulkan driver (libvulkan + an ICD such
        as Mesa's llvmpipe) nor EGL is present, or if ``RADIOMAP_NO_3D`` is set.
    """
    if os.environ.get("RADIOMAP_NO_3D"):
        raise RendererUnavailable("3D rendering disabled by the RADIOMAP_NO_3D environment variable")
    missing = []
    try:
        _load_library("libvulkan.so.1")
        if _vulkan_icds():
            return "vulkan"
        missing.append("a Vulkan driver (no ICD file in /usr/share/vulkan/icd.d)")
    except OSError:
        missing.append("libvulkan.so.1")
    try:
        _load_library("libEGL.so.1")
        return "egl"
    except OSError:
        missing.append("libEGL.so.1")
    raise RendererUnavailable(f"Open3D's off-screen renderer cannot start: missing {', '.join(missing)}. "
                              f"Install the Debian packages {RENDER_PACKAGES}, e.g. "
                              "`sudo apt-get install libvulkan1 mesa-vulkan-drivers`.")


_RENDER_TIMEOUT_S = 180.0


def _render_timeout_s() -> float:
    v = os.environ.get("RADIOMAP_RENDER_TIMEOUT")
    try:
        return float(v) if v else _RENDER_TIMEOUT_S
    except ValueError:
        raise ValueError(f"RADIOMAP_RENDER_TIMEOUT must be a number of seconds; got {v!r}") from None


@dataclass
class _Prim:
    """One drawable: ``kind`` mesh / lines / points, pure numpy (sent to the render process)."""

    name: str
    kind: str  # "mesh", "lines", "points"
    vertices: np.ndarray  # mesh: (V, 3); lines: (S, 2, 3); points: (N, 3)
    color: np.ndarray  # (3,) or (N, 3)
    triangles: np.ndarray | None = None
    shader: str = "defaultLit"  # defaultLit, defaultUnlit, unlitLine, defaultLitTransparency
    width: float = 1.0  # line width or point size [px]
    alpha: float = 1.0


def _o3d_geometry(p: _Prim):
    import open3d as o3d

    if p.kind == "mesh":
        f = np.concatenate([p.triangles, p.triangles[:, ::-1]])  # two-sided (walls, ground seen from below)
        v = p.vertices[f].reshape(-1, 3)  # unshared vertices: flat shading
        g = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v),
                                      o3d.utility.Vector3iVector(np.arange(len(v), dtype=np.int32).reshape(-1, 3)))
        g.compute_vertex_normals()
        if p.color.ndim == 2:  # per-triangle colours (baked shading), same on both sides
            g.vertex_colors = o3d.utility.Vector3dVector(np.repeat(np.concatenate([p.color, p.color]), 3, axis=0))
        else:
            g.paint_uniform_color(p.color[:3])
        return g
    if p.kind == "lines":
        seg = p.vertices.reshape(-1, 2, 3)
        g = o3d.geometry.LineSet(o3d.utility.Vector3dVector(seg.reshape(-1, 3)),
                                 o3d.utility.Vector2iVector(np.arange(2 * len(seg), dtype=np.int32).reshape(-1, 2)))
        g.paint_uniform_color(p.color[:3])
        return g
    g = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p.vertices))
    g.colors = o3d.utility.Vector3dVector(np.broadcast_to(p.color, p.vertices.shape).astype(np.float64))
    return g


def _render_prims(size: tuple[int, int], prims: list[_Prim], camera: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Render primitives with Open3D in this process: (H, W, 3) uint8 image, view and projection matrices."""
    try:
        import open3d as o3d  # noqa: F401
        from open3d.visualization import rendering
    except ImportError as e:
        raise RendererUnavailable(f"Open3D's rendering module cannot be imported: {e}; install open3d (or "
                                  f"open3d-cpu) and the Debian packages {RENDER_PACKAGES}") from None
    w, h = size
    try:
        r = rendering.OffscreenRenderer(int(w), int(h))
    except Exception as e:  # Open3D raises RuntimeError or a plain Exception from C++
        raise RendererUnavailable(f"Open3D's off-screen renderer failed to start: {e}. Install the Debian packages "
                                  f"{RENDER_PACKAGES}") from None
    for p in prims:
        m = rendering.MaterialRecord()
        m.shader = p.shader
        m.base_color = [1.0, 1.0, 1.0, float(p.alpha)] if p.shader != "defaultLitTransparency" else \
            [*np.asarray(p.color, float)[:3].tolist(), float(p.alpha)]
        if p.shader == "defaultLit":
            m.base_roughness = 0.9
        if p.kind == "lines":
            # Filament's thick lines scale with the field of view (calibrated at 60 degrees vertical).
            fov = camera.get("fov_deg", 60.0)
            m.line_width = float(p.width) * float(np.tan(np.deg2rad(fov) / 2) / np.tan(np.deg2rad(30.0)))
        if p.kind == "points":
            m.point_size = float(p.width)
        r.scene.add_geometry(p.name, _o3d_geometry(p), m)
    r.scene.set_lighting(rendering.Open3DScene.LightingProfile.NO_SHADOWS, np.array([0.45, 0.75, -0.5]))
    r.scene.show_skybox(False)
    r.scene.set_background([1.0, 1.0, 1.0, 1.0])
    r.scene.view.set_post_processing(False)  # exact colours; tone mapping and AA passes are slow on llvmpipe
    cam = r.scene.camera
    if camera["projection"] == "ortho":
        cam.set_projection(rendering.Camera.Projection.Ortho, *camera["frustum"])
    else:
        cam.set_projection(camera["fov_deg"], w / h, camera["near"], camera["far"], rendering.Camera.FovType.Vertical)
    cam.look_at(camera["centre"], camera["eye"], camera["up"])
    img = np.asarray(r.render_to_image()).copy()
    view, proj = (np.asarray(cam.get_view_matrix(), np.float64).copy(),
                  np.asarray(cam.get_projection_matrix(), np.float64).copy())
    del r
    return img, view, proj


def _child_main() -> None:  # entry point of the render child process (python -c ...)
    import pickle
    import sys

    size, prims, camera = pickle.load(sys.stdin.buffer)
    # Keep driver chatter (C-level writes to fd 1) out of the result stream: fd 1 -> stderr.
    sys.stdout.flush()
    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    try:
        result = ("ok", _render_prims(size, prims, camera))
    except BaseException as e:  # report everything; the parent decides
        result = ("error", (type(e).__name__, str(e)))
    pickle.dump(result, out, protocol=pickle.HIGHEST_PROTOCOL)
    out.close()


def _render_isolated(size, prims, camera, timeout_s: float):
    """Render in a fresh Python child process: a crash or a stall of the driver cannot take the caller down."""
    import pickle
    import subprocess
    import sys
    from pathlib import Path

    env = dict(os.environ)
    root = str(Path(__file__).resolve().parent.parent)
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    payload = pickle.dumps((size, prims, camera), protocol=pickle.HIGHEST_PROTOCOL)
    try:
        cp = subprocess.run([sys.executable, "-c", "from radiomap.render import _child_main; _child_main()"],
                            input=payload, capture_output=True, timeout=timeout_s, env=env)
    except subprocess.TimeoutExpired:
        raise RendererUnavailable(f"Open3D's off-screen renderer did not finish within {timeout_s:g} s (set "
                                  "RADIOMAP_RENDER_TIMEOUT to allow more; the first render on a machine compiles "
                                  "shaders)") from None
    try:
        status, result = pickle.loads(cp.stdout)
    except Exception:
        tail = cp.stderr.decode(errors="replace").strip().splitlines()[-3:]
        raise RendererUnavailable(f"Open3D's off-screen renderer crashed (exit code {cp.returncode}: "
                                  f"{' | '.join(tail)}); install the Debian packages {RENDER_PACKAGES}") from None
    if status == "error":
        name, msg = result
        if name == "RendererUnavailable":
            raise RendererUnavailable(msg)
        raise RuntimeError(f"3D rendering failed: {name}: {msg}")
    return result


def _run_render(size, prims, camera, isolate: bool | None = None):
    check_renderer()
    if isolate is None:
        isolate = not os.environ.get("RADIOMAP_RENDER_IN_PROCESS")
    if not isolate:
        with _RENDER_LOCK:
            return _render_prims(size, prims, camera)
    return _render_isolated(size, prims, camera, _render_timeout_s())


_RENDER_LOCK = threading.Lock()


LIGHT_DIRECTION = np.array([-0.35, -0.55, 0.76]) / np.linalg.norm([-0.35, -0.55, 0.76])
"""Unit vector towards the light used to shade 3D renders (from the south-west, high)."""
AMBIENT = 0.45


def shade_faces(vertices: np.ndarray, triangles: np.ndarray, color) -> np.ndarray:
    """(F, 3) per-triangle RGB: ``color`` times ``AMBIENT + (1 - AMBIENT) |n . l|`` (two-sided Lambert).

    Shading is baked into the colours and drawn with Open3D's unlit shader: deterministic colours,
    roofs close to the material colour, and few shader variants to compile on llvmpipe.
    """
    tri = vertices[triangles]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nn = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.divide(n, nn, out=np.zeros_like(n), where=nn > 0)
    f = AMBIENT + (1.0 - AMBIENT) * np.abs(n @ LIGHT_DIRECTION)
    base = to_rgb(color) if isinstance(color, str) else np.asarray(color, np.float64)[:3]
    return np.clip(f[:, None] * base[None, :], 0.0, 1.0)


def _mesh_prim(name, vertices, triangles, color, shader="defaultUnlit", alpha=1.0) -> _Prim:
    v, f = np.asarray(vertices, np.float64), np.asarray(triangles, np.int64)
    col = shade_faces(v, f, color) if shader == "defaultUnlit" else (
        to_rgb(color) if isinstance(color, str) else np.asarray(color, np.float64))
    return _Prim(name, "mesh", v, col, f, shader, alpha=alpha)


def _line_prim(name, segments, color, width) -> _Prim:
    return _Prim(name, "lines", np.asarray(segments, np.float64).reshape(-1, 2, 3),
                 to_rgb(color) if isinstance(color, str) else np.asarray(color, np.float64), None, "unlitLine", width)


def feature_edges(vertices: np.ndarray, triangles: np.ndarray, angle_rad: float = np.deg2rad(20.0)) -> np.ndarray:
    """Edges where a mesh creases by more than ``angle_rad`` or ends (boundary edges).

    Vertices are merged by position first, so meshes with unshared vertices work too.

    Returns
    -------
    (E, 2, 3) float64
        Edge end points [m].
    """
    if len(triangles) == 0:
        return np.zeros((0, 2, 3))
    uniq, inv = np.unique(np.round(vertices, 9), axis=0, return_inverse=True)
    f = inv.reshape(-1)[triangles]
    a, b, c = (uniq[f[:, i]] for i in range(3))
    n = np.cross(b - a, c - a)
    nn = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.divide(n, nn, out=np.zeros_like(n), where=nn > 0)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    tri = np.tile(np.arange(len(f)), 3)
    e = np.sort(e, axis=1)
    order = np.lexsort((e[:, 1], e[:, 0]))
    e, tri = e[order], tri[order]
    new = np.r_[True, np.any(e[1:] != e[:-1], axis=1)]
    gid = np.cumsum(new) - 1
    counts = np.bincount(gid)
    first = np.flatnonzero(new)
    keep = counts == 1  # boundary
    two = np.flatnonzero(counts == 2)
    cosang = np.einsum("ij,ij->i", n[tri[first[two]]], n[tri[first[two] + 1]])
    # Opposite normals (back-to-back sheets) count as smooth, coplanar triangles too.
    keep[two] = np.abs(cosang) < np.cos(angle_rad)
    keep |= counts > 2
    ed = e[first[keep]]
    return np.stack([uniq[ed[:, 0]], uniq[ed[:, 1]]], axis=1)


def _sphere_mesh(resolution: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Unit UV sphere: (V, 3) vertices, (F, 3) triangles (outward)."""
    n_lat, n_lon = max(resolution, 3), max(2 * resolution, 6)
    th = np.linspace(0.0, np.pi, n_lat + 1)[1:-1]
    ph = np.linspace(0.0, 2 * np.pi, n_lon, endpoint=False)
    t, p = np.meshgrid(th, ph, indexing="ij")
    ring = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=-1).reshape(-1, 3)
    v = np.concatenate([[[0.0, 0.0, 1.0]], ring, [[0.0, 0.0, -1.0]]])
    j = np.arange(n_lon)
    jn = (j + 1) % n_lon
    top = np.stack([np.zeros(n_lon, int), 1 + j, 1 + jn], axis=1)
    bottom_base = 1 + (n_lat - 2) * n_lon
    bottom = np.stack([np.full(n_lon, len(v) - 1), bottom_base + jn, bottom_base + j], axis=1)
    i = np.arange(n_lat - 2)[:, None]
    a, b = 1 + i * n_lon + j, 1 + i * n_lon + jn
    c, d = a + n_lon, b + n_lon
    mid = np.concatenate([np.stack([a, c, b], -1).reshape(-1, 3), np.stack([b, c, d], -1).reshape(-1, 3)])
    return v, np.concatenate([top, mid, bottom]).astype(np.int64)


def _spheres(centres: np.ndarray, radius: float, resolution: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """One mesh holding a sphere of ``radius`` at each centre (N, 3): (V, 3) vertices, (F, 3) triangles."""
    sv, sf = _sphere_mesh(resolution)
    c = np.asarray(centres, dtype=np.float64).reshape(-1, 3)
    v = (c[:, None, :] + radius * sv[None]).reshape(-1, 3)
    f = (sf[None] + (np.arange(len(c)) * len(sv))[:, None, None]).reshape(-1, 3)
    return v, f


@dataclass
class Render3D:
    """A 3D render and what is needed to annotate it.

    Attributes
    ----------
    image : (H, W, 3) uint8
        The rendered pixels.
    view : str
        ``"oblique"`` (perspective) or ``"top"`` (orthographic, x right, y up).
    view_matrix, projection_matrix : (4, 4) float64
        Camera matrices (world -> eye -> clip, OpenGL conventions).
    extent : (4,) float64 or None
        For ``"top"``: world (x_min, x_max, y_min, y_max) [m] covered by the image.
    legend : list of (label, kind, colour)
        kind is ``"patch"``, ``"line"``, ``"marker"`` or ``"note"``.
    labels : list of (text, (3,) world point)
        Device names to annotate.
    scale_bar : (length_m, (2, 3) end points) or None
    """

    image: np.ndarray
    view: str
    view_matrix: np.ndarray
    projection_matrix: np.ndarray
    extent: np.ndarray | None = None
    legend: list = field(default_factory=list)
    labels: list = field(default_factory=list)
    scale_bar: tuple | None = None

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates (N, 2) (column, row from the top-left) of world points (N, 3), and (N,) visible-in-front."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        h, w = self.image.shape[:2]
        clip = np.c_[p, np.ones(len(p))] @ (self.projection_matrix @ self.view_matrix).T
        wc = clip[:, 3:4]
        ndc = np.divide(clip[:, :3], wc, out=np.full_like(clip[:, :3], np.nan), where=np.abs(wc) > 1e-12)
        px = np.column_stack([(ndc[:, 0] + 1.0) * 0.5 * w, (1.0 - ndc[:, 1]) * 0.5 * h])
        front = (wc[:, 0] > 0) & np.all(np.abs(ndc[:, :2]) <= 1.0, axis=1)
        return px, front


def _camera_oblique(lo, hi, aspect: float, fov_deg: float, azimuth_deg: float, elevation_deg: float):
    """Eye, centre, up for a perspective camera that frames the box [lo, hi] tightly."""
    centre = 0.5 * (lo + hi)
    az, el = np.deg2rad(azimuth_deg), np.deg2rad(elevation_deg)
    back = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])  # centre -> eye
    fwd = -back
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]) - centre
    tv = np.tan(np.deg2rad(fov_deg) / 2.0)
    th = tv * aspect
    x, y, z = corners @ right, corners @ up, corners @ fwd
    # Shift the look-at point sideways/up so the corners are centred, then back off until they fit.
    for _ in range(3):
        d = max(float(np.max(np.abs(x) / th - z)), float(np.max(np.abs(y) / tv - z)), 1e-3)
        depth = d + z
        sx = 0.5 * (np.max(x / depth) + np.min(x / depth)) * d
        sy = 0.5 * (np.max(y / depth) + np.min(y / depth)) * d
        centre = centre + sx * right + sy * up
        corners = corners - sx * right - sy * up
        x, y, z = corners @ right, corners @ up, corners @ fwd
    d = max(float(np.max(np.abs(x) / th - z)), float(np.max(np.abs(y) / tv - z)), 1e-3) * 1.04
    eye = centre + d * back
    far = d + float(np.max(np.linalg.norm(corners, axis=1))) * 2.0 + 1.0
    return eye, centre, up, far


def render_3d(scene, paths=None, clouds=None, hulls=None, view: str = "oblique", size: tuple[int, int] = (1280, 960),
              max_paths: int | None = 400, hull_style: str = "transparent", azimuth_deg: float = -120.0,
              elevation_deg: float = 35.0, fov_deg: float = 40.0, path_width: float = 1.5,
              point_size: float = 4.0, show_ground: bool = True, isolate: bool | None = None) -> Render3D:
    """Render a scene off-screen with Open3D; see :func:`render_scene_3d` for the parameters.

    The geometry is assembled here (numpy); Open3D renders it in a fresh child process (``isolate``,
    default on unless ``RADIOMAP_RENDER_IN_PROCESS`` is set) so that a driver crash or stall cannot
    take the caller down; it is stopped after ``RADIOMAP_RENDER_TIMEOUT`` seconds (default 180).

    Returns
    -------
    Render3D
        Image, camera matrices, legend entries and device labels (for :func:`figure_3d`).

    Raises
    ------
    RendererUnavailable
        If Open3D's renderer cannot start, crashes or stalls (names the Debian packages to install).
    """
    if view not in ("oblique", "top"):
        raise ValueError(f"view must be 'oblique' or 'top'; got {view!r}")
    if hull_style not in ("transparent", "wireframe"):
        raise ValueError(f"hull_style must be 'transparent' or 'wireframe'; got {hull_style!r}")
    w, h = _check_size(size)
    cloud_layers = _as_cloud_layers(clouds)
    hull_layers = _as_hull_layers(hulls)
    shown = select_display_paths(paths, max_paths) if paths is not None else None

    lo, hi = scene.bounds()
    extra = [a for a in [*(lay.points for lay in cloud_layers), *(lay.points for lay in hull_layers)] if len(a)]
    if shown is not None and len(shown):
        pp = shown.points.reshape(-1, 3)
        extra.append(pp[np.all(np.isfinite(pp), axis=1)])
    if extra:
        allp = np.concatenate([lo[None], hi[None], *extra])
        lo, hi = allp.min(axis=0), allp.max(axis=0)
    diag = max(float(np.linalg.norm(hi - lo)), 1.0)
    prims: list[_Prim] = []
    legend: list = []
    labels: list = []

    # Objects coloured by material, with dark crease edges.
    seen: dict[str, np.ndarray] = {}
    edges = []
    fps = {fp.name: fp for fp in object_footprints(scene)}
    for i, o in enumerate(scene.objects):
        ground = fps[o.name].is_ground
        if ground and not show_ground:
            continue
        col = _lighten(material_color(o.material), 0.45) if ground else to_rgb(material_color(o.material))
        prims.append(_mesh_prim(f"obj{i}", o.mesh.vertices, o.mesh.triangles, col))
        edges.append(feature_edges(o.mesh.vertices, o.mesh.triangles))
        seen.setdefault(("ground: " if ground else "") + o.material, col)
    legend.extend((key, "patch", col) for key, col in seen.items())
    if edges and sum(len(e) for e in edges):
        prims.append(_line_prim("edges", np.concatenate(edges), EDGE_COLOR, 1.0))

    if shown is not None and len(shown):
        seg, pidx = path_segments(shown, *_device_positions(scene, shown))
        orders = shown.order[pidx]
        for o in sorted(set(shown.order.tolist()), key=lambda k: (k < 0, k)):
            m = orders == o
            if m.any():
                prims.append(_line_prim(f"paths{o}", seg[m], order_color(o), path_width))
            legend.append((f"{order_name(o)} ({int((shown.order == o).sum())} paths)", "line", to_rgb(order_color(o))))
        if len(shown) < len(paths):
            legend.append((f"showing {len(shown)} of {len(paths)} paths", "note", None))

    rb = 0.009 * diag
    bs = scene.bs_positions
    if len(bs):
        prims.append(_mesh_prim("bs", *_spheres(bs, rb, 8), BS_COLOR))
        bore = np.stack([bs, bs + 3.5 * rb * np.array([b.rotation[:, 0] for b in scene.base_stations])], axis=1)
        prims.append(_line_prim("bs_boresight", bore, BS_COLOR, 3.0))
        legend.append(("base station (tick: boresight)", "marker", to_rgb(BS_COLOR)))
        labels.extend((b.name, b.position) for b in scene.base_stations)
    for i, t in enumerate(scene.trajectories):
        col = to_rgb(TRAJECTORY_COLORS[i % len(TRAJECTORY_COLORS)])
        p = t.positions
        if len(p) > 1:
            prims.append(_line_prim(f"traj{i}", np.stack([p[:-1], p[1:]], axis=1), col, 3.0))
        prims.append(_mesh_prim(f"traj{i}_samples", *_spheres(p, 0.35 * rb, 4), col))
        legend.append((f"UE {t.name} ({len(t)} samples)", "line", col))
        labels.append((t.name, p[0]))

    for i, layer in enumerate(cloud_layers):
        n = len(layer.points)
        legend.append((f"{layer.label} ({n} points)", "marker",
                       layer.color if layer.color.ndim == 1 else np.array([0.3, 0.3, 0.3])))
        if n:
            prims.append(_Prim(f"cloud{i}", "points", layer.points, layer.color, None, "defaultUnlit", point_size))
    for i, layer in enumerate(hull_layers):
        if hull_style == "transparent":
            prims.append(_mesh_prim(f"hull{i}", layer.points, layer.triangles, layer.color, "defaultLitTransparency",
                                    alpha=0.35))
        e = feature_edges(layer.points, layer.triangles)
        if len(e):
            prims.append(_line_prim(f"hull{i}_edges", e, layer.color, 1.5))
        legend.append((layer.label, "patch" if hull_style == "transparent" else "line", layer.color))

    # Scale bar on the ground along x, at the front-left of the scene.
    span = float(hi[0] - lo[0]) if hi[0] > lo[0] else diag
    bar = _nice_length(0.25 * span)
    z0 = float(lo[2]) + 0.001 * diag
    y_bar = float(lo[1]) + 0.03 * (hi[1] - lo[1])
    x0 = float(lo[0]) + 0.03 * span
    bar_pts = np.array([[x0, y_bar, z0], [x0 + bar, y_bar, z0]])
    ticks = np.array([[[x, y_bar - 0.01 * diag, z0], [x, y_bar + 0.01 * diag, z0]] for x in (x0, x0 + bar)])
    prims.append(_line_prim("scale_bar", np.concatenate([bar_pts[None], ticks]), "#000000", 4.0))

    centre = 0.5 * (lo + hi)
    extent = None
    if view == "top":
        half = 0.5 * (hi[:2] - lo[:2]) * 1.04 + 0.01 * diag
        aspect = w / h
        hw, hh = max(half[0], half[1] * aspect), max(half[1], half[0] / aspect)
        # Open3D's thick lines vanish under its orthographic projection, so the top view is a
        # telephoto perspective (1 degree field of view) from far above: scale error < 0.5 % over
        # the scene's height; the extent holds at the mid-height plane.
        fov_top = 1.0
        dist = hh / np.tan(np.deg2rad(fov_top) / 2.0)
        zr = float(hi[2] - lo[2]) + 0.01 * diag
        camera = {"projection": "perspective", "fov_deg": fov_top, "near": max(dist - zr, 1e-3), "far": dist + zr,
                  "centre": centre, "eye": centre + np.array([0.0, 0.0, dist]), "up": np.array([0.0, 1.0, 0.0])}
        extent = np.array([centre[0] - hw, centre[0] + hw, centre[1] - hh, centre[1] + hh])
    else:
        eye, ctr, up, far = _camera_oblique(lo, hi, w / h, fov_deg, azimuth_deg, elevation_deg)
        camera = {"projection": "perspective", "fov_deg": float(fov_deg), "near": max(0.002 * diag, 0.01),
                  "far": far, "centre": ctr, "eye": eye, "up": up}
    img, view_m, proj_m = _run_render((w, h), prims, camera, isolate)
    return Render3D(img, view, view_m, proj_m, extent, legend, labels, (bar, bar_pts))


def render_scene_3d(scene, paths=None, clouds=None, hulls=None, view: str = "oblique",
                    size: tuple[int, int] = (1280, 960), out: str | os.PathLike | None = None,
                    title: str | None = None, **kwargs) -> np.ndarray:
    """Render a scene in 3D off-screen (Open3D, headless) and optionally save a legended PNG.

    Parameters
    ----------
    scene : radiomap.Scene
        Objects are coloured by material (:func:`material_color`, ground planes lighter) with dark
        crease edges; BSs are black spheres with a boresight tick; trajectories coloured polylines
        with sample spheres.
    paths : radiomap.Paths, optional
        Path polylines coloured by order (:data:`ORDER_COLORS`); at most ``max_paths`` shown.
    clouds : (N, 3) array, RadioCloud, Open3D cloud, (points, colour), list or {label: ...}, optional
        Point clouds (per-point colours kept).
    hulls : mesh, list of meshes or {label: meshes}, optional
        Hull meshes, semi-transparent with edges (``hull_style="transparent"``) or edges only
        (``"wireframe"``).
    view : {"oblique", "top"}
        Perspective view from ``azimuth_deg`` / ``elevation_deg`` framing the whole scene, or a
        top view (x right, y up) through a 1-degree telephoto from far above (near-orthographic:
        scale error below 0.5 % over the scene's height).
    size : (width, height)
        Image size [px] of the returned render; also the size of the PNG written to ``out``.
    out : path, optional
        Write a PNG composed with :func:`figure_3d` (legend, title, scale note) there, atomically.
    title : str, optional
        Figure title for ``out``.
    **kwargs
        ``max_paths`` (400), ``hull_style``, ``azimuth_deg`` (-120), ``elevation_deg`` (35),
        ``fov_deg`` (40, vertical), ``path_width`` [px], ``point_size`` [px], ``show_ground``.

    Returns
    -------
    (H, W, 3) uint8
        The rendered image (without legend); with ``out``, the pixels of the composed PNG.

    Raises
    ------
    RendererUnavailable
        If the renderer cannot start (no Vulkan/EGL driver); the message names the packages.
    """
    if out is None:
        return render_3d(scene, paths=paths, clouds=clouds, hulls=hulls, view=view, size=size, **kwargs).image
    fig = figure_3d(scene, paths=paths, clouds=clouds, hulls=hulls, view=view, size=size, title=title, **kwargs)
    save_figure(fig, out)
    return figure_to_array(fig)


def figure_3d(scene, paths=None, clouds=None, hulls=None, view: str = "oblique", size: tuple[int, int] = (1280, 960),
              title: str | None = None, subtitle: str | None = None, **kwargs):
    """A figure of ``size`` pixels: the 3D render on the left, legend on the right, title and scale note.

    The render is made at the pixel size of its panel (sharp). For ``view="top"`` the panel has
    axes in metres (the orthographic image is placed at its world extent).

    Returns
    -------
    matplotlib.figure.Figure

    Raises
    ------
    RendererUnavailable
        If the renderer cannot start.
    """
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    w, h = _check_size(size)
    fig = _new_figure((w, h))
    rect = (0.07, 0.08, 0.66, 0.84) if view == "top" else (0.005, 0.05, 0.735, 0.88)
    pw, ph = max(int(round(rect[2] * w)), 64), max(int(round(rect[3] * h)), 64)
    res = render_3d(scene, paths=paths, clouds=clouds, hulls=hulls, view=view, size=(pw, ph), **kwargs)
    ax = fig.add_axes(rect)
    bar, bar_pts = res.scale_bar
    if view == "top":
        ax.imshow(res.image, extent=tuple(res.extent), origin="upper", interpolation="antialiased")
        ax.set_xlabel("x (east) [m]")
        ax.set_ylabel("y (north) [m]")
        note = f"top view (near-orthographic telephoto); axes in metres at mid-height; black bar = {bar:g} m"
    else:
        ax.imshow(res.image, interpolation="antialiased")
        ax.set_axis_off()
        note = (f"perspective view from azimuth {kwargs.get('azimuth_deg', -120.0):g} deg, elevation "
                f"{kwargs.get('elevation_deg', 35.0):g} deg; black bar on the ground = {bar:g} m")
        px, ok = res.project(bar_pts.mean(axis=0, keepdims=True))
        if ok[0]:
            ax.annotate(f"{bar:g} m", px[0], xytext=(0, 6), textcoords="offset points", ha="center", fontsize=9)
    pts = np.array([p for _, p in res.labels]).reshape(-1, 3)
    if len(pts):
        px, ok = res.project(pts)
        for (text, _), q, good in zip(res.labels, px, ok):
            if not good:
                continue
            if view == "top":
                q = (res.extent[0] + q[0] / pw * (res.extent[1] - res.extent[0]),
                     res.extent[3] - q[1] / ph * (res.extent[3] - res.extent[2]))
            ax.annotate(text, q, xytext=(6, 6), textcoords="offset points", fontsize=8,
                        bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.75))
    handles = []
    for label, kind, col in res.legend:
        if kind == "patch":
            handles.append(Patch(facecolor=col, edgecolor=EDGE_COLOR, label=label))
        elif kind == "line":
            handles.append(Line2D([], [], color=col, lw=2.0, label=label))
        elif kind == "marker":
            handles.append(Line2D([], [], ls="none", marker="o", ms=6, color=col, label=label))
        else:
            handles.append(Line2D([], [], color="none", label=label))
    if handles:
        fig.legend(handles=handles, loc="upper left", bbox_to_anchor=(rect[0] + rect[2] + 0.015, rect[1] + rect[3]),
                   fontsize=8, frameon=False, borderaxespad=0.0)
    if title is None:
        title = f"{scene.name}: {'3D top' if view == 'top' else '3D'} view" + (
            f", {len(paths)} paths" if paths is not None else "")
    fig.suptitle(title, y=0.985, fontsize=12)
    fig.text(0.01, 0.012, note + (f"; {subtitle}" if subtitle else ""), fontsize=8, color="#444444")
    return fig
