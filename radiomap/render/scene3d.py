"""3D renders of a scene: the geometry assembled as numpy primitives, framed by a camera, drawn off-screen.

:func:`render_3d` turns a scene, its paths, clouds and hulls into :class:`~radiomap.render.offscreen.Primitive`
objects (objects coloured by material with baked shading and crease edges, path polylines by
order, devices as spheres, a scale bar), frames them with a camera and renders them through
:func:`radiomap.render.offscreen.run_render` (Open3D, in a child process). :func:`figure_3d` composes the
image with a legend, a title and a scale note into a matplotlib figure (the renderer cannot
draw text); :func:`render_scene_3d` does either and can save the PNG.

Frames: world ENU, z up, metres; images have their origin at the top-left.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from .figures import check_size, figure_to_array, new_figure, save_figure
from .footprints import object_footprints
from .layers import Layer, cloud_layers, device_positions, hull_layers, path_segments, select_display_paths
from .offscreen import Primitive, run_render
from .style import BS_COLOR, EDGE_COLOR, TRAJECTORY_COLORS, lighten, material_color, nice_length, order_color, \
    order_name, to_rgb

__all__ = ["LIGHT_DIRECTION", "AMBIENT", "shade_faces", "feature_edges", "Render3D", "render_3d", "render_scene_3d",
           "figure_3d"]

LIGHT_DIRECTION = np.array([-0.35, -0.55, 0.76]) / np.linalg.norm([-0.35, -0.55, 0.76])
"""Unit vector towards the light used to shade 3D renders (from the south-west, high)."""
AMBIENT = 0.45
"""Share of a face's colour it keeps when it faces away from the light (see :func:`shade_faces`)."""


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


def _mesh_prim(name, vertices, triangles, color, shader="defaultUnlit", alpha=1.0) -> Primitive:
    v, f = np.asarray(vertices, np.float64), np.asarray(triangles, np.int64)
    col = shade_faces(v, f, color) if shader == "defaultUnlit" else (
        to_rgb(color) if isinstance(color, str) else np.asarray(color, np.float64))
    return Primitive(name, "mesh", v, col, f, shader, alpha=alpha)


def _line_prim(name, segments, color, width) -> Primitive:
    return Primitive(name, "lines", np.asarray(segments, np.float64).reshape(-1, 2, 3),
                     to_rgb(color) if isinstance(color, str) else np.asarray(color, np.float64), None, "unlitLine",
                     width)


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


def _camera_top(lo, hi, diag: float, aspect: float) -> tuple[dict, np.ndarray]:
    """Camera looking straight down on the box [lo, hi] (x right, y up) and the (4,) world extent it shows.

    Open3D's thick lines vanish under its orthographic projection, so the top view is a telephoto
    perspective (1 degree field of view) from far above: scale error < 0.5 % over the scene's
    height; the extent holds at the mid-height plane.
    """
    centre = 0.5 * (lo + hi)
    half = 0.5 * (hi[:2] - lo[:2]) * 1.04 + 0.01 * diag
    hw, hh = max(half[0], half[1] * aspect), max(half[1], half[0] / aspect)
    fov_top = 1.0
    dist = hh / np.tan(np.deg2rad(fov_top) / 2.0)
    zr = float(hi[2] - lo[2]) + 0.01 * diag
    camera = {"projection": "perspective", "fov_deg": fov_top, "near": max(dist - zr, 1e-3), "far": dist + zr,
              "centre": centre, "eye": centre + np.array([0.0, 0.0, dist]), "up": np.array([0.0, 1.0, 0.0])}
    extent = np.array([centre[0] - hw, centre[0] + hw, centre[1] - hh, centre[1] + hh])
    return camera, extent


def _content_bounds(scene, clouds: list[Layer], hulls: list[Layer], shown) -> tuple[np.ndarray, np.ndarray]:
    """(3,) lower and upper corners [m] of the scene, the clouds, the hulls and the shown paths' points."""
    lo, hi = scene.bounds()
    extra = [a for a in [*(lay.points for lay in clouds), *(lay.points for lay in hulls)] if len(a)]
    if shown is not None and len(shown):
        pp = shown.points.reshape(-1, 3)
        extra.append(pp[np.all(np.isfinite(pp), axis=1)])
    if extra:
        allp = np.concatenate([lo[None], hi[None], *extra])
        lo, hi = allp.min(axis=0), allp.max(axis=0)
    return lo, hi


