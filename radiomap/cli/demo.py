"""``radiomap demo``: the main job on the default scene (the README's first command).

Trace t_junction, synthesise and estimate the uplink OFDM channels (or take the true paths with noise,
``--fast``), locate the UEs by their LoS paths, fuse the other paths' incidence points into a radio point
cloud, map it, and write the figures and a short table: the pilot-based reproduction's run 0
(:mod:`radiomap.pipelines.pilot_based`), with its defaults.
"""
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
    table = None
    if not args.no_map:
        table, map_files = _radio_map(scene, out, size, fast=args.fast)
        files += map_files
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
    if table:
        print(table)
    print(f"time: load {t_load - t0:.2f} s, trace {t_trace - t_load:.2f} s, figures {t_fig - t_trace:.2f} s, "
          f"radio map and write {t_end - t_fig:.2f} s, total {t_end - t0:.2f} s")
    print("wrote:")
    for f, what in zip(files, ["traced paths (radiomap.Paths.load)", "2D top-down map",
                               f"3D oblique render ({'2D fallback' if drawn == '2d' else drawn})",
                               "the radio map: kept IPs by map element, discarded IPs, BSs and UEs",
                               "the radio point cloud with its map labels (radiomap map / render --cloud)"]):
        print(f"  {f}  {what}")
    return 0


def _radio_map(scene, out: Path, size, fast: bool) -> tuple[str, list[Path]]:
    """Run 0 of the pilot-based chain on ``scene``; write map.png and cloud.ply; return the table and files."""
    import numpy as np

    from radiomap import render
    from radiomap.mapping import Mapper, RadioCloud
    from radiomap.pipelines.pilot_based import PilotBasedConfig, prepare, run_once

    cfg = PilotBasedConfig(measurements="true-noisy" if fast else "estimated")
    t0 = time.perf_counter()
    setup = prepare(cfg, scene)
    r = run_once(setup, cfg, 0, keep_arrays=True)
    c = r["arrays"]["cloud"]
    cloud = RadioCloud(c["points"], **c["attrs"])
    res = Mapper(cfg.map)(cloud)  # the same map run_once scored (deterministic), kept for the figure
    seconds = time.perf_counter() - t0
    fig = render.figure_map(res, setup.scene, size=size,
                            title=f"{scene.name}: radio map of run 0 ({'true paths + noise' if fast else 'estimated'})")
    files = [out / "map.png", out / "map"]
    render.save_figure(fig, files[0])
    res.save(files[1])
    err = np.asarray(r["errors_m"], dtype=np.float64)
    ok = np.isfinite(err)
    rows = [("measurements", "true paths + noise" if fast else "OFDM pilots -> ESPRIT", ""),
            ("served links", f"{r['n_links']}", f"{r['n_measured_paths']} measured paths"),
            ("UE error (LoS ML)", f"{np.nanmean(err):.3f} m mean", f"{np.nanmedian(err):.3f} m median, "
             f"{np.mean(err[ok] < 1.0):.1%} sub-metre"),
            ("incidence points", f"{r['ips_total']}", f"{r['ips_kept']} kept ({1 - r['discard_rate']:.1%})"),
            ("outlier removal", f"precision {r['outlier_precision']:.3f}", f"recall {r['outlier_recall']:.3f} "
             f"(a single bounce is a true surface point)"),
            ("kept IPs on a surface", f"precision {r['kept_precision']:.3f}",
             f"recall {r['kept_recall']:.3f} (facades and the ground; {r['ips_within_2m_after']} within 2 m of a facade)"),
            ("time", f"{seconds:.1f} s", "positioning, mapping and scoring included")]
    w = max(len(a) for a, _, _ in rows)
    table = "radio map (pilot-based chain, run 0):\n" + "\n".join(f"  {a:<{w}}  {b:<22} {c_}" for a, b, c_ in rows)
    return table, files


def register(sub: argparse._SubParsersAction) -> None:
    from . import FORMATTER

    p = sub.add_parser(
        "demo", help="the main job on the default scene: trace, estimate, locate, map (start here)",
        formatter_class=FORMATTER,
        description="Load the default scene (the shipped t_junction: three brick buildings, four base stations, "
                    "three UE trajectories; or --scene), trace every BS x UE link with the exact image method, "
                    "synthesise and estimate the uplink OFDM channels (--fast: true paths with noise), locate the "
                    "UEs, fuse the incidence points into a radio point cloud and map it. Writes OUTDIR/paths.npz, "
                    "OUTDIR/scene_top.png (2D map), OUTDIR/scene_oblique.png (3D render; 2D fallback without a 3D "
                    "renderer), OUTDIR/map.png (the radio map) and OUTDIR/map/ (the mapped cloud); prints a table.",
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
    p.add_argument("--fast", action="store_true",
                   help="the radio map from the true paths with noise instead of estimated OFDM channels")
    p.add_argument("--no-map", action="store_true", help="trace and draw only (no radio map)")
    p.set_defaults(func=_demo)
