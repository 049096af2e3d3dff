"""Paths from Sionna RT 2.x: a ``sionna.rt.Paths`` object (or its arrays) into radiomap's path file.

    import sionna.rt as srt
    from radiomap.io import sionna as rs
    sp = srt.PathSolver()(scene, max_depth=2, synthetic_array=True)
    paths = rs.from_sionna(sp, devices=radiomap_scene)     # radiomap.tracing.Paths
    rs.write_sionna_paths(sp, "paths.csv")                  # the tracer-neutral path file (CSV or npz)

``sionna-rt`` is optional: this module imports nothing of it (it only calls ``.numpy()`` on the object's
tensors), and :func:`from_sionna_arrays` converts plain numpy arrays, e.g. recorded ones.

What is taken from Sionna RT (shapes as its ``Paths`` documents them; R receivers, T transmitters,
K paths, D = ``max_depth``):

* ``valid`` (R, T, K), ``tau`` (R, T, K) [s] and the angles ``theta_t``, ``phi_t``, ``theta_r``,
  ``phi_r`` (R, T, K) [rad], zenith and azimuth in the world frame (elevation = pi/2 - zenith), with
  ``synthetic_array=True``; without synthetic arrays every one of them is (R, R_ant, T, T_ant, K) and
  **each antenna is a device of its own** (BS index ``t * T_ant + t_ant``, UE index ``r * R_ant + r_ant``,
  positions from ``sources`` / ``targets``, one per antenna);
* ``a`` (real, imaginary), (R, R_ant, T, T_ant, K): the gain of antenna pair (``rx_antenna``,
  ``tx_antenna``), default (0, 0) (with 1 x 1 arrays: the gain at the device position), times the
  carrier phase ``exp(-j 2 pi f tau)`` that radiomap's gain carries and Sionna RT's ``a`` does not (so the
  frequency must be known);
* ``interactions`` (D, R, T, K) (or (D, R, R_ant, T, T_ant, K)): ``InteractionType`` bit values,
  0 none, 1 specular -> kind 0, 2 diffuse -> kind 1; refraction (4), diffraction (8) and sensing (16)
  have no radiomap kind: refused, or dropped with ``drop_unsupported=True``;
* ``vertices`` (D, R, T, K, 3) [m]: the interaction points;
* ``sources`` (T, 3) and ``targets`` (R, 3) (or per antenna): the device positions.

Transmitters are the BSs and receivers the UEs (``bs_side="tx"``, downlink); ``bs_side="rx"`` swaps them
(uplink traces: departure and arrival angles and the interaction order are swapped too). Device
rotations and the frequency come from ``devices`` (a radiomap ``Scene`` or dict; the angles of the file
are world-frame, so only the conversion to :class:`~radiomap.tracing.Paths` uses them).
"""
from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np

__all__ = ["SIONNA_KEYS", "sionna_arrays", "from_sionna_arrays", "from_sionna", "write_sionna_paths",
           "SionnaConversionError"]

log = logging.getLogger(__name__)

SIONNA_KEYS = ("a_real", "a_imag", "tau", "theta_t", "phi_t", "theta_r", "phi_r", "interactions", "vertices",
               "valid", "sources", "targets")
"""The arrays :func:`from_sionna_arrays` reads (``a_real``/``a_imag`` are the two parts of ``Paths.a``)."""

_SPECULAR, _DIFFUSE = 1, 2
_UNSUPPORTED = {4: "refraction", 8: "diffraction", 16: "sensing"}


class SionnaConversionError(ValueError):
    """Sionna RT arrays that cannot become a path file: names the array, what was expected and what was got."""


def _np(x) -> np.ndarray:
    """A Sionna / Dr.Jit / Mitsuba tensor (anything with ``.numpy()``) or array-like as numpy."""
    return np.asarray(x.numpy() if hasattr(x, "numpy") else x)


def sionna_arrays(paths) -> dict[str, np.ndarray]:
    """The arrays of a ``sionna.rt.Paths`` object that :func:`from_sionna_arrays` needs, as numpy.

    ``sources`` / ``targets`` come out as (N, 3) (Mitsuba's ``Point3f`` is (3, N)).
    """
    a_re, a_im = paths.a
    out = {"a_real": _np(a_re), "a_imag": _np(a_im)}
    for k in ("tau", "theta_t", "phi_t", "theta_r", "phi_r", "interactions", "vertices", "valid"):
        out[k] = _np(getattr(paths, k))
    for k in ("sources", "targets"):
        x = getattr(paths, k)
        v = _np(x)
        # Mitsuba's Point3f is (3, N) as numpy (also when N = 3); a plain array is taken as (N, 3)
        out[k] = v.T if hasattr(x, "numpy") and v.ndim == 2 and v.shape[0] == 3 else v
    out["synthetic_array"] = np.bool_(bool(getattr(paths, "synthetic_array", out["tau"].ndim == 3)))
    return out


