"""The Kampusareena 60 GHz radio SLAM measurements (Tampere University), shipped with radiomap.

One BS, 45 UE positions, 60 GHz, 400 MHz bandwidth, 5G NR downlink positioning reference signals;
channel parameters estimated per position (ToA as range, AoD, AoA, power). Source: the public
repository ``okaltiok/Robust-snapshot-radio-SLAM`` (``measurements/Kampusareena_slam_measurements_svd_p999.mat``
and ``measurements/kampusarena_depleted_background_medium.png``) by Ossi Kaltiokallio, Tampere
University, free to use, modify and distribute crediting the original author. Cite: O. Kaltiokallio et
al., "Robust snapshot radio SLAM", IEEE Trans. Veh. Technol. (arXiv 2404.10291), and for the
filtering: O. Kaltiokallio et al., "Integrated snapshot and filtering-based bistatic radio SLAM in mmWave
networks", IEEE SPAWC 2024.

Preprocessing applied by :func:`load_kampusareena`, as in the original evaluation
(``simulation_setup.m`` of the repository):

* **Clock bias.** The file holds ranges without clock bias. A random-walk UE clock bias [m] is added
  to every ToA range: it starts at ``clock_start_m`` = 10 m and takes a standard-normal step
  (``clock_step_var_m2`` = 1 m^2 variance) before each position except the last, exactly as the
  original loop (``bias = bias + randn`` for ``k < T``; so position 0 already carries one step and the
  last two positions share a value). The original used MATLAB's unseeded ``randn``; here the steps
  come from ``numpy.random.default_rng(seed)`` (default seed 0), so the bias differs from any one
  MATLAB run, but is the same for the same seed. Snapshot SLAM is invariant to the bias (it is
  estimated jointly); the filters' clock errors depend on it a little.
* **BS heading calibration.** ``bs_heading_offset_rad`` = -1.6 deg is added to the BS heading.
* Angles are wrapped to [-pi, pi).

Frames: 2D floor-plan world frame, metres and radians; AoD in the BS frame, AoA in the UE frame,
both azimuths counter-clockwise from the device's boresight.
"""
from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

import numpy as np

from .measurements import MeasurementFormatError, SlamMeasurements

__all__ = ["load_kampusareena", "kampusareena_path", "kampusareena_floorplan_path", "load_kampusareena_floorplan",
           "KAMPUSAREENA_BS_HEADING_OFFSET_RAD"]

KAMPUSAREENA_BS_HEADING_OFFSET_RAD = -1.6 * np.pi / 180.0


def kampusareena_path() -> Path:
    """Path of the shipped MATLAB file ``radiomap/data/kampusareena.mat``."""
    return Path(str(resources.files("radiomap") / "data" / "kampusareena.mat"))


def kampusareena_floorplan_path() -> Path:
    """Path of the shipped floor-plan picture ``radiomap/data/kampusareena_floorplan.png``."""
    return Path(str(resources.files("radiomap") / "data" / "kampusareena_floorplan.png"))


def load_kampusareena_floorplan() -> tuple[np.ndarray, tuple[float, float, float, float]]:
    """The floor-plan picture and its placement in world coordinates, as the original plots it.

    The original (``result_summary.m``) takes pixel sizes ``18 / Nx`` and ``16 / Ny`` m, crops rows
    and columns 20..N-20 (1-based) and draws the crop with ``imagesc`` between pixel centres
    ``x = 18 / Nx - 7 .. 11`` and ``y = 4 (top row) .. 16 / Ny - 12 (bottom row)``.

    Returns
    -------
    image : (H, W, 3 or 4) float32
        The cropped picture (values in [0, 1]).
    extent : (left, right, bottom, top) tuple of float
        Pixel-edge extent [m] for ``matplotlib.pyplot.imshow(image, extent=extent, origin="upper")``.
    """
    import matplotlib.image as mpimg

    img = mpimg.imread(str(kampusareena_floorplan_path()))
    ny, nx = img.shape[:2]
    crop = img[19:ny - 20, 19:nx - 20]
    h, w = crop.shape[:2]
    x0, x1 = 18.0 / nx - 7.0, 11.0
    y_top, y_bot = 4.0, 16.0 / ny - 12.0
    dx = (x1 - x0) / (w - 1)
    dy = (y_top - y_bot) / (h - 1)
    return crop, (x0 - dx / 2, x1 + dx / 2, y_bot - dy / 2, y_top + dy / 2)


