"""``radiomap trace``: trace a scene folder into a paths file."""
from __future__ import annotations

import argparse

ORDER = 20


def _trace(args: argparse.Namespace) -> int:
    import dataclasses

    from pathlib import Path

    from radiomap import scenes
    from radiomap.config import load_config
    from radiomap.io import check_output_file
    from radiomap.tracing import TraceConfig, Tracer

    sdir = Path(args.scene).parent if Path(args.scene).suffix == ".toml" else Path(args.scene)
    check_output_file(args.output, [sdir / "scene.toml", sdir / "meshes", args.config])
    cfg = load_config(TraceConfig, args.config)
    changes = {}
    if args.max_order is not None:
        changes["max_order"] = args.max_order
    if args.no_los:
        changes["include_los"] = False
    if args.no_scatter:
        changes["scatter"] = False
        changes["generate_scatterers"] = False
    if args.scatter_grid is not None:
        if args.no_scatter:
            raise ValueError("--scatter-grid and --no-scatter exclude each other; got both")
        changes["generate_scatterers"] = True
        changes["scatter_azimuths"] = args.scatter_grid
    if args.min_gain_db is not None:
        changes["min_gain_db"] = args.min_gain_db
    cfg = dataclasses.replace(cfg, **changes)
    scene = scenes.load(args.scene)
    if not scene.base_stations or not len(scene.ue_positions):
        raise ValueError(f"{args.scene}: nothing to trace: the scene has {len(scene.base_stations)} base stations and "
                         f"{len(scene.ue_positions)} UE samples (it needs at least one of each)")
    scene.check_devices_outside()
    tracer = Tracer(cfg)
    paths = tracer(scene)
    paths.save(args.output)  # atomic: nothing is written if anything above failed
    print(scene.summary())
    print(paths.summary())
    st = tracer.stats
    print(f"  {st.get('n_facets', 0)} facets, {st.get('pairs_order2', 0)} second-order facet pairs, {st.get('n_rays', 0)} rays, "
          f"{st.get('t_total_s', 0.0):.3f} s")
    print(f"wrote {args.output}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    from . import FORMATTER

    p = sub.add_parser(
        "trace", help="trace a scene (exact image method) into a paths file", formatter_class=FORMATTER,
        description="Trace every BS x UE-sample link of a scene folder: line of sight, specular reflections up to "
                    "--max-order (exact image method on planar facets, blockage by Open3D ray casting) and point "
                    "scattering. Writes a radiomap paths .npz (see radiomap.tracing.paths) atomically.",
        epilog="examples:\n  radiomap trace scenes/two_buildings -o out/paths.npz\n"
               "  radiomap trace scenes/t_junction -o out/tj.npz --max-order 1\n"
               "  radiomap trace scenes/two_buildings -o out/rp.npz --scatter-grid 36\n"
               "  radiomap config dump trace > trace.toml; radiomap trace DIR -o p.npz --config trace.toml")
    p.add_argument("scene", help="scene: a folder holding scene.toml, a Mitsuba .xml file or a shipped name "
                   "(radiomap scene list)")
    p.add_argument("-o", "--output", required=True, help="paths file to write (.npz)")
    p.add_argument("--max-order", type=int, choices=(0, 1, 2, 3), default=None,
                   help="highest number of specular reflections (default: the config's, 2)")
    p.add_argument("--config", help="TOML file with a [trace] table (see `radiomap config dump trace`)")
    p.add_argument("--no-los", action="store_true", help="leave out the direct path")
    p.add_argument("--no-scatter", action="store_true", help="no point scattering (explicit or generated)")
    p.add_argument("--scatter-grid", type=int, metavar="N", default=None,
                   help="generate scatterers per UE sample from N grid rays in azimuth (36 = 10 degree steps)")
    p.add_argument("--min-gain-db", type=float, default=None, help="drop paths weaker than this [dB]")
    p.set_defaults(func=_trace)
