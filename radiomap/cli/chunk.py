"""``radiomap chunk CLOUD -o FOLDER``: convert a cloud file into a chunked cloud (x-y tiles + manifest.json).

The file is read in batches of ``--batch-points`` points (binary PLY read a batch at a time, radiomap .npz streamed
member by member; ASCII PLY and PCD are read whole first) and split into square x-y tiles of ``--tile-m``
metres: one geometry file (``index``, ``points``) and one attribute file per tile, with their sizes and
SHA-256 digests in ``manifest.json``. The folder is written atomically. ``radiomap map FOLDER`` clusters it
tile by tile (``--scheduler`` for Dask); ``pydoc radiomap.mapping.chunked`` describes the format.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

ORDER = 46


def _run(args: argparse.Namespace) -> int:
    from radiomap.mapping.chunked import is_chunked_cloud
    from radiomap.mapping.streaming import convert_to_chunks

    src, out = Path(args.cloud), Path(args.output)
    if out.exists():
        if not is_chunked_cloud(out):
            raise FileExistsError(f"{out}: exists and is not a chunked cloud; choose a new folder")
        if not args.force:
            raise FileExistsError(f"{out}: a chunked cloud exists there (pass --force to replace it)")
    if out.resolve() == src.resolve() or src.resolve().is_relative_to(out.resolve()):
        raise ValueError(f"{out}: would replace the input {src}")
    cc = convert_to_chunks(src, out, args.tile_m, args.batch_points, overwrite=args.force,
                           progress=sys.stderr.isatty())
    lo, hi = cc.bounds()
    print(f"{len(cc)} points -> {len(cc.tiles)} tiles of {cc.tile_m:g} m (x {lo[0]:.1f}..{hi[0]:.1f}, "
          f"y {lo[1]:.1f}..{hi[1]:.1f} m); attributes {sorted(cc.attributes)}")
    print(f"wrote {out}/ (manifest.json, {2 * len(cc.tiles)} tile files)")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    from . import FORMATTER

    p = sub.add_parser("chunk", help="convert a cloud file into a chunked cloud folder (x-y tiles + manifest)",
                       formatter_class=FORMATTER, description=__doc__.split("\n\n", 1)[1],
                       epilog="examples:\n  radiomap chunk big.ply -o big_chunks/ --tile-m 100\n"
                              "  radiomap map big_chunks/ -o out/map --scheduler local --clusters-only")
    p.add_argument("cloud", help="cloud file (.ply, .pcd or radiomap .npz)")
    p.add_argument("-o", "--output", required=True, help="chunked cloud folder to write (new)")
    p.add_argument("--tile-m", type=float, default=100.0,
                   help="tile side [m]: one tile and its 2-eps halo is what one DBSCAN task holds; aim at 1e4 .. 1e6 "
                        "points a tile (smaller tiles cost more halo and per-task overhead)")
    p.add_argument("--batch-points", type=int, default=2_000_000, help="points read and split at a time")
    p.add_argument("--force", action="store_true", help="replace an existing chunked cloud folder")
    p.set_defaults(func=_run)
