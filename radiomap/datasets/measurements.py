"""Channel-parameter measurements for bistatic 2D radio SLAM: the user input format.

A *SLAM measurement set* holds, for each time step ``k`` (one UE position), the estimated
propagation paths between one BS and the UE and the BS pose:

========== ======= ============================================================================
field      shape   meaning
========== ======= ============================================================================
bs_pose    (K, 3)  BS state per step: x [m], y [m], heading [rad] in the world frame
step       (P,)    time-step index of every path, 0 <= step < K (paths of a step may be in any
                   order; steps without paths are allowed)
range_m    (P,)    ToA expressed as a range, c * ToA [m]; it contains the UE clock bias (so it
                   may be negative)
aod_rad    (P,)    azimuth angle of departure in the BS frame [rad], |aod| <= pi
aoa_rad    (P,)    azimuth angle of arrival in the UE frame [rad], |aoa| <= pi
power_db   (P,)    path power [dB] (only differences matter: it weights the snapshot cost)
========== ======= ============================================================================

Optional ground truth (for evaluation; the SLAM never reads it): ``ue_state`` (K, 4) UE x, y [m],
heading [rad] and clock bias [m]; ``is_los`` (P,) and ``is_single_bounce`` (P,) path labels;
``incidence_points`` (P, 2) true incidence points [m] (NaN where unknown).

Angle conventions (2D): ``AoD = atan2(p - p_BS) - heading_BS`` and ``AoA = atan2(p - p_UE) -
heading_UE``, azimuth counter-clockwise from the device's boresight, where ``p`` is the incidence
point of a single-bounce path (the other device for the LoS path).

Files
-----
npz (:func:`save_measurements`, :func:`load_measurements`): a radiomap npz archive with format tag
``"slam_measurements"`` holding the arrays above under the same names (``bs_pose`` may be (3,) for
a static BS; it is then repeated over the ``K = step.max() + 1`` steps, or ``n_steps`` when given).

CSV: one row per path, a header line naming at least the columns
``step,range_m,aod_rad,aoa_rad,power_db,bs_x,bs_y,bs_heading_rad``; rows of one step must repeat the
same BS pose. Lines starting with ``#`` are comments. Example::

    step,range_m,aod_rad,aoa_rad,power_db,bs_x,bs_y,bs_heading_rad
    0,13.062,1.2548,0.3906,-41.7,2.25,2.5,-1.5987
    0,17.454,-1.2493,0.3103,-45.6,2.25,2.5,-1.5987
"""
from __future__ import annotations

import csv
import io as _io
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..io import atomic_write_bytes, load_npz, save_npz

__all__ = ["SlamMeasurements", "load_measurements", "save_measurements", "validate_measurements",
           "MeasurementFormatError", "FORMAT_NAME", "CSV_COLUMNS"]

FORMAT_NAME = "slam_measurements"
CSV_COLUMNS = ("step", "range_m", "aod_rad", "aoa_rad", "power_db", "bs_x", "bs_y", "bs_heading_rad")
_ANGLE_TOL = 1e-9
MAX_STEPS = 1_000_000
"""Largest number of steps K a measurement set may declare (a step index past the data is refused before
any per-step array is allocated)."""
MAX_RANGE_M = 1e7
"""Largest |range_m| and BS coordinate magnitude [m] a measurement set may hold."""
MAX_POWER_DB = 1000.0
"""Largest |power_db| a measurement set may hold (the snapshot cost weights paths by 10^(power / 10))."""


class MeasurementFormatError(ValueError):
    """A SLAM measurement file or array set does not follow the documented format."""


