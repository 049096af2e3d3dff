"""Boundary checks of a paths file (:meth:`radiomap.tracing.Paths.load`): dtypes, shapes, ranges, finiteness.

A paths file may come from another tracer or be broken or crafted. Before a :class:`Paths` is built
from its arrays, :func:`check_paths_arrays` checks every field generically from
:data:`~radiomap.tracing.paths.PATH_FIELDS` and the device metadata:

* dtype kinds: integer fields hold integers, float fields real numbers, ``gain`` real or complex
  numbers (a complex array in a real field is refused, never silently cast);
* shapes: one row per path in every per-path field, the trailing shapes of ``PATH_FIELDS`` (the
  interaction width may be wider, the same for every per-interaction field), ``(B, 3)`` /
  ``(B, 3, 3)`` / ``(U, 3)`` / ``(U, 3, 3)`` / ``(U,)`` device metadata, a scalar frequency;
* values: no ``inf`` anywhere; NaN only as the padding of fields with two or more trailing axes
  (interaction points) and in the fields another tracer may not know (:data:`UNKNOWN_ALLOWED`:
  ``length_m``, ``image``, ``aod``, ``aoa``; a stage that needs them checks them); delays in [0, :data:`MAX_DELAY_S`], lengths and coordinates within
  :data:`radiomap.io.MAX_COORD_M`, angles within 2 pi, the frequency in :data:`FREQUENCY_RANGE_HZ`,
  rotations orthonormal, device indices within the device tables.

Errors name the file, the field, what was expected and what was got.
"""
from __future__ import annotations

import numpy as np

from ..constants import FREQUENCY_RANGE_HZ
from ..io import MAX_COORD_M

__all__ = ["check_paths_arrays", "MAX_DELAY_S", "FREQUENCY_RANGE_HZ", "UNKNOWN_ALLOWED"]

UNKNOWN_ALLOWED = ("length_m", "image", "aod", "aoa")
"""Per-path fields that may be NaN (unknown) in a paths file (hand-made paths, other tracers); a stage that
needs them checks (``radiomap simulate`` refuses paths without angles)."""

MAX_DELAY_S = 1.0
"""Largest path delay a paths file may hold [s] (300,000 km)."""

_KINDS = {"i": "iub", "f": "iuf", "c": "iufc"}


def _fail(path, name: str, msg: str) -> None:
    raise ValueError(f"{path}: field {name!r}: {msg}")


def _finite(path, name: str, a: np.ndarray, allow_nan: bool, bound: float | None) -> None:
    if a.dtype.kind not in "fc" or not a.size:
        return
    bad = np.isinf(a) if allow_nan else ~np.isfinite(a)
    if np.any(bad):
        _fail(path, name, f"expected finite values{' (NaN padding allowed)' if allow_nan else ''}; got "
                          f"{a[bad].ravel()[:3].tolist()} at rows {np.unique(np.argwhere(bad)[:, 0])[:5].tolist()}")
    if bound is not None:
        m = np.abs(a[np.isfinite(a)])
        if m.size and float(m.max()) > bound:
            _fail(path, name, f"expected magnitudes <= {bound:g}; got {float(m.max()):.6g}")


def _rotations(path, name: str, r: np.ndarray) -> None:
    if not r.size:
        return
    err = np.abs(np.einsum("nji,njk->nik", r, r) - np.eye(3)).max()
    if not err <= 1e-6:
        _fail(path, name, f"expected orthonormal rotation matrices; got a deviation of {err:.3g} from R^T R = I")


