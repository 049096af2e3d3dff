"""Configuration dataclasses: load from TOML, dump defaults (``radiomap config dump``).

Every configured callable in radiomap takes a dataclass config registered here with
``@register_config("section")``. A TOML file holds one table per section::

    [trace]
    max_order = 2

Unknown keys are errors (a typo never passes silently).
"""
from __future__ import annotations

import dataclasses
import importlib
import os
import pkgutil
import tomllib
from pathlib import Path
from typing import Any, TypeVar

import tomli_w

__all__ = ["register_config", "registered_configs", "config_from_dict", "load_config", "dump_configs", "config_to_dict"]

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


def config_from_dict(cls: type[T], d: dict | None, where: str = "config") -> T:
    """Build ``cls`` from a mapping, rejecting unknown keys; nested dataclass fields are recursed into."""
    d = dict(d or {})
    names = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - set(names))
    if unknown:
        raise ValueError(f"{where}: unknown keys {unknown}; expected some of {sorted(names)}")
    kwargs = {}
    for k, v in d.items():
        f = names[k]
        default = f.default if f.default is not dataclasses.MISSING else (
            f.default_factory() if f.default_factory is not dataclasses.MISSING else None)
        if dataclasses.is_dataclass(default) and isinstance(v, dict):
            v = config_from_dict(type(default), v, f"{where}.{k}")
        elif isinstance(default, tuple) and isinstance(v, list):
            v = tuple(v)
        elif isinstance(default, float) and isinstance(v, int) and not isinstance(v, bool):
            v = float(v)
        kwargs[k] = v
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{where}: {e}") from None


def load_config(cls: type[T], path: str | os.PathLike | None, section: str | None = None) -> T:
    """Read section ``section`` (default the class's registered one) of a TOML file into ``cls``."""
    section = section or getattr(cls, "__config_section__", None)
    if path is None:
        return cls()
    p = Path(path)
    if not p.exists():
        raise ValueError(f"{p}: config file not found")
    try:
        d = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{p}: malformed TOML: {e}") from None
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
