"""Optional numba compilation of small scalar kernels: ``@njit`` and ``jit_enabled()``.

The hot loops of CP-ALS (ESPRIT) and of the snapshot-SLAM front end work on tensors of a few
dozen entries, where numpy spends its time in call overhead. Where numba is installed (the
``fast`` extra, installed by ``tools/setup.sh``) such a kernel is compiled on its first call (cached
on disk by numba); otherwise, or when the environment sets ``RADIOMAP_JIT=0``, :func:`jit_enabled`
is False and every caller runs its numpy code path instead, which the tests compare with the
compiled one. numba is imported by the first :func:`jit_enabled` that finds it installed.
"""
from __future__ import annotations

import importlib.util
import logging
import os
import types
from collections.abc import Callable
from functools import lru_cache
from typing import Any

__all__ = ["njit", "jit_enabled"]

log = logging.getLogger(__name__)


@lru_cache(maxsize=1)
def _numba_installed() -> bool:
    """Whether numba imports (a numba built for another numpy fails here, and the numpy paths run)."""
    if importlib.util.find_spec("numba") is None:
        return False
    try:
        import numba  # noqa: F401
    except Exception as e:  # noqa: BLE001 - any import failure means: no compiled kernels
        log.warning("numba is installed but does not import (%s): the numpy code paths run", e)
        return False
    return True


def jit_enabled() -> bool:
    """True when numba is installed and ``RADIOMAP_JIT`` is not ``0`` (read at every call)."""
    return os.environ.get("RADIOMAP_JIT", "1") != "0" and _numba_installed()


class _Kernel:
    """A function compiled by ``numba.njit(cache=True, error_model="numpy")`` on its first call (a division
    by zero gives inf / NaN as in numpy, not an exception); ``.py`` is the Python original."""

    def __init__(self, fn: Callable[..., Any]) -> None:
        self.py = fn
        self.__doc__ = fn.__doc__
        self.__name__ = fn.__name__
        self._compiled: Callable[..., Any] | None = None

    def __call__(self, *args: Any) -> Any:
        if self._compiled is None:
            if not jit_enabled():  # only reached when a caller ignores jit_enabled(): run the Python source
                return self.py(*args)
            self._compiled = self.compiled()
        return self._compiled(*args)

    def compiled(self) -> Callable[..., Any]:
        """The numba dispatcher; kernels this one calls are compiled first and seen by numba as such."""
        if self._compiled is None:
            import numba

            fn = self.py
            glob = fn.__globals__
            deps = {n: glob[n].compiled() for n in fn.__code__.co_names if isinstance(glob.get(n), _Kernel)}
            if deps:
                fn = types.FunctionType(fn.__code__, {**glob, **deps}, fn.__name__, fn.__defaults__, fn.__closure__)
                # numba's disk cache checks only this kernel's own source file: a kernel it calls from another
                # file is compiled into it, so that file's content goes into the cache name (an edit there
                # compiles afresh instead of loading the old code)
                foreign = sorted(self._source_files() - {self.py.__code__.co_filename})
                fn.__qualname__ = self.py.__qualname__ + (f"__{_files_digest(tuple(foreign))}" if foreign else "")
            self._compiled = numba.njit(cache=True, nogil=True, error_model="numpy")(fn)
        return self._compiled

    def _source_files(self) -> set[str]:
        """The source files of this kernel and of every kernel it calls (transitively)."""
        files, todo, seen = set(), [self], set()
        while todo:
            k = todo.pop()
            if id(k) in seen:
                continue
            seen.add(id(k))
            files.add(k.py.__code__.co_filename)
            glob = k.py.__globals__
            todo += [glob[n] for n in k.py.__code__.co_names if isinstance(glob.get(n), _Kernel)]
        return files


def _files_digest(paths: tuple[str, ...]) -> str:
    """A short digest of the files' contents (12 hex digits; unreadable files count by name only)."""
    import hashlib

    h = hashlib.blake2b(digest_size=6)
    for path in paths:
        h.update(path.encode())
        try:
            with open(path, "rb") as f:
                h.update(f.read())
        except OSError:
            pass
    return h.hexdigest()


def njit(fn: Callable[..., Any]) -> _Kernel:
    """Decorator: compile ``fn`` with numba on its first call (see the module docstring)."""
    return _Kernel(fn)
