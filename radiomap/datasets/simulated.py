"""Bistatic SLAM measurements simulated from traced paths, with known landmarks.

:func:`simulate_measurements` turns the paths of one BS to the positions of one UE trajectory (from the
exact image-method tracer, :func:`radiomap.trace`) into
:class:`~radiomap.datasets.measurements.SlamMeasurements`: Gaussian channel-parameter errors
(``range_std_m``, ``angle_std_deg``), a random-walk clock bias as in the Kampusareena evaluation, and
Poisson false paths (``clutter_rate`` per step). The truth travels with them: the UE states, the LoS and
single-bounce labels, and the reflection point of every single-bounce path (the true landmark). The 2D
model holds exactly when every path is horizontal (BS and UE at one height, vertical walls, no floor
or ceiling), as in the indoor hall of ``radiomap reproduce snapshot-filter --simulated``.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..constants import SPEED_OF_LIGHT
from .measurements import SlamMeasurements

if TYPE_CHECKING:
    from ..tracing.paths import Paths

__all__ = ["simulate_measurements"]


def simulate_measurements(paths: Paths, rng: np.random.Generator, range_std_m: float = 0.05, angle_std_deg: float = 0.5,
                          clutter_rate: float = 0.3, clock_start_m: float = 10.0, clock_step_var_m2: float = 1.0
                          ) -> SlamMeasurements:
    """Channel-parameter estimates from traced paths (one BS, one trajectory).

    Parameters
    ----------
    paths : Paths
        Traced paths of BS 0 to each UE position of the trajectory (``order`` 0 LoS, 1 single bounce,
        2 double bounce).
    rng : numpy.random.Generator
        Source of the errors, the clock walk and the false paths (drawn in a fixed order).
    range_std_m, angle_std_deg : float
        Standard deviations of the Gaussian range [m] and AoD / AoA [deg] errors.
    clutter_rate : float
        Mean number of false paths per step (Poisson): range 1-15 m beyond the LoS distance, uniform
        angles, power within 5 dB of the weakest true path.
    clock_start_m, clock_step_var_m2 : float
        Starting value of the clock-bias random walk (as a range) [m] and the variance of its steps [m^2].

    Returns
    -------
    SlamMeasurements
        With ``ue_state`` (K, 4) the truth (x, y, heading, clock) and ``is_los`` / ``is_single_bounce`` /
        ``incidence_points`` the path labels (order 0, order 1 and its reflection point); false paths
        have neither label.
    """
    ue_pos, ue_rot = paths.ue_positions, paths.ue_rotations
    k_n = len(ue_pos)
    heading = np.arctan2(ue_rot[:, 1, 0], ue_rot[:, 0, 0])
    bs_rot = paths.bs_rotations[0]
    bs_pose = np.tile([paths.bs_positions[0, 0], paths.bs_positions[0, 1], np.arctan2(bs_rot[1, 0], bs_rot[0, 0])],
                      (k_n, 1))
    clock = clock_start_m + np.r_[np.cumsum(rng.standard_normal(k_n - 1) * np.sqrt(clock_step_var_m2)), 0.0]
    clock[-1] = clock[-2] if k_n > 1 else clock_start_m
    sel = (paths.bs == 0) & (paths.order >= 0)
    step = paths.ue[sel]
    n = int(sel.sum())
    rng_m = paths.delay_s[sel] * SPEED_OF_LIGHT + clock[step] + rng.normal(0, range_std_m, n)
    sd = np.deg2rad(angle_std_deg)
    aod = paths.aod[sel, 0] + rng.normal(0, sd, n)
    aoa = paths.aoa[sel, 0] + rng.normal(0, sd, n)
    power = 20 * np.log10(np.maximum(np.abs(paths.gain[sel]), 1e-30))
    order = paths.order[sel]
    ip = np.where((order == 1)[:, None], paths.points[sel, 0, :2], np.nan)
    # false paths: Poisson per step, range beyond the LoS distance, uniform angles, weak
    n_c = rng.poisson(clutter_rate, k_n)
    c_step = np.repeat(np.arange(k_n), n_c)
    nc = int(n_c.sum())
    d_los = np.linalg.norm(ue_pos[c_step, :2] - bs_pose[c_step, :2], axis=1)
    c_rng = d_los + rng.uniform(1.0, 15.0, nc) + clock[c_step]
    c_pow = (power.min() if n else -100.0) + rng.uniform(-5.0, 5.0, nc)
    wrap = lambda a: np.mod(a + np.pi, 2 * np.pi) - np.pi  # noqa: E731
    allstep = np.r_[step, c_step]
    order_k = np.argsort(allstep, kind="stable")
    return SlamMeasurements(
        bs_pose, allstep[order_k], np.r_[rng_m, c_rng][order_k],
        wrap(np.r_[aod, rng.uniform(-np.pi, np.pi, nc)])[order_k], wrap(np.r_[aoa, rng.uniform(-np.pi, np.pi, nc)])[order_k],
        np.r_[power, c_pow][order_k],
        ue_state=np.column_stack([ue_pos[:, :2], heading, clock]),
        is_los=np.r_[order == 0, np.zeros(nc, bool)][order_k],
        is_single_bounce=np.r_[order == 1, np.zeros(nc, bool)][order_k],
        incidence_points=np.vstack([ip, np.full((nc, 2), np.nan)])[order_k])
