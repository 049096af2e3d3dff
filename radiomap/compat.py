"""Old import paths that keep working for now, with a ``DeprecationWarning``.

The package was regrouped so that its folders show the data flow (see ``docs/ARCHITECTURE.md``).
Importing a module by its old name gives the module at its new home (the same object), or, for a
module that was split in several, a read-only view that looks names up in the new modules in turn::

    import radiomap.paths            # DeprecationWarning: use radiomap.tracing.paths
    from radiomap.estimation.learned import RangeEstimator   # found in radiomap.learning.estimator

Nothing inside radiomap imports an old name (``tests/test_architecture.py`` checks it). The aliases
will be removed in a later release.
"""
from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
import types
import warnings
from pathlib import Path

__all__ = ["MOVED", "install", "new_home"]

MOVED: dict[str, tuple[str, ...]] = {
    # scene and geometry
    "radiomap.mesh": ("radiomap.geometry.mesh",),
    "radiomap.facets": ("radiomap.geometry.facets",),
    "radiomap.raycast": ("radiomap.geometry.raycast",),
    "radiomap.materials": ("radiomap.scene.materials",),
    "radiomap.builders": ("radiomap.scene.builders",),
    "radiomap.mitsuba": ("radiomap.scene.mitsuba",),
    "radiomap.citygen": ("radiomap.scene.citygen",),
    # tracing and channel
    "radiomap.paths": ("radiomap.tracing.paths",),
    "radiomap.arrays": ("radiomap.channel.arrays",),
    # SLAM
    "radiomap.positioning.snapshot": ("radiomap.slam.snapshot", "radiomap.slam.candidates",
                                      "radiomap.slam.refinement", "radiomap.blas", "radiomap.constants"),
    "radiomap.filters": ("radiomap.slam",),
    "radiomap.filters.gmphd": ("radiomap.slam.gmphd",),
    "radiomap.filters.nearest_neighbour": ("radiomap.slam.nearest_neighbour", "radiomap.slam.detector"),
    "radiomap.pipelines.snapshot_filter_sim": ("radiomap.datasets.simulated", "radiomap.pipelines.snapshot_filter"),
    # the learned model
    "radiomap.estimation.learned": ("radiomap.learning", "radiomap.learning.config", "radiomap.learning.checkpoint",
                                    "radiomap.learning.training", "radiomap.learning.estimates"),
    "radiomap.estimation.learned_data": ("radiomap.learning.data",),
    "radiomap.estimation.learned_baseline": ("radiomap.learning", "radiomap.learning.snap"),
}
"""Old module name -> the new module(s) its names now live in (searched in order)."""

_ROOT = Path(__file__).parent


def new_home(old: str) -> tuple[str, ...]:
    """The new module(s) of an old module name (``KeyError`` when it did not move)."""
    return MOVED[old]


def _caller_stacklevel() -> int:
    """``stacklevel`` for a warning raised in :meth:`_Loader.exec_module` that points at the importing line.

    ``warnings`` itself skips the import system's bootstrap frames when it counts, so only the other
    frames between here and the importer are counted.
    """
    level = 1
    f = sys._getframe(2)  # the frame above exec_module
    while f is not None:
        name = f.f_code.co_filename
        internal = "importlib" in name and "_bootstrap" in name
        if not internal:
            level += 1
            if not (name == __file__ or name.endswith(("importlib/__init__.py",))):
                return level
        f = f.f_back
    return 1


class _Loader(importlib.abc.Loader):
    def create_module(self, spec):  # noqa: D401 - importlib protocol
        return None  # a blank module; exec_module replaces it

    def exec_module(self, module: types.ModuleType) -> None:
        old = module.__name__
        targets = MOVED[old]
        warnings.warn(f"{old} is deprecated; import {' / '.join(targets)} instead", DeprecationWarning,
                      stacklevel=_caller_stacklevel())
        if len(targets) == 1:
            sys.modules[old] = importlib.import_module(targets[0])  # the import system returns this object
            return
        mods = [importlib.import_module(t) for t in targets]

        def __getattr__(name: str):
            for m in mods:
                if hasattr(m, name):
                    return getattr(m, name)
            raise AttributeError(f"module {old!r} (now {', '.join(targets)}) has no attribute {name!r}")

        module.__getattr__ = __getattr__
        module.__doc__ = f"Deprecated alias of {', '.join(targets)}."


class _Finder(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname, path, target=None):
        if fullname not in MOVED or _old_file_exists(fullname):
            return None
        return importlib.util.spec_from_loader(fullname, _Loader())


def _old_file_exists(name: str) -> bool:
    """Whether the old module is still a file of the package (then it is imported as it is, not aliased)."""
    rel = Path(*name.split(".")[1:])
    return (_ROOT / rel).with_suffix(".py").is_file() or (_ROOT / rel / "__init__.py").is_file()


_FINDER = _Finder()


def install() -> None:
    """Put the old-name finder first on ``sys.meta_path`` (idempotent; ``import radiomap`` calls it)."""
    if _FINDER not in sys.meta_path:
        sys.meta_path.insert(0, _FINDER)