def _cells(a, n: int, name: str) -> list[np.ndarray]:
    a = np.asarray(a, dtype=object) if not isinstance(a, np.ndarray) else a
    if a.dtype != object or a.shape != (n,):
        raise MeasurementFormatError(f"kampusareena: field {name!r} must be {n} cells; got {a.dtype} {a.shape}")
    return [np.atleast_1d(np.asarray(c, dtype=np.float64)) for c in a]


def load_kampusareena(path: str | os.PathLike | None = None, seed: int | np.random.Generator | None = 0,
                      clock_bias: bool = True, clock_start_m: float = 10.0, clock_step_var_m2: float = 1.0,
                      bs_heading_offset_rad: float = KAMPUSAREENA_BS_HEADING_OFFSET_RAD) -> SlamMeasurements:
    """Load the Kampusareena measurements with the original evaluation's preprocessing.

    Parameters
    ----------
    path : path-like, optional
        The MATLAB file; default the copy shipped in ``radiomap/data``.
    seed : int or numpy.random.Generator, optional
        Seed of the clock-bias random walk (default 0: the same bias every call).
    clock_bias : bool
        Add the random-walk clock bias to the ranges (True, as the original); False leaves the
        ranges as in the file and the true clock bias at 0.
    clock_start_m, clock_step_var_m2 : float
        Start value [m] and per-step variance [m^2] of the random walk (10 m and 1 m^2 as the original).
    bs_heading_offset_rad : float
        Calibration offset added to the BS heading [rad] (-1.6 deg as the original).

    Returns
    -------
    SlamMeasurements
        45 steps; ``ue_state`` (45, 4) holds the true UE x, y [m], heading [rad] and clock bias [m];
        ``is_los``, ``is_single_bounce`` and ``incidence_points`` (true incidence points [m]) hold the
        file's labels. Paths keep the file's order within each step.
    """
    import scipy.io as sio

    path = Path(path) if path is not None else kampusareena_path()
    if not path.exists():
        raise MeasurementFormatError(f"{path}: Kampusareena file not found")
    try:
        sim = sio.loadmat(str(path), squeeze_me=True, struct_as_record=False)["sim"]
    except Exception as e:  # scipy raises several kinds for foreign files
        raise MeasurementFormatError(f"{path}: not a readable Kampusareena MATLAB file: {e}") from None
    tx = np.asarray(sim.tx, dtype=np.float64)
    rx = np.asarray(sim.rx, dtype=np.float64)
    if tx.ndim != 2 or tx.shape[0] != 3 or rx.shape != tx.shape:
        raise MeasurementFormatError(f"{path}: tx and rx must be (3, K); got {tx.shape} and {rx.shape}")
    k_steps = tx.shape[1]
    ys = _cells(sim.y, k_steps, "y")
    pw = _cells(sim.power, k_steps, "power")
    lab = _cells(sim.inlier, k_steps, "inlier")
    mus = _cells(sim.MU, k_steps, "MU")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    clock = np.zeros(k_steps)
    if clock_bias:
        bias = float(clock_start_m)
        steps = rng.standard_normal(k_steps - 1) * np.sqrt(clock_step_var_m2)
        for k in range(k_steps):
            if k < k_steps - 1:
                bias += steps[k]
            clock[k] = bias
    step, rng_m, aod, aoa, pdb, los, sb, ip = [], [], [], [], [], [], [], []
    for k in range(k_steps):
        y = ys[k].reshape(3, -1)
        n = y.shape[1]
        step.append(np.full(n, k))
        rng_m.append(y[0] + clock[k])
        aod.append(y[1])
        aoa.append(y[2])
        pdb.append(pw[k].reshape(n))
        lb = lab[k].reshape(2, n)
        los.append(lb[0] == 1)
        sb.append(lb[1] == 1)
        ip.append(mus[k].reshape(2, n).T)
    wrap = lambda a: np.mod(a + np.pi, 2 * np.pi) - np.pi  # noqa: E731
    bs = tx.T.copy()
    bs[:, 2] = wrap(bs[:, 2] + bs_heading_offset_rad)
    ue = np.column_stack([rx.T, clock])
    return SlamMeasurements(bs, np.concatenate(step), np.concatenate(rng_m), wrap(np.concatenate(aod)),
                            wrap(np.concatenate(aoa)), np.concatenate(pdb), ue_state=ue,
                            is_los=np.concatenate(los), is_single_bounce=np.concatenate(sb),
                            incidence_points=np.concatenate(ip))
