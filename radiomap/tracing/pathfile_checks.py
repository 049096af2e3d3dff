"""The path file's columns, their boundary checks and their conversion into :class:`Paths`.

:mod:`radiomap.tracing.pathfile` documents the format (columns, metadata, CSV and npz layouts) and reads
and writes the files; this module holds the column table and :func:`columns_to_paths`, which checks every
column (shapes, finiteness, ranges, interaction kinds against points and order, device positions against
the per-row columns and the device tables) and turns the world-frame angles into the device frames.
Every error names the file, the column, the row, what was expected and what was got.
"""
from __future__ import annotations

import logging
import re

import numpy as np

from ..geometry import angles_to_directions, directions_to_angles
from ..io import MAX_COORD_M
from .checks import MAX_DELAY_S
from .paths import KIND_DIFFUSE, KIND_SCATTER, KIND_SPECULAR, Paths

__all__ = ["KIND_NONE", "KIND_SPECULAR", "KIND_DIFFUSE", "KIND_SCATTER", "KIND_NAMES", "MAX_WIDTH", "META_SHAPES",
           "PathFileError", "columns_to_paths", "column_kind", "check_column_names", "fail"]

log = logging.getLogger(__name__)

KIND_NONE = -1
KIND_NAMES = {KIND_SPECULAR: "specular", KIND_DIFFUSE: "diffuse", KIND_SCATTER: "scatter"}
"""Interaction kinds of the ``kind_i`` columns (the same codes as the ``kind`` attribute of a RadioCloud)."""

_INT = ("bs", "ue", "order", "scatterer")
_FLOAT = ("delay_s", "gain_re", "gain_im", "power_db", "phase_rad", "aod_az_rad", "aod_el_rad", "aoa_az_rad",
          "aoa_el_rad", "aod_bs_az_rad", "aod_bs_el_rad", "aoa_ue_az_rad", "aoa_ue_el_rad", "bs_x", "bs_y", "bs_z", "ue_x", "ue_y", "ue_z", "length_m", "image_x", "image_y", "image_z")
_PER = {"kind": "i", "point_x": "f", "point_y": "f", "point_z": "f", "facet": "i", "object": "i"}
_PER_RE = re.compile(r"^(kind|point|facet|object)_(\d{1,2})(?:_([xyz]))?$")
MAX_WIDTH = 16
META_SHAPES = {"frequency_hz": (), "bs_positions": ("B", 3), "bs_rotations": ("B", 3, 3), "ue_positions": ("U", 3),
                "ue_rotations": ("U", 3, 3), "ue_trajectory": ("U",), "ue_times_s": ("U",)}


class PathFileError(ValueError):
    """A path file that cannot be read: names the file, the column or line, what was expected and what was got."""


def fail(where, msg: str):
    raise PathFileError(f"{where}: {msg}")


def column_kind(name: str) -> str | None:
    """``"i"`` / ``"f"`` for a known column name, None for an unknown one."""
    if name in _INT:
        return "i"
    if name in _FLOAT:
        return "f"
    m = _PER_RE.match(name)
    if not m or int(m.group(2)) >= MAX_WIDTH:
        return None
    base, axis = m.group(1), m.group(3)
    if (base == "point") != (axis is not None):
        return None
    return _PER[f"point_{axis}" if axis else base]


# ---------------------------------------------------------------------------------------------- Paths -> columns
def check_column_names(where, names) -> None:
    unknown = [c for c in names if column_kind(c) is None]
    if unknown:
        fail(where, f"unknown columns {unknown[:8]}; expected the columns of radiomap.tracing.pathfile (bs, ue, "
                     "delay_s, gain_re/gain_im or power_db, aod_*_rad, aoa_*_rad, kind_i, point_i_x, ...)")


