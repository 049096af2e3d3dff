"""``radiomap reproduce NAME``: run a paper reproduction end to end (see radiomap.pipelines)."""
from __future__ import annotations

import argparse
import importlib
import pkgutil

ORDER = 60


def register(sub: argparse._SubParsersAction) -> None:
    from . import FORMATTER
    import radiomap.pipelines as pl

    p = sub.add_parser("reproduce", help="reproduce a paper's results", formatter_class=FORMATTER,
                       description="Run one of the paper reproductions end to end and write results.json, a "
                                   "Markdown table beside the published figures, and the figures.",
                       epilog="examples:\n  radiomap reproduce pilot-based --out out/pilot --runs 100\n"
                              "  radiomap reproduce radio-point-cloud --out out/rpc --preset cpu\n"
                              "  radiomap reproduce snapshot-filter --out out/slam")
    s = p.add_subparsers(dest="pipeline", metavar="PIPELINE")
    for m in sorted(pkgutil.iter_modules(pl.__path__), key=lambda m: m.name):
        mod = importlib.import_module(f"radiomap.pipelines.{m.name}")
        if not hasattr(mod, "CLI_NAME"):
            continue
        q = s.add_parser(mod.CLI_NAME, help=getattr(mod, "CLI_HELP", ""), formatter_class=FORMATTER,
                         description=getattr(mod, "CLI_HELP", ""), epilog=getattr(mod, "CLI_EPILOG", None))
        mod.add_arguments(q)
        q.set_defaults(func=mod.run_cli)
