"""``radiomap config dump``: print the default configuration of every configured stage."""
from __future__ import annotations

import argparse

ORDER = 90


def _dump(args: argparse.Namespace) -> int:
    from radiomap.config import dump_configs

    text = dump_configs(args.sections or None)
    if args.output:
        from radiomap.io import atomic_write_bytes

        atomic_write_bytes(args.output, text.encode())
    else:
        print(text, end="")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    from . import FORMATTER

    p = sub.add_parser("config", help="configuration files", formatter_class=FORMATTER,
                       description="Configuration of radiomap's stages as TOML.",
                       epilog="examples:\n  radiomap config dump > radiomap.toml\n  radiomap config dump trace")
    s = p.add_subparsers(dest="config_command", metavar="ACTION")
    d = s.add_parser("dump", help="print the defaults of every stage as TOML", formatter_class=FORMATTER,
                     epilog="examples:\n  radiomap config dump\n  radiomap config dump trace -o trace.toml")
    d.add_argument("sections", nargs="*", help="only these sections")
    d.add_argument("-o", "--output", help="write to this file instead of printing")
    d.set_defaults(func=_dump)
