"""Incidence points (IPs) of NLoS paths treated as single bounces (the pilot-based paper's eq. 9).

For a path measured at a BS with delay ``tau`` (total length ``L = c tau``) and arrival direction
``u`` (unit, world frame, pointing from the BS towards where the wave comes from), the IP lies on
the ellipsoid with foci BS ``b`` and UE ``p`` (``|x - b| + |x - p| = L``) and on the half-line
``x = b + s u``, ``s >= 0``. Substituting gives a linear equation in ``s`` with the closed form

    s = (L^2 - |b - p|^2) / (2 (L + (b - p) . u))

which is valid (a unique point on the half-line) exactly when ``L > |b - p|``; then the
denominator is positive and ``0 < s <= L``. Paths whose length does not exceed the direct
distance (e.g. the LoS path itself or noise) have no intersection and are dropped and counted.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from ..geometry import angles_to_directions
from ..constants import SPEED_OF_LIGHT

__all__ = ["IncidenceResult", "incidence_points", "directions_from_bs_angles", "incidence_cloud"]

log = logging.getLogger(__name__)



@dataclass
class IncidenceResult:
    """IPs of P paths.

    Attributes
    ----------
    points : (P, 3) float64
        IPs [m], world frame; NaN for dropped paths.
    valid : (P,) bool
        Whether the path gave an IP.
    range_m : (P,) float64
        Distance BS -> IP ``s`` [m] (NaN when dropped).
    n_dropped : int
        Paths without a valid intersection.
    """

    points: np.ndarray
    valid: np.ndarray
    range_m: np.ndarray
    n_dropped: int

    def __len__(self) -> int:
        return int(len(self.points))


def directions_from_bs_angles(azimuth: np.ndarray, elevation: np.ndarray, bs_rotation: np.ndarray) -> np.ndarray:
    """World-frame unit directions of angles measured in BS local frames (eq. 10).

    Parameters
    ----------
    azimuth, elevation : (P,) float
        Angles [rad] in the BS local frame (boresight +x).
    bs_rotation : (3, 3) or (P, 3, 3) float
        ``R_world_bs`` of the BS of each path.

    Returns
    -------
    (P, 3) float64
        ``R_world_bs @ (cos el cos az, cos el sin az, sin el)``.
    """
    loc = angles_to_directions(np.asarray(azimuth, float).reshape(-1), np.asarray(elevation, float).reshape(-1))
    r = np.asarray(bs_rotation, dtype=np.float64)
    if r.shape == (3, 3):
        return loc @ r.T
    if r.ndim != 3 or r.shape[1:] != (3, 3) or len(r) != len(loc):
        raise ValueError(f"bs_rotation must be (3, 3) or ({len(loc)}, 3, 3); got {r.shape}")
    return np.einsum("nij,nj->ni", r, loc)


def incidence_points(bs_position: np.ndarray, ue_position: np.ndarray, direction: np.ndarray,
                     delay_s: np.ndarray | None = None, length_m: np.ndarray | None = None,
                     min_excess_m: float = 1e-6) -> IncidenceResult:
    """Closed-form intersection of the delay ellipsoid and the BS arrival half-line, vectorised.

    Parameters
    ----------
    bs_position : (3,) or (P, 3) float
        BS positions [m] (one focus).
    ue_position : (3,) or (P, 3) float
        UE positions [m] (other focus), typically the LoS estimate of the path's link.
    direction : (P, 3) float
        Arrival directions at the BS in the world frame (need not be unit length).
    delay_s : (P,) float, optional
        Path delays [s]; the length is ``c * delay_s``.
    length_m : (P,) float, optional
        Path lengths [m] (instead of ``delay_s``).
    min_excess_m : float
        A path must be longer than the BS-UE distance by more than this [m] to give an IP.

    Returns
    -------
    IncidenceResult
    """
    u = np.asarray(direction, dtype=np.float64)
    if u.ndim != 2 or u.shape[1] != 3:
        raise ValueError(f"direction must be (P, 3); got {u.shape}")
    n = len(u)
    if (delay_s is None) == (length_m is None):
        raise ValueError("give exactly one of delay_s and length_m; got "
                         f"{'both' if delay_s is not None else 'neither'}")
    length = (np.asarray(delay_s, dtype=np.float64) * SPEED_OF_LIGHT if delay_s is not None
              else np.asarray(length_m, dtype=np.float64)).reshape(-1)
    if length.shape != (n,):
        raise ValueError(f"delay_s / length_m must be ({n},); got {length.shape}")

    def rows(a, name):
        a = np.asarray(a, dtype=np.float64)
        if a.shape == (3,):
            return np.broadcast_to(a, (n, 3))
        if a.shape != (n, 3):
            raise ValueError(f"{name} must be (3,) or ({n}, 3); got {a.shape}")
        return a

    b, p = rows(bs_position, "bs_position"), rows(ue_position, "ue_position")
    with np.errstate(invalid="ignore", divide="ignore"):
        un = u / np.linalg.norm(u, axis=1, keepdims=True)
        w = b - p
        dd = np.einsum("ij,ij->i", w, w)
        denom = 2.0 * (length + np.einsum("ij,ij->i", w, un))
        s = (length ** 2 - dd) / denom
        valid = (np.isfinite(s) & np.all(np.isfinite(b), 1) & np.all(np.isfinite(p), 1) & np.all(np.isfinite(un), 1)
                 & (length - np.sqrt(dd) > min_excess_m) & (denom > 0) & (s > 0))
    s = np.where(valid, s, np.nan)
    pts = b + s[:, None] * np.where(valid[:, None], un, np.nan)
    dropped = int(n - valid.sum())
    if dropped:
        log.debug("incidence_points: %d of %d paths have no valid intersection", dropped, n)
    return IncidenceResult(pts, valid, s, dropped)


def incidence_cloud(paths, ue_positions: np.ndarray | None = None, kinds: np.ndarray | None = None):
    """The radio point cloud of a set of paths: the IP of every non-LoS path with its link's UE position.

    Parameters
    ----------
    paths : Paths-like
        Anything with the per-path arrays ``bs``, ``ue`` (P,) int, ``delay_s`` (P,) [s], ``aod`` (P, 2)
        [rad] in the BS frame, ``order`` (P,), ``power_db`` (P,) and the device tables ``bs_positions``
        (B, 3), ``bs_rotations`` (B, 3, 3), ``ue_positions`` (U, 3), ``ue_times_s`` (U,) [s]: a
        :class:`radiomap.tracing.Paths`, e.g. read from a path file of another tracer.
    ue_positions : (U, 3) float, optional
        UE positions to intersect with (e.g. estimated ones) instead of ``paths.ue_positions`` [m].
    kinds : (P, M) int, optional
        Interaction kinds (-1 none, 0 specular, 1 diffuse, 2 point scatterer); default ``paths.kinds``,
        or from ``order`` (-1: one scatterer, n: n specular reflections) when it has none.

    Returns
    -------
    RadioCloud
        One point per path with a valid IP (LoS paths (order 0) and paths no longer than the direct
        distance give none), with the attributes ``bs``, ``ue``, ``t`` (when the UE times are known),
        ``delay_s``, ``power_db``, ``bs_position``, ``ue_position``, ``order``, ``kind`` (of the first
        interaction) and ``n_interactions``.
    """
    from .cloud import RadioCloud

    bs, ue = np.asarray(paths.bs, dtype=np.int64), np.asarray(paths.ue, dtype=np.int64)
    order = np.asarray(paths.order, dtype=np.int64)
    uep = np.asarray(paths.ue_positions if ue_positions is None else ue_positions, dtype=np.float64).reshape(-1, 3)
    if len(ue) and ue.max() >= len(uep):
        raise ValueError(f"ue_positions must hold every UE index of the paths (up to {ue.max()}); got {len(uep)} rows")
    if kinds is None:
        kinds = getattr(paths, "kinds", None)
    if kinds is None:
        kinds = np.where(order[:, None] == -1, np.array([[2, -1]]),
                         np.where(np.arange(2)[None, :] < order[:, None], 0, -1))
    kinds = np.asarray(kinds, dtype=np.int64)
    if kinds.shape[0] != len(order) or kinds.ndim != 2:
        raise ValueError(f"kinds must be ({len(order)}, M); got {kinds.shape}")
    n_int = np.where(order == -1, 1, np.maximum(order, (kinds >= 0).sum(axis=1)))
    k = np.flatnonzero(order != 0)
    rot = np.asarray(paths.bs_rotations, dtype=np.float64)[bs[k]]
    aod = np.asarray(paths.aod, dtype=np.float64)[k]
    bsp = np.asarray(paths.bs_positions, dtype=np.float64)[bs[k]]
    ips = incidence_points(bsp, uep[ue[k]], directions_from_bs_angles(aod[:, 0], aod[:, 1], rot),
                           delay_s=np.asarray(paths.delay_s, dtype=np.float64)[k])
    kv = k[ips.valid]
    attrs = dict(bs=bs[kv], ue=ue[kv], delay_s=np.asarray(paths.delay_s)[kv], power_db=np.asarray(paths.power_db)[kv],
                 bs_position=bsp[ips.valid], ue_position=uep[ue[kv]], order=order[kv], kind=kinds[kv, 0],
                 n_interactions=n_int[kv])
    times = np.asarray(getattr(paths, "ue_times_s", np.zeros(0)), dtype=np.float64).reshape(-1)
    if len(times) == len(uep) and len(times):
        attrs["t"] = times[ue[kv]]
    log.debug("incidence_cloud: %d paths, %d non-LoS, %d IPs", len(order), len(k), len(kv))
    return RadioCloud(ips.points[ips.valid], **attrs)

