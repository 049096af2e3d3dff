"""``radiomap map CLOUD -o OUT/``: post-process any radio point cloud (DBSCAN, hulls, occlusion outlier removal).

Device positions for the occlusion step come, in this order, from the per-point attributes
``bs_position``/``ue_position`` (N, 3) (PLY columns ``bs_position_0..2``), from ``bs_x, bs_y, bs_z,
ue_x, ue_y, ue_z``, or from a sidecar file ``CLOUD.devices.json`` (or ``--devices FILE``, .json or
.npz) holding ``{"bs_positions": [[x, y, z], ...], "ue_positions": [[x, y, z], ...]}`` indexed by the
per-point integer attributes ``bs`` and ``ue``. Without them clustering and hulls still run, the
occlusion step is skipped with a warning, and summary.json says so.

Instead of a cloud, the input may be a path file of another tracer (CSV, or npz tagged
``radiomap.pathfile``; see ``pydoc radiomap.tracing.pathfile``) or radiomap's own paths npz: the
incidence point of every non-LoS path (:func:`radiomap.mapping.incidence_cloud`) with the true UE
positions is the cloud. Device positions missing from the file come from ``--scene`` or ``--devices``.

CLOUD may also be a chunked cloud folder (``radiomap chunk``: x-y tile files and a manifest.json): its DBSCAN
then runs tile by tile from the tile files (each tile with a 2-eps halo read from its neighbours), in this
process or, with ``--scheduler``, as Dask tasks; the steps after DBSCAN load the cloud whole, unless
``--clusters-only`` stops after DBSCAN and writes the labels as a chunked cloud (OUT/cloud/, attribute
``label``). ``--scheduler local`` starts a local Dask cluster of ``--workers`` processes; an address
(``tcp://host:8786``) uses that cluster (its workers must see a chunked cloud's folder under the same path).
The labels are identical to the single-machine grid DBSCAN's.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ORDER = 45


def _sidecar(cloud_path: Path, explicit: str | None) -> dict | None:
    import numpy as np

    if explicit:
        p = Path(explicit)
        if not p.exists():
            raise ValueError(f"{p}: devices file not found")
    else:
        p = cloud_path.with_name(cloud_path.stem + ".devices.json")
        if not p.exists():
            return None
    if p.suffix.lower() == ".npz":
        with np.load(p, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
    else:
        try:
            d = json.loads(p.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise ValueError(f"{p}: malformed devices JSON: {e}") from None
    if not isinstance(d, dict) or "bs_positions" not in d or "ue_positions" not in d:
        raise ValueError(f"{p}: a devices file needs 'bs_positions' and 'ue_positions'; got "
                         f"{sorted(d) if isinstance(d, dict) else type(d).__name__}")
    return d


def _read_input(path: Path, args: argparse.Namespace, side: dict | None):
    """The cloud to map: a cloud file as it is, or the incidence points of a path file's non-LoS paths."""
    from radiomap.mapping import RadioCloud, incidence_cloud
    from radiomap.tracing.pathfile import load_paths, path_kinds, paths_format

    if paths_format(path) is None:
        return RadioCloud.load(path)
    from radiomap import scenes

    paths = load_paths(path, devices=scenes.load(args.scene) if args.scene else side)
    return incidence_cloud(paths, kinds=path_kinds(paths))


def _empty_scene():
    from radiomap.scene import Scene

    return Scene("cloud")


