"""``radiomap demo``: trace the default scene and write its figures (the README's first command)."""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ORDER = 1


def load_demo_scene(scene_dir: str | None):
    """The scene of ``--scene`` (folder, Mitsuba XML or shipped name), else the shipped t_junction.

    Returns
    -------
    (Scene, str describing where it came from)
    """
    from radiomap import scenes

    where = scene_dir or "t_junction"
    return scenes.load(where), str(scenes.resolve(where))


def _demo(args: argparse.Namespace) -> int:
    import numpy as np

    from radiomap import render
    from radiomap.cli.render import make_figure, parse_size
    from radiomap.render import order_name
    from radiomap.tracing import trace

    from radiomap.io import claim_output_dir, record_outputs

    size = parse_size(args.size)
    out = Path(args.output)
    out, before = claim_output_dir(out, [args.scene], args.force)
    t0 = time.perf_counter()
    scene, source = load_demo_scene(args.scene)
    t_load = time.perf_counter()
    paths = trace(scene, max_order=args.max_order)
    t_trace = time.perf_counter()
    top = render.figure_top_view(scene, paths=paths, size=size, max_paths=args.max_paths,
                                 title=f"{scene.name}: top view, {len(paths)} traced paths")
    if args.no_3d:
        oblique, drawn, warning = make_figure(scene, paths, None, "2d", size, args.max_paths, None)
    else:
        oblique, drawn, warning = make_figure(scene, paths, None, "oblique", size, args.max_paths,
                                              f"{scene.name}: 3D view, {len(paths)} traced paths")
    t_fig = time.perf_counter()
    files = [out / "paths.npz", out / "scene_top.png", out / "scene_oblique.png"]
    paths.save(files[0])
    render.save_figure(top, files[1])
    render.save_figure(oblique, files[2])
    record_outputs(out, before)
    t_end = time.perf_counter()

    print(f"radiomap demo: scene from {source}")
    print(scene.summary())
    print(f"traced {len(paths)} paths over {paths.n_bs} BS x {paths.n_ue} UE samples at "
          f"{paths.frequency_hz / 1e9:g} GHz (max order {args.max_order})")
    for o in sorted(set(paths.order.tolist()), key=lambda k: (k < 0, k)):
        m = paths.order == o
        d = paths.delay_s[m] * 1e9
        print(f"  {order_name(o):>9}: {int(m.sum()):6d} paths, delay {d.min():8.2f} .. {d.max():8.2f} ns")
    if len(paths):
        print(f"  delay range {paths.delay_s.min() * 1e9:.2f} .. {paths.delay_s.max() * 1e9:.2f} ns, "
              f"strongest path {np.max(paths.power_db):.1f} dB")
    if warning:
        print(f"radiomap demo: warning: {warning}", file=sys.stderr)
    print(f"time: load {t_load - t0:.2f} s, trace {t_trace - t_load:.2f} s, figures {t_fig - t_trace:.2f} s, "
          f"write {t_end - t_fig:.2f} s, total {t_end - t0:.2f} s")
    print("wrote:")
    for f, what in zip(files, ["traced paths (radiomap.Paths.load)", "2D top-down map",
                               f"3D oblique render ({'2D fallback' if drawn == '2d' else drawn})"]):
        print(f"  {f}  {what}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    from . import FORMATTER

    p = sub.add_parser(
        "demo", help="trace the default scene and write figures (start here)", formatter_class=FORMATTER,
        description="Load the default scene (scenes/t_junction of the repository: three brick buildings, four "
                    "base stations, three UE trajectories; or --scene DIR), trace every BS x UE link with the exact "
                    "image method, and write OUTDIR/paths.npz, OUTDIR/scene_top.png (2D map) and "
                    "OUTDIR/scene_oblique.png (3D render; 2D fallback without a 3D renderer). Prints a summary.",
        epilog="examples:\n  radiomap demo\n  radiomap demo -o out/demo --max-order 1\n"
               "  radiomap demo --scene scenes/two_buildings -o out/tb")
    p.add_argument("-o", "--output", default="out/demo", help="output folder (new, or one radiomap wrote)")
    p.add_argument("--force", action="store_true",
                   help="also write into an existing folder radiomap did not create (its other files are kept)")
    p.add_argument("--scene", help="scene folder to use instead of the default t_junction")
    p.add_argument("--max-order", type=int, choices=(0, 1, 2), default=2, help="highest number of reflections")
    p.add_argument("--size", default="1280x960", help="figure size WIDTHxHEIGHT [px]")
    p.add_argument("--max-paths", type=int, default=400, help="draw at most N paths in the figures")
    p.add_argument("--no-3d", action="store_true", help="skip the 3D render (scene_oblique.png is the 2D map)")
    p.set_defaults(func=_demo)
