"""Configuration dataclasses: load from TOML, dump defaults (``radiomap config dump``).

Every configured callable in radiomap takes a dataclass config registered here with
``@register_config("section")``. A TOML file holds one table per section::

    [trace]
    max_order = 2

Unknown keys are errors (a typo never passes silently). Values are checked against the field's
type at load (:func:`config_from_dict`): an ``int`` field takes only TOML integers, of magnitude at
most :data:`INT_LIMIT`; a ``float`` field takes integers and finite floats (``inf`` only where the
default is infinite; never ``nan``); ``bool``, ``str``, tuples and nested tables are checked alike.
A config class may tighten the limits with ``__config_bounds__ = {"field": (low, high)}`` (inclusive,
either end ``None``). Errors name the file, section, field, what was expected and what was got.
"""
from __future__ import annotations

import dataclasses
import importlib
import math
import os
import pkgutil
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

import tomli_w

__all__ = ["register_config", "registered_configs", "config_from_dict", "load_config", "dump_configs", "config_to_dict",
           "INT_LIMIT"]

INT_LIMIT = 2**31 - 1
"""Largest magnitude of an integer config value (fields may set tighter ``__config_bounds__``)."""

T = TypeVar("T")
_REGISTRY: dict[str, type] = {}


def register_config(section: str):
    """Class decorator: register a dataclass config under a TOML section name."""

    def deco(cls: type[T]) -> type[T]:
        if not dataclasses.is_dataclass(cls):
            raise TypeError(f"{cls.__name__} must be a dataclass")
        _REGISTRY[section] = cls
        cls.__config_section__ = section
        return cls

    return deco


def registered_configs(import_all: bool = True) -> dict[str, type]:
    """Section name -> config class; with ``import_all`` every radiomap module is imported first."""
    if import_all:
        import radiomap

        for m in pkgutil.walk_packages(radiomap.__path__, "radiomap."):
            if ".cli" in m.name:
                continue
            try:
                importlib.import_module(m.name)
            except ImportError:  # optional heavy dependency missing: its configs are not listed
                pass
    return dict(sorted(_REGISTRY.items()))


def config_to_dict(cfg: Any) -> dict:
    """A dataclass config as a TOML-ready mapping (tuples as lists, None left out)."""

    def conv(v: Any) -> Any:
        if dataclasses.is_dataclass(v):
            return {f.name: conv(getattr(v, f.name)) for f in dataclasses.fields(v) if getattr(v, f.name) is not None}
        if isinstance(v, (tuple, list)):
            return [conv(x) for x in v]
        if isinstance(v, dict):
            return {k: conv(x) for k, x in v.items() if x is not None}
        if hasattr(v, "item") and callable(v.item):
            return v.item()
        return v

    return conv(cfg)


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp).replace("typing.", ""))


