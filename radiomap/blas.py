"""The thread count of numpy's bundled OpenBLAS: ``with blas_threads(1): ...``.

The matrix products of snapshot SLAM and of the channel-parameter estimators are small; on a loaded
machine a multi-threaded OpenBLAS spends more time waking its threads than computing (10x slower
measured for snapshot SLAM, 14x for ESPRIT on 2 shared cores). The SLAM filter, the estimators, the
reproductions and the benchmarks wrap their work in ``with blas_threads(1):``. The library
is found through ``ctypes`` in numpy's ``numpy.libs`` folder (wheels); elsewhere everything here is a
no-op.
"""
from __future__ import annotations

import contextlib
import ctypes
import glob
import os
from collections.abc import Callable, Iterator
from functools import lru_cache

import numpy as np

__all__ = ["blas_threads", "openblas_thread_functions"]


@contextlib.contextmanager
def blas_threads(n: int = 1) -> Iterator[None]:
    """Temporarily set the thread count of numpy's bundled OpenBLAS (best effort; no-op if not found).

    Parameters
    ----------
    n : int
        Threads inside the ``with`` block; the previous count is restored on exit.
    """
    lib = openblas_thread_functions()
    if lib is None:
        yield
        return
    old = int(lib[0]())
    lib[1](int(n))
    try:
        yield
    finally:
        lib[1](old)


@lru_cache(maxsize=1)
def openblas_thread_functions() -> tuple[Callable[[], int], Callable[[int], None]] | None:
    """``(get_num_threads, set_num_threads)`` of numpy's bundled OpenBLAS, or None where not found.

    Looks in numpy's ``numpy.libs`` folder for an ``*openblas*.so*`` exporting
    ``[scipy_]openblas_{get,set}_num_threads`` (with the ``64_`` / ``_64_`` suffixes of the ILP64
    builds). Cached: the library is loaded once per process.
    """
    libdir = os.path.join(os.path.dirname(np.__file__), os.pardir, "numpy.libs")
    for path in glob.glob(os.path.join(libdir, "*openblas*.so*")):
        try:
            so = ctypes.CDLL(path)
        except OSError:
            continue
        for suffix in ("64_", "_64_", ""):
            get = getattr(so, f"scipy_openblas_get_num_threads{suffix}", None) or \
                getattr(so, f"openblas_get_num_threads{suffix}", None)
            put = getattr(so, f"scipy_openblas_set_num_threads{suffix}", None) or \
                getattr(so, f"openblas_set_num_threads{suffix}", None)
            if get is not None and put is not None:
                get.restype = ctypes.c_int
                put.argtypes = [ctypes.c_int]
                return get, put
    return None
