"""The optional numba kernels (``radiomap.jit``): the disk cache follows edits of a kernel called from another file."""
import os
import subprocess
import sys
import textwrap

import pytest

pytest.importorskip("numba")

RUN = "import pkgx.top as t; print(t.top(2.0))"


def _run(root, cache):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(root), os.path.dirname(os.path.dirname(__file__))]),
           "NUMBA_CACHE_DIR": str(cache), "RADIOMAP_JIT": "1"}
    out = subprocess.run([sys.executable, "-c", RUN], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    return float(out.stdout.strip())


def test_cached_kernel_follows_an_edit_of_the_kernel_it_calls_in_another_file(tmp_path):
    """Regression: numba checks only a kernel's own source file before loading it from its disk cache, so a
    kernel compiled with ``base`` from another file kept running the old ``base`` after that file was edited."""
    pkg = tmp_path / "pkgx"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "top.py").write_text(textwrap.dedent("""
        from radiomap.jit import njit
        from .base import base

        @njit
        def top(x):
            return base(x) + 1.0
    """))
    (pkg / "base.py").write_text("from radiomap.jit import njit\n\n@njit\ndef base(x):\n    return x * 10.0\n")
    cache = tmp_path / "cache"
    assert _run(tmp_path, cache) == 21.0
    assert _run(tmp_path, cache) == 21.0  # from the cache
    (pkg / "base.py").write_text("from radiomap.jit import njit\n\n@njit\ndef base(x):\n    return x * 100.0\n")
    assert _run(tmp_path, cache) == 201.0
