"""UE positioning by alignment to the known BS, and radio point cloud mapping (radio point cloud paper,
eqs. 11-15), with an ICP variant for an unknown UE heading.

Frames: the UE frame has +x along the UE heading, +y to its left, z up; direction bin ``i`` is the
azimuth ``theta_i`` counter-clockwise from +x in that frame (:func:`radiomap.learning.direction_grid`).
The scenario is 2D (all devices and reflection points at the same height), so UE-centric points are
``(r cos theta, r sin theta, 0)`` and the UE rotation is a yaw ``R_t = Rz(heading_t)``.

* eq. 11-12: :func:`ue_centric_points` (RPs) and :func:`ue_centric_bs` (the BS, from its single
  detected direction);
* eq. 13: :func:`ue_positions_from_bs`: ``p_UE = p_BS - R_t p_BS^UE``;
* eq. 14: :func:`to_world`: ``p_RP = R_t p_RP^UE + p_UE``;
* eq. 15: :meth:`AlignmentResult.cloud` (union over time as a ``RadioCloud``).

:func:`align_unknown_heading` estimates the heading too: at step t it registers the step's
UE-centric BS and RP estimates against the known BS plus the map accumulated so far with Open3D's
point-to-point ICP (initial guess: the previous step's heading, translation from the BS
alignment), keeps the yaw of the result and places the UE by eq. 13 with that yaw.
"""
from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..config import register_config

__all__ = ["AlignConfig", "AlignmentResult", "ue_centric_points", "ue_centric_bs", "yaw_rotations",
           "ue_positions_from_bs", "to_world", "align_known_heading", "align_unknown_heading"]

log = logging.getLogger(__name__)


@register_config("rpc_align")
@dataclass
class AlignConfig:
    """ICP alignment for an unknown heading.

    Attributes
    ----------
    icp_max_distance_m : float
        Correspondence distance of the ICP [m]; map points farther than this are ignored.
    icp_iterations : int
        ICP iterations per step.
    bs_weight : int
        Copies of the BS point in the source cloud (the BS correspondence is known and exact, so it
        gets the weight of this many reflection points).
    min_map_points : int
        Below this many map points the step keeps its initial heading (nothing to register against).
    max_heading_step_deg : float
        An ICP result turning the UE by more than this from its initial guess is rejected (kept at
        the guess) [deg].
    """

    icp_max_distance_m: float = 3.0
    icp_iterations: int = 50
    bs_weight: int = 5
    min_map_points: int = 3
    max_heading_step_deg: float = 20.0

    def __post_init__(self) -> None:
        if not self.icp_max_distance_m > 0:
            raise ValueError(f"icp_max_distance_m must be > 0; got {self.icp_max_distance_m}")
        if self.icp_iterations < 1 or self.bs_weight < 1 or self.min_map_points < 1:
            raise ValueError("icp_iterations, bs_weight and min_map_points must be >= 1; got "
                             f"{self.icp_iterations}, {self.bs_weight}, {self.min_map_points}")


def _ranges(ranges: np.ndarray, valid: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, ...]:
    r = np.asarray(ranges, dtype=np.float64)
    v = np.asarray(valid, dtype=bool)
    d = np.asarray(directions, dtype=np.float64).reshape(-1)
    if r.ndim != 2 or r.shape != v.shape or r.shape[1] != len(d):
        raise ValueError(f"ranges and valid must be (N, M) with M = {len(d)} directions; got {r.shape} and {v.shape}")
    return r, v, d


def ue_centric_points(ranges_m: np.ndarray, valid: np.ndarray, directions_rad: np.ndarray,
                      z_m: float = 0.0) -> np.ndarray:
    """Eq. 12: UE-centric positions of the detected directions.

    Parameters
    ----------
    ranges_m : (N, M) float
        Range per direction bin [m].
    valid : (N, M) bool
        Detected directions.
    directions_rad : (M,) float
        Bin azimuths [rad], UE frame.
    z_m : float
        Height offset of the points relative to the UE [m] (0 in the 2D scenario).

    Returns
    -------
    (N, M, 3) float64
        Points [m] in the UE frame; NaN rows where not detected.
    """
    r, v, d = _ranges(ranges_m, valid, directions_rad)
    p = np.stack([r * np.cos(d), r * np.sin(d), np.full_like(r, z_m)], axis=-1)
    p[~v] = np.nan
    return p


