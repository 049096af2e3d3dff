"""2D top-down maps with matplotlib, in world metres: footprints, devices, paths, clouds and hulls.

:func:`plot_top_view` draws on a matplotlib ``Axes``: building footprints (filled by material),
walls seen edge-on as lines, base stations, UE trajectories, path polylines coloured by order,
point clouds and hull outlines. :func:`figure_top_view` wraps it in a ready figure with title and
legend. Frames: world ENU, x east, y north, metres.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from .figures import new_figure
from .footprints import mesh_footprint, object_footprints
from .layers import cloud_layers, device_positions, hull_layers, path_segments, select_display_paths
from .style import BACKGROUND_COLOR, BS_COLOR, EDGE_COLOR, TRAJECTORY_COLORS, lighten, material_color, order_color, \
    order_name, to_rgb

__all__ = ["plot_top_view", "figure_top_view", "geom_patch", "draw_footprints", "frame_axes"]


def geom_patch(geom, **kw):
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


# Each _draw_* step below adds its artists to ``ax``, appends its legend handles to ``handles``
# and the (N, 2) x-y points it covers to ``xy_all`` (for the axis limits).
def draw_footprints(ax, scene, handles: list, xy_all: list) -> None:
    """Object footprints filled by material (ground planes lightly, underneath) and thin walls as lines."""
    from matplotlib.collections import LineCollection
    from matplotlib.patches import Patch

    seen_mat: dict[str, Any] = {}
    for fp in object_footprints(scene):
        col = material_color(fp.material)
        face = lighten(col, 0.55) if fp.is_ground else to_rgb(col)
        patch = geom_patch(fp.polygon, facecolor=face, edgecolor=lighten(EDGE_COLOR, 0.4) if fp.is_ground else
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


def _draw_paths(ax, scene, paths, max_paths: int | None, path_width: float, handles: list, xy_all: list) -> None:
    """Path polylines coloured by order (at most ``max_paths``), one legend entry per order."""
    from matplotlib.collections import LineCollection
    from matplotlib.lines import Line2D

    shown = select_display_paths(paths, max_paths)
    seg, pidx = path_segments(shown, *(device_positions(scene, shown)))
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


def _draw_clouds(ax, clouds, point_size: float, handles: list, xy_all: list) -> None:
    """Point clouds scattered by x, y (per-point colours kept)."""
    from matplotlib.lines import Line2D

    for i, layer in enumerate(cloud_layers(clouds)):
        c = layer.color if layer.color.ndim == 2 else [layer.color]
        ax.scatter(layer.points[:, 0], layer.points[:, 1], s=point_size, c=c, marker="o", linewidths=0, zorder=4.0)
        handles.append(Line2D([], [], ls="none", marker="o", ms=4, color=c[0] if layer.color.ndim == 1 else "#444444",
                              label=f"{layer.label} ({len(layer.points)} points)"))
        xy_all.append(layer.points[:, :2])


def _draw_hulls(ax, hulls, scale: float, handles: list, xy_all: list) -> None:
    """Hull meshes as dashed projected outlines over a faint fill."""
    from matplotlib.collections import LineCollection
    from matplotlib.lines import Line2D

    for layer in hull_layers(hulls):
        import shapely

        tri = layer.points[layer.triangles][:, :, :2]
        poly, lines = mesh_footprint(layer.points, layer.triangles, scale)
        geom = poly if not poly.is_empty else lines
        rings = _geom_lines(shapely.boundary(geom) if not poly.is_empty else geom)
        if rings:
            ax.add_collection(LineCollection(rings, colors=[layer.color], linewidths=1.4, linestyles="--", zorder=4.5))
        if not poly.is_empty:
            p = geom_patch(poly, facecolor=(*layer.color, 0.15), edgecolor="none", zorder=4.4)
            if p is not None:
                ax.add_patch(p)
        handles.append(Line2D([], [], color=layer.color, ls="--", lw=1.4, label=layer.label))
        xy_all.append(tri.reshape(-1, 2))


def _draw_devices(ax, scene, scale: float, show_labels: bool, handles: list, xy_all: list) -> None:
    """Base stations (triangles with a boresight tick) and UE trajectories (square = start), optionally named."""
    from matplotlib.collections import LineCollection
    from matplotlib.lines import Line2D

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


def frame_axes(ax, xy_all: list, margin: float) -> None:
    """Axis limits around every drawn x-y point (plus ``margin``), equal aspect, labels and grid."""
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
    handles: list = []
    xy_all: list = []
    lo, hi = scene.bounds()
    scale = max(float(np.max(hi - lo)), 1.0)
    draw_footprints(ax, scene, handles, xy_all)
    if paths is not None and len(paths):
        _draw_paths(ax, scene, paths, max_paths, path_width, handles, xy_all)
    _draw_clouds(ax, clouds, point_size, handles, xy_all)
    _draw_hulls(ax, hulls, scale, handles, xy_all)
    if show_devices:
        _draw_devices(ax, scene, scale, show_labels, handles, xy_all)
    frame_axes(ax, xy_all, margin)
    if title is None:
        title = f"{scene.name}: top view" + (f", {len(paths)} paths" if paths is not None else "")
    if title:
        ax.set_title(title)
    if legend and handles:
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8, frameon=False,
                  borderaxespad=0.0)
    return handles


def figure_top_view(scene, paths=None, clouds=None, hulls=None, size: tuple[int, int] = (1280, 960),
                    title: str | None = None, subtitle: str | None = None, **kwargs):
    """A ready figure (``size`` pixels at 100 dpi) with :func:`plot_top_view` and its legend on the right.

    Returns
    -------
    matplotlib.figure.Figure
        Save it with :func:`save_figure`.
    """
    fig = new_figure(size)
    ax = fig.add_axes((0.07, 0.08, 0.64, 0.84))
    plot_top_view(ax, scene, paths=paths, clouds=clouds, hulls=hulls, title=title, **kwargs)
    if subtitle:
        fig.text(0.01, 0.01, subtitle, fontsize=8, color="#444444")
    return fig