@dataclass
class SlamMeasurements:
    """Per-step channel-parameter estimates of one BS-UE link (see the module docstring).

    Attributes
    ----------
    bs_pose : (K, 3) float64
        BS x, y [m] and heading [rad] (world frame) for each step.
    step : (P,) int64
        Step index of each path.
    range_m, aod_rad, aoa_rad, power_db : (P,) float64
        ToA as range [m] (includes the clock bias), AoD in the BS frame [rad], AoA in the UE frame
        [rad], power [dB].
    ue_state : (K, 4) float64 or None
        Ground truth UE x, y [m], heading [rad], clock bias [m] (evaluation only).
    is_los, is_single_bounce : (P,) bool or None
        Ground-truth path labels.
    incidence_points : (P, 2) float64 or None
        Ground-truth incidence points [m] of single-bounce paths (NaN elsewhere).
    """

    bs_pose: np.ndarray
    step: np.ndarray
    range_m: np.ndarray
    aod_rad: np.ndarray
    aoa_rad: np.ndarray
    power_db: np.ndarray
    ue_state: np.ndarray | None = None
    is_los: np.ndarray | None = None
    is_single_bounce: np.ndarray | None = None
    incidence_points: np.ndarray | None = None

    def __post_init__(self) -> None:
        validate_measurements(self)

    @property
    def n_steps(self) -> int:
        """Number of time steps K."""
        return int(self.bs_pose.shape[0])

    @property
    def n_paths(self) -> int:
        """Total number of paths P."""
        return int(self.step.shape[0])

    def indices(self, k: int) -> np.ndarray:
        """(N_k,) int64 indices into the flat path arrays of the paths of step ``k`` (file order)."""
        if not 0 <= k < self.n_steps:
            raise ValueError(f"step must be in [0, {self.n_steps}); got {k}")
        return np.flatnonzero(self.step == k)

    def step_paths(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Paths of step ``k``.

        Returns
        -------
        z : (N_k, 3) float64
            Rows ``(range_m, aod_rad, aoa_rad)``.
        power_db : (N_k,) float64
        """
        i = self.indices(k)
        return np.stack([self.range_m[i], self.aod_rad[i], self.aoa_rad[i]], axis=1), self.power_db[i]

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The fields as a name -> array mapping (optional fields left out when None)."""
        out = {k: getattr(self, k) for k in ("bs_pose", "step", "range_m", "aod_rad", "aoa_rad", "power_db")}
        for k in ("ue_state", "is_los", "is_single_bounce", "incidence_points"):
            if getattr(self, k) is not None:
                out[k] = getattr(self, k)
        return out


def _fail(msg: str) -> None:
    raise MeasurementFormatError(msg)


def validate_measurements(m: SlamMeasurements) -> SlamMeasurements:
    """Coerce dtypes and check shapes, ranges and consistency in place.

    Raises
    ------
    MeasurementFormatError
        Naming the offending field and what was got: missing BS pose, wrong lengths, angles outside
        [-pi, pi], non-finite values, step indices out of range.
    """
    if m.bs_pose is None:
        _fail("bs_pose is missing: the BS pose (x, y, heading) of every step is required; got None")
    bs = np.asarray(m.bs_pose, dtype=np.float64)
    step = np.asarray(m.step)
    if step.ndim != 1:
        _fail(f"step must be (P,); got shape {step.shape}")
    if step.size and not np.issubdtype(step.dtype, np.integer):
        if not np.all(np.isfinite(step.astype(float))) or np.any(step.astype(float) % 1 != 0):
            _fail(f"step must hold integer indices; got {step[:5]}")
    if step.size and (step.astype(float).max() >= MAX_STEPS or step.astype(float).min() < 0):
        _fail(f"step indices must be in [0, {MAX_STEPS}); got [{step.min()}, {step.max()}]")
    step = step.astype(np.int64)
    if bs.ndim == 1:
        if bs.shape != (3,):
            _fail(f"bs_pose must be (K, 3) or (3,); got {bs.shape}")
        k = int(step.max()) + 1 if step.size else 1
        if k > 2 * step.size + 1000:
            _fail(f"a static bs_pose (3,) with step indices up to {k - 1} over only {step.size} paths: give bs_pose "
                  "(K, 3) or n_steps when most steps have no paths")
        bs = np.tile(bs, (k, 1))
    if bs.ndim != 2 or bs.shape[1] != 3 or bs.shape[0] == 0:
        _fail(f"bs_pose must be (K, 3) with K >= 1; got {bs.shape}")
    if not np.all(np.isfinite(bs)):
        _fail(f"bs_pose must be finite (missing BS pose?); got NaN/inf in steps "
              f"{np.flatnonzero(~np.all(np.isfinite(bs), axis=1))[:10].tolist()}")
    p = step.shape[0]
    arrs = {}
    for name in ("range_m", "aod_rad", "aoa_rad", "power_db"):
        a = np.asarray(getattr(m, name), dtype=np.float64)
        if a.shape != (p,):
            _fail(f"{name} must have one value per path, shape ({p},) like step; got {a.shape}")
        if not np.all(np.isfinite(a)):
            _fail(f"{name} must be finite; got NaN/inf at paths {np.flatnonzero(~np.isfinite(a))[:10].tolist()}")
        arrs[name] = a
    for name, lim in (("range_m", MAX_RANGE_M), ("power_db", MAX_POWER_DB)):
        if arrs[name].size and np.abs(arrs[name]).max() > lim:
            _fail(f"{name} must have magnitude <= {lim:g}; got {np.abs(arrs[name]).max():.6g}")
    if np.abs(bs[:, :2]).max() > MAX_RANGE_M or np.abs(bs[:, 2]).max() > 100.0:
        _fail(f"bs_pose must hold |x|, |y| <= {MAX_RANGE_M:g} m and |heading| <= 100 rad; got "
              f"{np.abs(bs).max(axis=0).tolist()}")
    for name in ("aod_rad", "aoa_rad"):
        bad = np.abs(arrs[name]) > np.pi + _ANGLE_TOL
        if np.any(bad):
            _fail(f"{name} must be in [-pi, pi] radians (degrees given?); got {arrs[name][bad][:5].tolist()} "
                  f"at paths {np.flatnonzero(bad)[:5].tolist()}")
    if p and (step.min() < 0 or step.max() >= bs.shape[0]):
        _fail(f"step indices must be in [0, {bs.shape[0]}) (one BS pose per step); got range "
              f"[{step.min()}, {step.max()}]")
    m.bs_pose, m.step = bs, step
    for name, a in arrs.items():
        setattr(m, name, a)
    if m.ue_state is not None:
        ue = np.asarray(m.ue_state, dtype=np.float64)
        if ue.shape != (bs.shape[0], 4):
            _fail(f"ue_state must be (K, 4) = ({bs.shape[0]}, 4) (x, y, heading, clock_m); got {ue.shape}")
        if not np.all(np.isfinite(ue)) or np.abs(ue).max(initial=0) > MAX_RANGE_M:
            _fail(f"ue_state must be finite with magnitudes <= {MAX_RANGE_M:g}")
        m.ue_state = ue
    for name in ("is_los", "is_single_bounce"):
        a = getattr(m, name)
        if a is not None:
            a = np.asarray(a).astype(bool)
            if a.shape != (p,):
                _fail(f"{name} must be ({p},); got {a.shape}")
            setattr(m, name, a)
    if m.incidence_points is not None:
        ip = np.asarray(m.incidence_points, dtype=np.float64)
        if ip.shape != (p, 2):
            _fail(f"incidence_points must be ({p}, 2); got {ip.shape}")
        if np.any(np.isinf(ip)):
            _fail("incidence_points must be finite or NaN (unknown); got inf")
        m.incidence_points = ip
    return m


def save_measurements(path: str | os.PathLike, m: SlamMeasurements) -> Path:
    """Write ``m`` atomically as npz (``.npz``) or CSV (any other suffix; ground truth is left out)."""
    path = Path(path)
    if path.suffix.lower() == ".npz":
        return save_npz(path, FORMAT_NAME, m.to_arrays())
    buf = _io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    for i in range(m.n_paths):
        k = m.step[i]
        w.writerow([int(k)] + [repr(float(v)) for v in (m.range_m[i], m.aod_rad[i], m.aoa_rad[i], m.power_db[i],
                                                         *m.bs_pose[k])])
    return atomic_write_bytes(path, buf.getvalue().encode())


def _load_csv(path: Path, n_steps: int | None) -> SlamMeasurements:
    try:
        text = path.read_text()
    except (UnicodeDecodeError, OSError) as e:
        raise MeasurementFormatError(f"{path}: not a readable text CSV file: {' '.join(str(e).split())}") from None
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        _fail(f"{path}: empty CSV file; expected a header {','.join(CSV_COLUMNS)}")
    rows = list(csv.reader(lines))
    header = [h.strip() for h in rows[0]]
    missing = [c for c in CSV_COLUMNS if c not in header]
    if missing:
        what = "missing BS pose columns" if any(c.startswith("bs_") for c in missing) else "missing columns"
        _fail(f"{path}: {what} {missing}; header must name {list(CSV_COLUMNS)}; got {header}")
    col = {c: header.index(c) for c in CSV_COLUMNS}
    data = np.empty((len(rows) - 1, len(CSV_COLUMNS)))
    for r, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            _fail(f"{path}: line {r}: expected {len(header)} fields; got {len(row)}: {row}")
        for j, c in enumerate(CSV_COLUMNS):
            try:
                data[r - 2, j] = float(row[col[c]])
            except (ValueError, IndexError):
                _fail(f"{path}: line {r}: column {c!r} is not a number; got {row[col[c]]!r}")
    step = data[:, 0]
    if np.any(step % 1 != 0) or np.any(step < 0):
        _fail(f"{path}: step must be non-negative integers; got {step[(step % 1 != 0) | (step < 0)][:5].tolist()}")
    if step.size and step.max() >= len(step) + (n_steps or 0):
        _fail(f"{path}: step index {int(step.max())} exceeds the {len(step)} rows: in CSV every step needs rows "
              "holding its BS pose")
    step = step.astype(np.int64)
    k = max(int(step.max()) + 1 if step.size else 0, n_steps or 0)
    if k == 0:
        _fail(f"{path}: no paths and no n_steps given: cannot tell the BS pose")
    bs = np.full((k, 3), np.nan)
    for kk in np.unique(step):
        poses = data[step == kk, 5:8]
        if np.ptp(poses, axis=0).max() > 1e-9:
            _fail(f"{path}: step {kk}: rows disagree on the BS pose; got {np.unique(poses, axis=0).tolist()}")
        bs[kk] = poses[0]
    if np.any(np.isnan(bs)):
        _fail(f"{path}: missing BS pose for steps {np.flatnonzero(np.isnan(bs[:, 0]))[:10].tolist()} "
              f"(a step without paths has no BS pose in CSV; use npz)")
    return SlamMeasurements(bs, step, data[:, 1], data[:, 2], data[:, 3], data[:, 4])


def load_measurements(path: str | os.PathLike, n_steps: int | None = None) -> SlamMeasurements:
    """Read a SLAM measurement file (npz or CSV, chosen by suffix; see the module docstring).

    Parameters
    ----------
    path : path-like
        ``.npz`` (format ``slam_measurements``) or ``.csv``.
    n_steps : int, optional
        Number of steps K when the file has a static (3,) BS pose or trailing steps without paths.

    Raises
    ------
    MeasurementFormatError
        For a missing, malformed or inconsistent file.
    """
    path = Path(path)
    if not path.exists():
        _fail(f"{path}: measurement file not found")
    if path.is_dir():
        _fail(f"{path}: is a folder; expected a .csv or .npz measurement file")
    if n_steps is not None and not (isinstance(n_steps, int) and 0 < n_steps <= MAX_STEPS):
        _fail(f"{path}: n_steps must be an integer in [1, {MAX_STEPS}]; got {n_steps!r}")
    try:
        return _load(path, n_steps)
    except MeasurementFormatError as e:
        if str(path) in str(e):
            raise
        raise MeasurementFormatError(f"{path}: {e}") from None


def _load(path: Path, n_steps: int | None) -> SlamMeasurements:
    if path.suffix.lower() == ".npz":
        try:
            d = load_npz(path, FORMAT_NAME)
        except MeasurementFormatError:
            raise
        except ValueError as e:
            raise MeasurementFormatError(str(e)) from None
        missing = [k for k in ("step", "range_m", "aod_rad", "aoa_rad", "power_db") if k not in d]
        if "bs_pose" not in d:
            _fail(f"{path}: missing BS pose: field 'bs_pose' (K, 3) is required; got fields {sorted(d)}")
        if missing:
            _fail(f"{path}: missing fields {missing}; got fields {sorted(d)}")
        bad = [k for k, v in d.items() if v.dtype.kind not in "biuf"]
        if bad:
            _fail(f"{path}: fields {bad} must be numeric arrays; got dtypes {[str(d[k].dtype) for k in bad]}")
        bs = np.asarray(d["bs_pose"], dtype=np.float64)
        if bs.ndim == 1 and n_steps is not None:
            bs = np.tile(bs, (n_steps, 1))
        return SlamMeasurements(bs, d["step"], d["range_m"], d["aod_rad"], d["aoa_rad"], d["power_db"],
                                ue_state=d.get("ue_state"), is_los=d.get("is_los"),
                                is_single_bounce=d.get("is_single_bounce"),
                                incidence_points=d.get("incidence_points"))
    if path.suffix.lower() in (".csv", ".txt"):
        return _load_csv(path, n_steps)
    _fail(f"{path}: unknown measurement file type; expected .npz or .csv; got {path.suffix!r}")
    raise AssertionError  # unreachable