def ue_centric_bs(ranges_m: np.ndarray, valid: np.ndarray, directions_rad: np.ndarray) -> np.ndarray:
    """Eq. 11: the BS in the UE frame from its detected direction.

    Where several directions are marked valid the one with the largest range is used; where none
    is, the row is NaN.

    Returns
    -------
    (N, 3) float64
        ``(r cos theta*, r sin theta*, 0)`` [m], UE frame.
    """
    r, v, d = _ranges(ranges_m, valid, directions_rad)
    score = np.where(v, r, -np.inf)
    i = np.argmax(score, axis=1) if r.size else np.zeros(len(r), dtype=int)
    rows = np.arange(len(r))
    out = np.stack([r[rows, i] * np.cos(d[i]), r[rows, i] * np.sin(d[i]), np.zeros(len(r))], axis=-1) \
        if len(r) else np.zeros((0, 3))
    out[~v.any(axis=1)] = np.nan
    return out


def yaw_rotations(headings_rad: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations ``R_world_ue = Rz(heading)`` for (N,) yaws [rad]."""
    h = np.asarray(headings_rad, dtype=np.float64).reshape(-1)
    c, s = np.cos(h), np.sin(h)
    r = np.zeros((len(h), 3, 3))
    r[:, 0, 0], r[:, 0, 1], r[:, 1, 0], r[:, 1, 1], r[:, 2, 2] = c, -s, s, c, 1.0
    return r


def ue_positions_from_bs(bs_position: np.ndarray, rotations: np.ndarray, bs_ue: np.ndarray) -> np.ndarray:
    """Eq. 13: ``p_UE,t = p_BS - R_t p_BS,t^UE``.

    Parameters
    ----------
    bs_position : (3,) float
        Known BS position [m], world frame.
    rotations : (N, 3, 3) float
        ``R_world_ue`` per step.
    bs_ue : (N, 3) float
        BS estimates in the UE frame [m].

    Returns
    -------
    (N, 3) float64
        UE positions [m], world frame (NaN where ``bs_ue`` is NaN).
    """
    b = np.asarray(bs_position, dtype=np.float64).reshape(-1)
    rot = np.asarray(rotations, dtype=np.float64)
    q = np.asarray(bs_ue, dtype=np.float64)
    if b.shape != (3,) or rot.ndim != 3 or rot.shape[1:] != (3, 3) or q.shape != (len(rot), 3):
        raise ValueError(f"need bs_position (3,), rotations (N, 3, 3), bs_ue (N, 3); got {b.shape}, {rot.shape}, "
                         f"{q.shape}")
    return b[None, :] - np.einsum("nij,nj->ni", rot, q)


def to_world(rotations: np.ndarray, ue_positions: np.ndarray, points_ue: np.ndarray) -> np.ndarray:
    """Eq. 14: ``p = R_t p^UE + p_UE,t`` for (N, K, 3) UE-frame points (NaN rows stay NaN)."""
    rot = np.asarray(rotations, dtype=np.float64)
    t = np.asarray(ue_positions, dtype=np.float64)
    p = np.asarray(points_ue, dtype=np.float64)
    if rot.ndim != 3 or t.shape != (len(rot), 3) or p.ndim != 3 or p.shape[0] != len(rot) or p.shape[2] != 3:
        raise ValueError(f"need rotations (N, 3, 3), ue_positions (N, 3), points (N, K, 3); got {rot.shape}, "
                         f"{t.shape}, {p.shape}")
    return np.einsum("nij,nkj->nki", rot, p) + t[:, None, :]


@dataclass
class AlignmentResult:
    """UE trajectory and radio point cloud of an aligned sequence.

    Attributes
    ----------
    ue_positions : (T, 3) float64
        Estimated UE positions [m], world frame (eq. 13).
    headings_rad : (T,) float64
        UE yaw used (given or estimated) [rad].
    rp_points : (T, M, 3) float64
        Reflection points [m], world frame (eq. 14), NaN where not detected.
    rp_valid : (T, M) bool
    rp_range_m : (T, M) float64
        Range estimates behind ``rp_points``.
    heading_known : bool
    """

    ue_positions: np.ndarray
    headings_rad: np.ndarray
    rp_points: np.ndarray
    rp_valid: np.ndarray
    rp_range_m: np.ndarray
    heading_known: bool = True

    def __len__(self) -> int:
        return int(len(self.ue_positions))

    def map_points(self, upto: int | None = None) -> np.ndarray:
        """Eq. 15: the union of the detected RPs of steps ``0 .. upto - 1`` (all by default), (K, 3)."""
        n = len(self) if upto is None else int(upto)
        v = self.rp_valid[:n] & np.isfinite(self.rp_points[:n]).all(-1)
        return self.rp_points[:n][v]

    def cloud(self, times_s: np.ndarray | None = None):
        """The radio point cloud (eq. 15) as a ``radiomap.mapping.cloud.RadioCloud``.

        Per-point attributes: ``t`` (step index), ``direction`` (bin index), ``range_m``, and
        ``time_s`` when ``times_s`` (T,) is given.
        """
        from ..mapping.cloud import RadioCloud

        v = self.rp_valid & np.isfinite(self.rp_points).all(-1)
        t_idx, d_idx = np.nonzero(v)
        attrs = {"t": t_idx.astype(np.int64), "direction": d_idx.astype(np.int64),
                 "range_m": self.rp_range_m[t_idx, d_idx]}
        if times_s is not None:
            attrs["time_s"] = np.asarray(times_s, dtype=np.float64)[t_idx]
        cloud = RadioCloud()
        cloud.append(self.rp_points[t_idx, d_idx], **attrs)
        return cloud

    def save(self, path: str | os.PathLike) -> Path:
        from ..io import save_npz

        return save_npz(path, "radiomap.alignment",
                        {"ue_positions": self.ue_positions, "headings_rad": self.headings_rad,
                         "rp_points": self.rp_points, "rp_valid": self.rp_valid, "rp_range_m": self.rp_range_m,
                         "heading_known": self.heading_known})


def _estimate_parts(estimates) -> tuple[np.ndarray, ...]:
    for k in ("bs_range_m", "bs_valid", "rp_range_m", "rp_valid", "directions_rad"):
        if not hasattr(estimates, k):
            raise ValueError(f"estimates must be a RangeEstimates-like object with {k}; got {type(estimates).__name__}")
    return (estimates.bs_range_m, estimates.bs_valid, estimates.rp_range_m, estimates.rp_valid,
            estimates.directions_rad)


def align_known_heading(estimates, bs_position: np.ndarray, headings_rad: np.ndarray) -> AlignmentResult:
    """Eqs. 11-15 with the UE heading known.

    Parameters
    ----------
    estimates : RangeEstimates
        (T, M) direction-wise BS and RP ranges and detections, UE frame.
    bs_position : (3,) float
        Known BS position [m], world frame.
    headings_rad : (T,) float
        True UE yaw per step [rad].

    Returns
    -------
    AlignmentResult
    """
    bs_r, bs_v, rp_r, rp_v, d = _estimate_parts(estimates)
    h = np.asarray(headings_rad, dtype=np.float64).reshape(-1)
    if len(h) != len(bs_r):
        raise ValueError(f"headings_rad must have one yaw per step ({len(bs_r)}); got {len(h)}")
    rot = yaw_rotations(h)
    p_ue = ue_positions_from_bs(bs_position, rot, ue_centric_bs(bs_r, bs_v, d))
    pts = to_world(rot, p_ue, ue_centric_points(rp_r, rp_v, d))
    return AlignmentResult(p_ue, h, pts, np.asarray(rp_v, bool) & np.isfinite(pts).all(-1), np.asarray(rp_r, float))


def _icp_yaw(source: np.ndarray, target: np.ndarray, init_yaw: float, init_t: np.ndarray, cfg: AlignConfig) -> tuple[float, float]:
    """Yaw [rad] of Open3D's point-to-point ICP of ``source`` (UE frame) onto ``target`` (world), and its fitness."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(source))
    tgt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(target))
    init = np.eye(4)
    init[:3, :3] = yaw_rotations([init_yaw])[0]
    init[:3, 3] = init_t
    res = reg.registration_icp(src, tgt, cfg.icp_max_distance_m, init, reg.TransformationEstimationPointToPoint(),
                               reg.ICPConvergenceCriteria(max_iteration=cfg.icp_iterations))
    t = np.asarray(res.transformation)
    return float(np.arctan2(t[1, 0], t[0, 0])), float(res.fitness)


