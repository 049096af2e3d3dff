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

Modules (each imports only those above it):

=============  ==========================================================================================
``style``      colours and labels of path orders, materials, devices, clouds, hulls
``layers``     clouds / hulls given in many forms -> :class:`~radiomap.render.layers.Layer`; path segments;
               the displayed subset of paths
``footprints`` top-down outlines of meshes (shapely)
``figures``    figure creation at a pixel size, :func:`save_figure`, :func:`figure_to_array`
``topview``    the 2D top views (matplotlib)
``offscreen``  driver checks, the Open3D render of numpy primitives and its child-process isolation
``child``      ``python -m radiomap.render.child``: the render child process
``scene3d``    the 3D scene assembly (shading, edges, spheres, cameras) and the 3D figures
``colorby``    a cloud split by a per-point attribute (kept, label, element, element_kind, order, power_db)
               into legend-labelled layers
``mapview``    the figure of a post-processed map (``radiomap map``'s ``map.png``, and its 3D view)
=============  ==========================================================================================

Notes
-----
The first 3D render on a machine compiles Filament's shaders in Mesa (one to two minutes on a slow
CPU); Mesa caches them (``~/.cache/mesa_shader_cache``) and later renders take about a second.
If the 3D renderer cannot start, :class:`RendererUnavailable` (a ``RuntimeError``) names the
missing Debian packages; ``radiomap render`` then falls back to the 2D map.
"""
from __future__ import annotations

from .colorby import COLOR_BY, split_cloud
from .figures import figure_to_array, save_figure
from .footprints import Footprint, object_footprints
from .layers import path_segments, select_display_paths
from .offscreen import RENDER_PACKAGES, RendererUnavailable, check_renderer
from .scene3d import AMBIENT, LIGHT_DIRECTION, Render3D, feature_edges, figure_3d, render_3d, render_scene_3d, \
    shade_faces
from .style import BACKGROUND_COLOR, BS_COLOR, CLOUD_COLORS, EDGE_COLOR, HULL_COLOR, MATERIAL_COLORS, ORDER_COLORS, \
    ORDER_NAMES, TRAJECTORY_COLORS, material_color, order_color, order_name, to_rgb
from .topview import figure_top_view, plot_top_view
from .mapview import figure_map, figure_map_3d, flattened_scene, plot_map

__all__ = [
    "ORDER_NAMES", "ORDER_COLORS", "MATERIAL_COLORS", "BS_COLOR", "TRAJECTORY_COLORS", "CLOUD_COLORS", "HULL_COLOR",
    "BACKGROUND_COLOR", "EDGE_COLOR", "order_color", "order_name", "material_color", "to_rgb", "select_display_paths",
    "path_segments", "object_footprints", "Footprint", "plot_top_view", "figure_top_view", "save_figure",
    "RendererUnavailable", "RENDER_PACKAGES", "check_renderer", "Render3D", "render_3d", "render_scene_3d",
    "figure_3d", "figure_to_array", "feature_edges", "shade_faces", "LIGHT_DIRECTION", "AMBIENT", "COLOR_BY",
    "split_cloud", "plot_map", "figure_map", "figure_map_3d", "flattened_scene",
]