# Each _add_* step below appends its primitives to ``prims`` and its legend entries to ``legend``.
def _add_objects(scene, show_ground: bool, prims: list, legend: list) -> None:
    """Objects coloured by material (ground planes lighter), with dark crease edges."""
    seen: dict[str, np.ndarray] = {}
    edges = []
    fps = {fp.name: fp for fp in object_footprints(scene)}
    for i, o in enumerate(scene.objects):
        ground = fps[o.name].is_ground
        if ground and not show_ground:
            continue
        col = lighten(material_color(o.material), 0.45) if ground else to_rgb(material_color(o.material))
        prims.append(_mesh_prim(f"obj{i}", o.mesh.vertices, o.mesh.triangles, col))
        edges.append(feature_edges(o.mesh.vertices, o.mesh.triangles))
        seen.setdefault(("ground: " if ground else "") + o.material, col)
    legend.extend((key, "patch", col) for key, col in seen.items())
    if edges and sum(len(e) for e in edges):
        prims.append(_line_prim("edges", np.concatenate(edges), EDGE_COLOR, 1.0))


def _add_paths(scene, shown, paths, path_width: float, prims: list, legend: list) -> None:
    """The shown paths' polylines, one line primitive per order."""
    seg, pidx = path_segments(shown, *device_positions(scene, shown))
    orders = shown.order[pidx]
    for o in sorted(set(shown.order.tolist()), key=lambda k: (k < 0, k)):
        m = orders == o
        if m.any():
            prims.append(_line_prim(f"paths{o}", seg[m], order_color(o), path_width))
        legend.append((f"{order_name(o)} ({int((shown.order == o).sum())} paths)", "line", to_rgb(order_color(o))))
    if len(shown) < len(paths):
        legend.append((f"showing {len(shown)} of {len(paths)} paths", "note", None))


def _add_devices(scene, radius: float, prims: list, legend: list, labels: list) -> None:
    """BSs as spheres of ``radius`` [m] with a boresight tick; trajectories as polylines with sample spheres."""
    bs = scene.bs_positions
    if len(bs):
        prims.append(_mesh_prim("bs", *_spheres(bs, radius, 8), BS_COLOR))
        bore = np.stack([bs, bs + 3.5 * radius * np.array([b.rotation[:, 0] for b in scene.base_stations])], axis=1)
        prims.append(_line_prim("bs_boresight", bore, BS_COLOR, 3.0))
        legend.append(("base station (tick: boresight)", "marker", to_rgb(BS_COLOR)))
        labels.extend((b.name, b.position) for b in scene.base_stations)
    for i, t in enumerate(scene.trajectories):
        col = to_rgb(TRAJECTORY_COLORS[i % len(TRAJECTORY_COLORS)])
        p = t.positions
        if len(p) > 1:
            prims.append(_line_prim(f"traj{i}", np.stack([p[:-1], p[1:]], axis=1), col, 3.0))
        prims.append(_mesh_prim(f"traj{i}_samples", *_spheres(p, 0.35 * radius, 4), col))
        legend.append((f"UE {t.name} ({len(t)} samples)", "line", col))
        labels.append((t.name, p[0]))


def _add_clouds(clouds: list[Layer], point_size: float, prims: list, legend: list) -> None:
    """Point clouds, unlit, per-point colours kept."""
    for i, layer in enumerate(clouds):
        n = len(layer.points)
        legend.append((f"{layer.label} ({n} points)", "marker",
                       layer.color if layer.color.ndim == 1 else np.array([0.3, 0.3, 0.3])))
        if n:
            prims.append(Primitive(f"cloud{i}", "points", layer.points, layer.color, None, "defaultUnlit", point_size))


def _add_hulls(hulls: list[Layer], hull_style: str, prims: list, legend: list) -> None:
    """Hull meshes, semi-transparent with edges (``"transparent"``) or edges only (``"wireframe"``)."""
    for i, layer in enumerate(hulls):
        if hull_style == "transparent":
            prims.append(_mesh_prim(f"hull{i}", layer.points, layer.triangles, layer.color, "defaultLitTransparency",
                                    alpha=0.35))
        e = feature_edges(layer.points, layer.triangles)
        if len(e):
            prims.append(_line_prim(f"hull{i}_edges", e, layer.color, 1.5))
        legend.append((layer.label, "patch" if hull_style == "transparent" else "line", layer.color))


