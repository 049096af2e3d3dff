"""``radiomap render``: draw a scene (and optionally its paths and point clouds) as a PNG figure."""
from __future__ import annotations

import argparse
import sys

ORDER = 60


def parse_size(text: str) -> tuple[int, int]:
    """``"1280x960"`` -> (1280, 960); ValueError naming the expected form otherwise."""
    parts = str(text).lower().replace("*", "x").split("x")
    try:
        w, h = (int(p) for p in parts)
    except ValueError:
        raise ValueError(f"--size must be WIDTHxHEIGHT in pixels, e.g. 1280x960; got {text!r}") from None
    if not (64 <= w <= 8192 and 64 <= h <= 8192):
        raise ValueError(f"--size must be 64..8192 pixels per side; got {text!r}")
    return w, h


def check_paths_match(scene, paths, where: str) -> None:
    """Raise ValueError if a paths file was traced on other devices than the scene's."""
    if len(paths.bs_positions) and len(paths.bs_positions) != len(scene.base_stations):
        raise ValueError(f"{where}: paths were traced with {len(paths.bs_positions)} base stations; "
                         f"got a scene with {len(scene.base_stations)}")
    if len(paths.ue_positions) and len(paths.ue_positions) != len(scene.ue_positions):
        raise ValueError(f"{where}: paths were traced with {len(paths.ue_positions)} UE samples; "
                         f"got a scene with {len(scene.ue_positions)}")


def make_figure(scene, paths, clouds, view: str, size, max_paths: int | None, title: str | None):
    """The figure for ``view`` (2d, top, oblique), falling back to the 2D map if the 3D renderer is unavailable.

    Returns
    -------
    (figure, view actually drawn, warning or None)
    """
    from radiomap import render

    if view == "2d":
        return render.figure_top_view(scene, paths=paths, clouds=clouds, size=size, max_paths=max_paths,
                                      title=title), "2d", None
    try:
        fig = render.figure_3d(scene, paths=paths, clouds=clouds, view=view, size=size, max_paths=max_paths,
                               title=title)
        return fig, view, None
    except render.RendererUnavailable as e:
        warning = f"3D rendering unavailable ({e}); drew the 2D top view instead"
        fig = render.figure_top_view(scene, paths=paths, clouds=clouds, size=size, max_paths=max_paths, title=title,
                                     subtitle="2D fallback: the 3D renderer is unavailable on this machine")
        return fig, "2d", warning


def _render(args: argparse.Namespace) -> int:
    from radiomap import Paths, scenes
    from radiomap import render

    size = parse_size(args.size)
    if args.max_paths is not None and args.max_paths < 0:
        raise ValueError(f"--max-paths must be >= 0; got {args.max_paths}")
    if not str(args.output).lower().endswith(".png"):
        raise ValueError(f"-o/--output must be a .png file; got {args.output!r}")
    scene = scenes.load(args.scene)
    paths = None
    if args.paths:
        paths = Paths.load(args.paths)
        check_paths_match(scene, paths, args.paths)
    clouds = None
    if args.cloud:
        from radiomap.mapping.cloud import RadioCloud

        clouds = {c: RadioCloud.load(c) for c in args.cloud}
        if args.color_by:
            from pathlib import Path

            groups: dict = {}
            for c, cl in clouds.items():
                groups.update(render.split_cloud(cl, args.color_by, Path(c).stem if len(clouds) > 1 else ""))
            clouds = groups
    fig, drawn, warning = make_figure(scene, paths, clouds, args.view, size, args.max_paths, args.title)
    if warning:
        print(f"radiomap render: warning: {warning}", file=sys.stderr)
    render.save_figure(fig, args.output)  # atomic: nothing is written if anything above failed
    print(f"wrote {args.output} ({size[0]}x{size[1]} px, {drawn} view)")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    from . import FORMATTER

    p = sub.add_parser(
        "render", help="draw a scene, its paths and clouds as a PNG", formatter_class=FORMATTER,
        description="Draw a scene folder as a PNG figure with a legend: buildings coloured by material, base "
                    "stations, UE trajectories, and optionally traced paths (coloured by order: LoS, 1 bounce, "
                    "2 bounces, scatter) and point clouds. --view oblique and top render in 3D off-screen with "
                    "Open3D (headless; needs the Debian packages libvulkan1 mesa-vulkan-drivers); --view 2d draws "
                    "a top-down map with axes in metres. Without a working 3D renderer it falls back to the 2D "
                    "map with a warning. The PNG is written atomically.",
        epilog="examples:\n  radiomap render scenes/t_junction -o tj.png\n"
               "  radiomap trace scenes/t_junction -o tj.npz; radiomap render scenes/t_junction --paths tj.npz "
               "-o tj_paths.png --max-paths 200\n"
               "  radiomap render scenes/two_buildings --view 2d --size 1600x1200 -o tb.png\n"
               "  radiomap render scenes/t_junction --view top --cloud cloud.ply -o map.png\n"
               "  radiomap render scenes/t_junction --view 2d --cloud out/map/cloud.ply --color-by element_kind -o k.png")
    p.add_argument("scene", help="scene: a folder holding scene.toml, a Mitsuba .xml file or a shipped name "
                   "(radiomap scene list)")
    p.add_argument("-o", "--output", required=True, help="PNG file to write")
    p.add_argument("--paths", help="paths file (.npz from `radiomap trace`) to draw")
    p.add_argument("--cloud", action="append", help="point cloud file (PLY/PCD/npz RadioCloud) to draw; repeatable")
    p.add_argument("--color-by", choices=("kept", "label", "final_label", "element", "element_kind", "order",
                                          "power_db"), default=None,
                   help="colour cloud points by this per-point attribute, one legend entry per value or power bin "
                        "(the clouds written by `radiomap map` carry kept, label, element and element_kind)")
    p.add_argument("--view", choices=("oblique", "top", "2d"), default="oblique",
                   help="3D perspective, 3D orthographic top view, or 2D matplotlib map")
    p.add_argument("--size", default="1280x960", help="image size WIDTHxHEIGHT [px]")
    p.add_argument("--max-paths", type=int, default=400,
                   help="draw at most N paths (all paths of evenly spread UE samples)")
    p.add_argument("--title", help="figure title (default: scene name and content)")
    p.set_defaults(func=_render)
