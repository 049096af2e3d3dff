"""The ``radiomap`` command. The only place that prints or exits.

Sub-commands live in one module each under ``radiomap/cli/``; a module defines
``register(subparsers)`` which adds its parser(s) with ``set_defaults(func=...)``; ``func(args)``
returns an exit code. Modules are discovered automatically, ordered by their ``ORDER`` constant.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import os
import pkgutil
import sys

__all__ = ["main", "build_parser"]


class _Formatter(argparse.RawDescriptionHelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
    """Keeps descriptions as written and shows defaults, except empty ones (``None``, ``False``, suppressed)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        if action.default is None or action.default is False or action.default is argparse.SUPPRESS:
            return action.help or ""
        return super()._get_help_string(action)


def _add_verbose_everywhere(parser: argparse.ArgumentParser) -> None:
    """``-v`` after a sub-command too (``radiomap trace -v ...``): every sub-parser accepts it."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                if not any("-v" in a.option_strings for a in sub._actions):
                    sub.add_argument("-v", "--verbose", action="count", default=argparse.SUPPRESS,
                                     help="more log output (-vv for debug)")
                _add_verbose_everywhere(sub)


FORMATTER = _Formatter


def build_parser() -> argparse.ArgumentParser:
    from radiomap import __version__

    parser = argparse.ArgumentParser(
        prog="radiomap",
        formatter_class=FORMATTER,
        description="radiomap: exact radio positioning and mapping workbench.",
        epilog="examples:\n  radiomap demo -o out/demo\n  radiomap scene info scenes/t_junction\n"
               "  radiomap trace scenes/t_junction -o paths.npz\n  radiomap <command> --help",
    )
    parser.add_argument("--version", action="version", version=f"radiomap {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    mods = []
    for m in pkgutil.iter_modules(__path__):
        mod = importlib.import_module(f"{__name__}.{m.name}")
        if hasattr(mod, "register"):
            mods.append(mod)
    for mod in sorted(mods, key=lambda m: (getattr(m, "ORDER", 100), m.__name__)):
        mod.register(sub)
    _add_verbose_everywhere(parser)
    return parser


def _quiet_dask() -> None:
    """Dask's ``distributed`` loggers at WARNING, here and in the worker processes a local cluster spawns.

    ``distributed`` sets its loggers from its own configuration (INFO) when it is imported, in this process
    and in every worker: the environment variable reaches both (dask reads ``DASK_*`` at import), and the
    logger level covers a ``distributed`` imported before (a test calling :func:`main`). A user's own
    ``DASK_LOGGING__DISTRIBUTED`` wins.
    """
    os.environ.setdefault("DASK_LOGGING__DISTRIBUTED", "warning")
    if "distributed" in sys.modules:
        logging.getLogger("distributed").setLevel(logging.WARNING)


def main(argv: list[str] | None = None) -> int:
    from radiomap.results import command_context

    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=[logging.WARNING, logging.INFO, logging.DEBUG][min(args.verbose, 2)],
                        format="%(levelname)s %(name)s: %(message)s")
    if not args.verbose:  # Dask's scheduler and workers log at INFO by their own config: quiet unless -v
        _quiet_dask()
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        with command_context(argv, vars(args)):
            return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError, FileExistsError, IsADirectoryError, NotADirectoryError) as e:
        msg = " ".join(str(e).split())  # one line, whatever the message held
        print(f"radiomap {args.command}: error: {msg}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as e:
        if e.name != "torch":
            raise
        print(f"radiomap {args.command}: error: this command needs PyTorch, an optional dependency: "
              f"pip install 'radiomap[learn]' (for the CPU-only build, install torch from PyTorch's CPU wheel "
              f"index first)", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
