"""The figure of a post-processed radio map (``radiomap map`` writes it as ``map.png``).

Top view in world metres: the kept IPs coloured by their map element (by cluster for the paper's
hull method), the discarded IPs in grey, each element's polygon (facade elements seen from above
are their wall line, drawn thick; ground and other elements their outline, dashed, lightly
filled), the BSs and UE positions of the cloud, and the scene's footprints when a scene is given.
The legend names the element kinds and counts. :func:`figure_map_3d` draws the same in 3D off-screen
(element polygons as meshes).
"""
from __future__ import annotations

import numpy as np

from .colorby import KIND_COLORS, NOT_IN_MAP_COLOR, category_color
from .figures import new_figure
from .style import BS_COLOR, to_rgb

__all__ = ["plot_map", "figure_map", "figure_map_3d", "flattened_scene"]


def flattened_scene(scene, height_m: float = 0.5):
    """A copy of ``scene`` with every vertex clamped to ``height_m`` [m]: buildings drawn as low footprints so
    that the IPs on and behind their facades stay visible in a 3D render."""
    from ..geometry.mesh import TriMesh

    flat = scene.copy()
    for o in flat.objects:
        v = o.mesh.vertices.copy()
        v[:, 2] = np.minimum(v[:, 2], height_m)
        o.mesh = TriMesh(v, o.mesh.triangles)
    return flat


def _devices(cloud, sidecar=None):
    dev = cloud.device_positions(sidecar)
    if dev is None:
        return np.zeros((0, 3)), np.zeros((0, 3))
    b, u = dev
    fin = lambda x: np.unique(x[np.all(np.isfinite(x), axis=1)].round(3), axis=0)  # noqa: E731
    return fin(b), fin(u)