def _device_table(where, side: str, cols: dict, n_dev: int | None, given: np.ndarray | None) -> np.ndarray | None:
    """(D, 3) positions of one side from the per-row columns, checked against ``given`` (metadata or devices)."""
    names = [f"{side}_{a}" for a in "xyz"]
    have = [c in cols for c in names]
    if any(have) and not all(have):
        fail(where, f"expected all of {names} or none; got only {[c for c, h in zip(names, have) if h]}")
    if not all(have):
        return given
    xyz = np.column_stack([cols[c] for c in names])
    if not np.isfinite(xyz).all():
        r = int(np.flatnonzero(~np.isfinite(xyz).all(axis=1))[0])
        fail(where, f"columns {names}: expected finite positions; got {xyz[r].tolist()} at row {r}")
    idx = cols[side]
    size = max(int(idx.max()) + 1 if idx.size else 0, n_dev or 0, len(given) if given is not None else 0)
    table = np.full((size, 3), np.nan)
    table[idx] = xyz
    diff = np.abs(table[idx] - xyz).max(axis=1)
    if diff.size and diff.max() > 1e-9:
        r = int(np.argmax(diff))
        fail(where, f"columns {names}: expected one position per {side} index; {side} {idx[r]} is at "
                     f"{table[idx[r]].tolist()} and at {xyz[r].tolist()} (row {r})")
    if given is not None:
        seen = np.unique(idx)
        g = np.asarray(given, dtype=np.float64)
        if seen.size and seen.max() < len(g):
            d = np.abs(g[seen] - table[seen]).max(axis=1)
            if d.max() > 1e-6:
                s = int(seen[np.argmax(d)])
                fail(where, f"columns {names}: {side} {s} is at {table[s].tolist()} in the rows but at "
                             f"{g[s].tolist()} in the device table")
        out = g.copy() if len(g) >= size else np.vstack([g, table[len(g):]])
        return out
    return table