def _fail(msg: str):
    raise SionnaConversionError(f"Sionna RT paths: {msg}")


def from_sionna_arrays(arrays: dict, devices=None, frequency_hz: float | None = None, bs_side: str = "tx",
                       rx_antenna: int = 0, tx_antenna: int = 0, drop_unsupported: bool = False):
    """Convert Sionna RT's path arrays (see the module docstring) into :class:`~radiomap.tracing.Paths`.

    Parameters
    ----------
    arrays : dict of str to ndarray
        :data:`SIONNA_KEYS` (from :func:`sionna_arrays`, or recorded).
    devices : Scene or dict, optional
        Device rotations (and positions, checked against Sionna's) and the frequency.
    frequency_hz : float, optional
        The carrier [Hz] (else from ``arrays["frequency_hz"]`` or ``devices``).
    bs_side : {"tx", "rx"}
        Which side of Sionna's links is the BS.
    rx_antenna, tx_antenna : int
        Antenna pair whose ``a`` is the gain (synthetic arrays).
    drop_unsupported : bool
        Drop paths with refraction, diffraction or sensing interactions instead of refusing them.

    Returns
    -------
    Paths
        Sorted by (bs, ue, delay); angles in the device frames of ``devices`` (identity without them).
    """
    from ..tracing.pathfile import columns_to_paths

    missing = [k for k in SIONNA_KEYS if k not in arrays]
    if missing:
        _fail(f"missing arrays {missing}; expected {list(SIONNA_KEYS)}")
    if bs_side not in ("tx", "rx"):
        _fail(f"bs_side must be 'tx' or 'rx'; got {bs_side!r}")
    tau = np.asarray(arrays["tau"], dtype=np.float64)
    valid = np.asarray(arrays["valid"]).astype(bool)
    a = np.asarray(arrays["a_real"], dtype=np.float64) + 1j * np.asarray(arrays["a_imag"], dtype=np.float64)
    if a.ndim != 5:
        _fail(f"a: expected shape (R, R_ant, T, T_ant, K); got {a.shape}")
    nr, nra, nt, nta, k = a.shape
    synthetic = tau.ndim == 3
    lead = (nr, nt, k) if synthetic else (nr, nra, nt, nta, k)
    for name in ("tau", "theta_t", "phi_t", "theta_r", "phi_r", "valid"):
        if np.shape(arrays[name]) != lead:
            _fail(f"{name}: expected shape {lead} ({'synthetic' if synthetic else 'per-antenna'} arrays, as tau); "
                  f"got {np.shape(arrays[name])}")
    inter = np.asarray(arrays["interactions"])
    verts = np.asarray(arrays["vertices"], dtype=np.float64)
    depth = inter.shape[0] if inter.ndim else -1
    if inter.shape != (depth, *lead) or verts.shape != (depth, *lead, 3):
        _fail(f"interactions / vertices: expected shapes (D, {', '.join(map(str, lead))}) and (D, ..., 3); got "
              f"{inter.shape} and {verts.shape}")
    if not (0 <= rx_antenna < nra and 0 <= tx_antenna < nta):
        _fail(f"antenna pair ({rx_antenna}, {tx_antenna}) outside the arrays' {nra} x {nta} antennas")
    src = np.asarray(arrays["sources"], dtype=np.float64).reshape(-1, 3)
    tgt = np.asarray(arrays["targets"], dtype=np.float64).reshape(-1, 3)
    if synthetic:
        gain = a[:, rx_antenna, :, tx_antenna, :]
        n_tx, n_rx = nt, nr
    else:  # every antenna is a device: flatten (R, R_ant) and (T, T_ant)
        gain = a
        n_tx, n_rx = nt * nta, nr * nra
        lead2 = (n_rx, n_tx, k)
        tau, valid, gain = (x.reshape(lead2) for x in (tau, valid, gain))
        arrays = {**arrays, **{n: np.asarray(arrays[n]).reshape(lead2) for n in ("theta_t", "phi_t", "theta_r", "phi_r")}}
        inter = inter.reshape(depth, *lead2)
        verts = verts.reshape(depth, *lead2, 3)
    if len(src) != n_tx or len(tgt) != n_rx:
        _fail(f"sources / targets: expected {n_tx} and {n_rx} positions; got {len(src)} and {len(tgt)}")
    r, t, kk = np.nonzero(valid)
    kinds_raw = inter[:, r, t, kk].T.astype(np.int64)  # (P, D)
    bad = ~np.isin(kinds_raw, (0, _SPECULAR, _DIFFUSE))
    if bad.any():
        rows = np.flatnonzero(bad.any(axis=1))
        names = sorted({_UNSUPPORTED.get(int(v), f"type {int(v)}") for v in kinds_raw[bad]})
        if not drop_unsupported:
            _fail(f"{len(rows)} paths have interactions radiomap has no kind for ({', '.join(names)}); pass "
                  "drop_unsupported=True to leave them out")
        log.warning("Sionna RT paths: %d paths with %s interactions dropped", len(rows), ", ".join(names))
        keep = ~bad.any(axis=1)
        r, t, kk, kinds_raw = r[keep], t[keep], kk[keep], kinds_raw[keep]
    kinds = np.select([kinds_raw == _SPECULAR, kinds_raw == _DIFFUSE], [0, 1], -1)
    pts = np.transpose(verts[:, r, t, kk], (1, 0, 2))  # (P, D, 3)
    pts[kinds < 0] = np.nan
    el = lambda name: np.pi / 2 - np.asarray(arrays[name], dtype=np.float64)[r, t, kk]  # noqa: E731
    az = lambda name: np.asarray(arrays[name], dtype=np.float64)[r, t, kk]  # noqa: E731
    dep, arr = (az("phi_t"), el("theta_t")), (az("phi_r"), el("theta_r"))
    bs, ue, bsp, uep = t, r, src, tgt
    if bs_side == "rx":  # uplink: the receiver is the BS; the path runs the other way
        bs, ue, bsp, uep = r, t, tgt, src
        dep, arr = arr, dep
        n = (kinds >= 0).sum(axis=1)
        idx = np.clip(n[:, None] - 1 - np.arange(kinds.shape[1])[None, :], 0, None)
        rev = np.arange(kinds.shape[1])[None, :] < n[:, None]
        kinds = np.where(rev, np.take_along_axis(kinds, idx, 1), -1)
        pts = np.where(rev[..., None], np.take_along_axis(pts, idx[..., None], 1), np.nan)
    f = frequency_hz if frequency_hz is not None else arrays.get("frequency_hz")
    if f is None and devices is not None:
        f = devices.get("frequency_hz") if isinstance(devices, dict) else getattr(devices, "frequency_hz", None)
    if f is None:
        _fail("the carrier frequency is unknown; expected frequency_hz (an argument, an array, or the devices' "
              "frequency_hz): radiomap's gain carries the carrier phase exp(-j 2 pi f tau), Sionna RT's a does not")
    f = float(np.asarray(f))
    g = gain[r, t, kk] * np.exp(-2j * np.pi * f * tau[r, t, kk])
    cols = {"bs": bs.astype(np.int64), "ue": ue.astype(np.int64), "delay_s": tau[r, t, kk],
            "gain_re": g.real, "gain_im": g.imag,
            "aod_az_rad": dep[0], "aod_el_rad": dep[1], "aoa_az_rad": arr[0], "aoa_el_rad": arr[1]}
    width = max(2, kinds.shape[1])
    for i in range(width):
        cols[f"kind_{i}"] = kinds[:, i] if i < kinds.shape[1] else np.full(len(r), -1, dtype=np.int64)
        for j, ax in enumerate("xyz"):
            cols[f"point_{i}_{ax}"] = pts[:, i, j] if i < kinds.shape[1] else np.full(len(r), np.nan)
    order = np.lexsort((cols["delay_s"], cols["ue"], cols["bs"]))
    cols = {name: np.ascontiguousarray(v[order]) for name, v in cols.items()}
    meta = {"bs_positions": bsp, "ue_positions": uep, "frequency_hz": np.float64(f)}
    if devices is not None:
        _check_devices(devices, bsp, uep)
    return columns_to_paths(cols, meta, where="Sionna RT paths", devices=devices)