def plot_map(ax, result, scene=None, sidecar=None, point_size: float = 6.0, legend: bool = True) -> list:
    """Draw a :class:`~radiomap.mapping.MapResult` top-down on a matplotlib ``Axes`` (see the module docstring).

    Returns
    -------
    list of matplotlib artists
        Legend handles.
    """
    from matplotlib.collections import LineCollection
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    from .topview import draw_footprints, frame_axes, geom_patch

    handles: list = []
    xy_all: list = []
    if scene is not None:
        draw_footprints(ax, scene, handles, xy_all)
    pts = result.cloud.points
    fin = np.all(np.isfinite(pts), axis=1)
    kept = result.kept & fin
    gone = ~result.kept & fin
    ax.scatter(pts[gone, 0], pts[gone, 1], s=point_size * 0.6, c=NOT_IN_MAP_COLOR, linewidths=0, zorder=3.0)
    handles.append(Line2D([], [], ls="none", marker="o", ms=4, color=NOT_IN_MAP_COLOR,
                          label=f"discarded IPs ({int(gone.sum())})"))
    lab = result.final_element_labels if result.method == "planar" else result.final_labels
    cols = np.array([to_rgb(category_color(int(k))) for k in lab[kept]]).reshape(-1, 3)
    ax.scatter(pts[kept, 0], pts[kept, 1], s=point_size, c=cols, linewidths=0, zorder=4.0)
    what = "element" if result.method == "planar" else "cluster"
    handles.append(Line2D([], [], ls="none", marker="o", ms=4, color="#444444",
                          label=f"kept IPs ({int(kept.sum())}), colour = {what}"))
    xy_all.append(pts[fin, :2])
    if result.method == "planar":
        counts = {k: 0 for k in KIND_COLORS}
        for i, e in enumerate(result.elements):
            if e is None:
                continue
            code = e.kind_code
            counts[code] += 1
            col = to_rgb(category_color(i))
            if e.kind == "facade":
                u0, u1, _, _ = e.extent
                ends = e.to_world(np.array([[u0, 0.0], [u1, 0.0]]))[:, :2]
                ax.add_collection(LineCollection([ends], colors=[to_rgb(KIND_COLORS[0][1])], linewidths=5.0,
                                                 zorder=4.6, capstyle="butt", alpha=0.55))
                ax.add_collection(LineCollection([ends], colors=[col], linewidths=1.6, zorder=4.7))
            else:
                from shapely.geometry import Polygon

                for ring in e.outline():
                    poly = Polygon(ring[:, :2])
                    if poly.is_valid and poly.area > 0:
                        p = geom_patch(poly, facecolor=(*to_rgb(KIND_COLORS[code][1]), 0.18),
                                        edgecolor=KIND_COLORS[code][1], linestyle="--", linewidth=1.2, zorder=2.5)
                        if p is not None:
                            ax.add_patch(p)
        for code, (name, col) in KIND_COLORS.items():
            if counts[code]:
                handles.append(Line2D([], [], color=col, lw=4 if code == 0 else 1.2, ls="-" if code == 0 else "--",
                                      label=f"{name}s ({counts[code]})" + (": wall line" if code == 0 else
                                                                            ": outline")))
    else:
        for h in result.final_hulls:
            if h is None or len(h.triangles) == 0:
                continue
            from shapely.geometry import MultiPoint

            hull = MultiPoint(h.vertices[:, :2]).convex_hull
            if hull.geom_type == "Polygon":
                ax.add_collection(LineCollection([np.asarray(hull.exterior.coords)], colors=["#ff00aa"],
                                                 linewidths=1.2, linestyles="--", zorder=4.5))
        handles.append(Line2D([], [], color="#ff00aa", ls="--", label="hulls (x-y outline)"))
    bs, ue = _devices(result.cloud, sidecar)
    if len(bs):
        ax.scatter(bs[:, 0], bs[:, 1], s=70, marker="^", c=BS_COLOR, edgecolors="white", zorder=6.0)
        handles.append(Line2D([], [], ls="none", marker="^", ms=8, color=BS_COLOR, label=f"BS ({len(bs)})"))
        xy_all.append(bs[:, :2])
    if len(ue):
        ax.scatter(ue[:, 0], ue[:, 1], s=14, marker="x", c="black", linewidths=0.6, zorder=5.5)
        handles.append(Line2D([], [], ls="none", marker="x", ms=4, color="black", label=f"UE positions ({len(ue)})"))
        xy_all.append(ue[:, :2])
    frame_axes(ax, xy_all, 0.04)
    if legend:
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8, frameon=False,
                  borderaxespad=0.0)
    return handles


def figure_map(result, scene=None, sidecar=None, size: tuple[int, int] = (1400, 1000), title: str | None = None):
    """A ready top-view figure of a map (:func:`plot_map`) with its title; save it with ``save_figure``."""
    fig = new_figure(size)
    ax = fig.add_axes((0.06, 0.07, 0.62, 0.86))
    plot_map(ax, result, scene, sidecar)
    s = result.summary()
    if title is None:
        title = (f"radio map: {s['n_points']} IPs, {s['n_kept']} kept in "
                 + (f"{s['n_elements']} planar elements" if result.method == "planar" else
                    f"{s['n_clusters']} clusters (convex hulls)"))
    ax.set_title(title)
    return fig


def figure_map_3d(result, scene, size: tuple[int, int] = (1400, 1000), **kwargs):
    """The map in 3D off-screen: kept IPs by element kind, discarded in grey, element polygons as meshes.

    Raises
    ------
    RendererUnavailable
        If the off-screen renderer cannot start.
    """
    from .colorby import split_cloud
    from .scene3d import figure_3d

    c = result.cloud.concatenate([result.cloud])
    c.set_attr("element_kind", result.element_kinds)
    groups = split_cloud(c, "element_kind")
    hulls = {"map elements": [h for h in result.final_hulls if h is not None]}
    kwargs.setdefault("subtitle", "buildings drawn as 0.5 m footprints so that the IPs stay visible")
    return figure_3d(flattened_scene(scene), clouds=groups, hulls=hulls, size=size,
                     title=kwargs.pop("title", "radio map in 3D: IPs by element kind, element polygons"), **kwargs)
