"""Command-line conventions: help texts without '(default: None)', -v before or after the sub-command."""
from __future__ import annotations

import argparse

from radiomap.cli import build_parser


def _all_parsers(p: argparse.ArgumentParser, path=("radiomap",)):
    yield path, p
    for a in p._actions:
        if isinstance(a, argparse._SubParsersAction):
            for name, sub in a.choices.items():
                yield from _all_parsers(sub, path + (name,))


def test_no_empty_defaults_in_help():
    bad = [" ".join(path) for path, p in _all_parsers(build_parser())
           if "(default: None)" in p.format_help() or "(default: False)" in p.format_help()]
    assert not bad, f"help with an empty default: {bad}"


def test_verbose_before_or_after_the_subcommand():
    p = build_parser()
    assert p.parse_args(["-v", "trace", "t_junction", "-o", "x.npz"]).verbose == 1
    assert p.parse_args(["trace", "t_junction", "-o", "x.npz", "-vv"]).verbose == 2
    assert p.parse_args(["trace", "t_junction", "-o", "x.npz"]).verbose == 0
    assert p.parse_args(["reproduce", "snapshot-filter", "--out", "x", "-v"]).verbose == 1
    n = sum(1 for path, sub in _all_parsers(p) if len(path) > 1 and any("-v" in a.option_strings for a in sub._actions))
    assert n == sum(1 for path, _ in _all_parsers(p) if len(path) > 1)


def test_output_option_everywhere():
    """Every command that writes a folder or file takes -o / --output (reproduce keeps --out as an alias)."""
    p = build_parser()
    for name in ("pilot-based", "radio-point-cloud", "snapshot-filter"):
        for flag in ("-o", "--output", "--out"):
            assert p.parse_args(["reproduce", name, flag, "x"]).out == "x"
