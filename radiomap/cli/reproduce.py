"""``radiomap reproduce NAME``: run a paper reproduction end to end (see radiomap.pipelines)."""
from __future__ import annotations

import argparse
import functools
import importlib
import pkgutil

ORDER = 60

_INPUT_ARGS = ("scene", "config", "data")  # --checkpoint may live in --out (a cache)


def _guarded(run_cli, args: argparse.Namespace) -> int:
    """Run a pipeline with its ``--out`` folder checked first and its outputs listed in the folder's manifest.

    ``--out`` must be new, empty or written by radiomap (``--force`` to write beside other files, which are
    kept); never the working directory, one of its parents, or a folder holding an input.
    """
    from radiomap.io import claim_output_dir, record_outputs

    inputs = [getattr(args, k) for k in _INPUT_ARGS if isinstance(getattr(args, k, None), str)]
    inputs = [i for i in inputs if i and (i.startswith(("/", ".")) or "/" in i or i.endswith((".pt", ".toml")))]
    from pathlib import Path

    from radiomap.io import MANIFEST

    existed = Path(args.out).exists()
    folder, before = claim_output_dir(args.out, inputs, args.force)
    try:
        code = run_cli(args)
        _split_timings(folder)
        return code
    finally:
        record_outputs(folder, before)
        if not existed and [e.name for e in folder.iterdir()] == [MANIFEST]:  # failed before writing anything
            (folder / MANIFEST).unlink()
            folder.rmdir()


def _split_timings(folder) -> None:
    """Move wall times out of the pipeline's results.json / summary.json into timings.json, and write them as
    strict, self-describing JSON (schema, provenance, units: :mod:`radiomap.results`)."""
    import json

    from radiomap.io import write_json_outputs

    for name in ("results.json", "summary.json"):
        f = folder / name
        if not f.is_file():
            continue
        try:
            data = json.loads(f.read_text())
        except (OSError, ValueError):
            continue
        if isinstance(data, dict):
            write_json_outputs(folder, name, data)


def register(sub: argparse._SubParsersAction) -> None:
    from . import FORMATTER
    import radiomap.pipelines as pl

    p = sub.add_parser("reproduce", help="reproduce a paper's results", formatter_class=FORMATTER,
                       description="Run one of the paper reproductions end to end and write results.json, a "
                                   "Markdown table beside the published figures, and the figures.",
                       epilog="examples:\n  radiomap reproduce pilot-based -o out/pilot --runs 100\n"
                              "  radiomap reproduce radio-point-cloud -o out/rpc --preset cpu\n"
                              "  radiomap reproduce snapshot-filter -o out/slam")
    s = p.add_subparsers(dest="pipeline", metavar="PIPELINE")
    for m in sorted(pkgutil.iter_modules(pl.__path__), key=lambda m: m.name):
        mod = importlib.import_module(f"radiomap.pipelines.{m.name}")
        if not hasattr(mod, "CLI_NAME"):
            continue
        q = s.add_parser(mod.CLI_NAME, help=getattr(mod, "CLI_HELP", ""), formatter_class=FORMATTER,
                         description=getattr(mod, "CLI_HELP", ""), epilog=getattr(mod, "CLI_EPILOG", None))
        mod.add_arguments(q)
        q.add_argument("--force", action="store_true",
                       help="also write into an existing --out folder radiomap did not create (its files are kept)")
        q.set_defaults(func=functools.partial(_guarded, mod.run_cli))