def columns_to_paths(cols: dict[str, np.ndarray], meta: dict[str, np.ndarray] | None = None, where="path file",
                     devices=None) -> Paths:
    """Check a path file's columns and build :class:`Paths` (angles into the device frames).

    Parameters
    ----------
    cols : dict of str to (P,) ndarray
        Columns (see the module docstring).
    meta : dict, optional
        Device metadata of the file (wins over ``devices``).
    where : str
        The file, for the messages.
    devices : object or dict, optional
        Fills what the file lacks: anything with ``bs_positions`` (B, 3), ``ue_positions`` (U, 3) and
        optionally ``bs_rotations`` / ``ue_rotations`` / ``frequency_hz`` / ``ue_trajectory`` / ``ue_times_s``
        (a dict, or a :class:`~radiomap.scene.Scene`, whose base stations give the BS rotations).

    Raises
    ------
    PathFileError
        Naming the file, column and row, what was expected and what was got.
    """
    meta = dict(meta or {})
    check_column_names(where, list(cols))
    for need in ("bs", "ue", "delay_s"):
        if need not in cols:
            fail(where, f"missing column {need!r}; a path file needs bs, ue, delay_s and a gain "
                         "(gain_re/gain_im or power_db)")
    n = len(cols["delay_s"])
    for name, a in cols.items():
        if a.shape != (n,):
            fail(where, f"column {name!r}: expected {n} rows (as delay_s); got shape {a.shape}")
    d = cols["delay_s"]
    bad = ~np.isfinite(d) | (d < 0) | (d > MAX_DELAY_S)
    if bad.any():
        r = int(np.flatnonzero(bad)[0])
        fail(where, f"column 'delay_s': expected finite delays in [0, {MAX_DELAY_S:g}] s; got {float(d[r])!r} at row {r}"
                     f" ({int(bad.sum())} bad rows)")
    for name in ("bs", "ue"):
        if n and cols[name].min() < 0:
            r = int(np.argmin(cols[name]))
            fail(where, f"column {name!r}: expected indices >= 0; got {cols[name][r]} at row {r}")
    for name, a in cols.items():
        if a.dtype.kind == "f" and np.isinf(a).any():
            r = int(np.flatnonzero(np.isinf(a))[0])
            fail(where, f"column {name!r}: expected finite values (NaN for unknown); got {a[r]} at row {r}")
    gain = _gain(where, cols, n)
    # interactions
    width = 0
    for name in cols:
        m = _PER_RE.match(name)
        if m:
            width = max(width, int(m.group(2)) + 1)
    width = max(width, 2)
    kinds = np.full((n, width), KIND_NONE, dtype=np.int64)
    have_kinds = any(f"kind_{i}" in cols for i in range(width))
    for i in range(width):
        if f"kind_{i}" in cols:
            kinds[:, i] = cols[f"kind_{i}"]
    badk = ~np.isin(kinds, (KIND_NONE, KIND_SPECULAR, KIND_DIFFUSE, KIND_SCATTER))
    if badk.any():
        r, i = map(int, np.argwhere(badk)[0])
        fail(where, f"column 'kind_{i}': expected -1 (none), 0 (specular), 1 (diffuse) or 2 (point scatterer); "
                     f"got {kinds[r, i]} at row {r}")
    pts = np.full((n, width, 3), np.nan)
    have_points = False
    for i in range(width):
        names = [f"point_{i}_{a}" for a in "xyz"]
        got = [c in cols for c in names]
        if any(got) and not all(got):
            fail(where, f"expected all of {names} or none; got only {[c for c, g in zip(names, got) if g]}")
        if all(got):
            have_points = True
            pts[:, i] = np.column_stack([cols[c] for c in names])
    fin = np.isfinite(pts)
    part = fin.any(axis=2) & ~fin.all(axis=2)
    if part.any():
        r, i = map(int, np.argwhere(part)[0])
        fail(where, f"point_{i}: expected x, y, z all finite or all NaN; got {pts[r, i].tolist()} at row {r}")
    if np.abs(pts[fin]).max(initial=0.0) > MAX_COORD_M:
        fail(where, f"interaction points: expected coordinates within {MAX_COORD_M:g} m; got "
                     f"{np.abs(pts[fin]).max():.6g}")
    present = kinds != KIND_NONE if have_kinds else fin.all(axis=2)
    gap = present[:, 1:] & ~present[:, :-1]
    if gap.any():
        r, i = map(int, np.argwhere(gap)[0])
        fail(where, f"interaction {i + 1} of row {r}: expected interactions packed from 0 (no gaps); got "
                     f"interaction {i} empty")
    if have_kinds and have_points:
        mism = fin.all(axis=2) & ~present  # a kind with an unknown (NaN) point is fine, a point without a kind not
        if mism.any():
            r, i = map(int, np.argwhere(mism)[0])
            fail(where, f"row {r}: point_{i} is given but kind_{i} is -1 (none); expected a kind for every point")
    n_int = present.sum(axis=1)
    if "order" in cols:
        order = cols["order"]
        if n and (order.min() < -1 or order.max() > MAX_WIDTH):
            r = int(np.flatnonzero((order < -1) | (order > MAX_WIDTH))[0])
            fail(where, f"column 'order': expected -1 (one point scatterer), 0 (LoS) or a number of bounces up to "
                         f"{MAX_WIDTH}; got {order[r]} at row {r}")
        if have_kinds:
            derived = np.where((n_int == 1) & (kinds[:, 0] == KIND_SCATTER), -1, n_int)
            wrong = order != derived
        elif have_points:  # points only: rows with points must have as many as the order says
            wrong = present.any(axis=1) & (order != n_int) & ~((order == -1) & (n_int == 1))
        else:
            wrong = np.zeros(n, dtype=bool)
        if wrong.any():
            r = int(np.flatnonzero(wrong)[0])
            fail(where, f"column 'order': row {r} has order {order[r]} but {n_int[r]} interaction(s) (kinds "
                         f"{kinds[r, :max(int(n_int[r]), 1)].tolist()}); expected them to agree")
    elif have_kinds or have_points:
        order = np.where((n_int == 1) & (kinds[:, 0] == KIND_SCATTER), -1, n_int)
    else:
        fail(where, "missing column 'order' and no kind_i / point_i_* columns: the number of interactions of each "
                     "path is unknown; expected an order column (0 LoS, n bounces, -1 one point scatterer)")
    if not have_kinds:  # kinds from the order: reflections, or one point scatterer
        if n and order.max(initial=0) > width:
            width_needed = int(order.max())
            kinds = np.pad(kinds, ((0, 0), (0, width_needed - width)), constant_values=KIND_NONE)
            pts = np.pad(pts, ((0, 0), (0, width_needed - width), (0, 0)), constant_values=np.nan)
            width = width_needed
        kinds[np.arange(width)[None, :] < order[:, None]] = KIND_SPECULAR
        kinds[order == -1, 0] = KIND_SCATTER
    # devices
    dev = _devices_dict(devices)
    for k, v in dev.items():
        meta.setdefault(k, v)
    for k, v in list(meta.items()):
        v = np.asarray(v)
        want = META_SHAPES[k]
        if len(v.shape) != len(want) or any(isinstance(s, int) and s != g for s, g in zip(want, v.shape)):
            fail(where, f"metadata {k!r}: expected shape ({', '.join(map(str, want))}); got {v.shape}")
        if v.dtype.kind not in "iuf" or not np.isfinite(v.astype(np.float64)).all():
            fail(where, f"metadata {k!r}: expected finite numbers; got {v.ravel()[:3].tolist()} (dtype {v.dtype})")
        meta[k] = v
    bsp = _device_table(where, "bs", cols, None, meta.get("bs_positions"))
    uep = _device_table(where, "ue", cols, None, meta.get("ue_positions"))
    for side, table, idx in (("bs", bsp, cols["bs"]), ("ue", uep, cols["ue"])):
        if table is None:
            if n:
                fail(where, f"{side} positions unknown: expected columns {side}_x/{side}_y/{side}_z, a "
                             f"{side}_positions entry, or the devices (scene) to take them from")
            continue
        if n and idx.max() >= len(table):
            r = int(np.argmax(idx))
            fail(where, f"column {side!r}: expected indices below {len(table)} (the devices known); got {idx[r]} at row {r}")
        if not np.isfinite(table).all():
            s = int(np.flatnonzero(~np.isfinite(table).all(axis=1))[0])
            fail(where, f"{side} {s} has no rows and no position; expected consecutive {side} indices or a "
                         f"{side}_positions table")
        if np.abs(table).max(initial=0.0) > MAX_COORD_M:
            fail(where, f"{side} positions: expected coordinates within {MAX_COORD_M:g} m; got {np.abs(table).max():.6g}")
    bsp = np.zeros((0, 3)) if bsp is None else bsp
    uep = np.zeros((0, 3)) if uep is None else uep
    rots = {}
    for side, count in (("bs", len(bsp)), ("ue", len(uep))):
        r = meta.get(f"{side}_rotations")
        r = np.broadcast_to(np.eye(3), (count, 3, 3)).copy() if r is None else np.asarray(r, np.float64)
        if len(r) != count:
            fail(where, f"metadata '{side}_rotations': expected {count} rotations (one per {side}); got {len(r)}")
        err = np.abs(np.einsum("nji,njk->nik", r, r) - np.eye(3)).max(initial=0.0)
        if not err <= 1e-6:
            fail(where, f"metadata '{side}_rotations': expected orthonormal matrices; got a deviation of {err:.3g}")
        rots[side] = r
    u = len(uep)
    traj = np.asarray(meta.get("ue_trajectory", np.zeros(u)), dtype=np.float64)
    times = np.asarray(meta.get("ue_times_s", np.zeros(u)), dtype=np.float64)
    for k, v in (("ue_trajectory", traj), ("ue_times_s", times)):
        if len(v) != u:
            fail(where, f"metadata {k!r}: expected {u} values (one per UE sample); got {len(v)}")
    if np.any(traj != np.round(traj)) or np.any(traj < 0):
        fail(where, f"metadata 'ue_trajectory': expected non-negative integers; got {traj[:3].tolist()}")
    freq = float(meta["frequency_hz"]) if "frequency_hz" in meta else float("nan")
    if not np.isfinite(freq):
        log.info("%s: no carrier frequency given (frequency_hz unknown)", where)
    # angles: world frame in the file, device frames in Paths
    ang = {}
    for key, side, idx in (("aod", "bs", cols["bs"]), ("aoa", "ue", cols["ue"])):
        az = cols.get(f"{key}_az_rad", np.full(n, np.nan))
        el = cols.get(f"{key}_el_rad", np.full(n, np.nan))
        if (np.isnan(az) != np.isnan(el)).any():
            r = int(np.flatnonzero(np.isnan(az) != np.isnan(el))[0])
            fail(where, f"{key}: row {r} has azimuth {az[r]} and elevation {el[r]}; expected both or neither NaN")
        ok = np.isfinite(az)
        if (np.abs(az[ok]) > 2 * np.pi + 1e-9).any() or (np.abs(el[ok]) > np.pi / 2 + 1e-9).any():
            r = int(np.flatnonzero(ok & ((np.abs(az) > 2 * np.pi + 1e-9) | (np.abs(el) > np.pi / 2 + 1e-9)))[0])
            fail(where, f"{key}: expected |azimuth| <= 2 pi and |elevation| <= pi / 2 [rad]; got ({az[r]}, {el[r]}) "
                         f"at row {r}")
        a = np.full((n, 2), np.nan)
        if n and ok.any():
            a[ok] = directions_to_angles(angles_to_directions(az[ok], el[ok]), rots[side][idx[ok]])
        local = [f"{key}_{side}_az_rad", f"{key}_{side}_el_rad"]  # radiomap's own device-frame angles
        if all(c in cols for c in local):
            loc = np.column_stack([cols[c] for c in local])
            u, v = angles_to_directions(a[:, 0], a[:, 1]), angles_to_directions(loc[:, 0], loc[:, 1])
            off = np.where(np.isnan(a[:, 0]) & np.isnan(loc[:, 0]), 0.0, np.linalg.norm(u - v, axis=1))
            if not (off <= 1e-9).all():
                r = int(np.flatnonzero(~(off <= 1e-9))[0])
                fail(where, f"columns {local}: expected the {key} of the world-frame columns in the {side} frame "
                            f"(to 1e-9 rad); got {loc[r].tolist()} against {a[r].tolist()} at row {r}")
            a = loc
        ang[key] = a
    fields = {"bs": cols["bs"], "ue": cols["ue"], "order": order, "delay_s": d, "gain": gain,
              "length_m": cols.get("length_m", np.full(n, np.nan)), "points": pts,
              "facets": _ints(cols, "facet", n, width), "objects": _ints(cols, "object", n, width),
              "scatterer": cols.get("scatterer", np.full(n, -1, dtype=np.int64)), "aod": ang["aod"], "aoa": ang["aoa"],
              "image": np.column_stack([cols.get(f"image_{a}", np.full(n, np.nan)) for a in "xyz"])}
    fields["kinds"] = kinds
    try:
        return Paths(**fields, frequency_hz=freq, bs_positions=bsp, bs_rotations=rots["bs"], ue_positions=uep,
                     ue_rotations=rots["ue"], ue_trajectory=traj.astype(np.int64), ue_times_s=times)
    except ValueError as e:
        raise PathFileError(f"{where}: {e}") from None