def _run(args: argparse.Namespace) -> int:
    from radiomap.io import check_output_dir, output_dir, write_json_outputs
    from radiomap.mapping import MapConfig, Mapper
    from radiomap.mapping.chunked import is_chunked_cloud
    from radiomap.mapping.tiled import map_tiled

    path = Path(args.cloud)
    inputs = [path, args.devices, args.scene, path.with_name(path.stem + ".devices.json")]
    check_output_dir(args.output, inputs, args.force)  # before any work: never lose a user's file
    chunked = is_chunked_cloud(path)
    if args.workers < 1:
        raise ValueError(f"--workers must be >= 1; got {args.workers}")
    side = _sidecar(path, args.devices)
    if args.clusters_only:
        return _clusters_only(args, path, chunked, inputs, side)
    cfg = MapConfig(eps_m=args.eps, min_points=args.min_points, concave=args.concave, concave_ratio=args.concave_ratio,
                    backend=args.backend, occlusion=not args.no_occlusion, method=args.method)
    if chunked or args.scheduler:
        res = map_tiled(path if chunked else _read_input(path, args, side), cfg, _scheduler(args), args.workers,
                        args.tile_m, side, progress=sys.stderr.isatty())
    else:
        res = Mapper(cfg)(_read_input(path, args, side), sidecar=side)
    cloud = res.cloud
    if cfg.occlusion and not res.occlusion_done:
        print(f"radiomap map: warning: {path} has no BS/UE positions (attributes bs_position/ue_position or "
              f"bs_x..ue_z, or a {path.stem}.devices.json sidecar): clustering and hulls only, occlusion-based "
              "outlier removal skipped", file=sys.stderr)
    import numpy as np

    extra = {"source": str(path)}
    nan_attrs = {k: int(np.isnan(cloud.attr(k)).any(axis=1).sum()) for k in cloud.attributes
                 if cloud.attr(k).dtype.kind == "f" and np.isnan(cloud.attr(k)).any()}
    if nan_attrs:  # carried as they came (missing values), and said so
        extra["nan_attributes"] = nan_attrs
    if args.scene:
        from radiomap.metrics.maps import (building_footprints, facade_coverage, facade_mesh, hull_footprint_iou,
                                           outlier_precision_recall, within_distance)
        from radiomap import scenes

        scene = scenes.load(args.scene)
        fv, ft = facade_mesh(scene)
        pts = cloud.points
        m = {"ips_within_2m_before": within_distance(pts, fv, ft, 2.0)[0],
             "ips_within_2m_after": within_distance(pts[res.kept], fv, ft, 2.0)[0],
             "facade_coverage": facade_coverage(fv, ft, res.final_hulls, 1.0),
             "hull_iou": hull_footprint_iou(res.final_hulls, building_footprints(scene))}
        if cloud.has("order"):
            import numpy as np

            from radiomap.metrics.elements import element_kind_checks, horizontal_mesh, surface_point_scores

            # a single bounce of any kind (specular, diffuse, point scatterer) is a true surface point
            order = cloud.attr("order")[:, 0]
            ni = cloud.attr("n_interactions")[:, 0] if cloud.has("n_interactions") else None
            kind = cloud.attr("kind")[:, 0] if cloud.has("kind") else None
            sp = surface_point_scores(res.kept, order, kind, ni)
            true = (ni == 1) if ni is not None else ((order == 1) | (order == -1))
            p, r = outlier_precision_recall(~res.kept, ~true)
            m.update(outlier_precision=p, outlier_recall=r, kept_precision=sp["precision"], kept_recall=sp["recall"],
                     kept_per_kind={k: {"precision": v["precision"], "recall": v["recall"]}
                                    for k, v in sp["per_kind"].items()})
            if res.method == "planar":
                chk = element_kind_checks(pts, res.element_kinds, np.where(true, 1, 2), (fv, ft), horizontal_mesh(scene),
                                          res.elements)
                m.update(facade_element_ips_within_2m=chk["facade_within_fraction"],
                         ground_ips_in_ground_elements=chk["ground_in_ground_fraction"],
                         elements_spanning=chk["n_elements_spanning"])
        extra["metrics"] = m
    figures = []
    if not args.no_figure:
        from radiomap import render

        map_scene = scenes.load(args.scene) if args.scene else None
        figures.append(("map.png", render.figure_map(res, map_scene, side)))
        if args.view_3d:
            try:
                figures.append(("map_3d.png", render.figure_map_3d(res, map_scene or _empty_scene())))
            except render.RendererUnavailable as e:
                print(f"radiomap map: warning: 3D view skipped: {e}", file=sys.stderr)
    with output_dir(args.output, inputs, args.force) as tmp:
        res.save(tmp, extra=extra)
        for name, fig in figures:
            render.save_figure(fig, tmp / name)
        # wall times go to timings.json: the same command gives the same summary.json, byte for byte
        write_json_outputs(tmp, "summary.json", json.loads((tmp / "summary.json").read_text()))
    out = Path(args.output)
    s = res.summary()
    print(f"{s['n_points']} points -> {s['n_clusters']} clusters ({s['backend']} DBSCAN, eps {cfg.eps_m:g} m, "
          f"min {cfg.min_points}); noise {s['n_noise']}, occluded {s['n_occluded']}, kept {s['n_kept']}")
    for note in s["notes"]:
        print(f"  note: {note}")
    if "metrics" in extra:
        print("  metrics: " + ", ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}"
                                        for k, v in extra["metrics"].items()))
    print(f"wrote {out}/ (cloud.ply, hulls/, hulls_initial/, summary.json{''.join(', ' + n for n, _ in figures)})")
    return 0


def _scheduler(args: argparse.Namespace) -> str:
    """The Dask scheduler of ``--scheduler`` (``"sync"``: this process, for a chunked cloud without it)."""
    return args.scheduler or "sync"