def align_unknown_heading(estimates, bs_position: np.ndarray, initial_heading_rad: float,
                          cfg: AlignConfig | None = None) -> AlignmentResult:
    """Eqs. 11-15 with the heading estimated by ICP against the BS and the map so far.

    Step 0 uses ``initial_heading_rad`` (the start pose is the SLAM initialisation: with an empty map,
    a single BS point leaves the rotation unobservable). At step t > 0 the source cloud is the
    step's UE-centric BS estimate (``cfg.bs_weight`` copies) and RP estimates; the target is the
    known BS plus the map of steps < t. ICP starts from the previous heading with the translation
    that aligns the BS (eq. 13), its yaw is kept (the scenario is 2D), and the UE is placed by
    eq. 13 with that yaw, so the BS is always matched exactly.

    Returns
    -------
    AlignmentResult
        With ``heading_known = False`` and the estimated ``headings_rad``.
    """
    cfg = cfg or AlignConfig()
    bs_r, bs_v, rp_r, rp_v, d = _estimate_parts(estimates)
    bs_pos = np.asarray(bs_position, dtype=np.float64).reshape(3)
    n, m = np.shape(rp_r)
    b_ue = ue_centric_bs(bs_r, bs_v, d)
    rp_ue = ue_centric_points(rp_r, rp_v, d)
    headings = np.full(n, np.nan)
    p_ue = np.full((n, 3), np.nan)
    pts = np.full((n, m, 3), np.nan)
    world_map = [bs_pos[None, :]]
    n_map = 0
    yaw = float(initial_heading_rad)
    max_step = np.radians(cfg.max_heading_step_deg)
    for t in range(n):  # sequential by nature: each step registers against the map of the steps before
        if not np.isfinite(b_ue[t]).all():
            headings[t] = yaw
            continue
        rp_t = rp_ue[t][np.isfinite(rp_ue[t]).all(-1)]
        if t > 0 and n_map >= cfg.min_map_points and len(rp_t):
            src = np.concatenate([np.repeat(b_ue[t][None], cfg.bs_weight, axis=0), rp_t])
            init_t = bs_pos - yaw_rotations([yaw])[0] @ b_ue[t]
            new_yaw, fitness = _icp_yaw(src, np.concatenate(world_map), yaw, init_t, cfg)
            if abs(np.angle(np.exp(1j * (new_yaw - yaw)))) <= max_step:
                yaw = new_yaw
            else:
                log.debug("step %d: ICP turned %.1f deg, keeping the initial heading", t, np.degrees(new_yaw - yaw))
        headings[t] = yaw
        rot = yaw_rotations([yaw])
        p_ue[t] = ue_positions_from_bs(bs_pos, rot, b_ue[t][None])[0]
        pts[t] = to_world(rot, p_ue[t][None], rp_ue[t][None])[0]
        new = pts[t][np.isfinite(pts[t]).all(-1)]
        if len(new):
            world_map.append(new)
            n_map += len(new)
    valid = np.asarray(rp_v, bool) & np.isfinite(pts).all(-1)
    return AlignmentResult(p_ue, headings, pts, valid, np.asarray(rp_r, float), heading_known=False)