def _ints(cols: dict, base: str, n: int, width: int) -> np.ndarray:
    out = np.full((n, width), -1, dtype=np.int64)
    for i in range(width):
        if f"{base}_{i}" in cols:
            out[:, i] = cols[f"{base}_{i}"]
    if (out < -1).any():
        r, i = map(int, np.argwhere(out < -1)[0])
        fail("path file", f"column '{base}_{i}': expected values >= -1; got {out[r, i]} at row {r}")
    return out


def _gain(where, cols: dict, n: int) -> np.ndarray:
    has_c = ("gain_re" in cols, "gain_im" in cols)
    if any(has_c) and not all(has_c):
        fail(where, "expected both columns gain_re and gain_im or neither; got only "
                     f"{'gain_re' if has_c[0] else 'gain_im'}")
    if "phase_rad" in cols and "power_db" not in cols:
        fail(where, "column 'phase_rad' needs a 'power_db' column beside it; got phase_rad alone")
    g = None
    if all(has_c):
        g = cols["gain_re"] + 1j * cols["gain_im"]
        bad = ~np.isfinite(g)
        if bad.any():
            r = int(np.flatnonzero(bad)[0])
            fail(where, f"columns gain_re/gain_im: expected finite numbers; got {g[r]} at row {r}")
    if "power_db" in cols:
        p = cols["power_db"]
        ph = cols.get("phase_rad", np.zeros(n))
        bad = ~np.isfinite(p) | ~np.isfinite(ph) | (p > 120)
        if bad.any():
            r = int(np.flatnonzero(bad)[0])
            fail(where, f"columns power_db/phase_rad: expected finite values, power <= 120 dB; got ({p[r]}, {ph[r]}) "
                         f"at row {r}")
        if g is None:
            g = 10.0 ** (p / 20.0) * np.exp(1j * ph)
        else:
            with np.errstate(divide="ignore"):
                off = np.abs(20 * np.log10(np.abs(g)) - p)
            if (off > 1e-6).any():
                r = int(np.argmax(off))
                fail(where, f"columns power_db and gain_re/gain_im disagree at row {r}: power_db {float(p[r])!r}, |gain| "
                             f"{20 * np.log10(abs(g[r])):.9g} dB (expected equal to 1e-6 dB)")
    if g is None:
        fail(where, "missing gain: expected columns gain_re and gain_im, or power_db (and phase_rad)")
    if np.abs(g).max(initial=0.0) > 1e6:
        r = int(np.argmax(np.abs(g)))
        fail(where, f"gain: expected |gain| <= 1e6; got {abs(g[r]):.6g} at row {r}")
    return g


def _devices_dict(devices) -> dict[str, np.ndarray]:
    if devices is None:
        return {}
    if isinstance(devices, dict):
        return {k: np.asarray(v) for k, v in devices.items() if k in META_SHAPES}
    out = {}
    for k in ("bs_positions", "ue_positions", "ue_rotations", "frequency_hz"):
        v = getattr(devices, k, None)
        if v is not None:
            out[k] = np.asarray(v() if callable(v) else v)
    if getattr(devices, "base_stations", None) is not None:
        out["bs_rotations"] = np.stack([b.rotation for b in devices.base_stations]).reshape(-1, 3, 3)
    elif getattr(devices, "bs_rotations", None) is not None:
        out["bs_rotations"] = np.asarray(devices.bs_rotations)
    for k in ("ue_trajectory", "ue_trajectory_index"):
        v = getattr(devices, k, None)
        if v is not None:
            out["ue_trajectory"] = np.asarray(v() if callable(v) else v)
            break
    if getattr(devices, "ue_times_s", None) is not None:
        out["ue_times_s"] = np.asarray(devices.ue_times_s)
    return {k: v for k, v in out.items() if v.size or k != "frequency_hz"}