def _scale_bar(lo, hi, diag: float) -> tuple[float, np.ndarray, Primitive]:
    """A scale bar on the ground along x, at the front-left of the scene: length [m], (2, 3) end points, primitive."""
    span = float(hi[0] - lo[0]) if hi[0] > lo[0] else diag
    bar = nice_length(0.25 * span)
    z0 = float(lo[2]) + 0.001 * diag
    y_bar = float(lo[1]) + 0.03 * (hi[1] - lo[1])
    x0 = float(lo[0]) + 0.03 * span
    bar_pts = np.array([[x0, y_bar, z0], [x0 + bar, y_bar, z0]])
    ticks = np.array([[[x, y_bar - 0.01 * diag, z0], [x, y_bar + 0.01 * diag, z0]] for x in (x0, x0 + bar)])
    return bar, bar_pts, _line_prim("scale_bar", np.concatenate([bar_pts[None], ticks]), "#000000", 4.0)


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
    w, h = check_size(size)
    clouds_ = cloud_layers(clouds)
    hulls_ = hull_layers(hulls)
    shown = select_display_paths(paths, max_paths) if paths is not None else None
    lo, hi = _content_bounds(scene, clouds_, hulls_, shown)
    diag = max(float(np.linalg.norm(hi - lo)), 1.0)

    prims: list[Primitive] = []
    legend: list = []
    labels: list = []
    _add_objects(scene, show_ground, prims, legend)
    if shown is not None and len(shown):
        _add_paths(scene, shown, paths, path_width, prims, legend)
    _add_devices(scene, 0.009 * diag, prims, legend, labels)
    _add_clouds(clouds_, point_size, prims, legend)
    _add_hulls(hulls_, hull_style, prims, legend)
    bar, bar_pts, bar_prim = _scale_bar(lo, hi, diag)
    prims.append(bar_prim)

    extent = None
    if view == "top":
        camera, extent = _camera_top(lo, hi, diag, w / h)
    else:
        eye, ctr, up, far = _camera_oblique(lo, hi, w / h, fov_deg, azimuth_deg, elevation_deg)
        camera = {"projection": "perspective", "fov_deg": float(fov_deg), "near": max(0.002 * diag, 0.01),
                  "far": far, "centre": ctr, "eye": eye, "up": up}
    img, view_m, proj_m = run_render((w, h), prims, camera, isolate)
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


def _legend_handles(legend: list) -> list:
    """Matplotlib legend handles of :attr:`Render3D.legend` entries."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles = []
    for label, kind, col in legend:
        if kind == "patch":
            handles.append(Patch(facecolor=col, edgecolor=EDGE_COLOR, label=label))
        elif kind == "line":
            handles.append(Line2D([], [], color=col, lw=2.0, label=label))
        elif kind == "marker":
            handles.append(Line2D([], [], ls="none", marker="o", ms=6, color=col, label=label))
        else:
            handles.append(Line2D([], [], color="none", label=label))
    return handles


def _annotate_devices(ax, res: Render3D, view: str, pw: int, ph: int) -> None:
    """Device names at their projected positions (world metres on the top view's axes, pixels otherwise)."""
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
    w, h = check_size(size)
    fig = new_figure((w, h))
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
    _annotate_devices(ax, res, view, pw, ph)
    handles = _legend_handles(res.legend)
    if handles:
        fig.legend(handles=handles, loc="upper left", bbox_to_anchor=(rect[0] + rect[2] + 0.015, rect[1] + rect[3]),
                   fontsize=8, frameon=False, borderaxespad=0.0)
    if title is None:
        title = f"{scene.name}: {'3D top' if view == 'top' else '3D'} view" + (
            f", {len(paths)} paths" if paths is not None else "")
    fig.suptitle(title, y=0.985, fontsize=12)
    fig.text(0.01, 0.012, note + (f"; {subtitle}" if subtitle else ""), fontsize=8, color="#444444")
    return fig
