"""The scenes shipped with radiomap, and the one resolver every command uses to find a scene.

The top-level ``scenes/<name>/`` folders of the source tree, with their ``build.py`` scripts, are the
source; a copy of each saved scene (``scene.toml`` and ``meshes/``, no script) is installed with the package
here, so every command finds them from any directory after ``pip install`` (``tests/test_scenes_shipped``
checks that the two agree).

>>> from radiomap import scenes
>>> scenes.names()
['t_junction', 'two_buildings']
>>> scene = scenes.load("t_junction")            # a shipped name, a scene folder or a Mitsuba XML file
"""
from __future__ import annotations

import os
from pathlib import Path

__all__ = ["names", "path", "resolve", "load"]

_HERE = Path(__file__).resolve().parent


def names() -> list[str]:
    """Names of the shipped scenes, sorted."""
    return sorted(p.name for p in _HERE.iterdir() if (p / "scene.toml").is_file())


def path(name: str) -> Path:
    """The folder of the shipped scene ``name`` (``ValueError`` naming the shipped ones when unknown)."""
    p = _HERE / str(name)
    if str(name) in names():
        return p
    raise ValueError(f"no shipped scene {name!r}; shipped scenes: {names()}")


def resolve(where: str | os.PathLike) -> Path:
    """Where a scene argument points: a scene folder (holding ``scene.toml``), a ``scene.toml`` file, a
    Mitsuba ``.xml`` file, or the name of a shipped scene (when no such file or folder exists).

    Raises
    ------
    ValueError
        Naming the argument when it is none of these.
    """
    p = Path(where)
    if p.is_dir() and (p / "scene.toml").is_file():
        return p
    if p.is_file() and (p.name == "scene.toml" or p.suffix.lower() == ".xml"):
        return p.parent if p.name == "scene.toml" else p
    if p.is_dir() and any(p.glob("*.xml")):
        return p  # a folder holding one Mitsuba XML file (read_mitsuba checks that there is one)
    if not p.exists() and str(where) in names():
        return path(str(where))
    hint = f"; shipped scenes: {names()}" if not p.exists() else ""
    raise ValueError(f"{where}: not a scene (expected a folder holding scene.toml, a Mitsuba .xml file or the "
                     f"name of a shipped scene){hint}")


def load(where: str | os.PathLike, frequency_hz: float = 28e9):
    """Load a scene from anything :func:`resolve` accepts; ``frequency_hz`` is the carrier of a Mitsuba scene
    without a radiomap device side file.

    Returns
    -------
    radiomap.Scene
    """
    from ..scene import Scene

    p = resolve(where)
    if p.is_dir() and (p / "scene.toml").is_file():
        return Scene.load(p)
    return Scene.from_mitsuba(p, frequency_hz=frequency_hz)
