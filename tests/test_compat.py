"""Old import paths (radiomap.compat): each still imports, warns, and gives the new home's objects."""
from __future__ import annotations

import importlib
import subprocess
import sys

import pytest

import radiomap
from radiomap.compat import MOVED


@pytest.mark.parametrize("old", sorted(MOVED))
def test_old_path_warns_and_resolves(old):
    parent = old.rpartition(".")[0]
    code = (f"import warnings, importlib\n"
            f"import radiomap\n"
            f"with warnings.catch_warnings():\n"
            f"    warnings.simplefilter('ignore')\n"
            f"    importlib.import_module({parent!r})\n"
            f"warnings.simplefilter('error', DeprecationWarning)\n"
            f"try:\n"
            f"    importlib.import_module({old!r})\n"
            f"except DeprecationWarning as e:\n"
            f"    print('WARNED', e)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.startswith("WARNED") and MOVED[old][0] in out, out


@pytest.mark.parametrize("old", sorted(k for k, v in MOVED.items() if len(v) == 1))
def test_single_target_alias_is_the_new_module(old):
    with pytest.warns(DeprecationWarning):
        sys.modules.pop(old, None)
        mod = importlib.import_module(old)
    assert mod is importlib.import_module(MOVED[old][0])


def test_submodule_of_an_aliased_package_is_not_loaded_twice():
    with pytest.warns(DeprecationWarning):
        sys.modules.pop("radiomap.filters", None)
        sys.modules.pop("radiomap.filters.gmphd", None)
        old = importlib.import_module("radiomap.filters.gmphd")
    import radiomap.slam.gmphd as new

    assert old is new and old.GMPHDFilter is new.GMPHDFilter


def test_split_module_resolves_every_old_public_name():
    with pytest.warns(DeprecationWarning):
        sys.modules.pop("radiomap.estimation.learned", None)
        old = importlib.import_module("radiomap.estimation.learned")
    from radiomap.learning import RangeEstimator, train

    assert old.RangeEstimator is RangeEstimator and old.train is train
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        old.nope  # noqa: B018


def test_old_names_in_the_api_contract():
    # DESIGN.md's public API stays at the top level
    for name in ("Scene", "Paths", "trace", "SceneError", "BaseStation", "Trajectory", "TriMesh", "Material"):
        assert hasattr(radiomap, name)
        assert name in dir(radiomap)


def test_importing_radiomap_does_not_import_open3d_or_torch():
    code = "import sys, radiomap; print('open3d' in sys.modules, 'torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["False", "False"]