def _clusters_only(args: argparse.Namespace, path: Path, chunked: bool, inputs: list, side: dict | None) -> int:
    """DBSCAN only (tiled when chunked or with --scheduler): labels written as OUT/cloud/ (chunked) or cloud.ply."""
    import time

    import numpy as np

    from radiomap.io import output_dir, write_json_outputs
    from radiomap.mapping.chunked import ChunkedCloud, with_attribute
    from radiomap.mapping.clustering import dbscan
    from radiomap.mapping.tiled import dbscan_chunked, dbscan_tiled

    t0 = time.perf_counter()
    if chunked:
        src = ChunkedCloud(path)
        labels = dbscan_chunked(src, args.eps, args.min_points, _scheduler(args), args.workers,
                                progress=sys.stderr.isatty())
        backend = "tiled"
    else:
        src = _read_input(path, args, side)
        if args.scheduler:
            labels, backend = dbscan_tiled(src.points, args.eps, args.min_points, args.tile_m, args.scheduler,
                                           args.workers), "tiled"
        else:
            labels, backend = dbscan(src.points, args.eps, args.min_points, args.backend)
    dt = time.perf_counter() - t0
    n_clusters = int(labels.max() + 1) if len(labels) and labels.max() >= 0 else 0
    summary = {"source": str(path), "n_points": int(len(labels)), "n_clusters": n_clusters,
               "n_noise": int((labels < 0).sum()), "backend": backend, "eps_m": args.eps, "min_points": args.min_points,
               "cluster_sizes": np.bincount(labels[labels >= 0], minlength=n_clusters).tolist(),
               "timings_s": {"dbscan": dt}}
    with output_dir(args.output, inputs, args.force) as tmp:
        if chunked:
            with_attribute(src, "label", labels, tmp / "cloud")
            wrote = "cloud/ (chunked, attribute label)"
        else:
            src.set_attr("label", labels)
            src.save(tmp / "cloud.ply")
            wrote = "cloud.ply (attribute label)"
        write_json_outputs(tmp, "summary.json", summary)
    print(f"{summary['n_points']} points -> {n_clusters} clusters ({backend} DBSCAN, eps {args.eps:g} m, min "
          f"{args.min_points}); noise {summary['n_noise']}; {dt:.1f} s")
    print(f"wrote {args.output}/ ({wrote}, summary.json)")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    from . import FORMATTER

    p = sub.add_parser("map", help="post-process a radio point cloud: DBSCAN, hulls, occlusion outlier removal",
                       formatter_class=FORMATTER, description=__doc__.split("\n\n", 1)[1],
                       epilog="examples:\n  radiomap map ips.ply -o out/map\n"
                              "  radiomap map ips.ply -o out/map --eps 2 --min-points 4 --scene scenes/t_junction\n"
                              "  radiomap map scan.pcd -o out/map --devices scan.devices.json --concave\n"
                              "  radiomap map sionna_paths.csv -o out/map --scene t_junction   # a path file\n"
                              "  radiomap map big.ply -o out/map --scheduler local --workers 2\n"
                              "  radiomap chunk huge.ply -o huge/ && radiomap map huge/ -o out/map --clusters-only")
    p.add_argument("cloud", help="point cloud file (.ply, .pcd or radiomap .npz), a chunked cloud folder, or a path "
                                 "file (.csv, or radiomap.pathfile / radiomap.paths .npz): its non-LoS paths' incidence "
                                 "points")
    p.add_argument("-o", "--output", required=True,
                   help="output folder (new, or one radiomap wrote; only radiomap's own entries are replaced)")
    p.add_argument("--force", action="store_true",
                   help="also write into an existing folder radiomap did not create (its other files are kept)")
    p.add_argument("--eps", type=float, default=3.0, help="DBSCAN radius [m]")
    p.add_argument("--min-points", type=int, default=5, help="DBSCAN minimum neighbourhood size (point included)")
    p.add_argument("--backend", choices=("auto", "open3d", "kdtree", "grid"), default="auto",
                   help="single-machine DBSCAN backend (auto: Open3D for up to 20000 points while its neighbour lists "
                        "stay under 2 GB, else grid)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS|local|sync",
                   help="run the DBSCAN over x-y tiles as Dask tasks: 'local' (a local cluster of --workers processes), "
                        "a scheduler address, or 'sync' (tiles in this process); labels identical to the "
                        "single-machine run")
    p.add_argument("--workers", type=int, default=2, help="workers of --scheduler local")
    p.add_argument("--tile-m", type=float, default=None,
                   help="tile side [m] for --scheduler on a cloud file (>= 4 eps; default: about 16 tiles); chunked "
                        "clouds use their own tiles")
    p.add_argument("--clusters-only", action="store_true",
                   help="stop after DBSCAN: write the labels (OUT/cloud/ for a chunked cloud, else OUT/cloud.ply) and "
                        "summary.json")
    p.add_argument("--concave", action="store_true", help="concave hulls (shapely) instead of convex ones")
    p.add_argument("--concave-ratio", type=float, default=0.3, help="shapely concave_hull ratio")
    p.add_argument("--devices", default=None, help="devices sidecar (.json / .npz); default CLOUD.devices.json")
    p.add_argument("--no-occlusion", action="store_true", help="skip the occlusion-based outlier removal")
    p.add_argument("--scene", default=None, help="scene (folder, Mitsuba .xml or shipped name): also evaluate "
                   "against its facades, and draw its footprints in map.png")
    p.add_argument("--method", choices=("planar", "hulls"), default="planar",
                   help="planar map elements (facade / ground / other, polygons in their planes) or the pilot-based "
                        "paper's convex hull per DBSCAN cluster")
    p.add_argument("--no-figure", action="store_true", help="do not write map.png")
    p.add_argument("--view-3d", action="store_true", help="also write map_3d.png (3D off-screen render)")
    p.set_defaults(func=_run)