def _check_devices(devices, bsp: np.ndarray, uep: np.ndarray) -> None:
    """Sionna's device positions against the scene's (float32 in Sionna: 1e-3 m relative tolerance)."""
    for side, mine in (("bs", bsp), ("ue", uep)):
        theirs = devices.get(f"{side}_positions") if isinstance(devices, dict) else getattr(devices, f"{side}_positions", None)
        if theirs is None:
            continue
        theirs = np.asarray(theirs, dtype=np.float64).reshape(-1, 3)
        if theirs.shape != mine.shape or np.abs(theirs - mine).max(initial=0.0) > 1e-3 * (1 + np.abs(mine).max(initial=0)):
            _fail(f"{side} positions of Sionna RT ({mine.shape[0]}) and of the devices ({theirs.shape[0]}) differ; "
                  f"expected the same devices in the same order")


def from_sionna(paths, devices=None, **kw):
    """Convert a ``sionna.rt.Paths`` object (see :func:`from_sionna_arrays` for the options)."""
    return from_sionna_arrays(sionna_arrays(paths), devices=devices, **kw)


def write_sionna_paths(paths, path: str | os.PathLike, devices=None, **kw) -> Path:
    """Write a ``sionna.rt.Paths`` object (or a dict of its arrays) as a path file (CSV or npz, atomically)."""
    from ..tracing.pathfile import write_path_file

    p = from_sionna_arrays(paths if isinstance(paths, dict) else sionna_arrays(paths), devices=devices, **kw)
    return write_path_file(p, path)