def check_paths_arrays(d: dict[str, np.ndarray], path, path_fields: dict, interaction_fields: tuple[str, ...] = (),
                       meta_fields: tuple[str, ...] = ()) -> None:
    """Check the raw arrays of a paths file (see the module docstring).

    Parameters
    ----------
    d : dict of str to ndarray
        The file's arrays (every name of ``path_fields`` and ``meta_fields`` present).
    path : str or PathLike
        The file, for the messages.
    path_fields : dict
        :data:`~radiomap.tracing.paths.PATH_FIELDS`: name -> (trailing shape, dtype, fill).
    interaction_fields : tuple of str
        Fields whose first trailing axis is the interaction width (may exceed the default, the same for all).

    Raises
    ------
    ValueError
        Naming the file and field.
    """
    n = None
    widths = set()
    for name, (shape, dtype, _) in path_fields.items():
        a = d[name]
        kind = np.dtype(dtype).kind
        if a.dtype.kind not in _KINDS.get(kind, kind):
            _fail(path, name, f"expected {dtype} values; got dtype {a.dtype}")
        if n is None:
            n = a.shape[0] if a.ndim else -1
        if a.ndim != 1 + len(shape) or a.shape[0] != n:
            _fail(path, name, f"expected shape ({n}, {', '.join(map(str, shape))}); got {a.shape}".replace(", )", ")"))
        got = tuple(a.shape[1:])
        if name in interaction_fields and shape:
            widths.add(got[0])
            ok = got[0] >= shape[0] and got[1:] == tuple(shape[1:])
        else:
            ok = got == tuple(shape)
        if not ok:
            _fail(path, name, f"expected rows of shape {tuple(shape)}; got {got}")
        _finite(path, name, a, allow_nan=len(shape) >= 2 or name in UNKNOWN_ALLOWED, bound=None)
    if len(widths) > 1:
        raise ValueError(f"{path}: per-interaction fields {list(interaction_fields)} must share one width; got "
                         f"{sorted(widths)}")
    f = np.asarray(d["frequency_hz"]) if "frequency_hz" in d else None
    if f is not None:
        if f.size != 1 or f.dtype.kind not in "iuf":
            _fail(path, "frequency_hz", f"expected one number; got dtype {f.dtype} shape {f.shape}")
        fv = float(f.reshape(()))
        if not FREQUENCY_RANGE_HZ[0] <= fv <= FREQUENCY_RANGE_HZ[1]:
            _fail(path, "frequency_hz", f"expected a carrier in [{FREQUENCY_RANGE_HZ[0]:g}, "
                                        f"{FREQUENCY_RANGE_HZ[1]:g}] Hz; got {fv!r}")
    shapes = {"bs_positions": ("B", 3), "bs_rotations": ("B", 3, 3), "ue_positions": ("U", 3),
              "ue_rotations": ("U", 3, 3), "ue_trajectory": ("U",), "ue_times_s": ("U",)}
    sizes: dict[str, int] = {}
    for name in meta_fields:
        if name not in shapes:
            continue
        a = d[name]
        want = shapes[name]
        if a.dtype.kind not in ("iub" if name == "ue_trajectory" else "iuf"):
            _fail(path, name, f"expected {'integers' if name == 'ue_trajectory' else 'real numbers'}; got dtype {a.dtype}")
        if a.ndim != len(want) or tuple(a.shape[1:]) != tuple(want[1:]):
            _fail(path, name, f"expected shape ({', '.join(map(str, want))}); got {a.shape}")
        k = sizes.setdefault(want[0], a.shape[0])
        if a.shape[0] != k:
            _fail(path, name, f"expected {k} rows ({want[0]} devices, as the other {want[0]} fields); got {a.shape[0]}")
        _finite(path, name, a, allow_nan=False, bound=MAX_COORD_M if name.endswith("positions") else
                (1e12 if name == "ue_times_s" else None))
        if name.endswith("rotations"):
            _rotations(path, name, a.astype(np.float64))
    nb, nu = sizes.get("B"), sizes.get("U")
    checks = [("delay_s", 0.0, MAX_DELAY_S), ("length_m", 0.0, MAX_COORD_M * 10)]
    for name, lo, hi in checks:
        if name in d and np.isfinite(d[name]).any():
            a = d[name][np.isfinite(d[name])]
            if a.min() < lo or a.max() > hi:
                _fail(path, name, f"expected values in [{lo:g}, {hi:g}]; got [{a.min():.6g}, {a.max():.6g}]")
    for name, bound in (("points", MAX_COORD_M), ("image", MAX_COORD_M * 10), ("aod", 2 * np.pi + 1e-9),
                        ("aoa", 2 * np.pi + 1e-9), ("gain", 1e6)):
        if name in d:
            _finite(path, name, d[name], allow_nan=d[name].ndim >= 3 or name in UNKNOWN_ALLOWED, bound=bound)
    for name, hi in (("bs", nb), ("ue", nu)):
        a = d.get(name)
        if a is not None and a.size and hi is not None and (a.min() < 0 or a.max() >= hi):
            _fail(path, name, f"expected device indices in [0, {hi}); got [{a.min()}, {a.max()}]")
    for name in ("order", "scatterer") + tuple(f for f in interaction_fields if f != "points"):
        a = d.get(name)
        if a is not None and a.size and a.min() < -1:
            _fail(path, name, f"expected values >= -1; got {a.min()}")
    if "kinds" in d and d["kinds"].size and d["kinds"].max() > 2:
        _fail(path, "kinds", f"expected interaction kinds in [-1, 2] (0 specular, 1 diffuse, 2 point scatterer); got "
                             f"{d['kinds'].max()}")
    if "order" in d and d["order"].size and d["order"].max() > 16:
        _fail(path, "order", f"expected bounce orders in [-1, 16]; got {d['order'].max()}")
