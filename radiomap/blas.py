"""The thread count of the bundled OpenBLAS libraries (numpy's and scipy's): ``with blas_threads(1): ...``.

The matrix products of snapshot SLAM and of the channel-parameter estimators are small; on a loaded
machine a multi-threaded OpenBLAS spends more time waking its threads than computing (10x slower
measured for snapshot SLAM, 14x for ESPRIT on 2 shared cores). The SLAM filter, the estimators, the
reproductions and the benchmarks wrap their work in ``with blas_threads(1):``. numpy and scipy wheels
each bundle their own OpenBLAS (``numpy.libs``, ``scipy.libs``) and both are set: scipy's, left at its
default, kept threads spinning beside the estimator in the pilot-based runs (7.3-7.8 s of CPU per run
with both set, 9.2-10.5 s with numpy's alone, at a load average of 12). The libraries are found
through ``ctypes``; where none is found everything here is a no-op.
"""
from __future__ import annotations

import contextlib
import ctypes
import glob
import importlib.util
import os
from collections.abc import Callable, Iterator
from functools import lru_cache

import numpy as np

__all__ = ["blas_threads", "openblas_thread_functions", "dask_worker_environ", "dask_client"]


@contextlib.contextmanager
def blas_threads(n: int = 1) -> Iterator[None]:
    """Temporarily set the thread count of numpy's bundled OpenBLAS (best effort; no-op if not found).

    Parameters
    ----------
    n : int
        Threads inside the ``with`` block; the previous count is restored on exit.
    """
    libs = _all_thread_functions()
    old = [int(get()) for get, _ in libs]
    for _, put in libs:
        put(int(n))
    try:
        yield
    finally:
        for (_, put), k in zip(libs, old):
            put(k)


@lru_cache(maxsize=1)
def openblas_thread_functions() -> tuple[Callable[[], int], Callable[[int], None]] | None:
    """``(get_num_threads, set_num_threads)`` of numpy's bundled OpenBLAS, or None where not found.

    Looks in numpy's ``numpy.libs`` folder for an ``*openblas*.so*`` exporting
    ``[scipy_]openblas_{get,set}_num_threads`` (with the ``64_`` / ``_64_`` suffixes of the ILP64
    builds). Cached: the library is loaded once per process.
    """
    return _thread_functions(os.path.join(os.path.dirname(np.__file__), os.pardir, "numpy.libs"))


@lru_cache(maxsize=1)
def _all_thread_functions() -> tuple[tuple[Callable[[], int], Callable[[int], None]], ...]:
    """The thread functions of numpy's and (when scipy is installed) scipy's bundled OpenBLAS."""
    found = [openblas_thread_functions()]
    spec = importlib.util.find_spec("scipy")
    if spec is not None and spec.origin:
        found.append(_thread_functions(os.path.join(os.path.dirname(spec.origin), os.pardir, "scipy.libs")))
    return tuple(f for f in found if f is not None)


def _thread_functions(libdir: str) -> tuple[Callable[[], int], Callable[[int], None]] | None:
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


def dask_worker_environ() -> dict[str, str]:
    """The environment for the worker processes of a local Dask cluster: Dask's own pre-spawn variables
    (single-threaded OpenBLAS, MKL and OpenMP) without ``MALLOC_TRIM_THRESHOLD_``.

    Dask sets ``MALLOC_TRIM_THRESHOLD_=65536`` in its workers to give memory back to the system sooner;
    setting it turns off glibc's dynamic mmap threshold, so the estimators' many short-lived arrays of a
    few hundred kB are mapped and unmapped each time: the pilot-based runs spent 25 % more wall time
    in the kernel with it (2 runs in one process: 3.8 s of system time against 0.6 s). Use as
    ``with dask.config.set({"distributed.nanny.pre-spawn-environ": dask_worker_environ()}):`` around the
    cluster's creation. Needs ``distributed`` (imported here, only when called).
    """
    import dask
    import distributed  # noqa: F401  (registers its configuration defaults)

    env = dict(dask.config.get("distributed.nanny.pre-spawn-environ", default={}) or {})
    env.pop("MALLOC_TRIM_THRESHOLD_", None)
    return {str(k): str(v) for k, v in env.items()}


@contextlib.contextmanager
def dask_client(scheduler: str | None, n_workers: int = 2, **cluster_kwargs) -> Iterator:
    """A ``distributed.Client`` for ``scheduler``, closed on exit (with the local cluster it started, if any).

    Parameters
    ----------
    scheduler : str or None
        A scheduler address (``"tcp://host:8786"``), or None / ``"local"`` for a ``LocalCluster`` of
        ``n_workers`` single-threaded worker processes started with :func:`dask_worker_environ`.
    n_workers : int
        Worker processes of the local cluster (>= 1); ignored for an address.
    **cluster_kwargs
        Further ``LocalCluster`` arguments (e.g. ``silence_logs``).
    """
    import dask
    from distributed import Client, LocalCluster

    cluster = None
    if scheduler in (None, "local"):
        if int(n_workers) < 1:
            raise ValueError(f"n_workers must be >= 1; got {n_workers}")
        with dask.config.set({"distributed.nanny.pre-spawn-environ": dask_worker_environ()}):
            cluster = LocalCluster(n_workers=int(n_workers), threads_per_worker=1, processes=True,
                                   dashboard_address=":0", **cluster_kwargs)
        client = Client(cluster)
    else:
        client = Client(scheduler)
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