def _check_value(v: Any, tp: Any, default: Any, where: str, bounds: tuple | None) -> Any:
    """``v`` checked against the annotation ``tp`` (and ``bounds``), converted where TOML is looser."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if v is None and len(args) < len(typing.get_args(tp)):
            return None
        errors = []
        for a in args:
            try:
                return _check_value(v, a, default, where, bounds)
            except ValueError as e:
                errors.append(str(e))
        raise ValueError(errors[0] if len(errors) == 1 else f"{where}: expected one of "
                         f"{[_type_name(a) for a in args]}; got {type(v).__name__} {v!r:.60}")
    if tp is Any or tp is None:
        return v
    if dataclasses.is_dataclass(tp):
        if dataclasses.is_dataclass(v) and isinstance(v, tp):
            return v
        if not isinstance(v, dict):
            raise ValueError(f"{where}: expected a table; got {type(v).__name__} {v!r:.60}")
        return config_from_dict(tp, v, where)
    if tp is bool:
        if not isinstance(v, bool):
            raise ValueError(f"{where}: expected true or false; got {type(v).__name__} {v!r:.60}")
        return v
    if tp is int:
        if not isinstance(v, int) or isinstance(v, bool):
            raise ValueError(f"{where}: expected an integer; got {type(v).__name__} {v!r:.60}")
        lo, hi = bounds or (-INT_LIMIT, INT_LIMIT)
        lo = -INT_LIMIT if lo is None else lo
        hi = INT_LIMIT if hi is None else hi
        if not lo <= v <= hi:
            raise ValueError(f"{where}: expected an integer in [{lo}, {hi}]; got {v}")
        return v
    if tp is float:
        if not isinstance(v, (int, float)) or isinstance(v, bool):
            raise ValueError(f"{where}: expected a number; got {type(v).__name__} {v!r:.60}")
        v = float(v)
        if math.isnan(v) or (math.isinf(v) and not (isinstance(default, float) and math.isinf(default)
                                                     and v == default)):
            raise ValueError(f"{where}: expected a finite number; got {v}")
        if bounds:
            lo, hi = bounds
            if (lo is not None and v < lo) or (hi is not None and v > hi):
                raise ValueError(f"{where}: expected a number in [{lo}, {hi}]; got {v}")
        return v
    if tp is str:
        if not isinstance(v, str):
            raise ValueError(f"{where}: expected a string; got {type(v).__name__} {v!r:.60}")
        return v
    if origin in (tuple, list) or tp in (tuple, list):
        if not isinstance(v, (list, tuple)):
            raise ValueError(f"{where}: expected an array; got {type(v).__name__} {v!r:.60}")
        args = typing.get_args(tp)
        if args and len(args) == 2 and args[1] is Ellipsis:
            items = [_check_value(x, args[0], None, f"{where}[{i}]", bounds) for i, x in enumerate(v)]
        elif args and origin is tuple:
            if len(v) != len(args):
                raise ValueError(f"{where}: expected {len(args)} values; got {len(v)}")
            items = [_check_value(x, a, None, f"{where}[{i}]", bounds) for i, (x, a) in enumerate(zip(v, args))]
        elif args:
            items = [_check_value(x, args[0], None, f"{where}[{i}]", bounds) for i, x in enumerate(v)]
        else:
            items = list(v)
        return tuple(items) if (origin is tuple or tp is tuple) else items
    if origin is dict or tp is dict:
        if not isinstance(v, dict):
            raise ValueError(f"{where}: expected a table; got {type(v).__name__} {v!r:.60}")
        return v
    return v


def config_from_dict(cls: type[T], d: dict | None, where: str = "config") -> T:
    """Build ``cls`` from a mapping, rejecting unknown keys and values of the wrong type or range.

    Nested dataclass fields are recursed into. See the module docstring for the rules.

    Raises
    ------
    ValueError
        ``"{where}.{field}: expected ...; got ..."``.
    """
    if not isinstance(d, (dict, type(None))):
        raise ValueError(f"{where}: expected a table; got {type(d).__name__} {d!r:.60}")
    d = dict(d or {})
    names = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - set(names))
    if unknown:
        raise ValueError(f"{where}: unknown keys {unknown}; expected some of {sorted(names)}")
    try:
        hints = typing.get_type_hints(cls)
    except Exception:  # an annotation that does not resolve: fall back to the defaults' types
        hints = {}
    limits = getattr(cls, "__config_bounds__", {})
    kwargs = {}
    for k, v in d.items():
        f = names[k]
        default = f.default if f.default is not dataclasses.MISSING else (
            f.default_factory() if f.default_factory is not dataclasses.MISSING else None)
        tp = hints.get(k, type(default) if default is not None else Any)
        kwargs[k] = _check_value(v, tp, default, f"{where}.{k}", limits.get(k))
    try:
        return cls(**kwargs)
    except (TypeError, ValueError, OverflowError, ArithmeticError) as e:
        raise ValueError(f"{where}: {e}") from None


def load_config(cls: type[T], path: str | os.PathLike | None, section: str | None = None) -> T:
    """Read section ``section`` (default the class's registered one) of a TOML file into ``cls``."""
    section = section or getattr(cls, "__config_section__", None)
    if path is None:
        return cls()
    p = Path(path)
    if not p.exists():
        raise ValueError(f"{p}: config file not found")
    if p.is_dir():
        raise ValueError(f"{p}: is a folder; expected a TOML config file")
    try:
        d = tomllib.loads(p.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{p}: malformed TOML: {' '.join(str(e).split())}") from None
    sub = d.get(section, {}) if section else d
    return config_from_dict(cls, sub, f"{p} [{section}]")


def dump_configs(sections: list[str] | None = None) -> str:
    """TOML text with the defaults of every registered config (or of ``sections``)."""
    reg = registered_configs()
    if sections:
        missing = [s for s in sections if s not in reg]
        if missing:
            raise ValueError(f"unknown config sections {missing}; expected some of {sorted(reg)}")
        reg = {s: reg[s] for s in sections}
    return tomli_w.dumps({s: config_to_dict(c()) for s, c in reg.items()})
