"""Results files that describe themselves: strict JSON with a schema, provenance and units.

Every ``results.json`` / ``summary.json`` a command writes (through :func:`radiomap.io.write_json_outputs`)
carries, besides its table:

* ``schema``: ``"radiomap.results/1"``;
* ``provenance``: radiomap's version, the Python version, the command line, the parsed arguments (the full
  configuration of the run, with the config file's name when one was given) and the seeds among them;
* ``units``: the unit of every number in the table, from its key (``_m`` metres, ``_s`` seconds, ``_db``
  decibels, ``_deg`` degrees, ``_ns`` nanoseconds, ``_hz`` hertz, ``_rad`` radians, ``_mb`` megabytes); rates,
  fractions, precisions and recalls are ``"1"`` (a number in [0, 1]), integer counts ``"count"``.

Missing values are ``null`` (never ``NaN``, which strict parsers reject); wall times live in
``timings.json`` beside it. The command line sets the context (:func:`command_context`); outside a command
no provenance is added.
"""
from __future__ import annotations

import contextlib
import contextvars
import platform
from typing import Any, Iterator

__all__ = ["SCHEMA", "command_context", "current_command", "describe", "units_of"]

SCHEMA = "radiomap.results/1"

_COMMAND: contextvars.ContextVar[dict | None] = contextvars.ContextVar("radiomap_command", default=None)

_SUFFIX_UNITS = (("_m", "m"), ("_s", "s"), ("_db", "dB"), ("_dbm", "dBm"), ("_deg", "deg"), ("_ns", "ns"),
                 ("_hz", "Hz"), ("_rad", "rad"), ("_mb", "MB"), ("_gb", "GB"), ("_m2", "m^2"), ("_ms", "ms"))
_FRACTION_WORDS = ("rate", "fraction", "precision", "recall", "coverage", "iou", "share", "ratio")


@contextlib.contextmanager
def command_context(argv: list[str], arguments: dict[str, Any]) -> Iterator[None]:
    """While a command runs: its command line and parsed arguments, for :func:`describe`."""
    token = _COMMAND.set({"argv": [str(a) for a in argv], "arguments": arguments})
    try:
        yield
    finally:
        _COMMAND.reset(token)


def current_command() -> str | None:
    """The running command's line (``radiomap ...``), or None outside a command."""
    ctx = _COMMAND.get()
    return None if ctx is None else "radiomap " + " ".join(ctx["argv"])


_NAMED_UNITS = {"seconds": "s", "frequency_hz": "Hz", "eps": "m"}


def _unit(key: str, value: Any) -> str | None:
    k = key.lower()
    if k in _NAMED_UNITS:
        return _NAMED_UNITS[k]
    for suffix, unit in sorted(_SUFFIX_UNITS, key=lambda x: -len(x[0])):
        if k.endswith(suffix):
            return unit
    if any(w in k for w in _FRACTION_WORDS):
        return "1"
    if isinstance(value, bool):
        return None
    if isinstance(value, int):
        return "count"
    if isinstance(value, float):
        return "1"
    return None


def units_of(table: Any, prefix: str = "") -> dict[str, str]:
    """Dotted key -> unit of every number in a nested table (see the module docstring)."""
    out: dict[str, str] = {}
    if isinstance(table, dict):
        for k, v in table.items():
            if k in ("provenance", "units", "schema"):
                continue
            if isinstance(v, dict):
                out.update(units_of(v, f"{prefix}{k}."))
            elif isinstance(v, (int, float)) and not isinstance(v, bool) or (
                    isinstance(v, list) and v and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                      for x in v)):
                u = _unit(str(k), v if not isinstance(v, list) else v[0])
                if u is not None:
                    out[f"{prefix}{k}"] = u
    return out


def _plain(v: Any) -> Any:
    """A parsed argument as JSON-ready data (paths and other objects as text, non-finite floats as None)."""
    if isinstance(v, float):
        return v if v == v and abs(v) != float("inf") else None
    if v is None or isinstance(v, (bool, int, str)):
        return v
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    return str(v)


def describe(table: dict) -> dict:
    """``table`` with ``schema``, ``provenance`` (when a command is running) and ``units`` added."""
    from . import __version__

    out = {"schema": SCHEMA, **{k: v for k, v in table.items() if k not in ("schema", "provenance", "units")}}
    ctx = _COMMAND.get()
    if ctx is not None:
        args = {k: _plain(v) for k, v in ctx["arguments"].items() if k != "func"}
        out["provenance"] = {"radiomap_version": __version__, "python": platform.python_version(),
                             "command": "radiomap " + " ".join(ctx["argv"]), "arguments": args,
                             "seeds": {k: v for k, v in args.items() if k == "seed" or k.endswith("_seed")}}
    out["units"] = units_of(out)
    return out
