"""Frames, rotations and angles shared by every stage.

Conventions (see DESIGN.md): right-handed ENU world frame, z up, metres, radians. A device
(BS or UE) has a local frame whose +x axis is its boresight/heading, +y points to its left and +z
up. Its orientation is given as (yaw, pitch, roll) [rad] and its rotation matrix is
``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``: yaw turns +x counter-clockwise about +z, pitch > 0 tilts
the boresight downwards (down-tilt), roll turns about the boresight. Poses are (4, 4) matrices
``T_world_device`` acting on column vectors.

Azimuth is measured counter-clockwise from the local +x axis in the local x-y plane and elevation
up from that plane, so a unit direction is ``(cos el cos az, cos el sin az, sin el)``.
"""
from __future__ import annotations

import numpy as np

__all__ = [
    "rotation_from_ypr",
    "ypr_from_rotation",
    "pose_matrix",
    "directions_to_angles",
    "angles_to_directions",
    "wrap_angle",
]


def rotation_from_ypr(yaw: float, pitch: float = 0.0, roll: float = 0.0) -> np.ndarray:
    """Rotation matrix ``Rz(yaw) @ Ry(pitch) @ Rx(roll)``.

    Parameters
    ----------
    yaw, pitch, roll : float
        Angles [rad]; see the module docstring for their meaning.

    Returns
    -------
    (3, 3) float
        Columns are the device's local x, y, z axes in the world frame.
    """
    cy, sy = np.cos(yaw), np.sin(yaw)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cr, sr = np.cos(roll), np.sin(roll)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return rz @ ry @ rx


def ypr_from_rotation(rot: np.ndarray) -> tuple[float, float, float]:
    """Inverse of :func:`rotation_from_ypr` (pitch in [-pi/2, pi/2]).

    Parameters
    ----------
    rot : (3, 3) float
        Rotation matrix.

    Returns
    -------
    (yaw, pitch, roll) : tuple of float
        Angles [rad].
    """
    rot = np.asarray(rot, dtype=float)
    if rot.shape != (3, 3):
        raise ValueError(f"rotation must be (3, 3); got {rot.shape}")
    pitch = float(np.arcsin(np.clip(-rot[2, 0], -1.0, 1.0)))
    yaw = float(np.arctan2(rot[1, 0], rot[0, 0]))
    roll = float(np.arctan2(rot[2, 1], rot[2, 2]))
    return yaw, pitch, roll


def pose_matrix(position: np.ndarray, orientation: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    """(4, 4) pose ``T_world_device`` from a position [m] and (yaw, pitch, roll) [rad]."""
    t = np.eye(4)
    t[:3, :3] = rotation_from_ypr(*orientation)
    t[:3, 3] = np.asarray(position, dtype=float).reshape(3)
    return t


def directions_to_angles(directions: np.ndarray, rotation: np.ndarray | None = None) -> np.ndarray:
    """Azimuth and elevation of direction vectors, optionally in a device frame.

    Parameters
    ----------
    directions : (..., 3) float
        Direction vectors in the world frame (need not be unit length).
    rotation : (3, 3) or (..., 3, 3) float, optional
        Device rotation(s) ``R_world_device``; angles are then in the device frame.

    Returns
    -------
    (..., 2) float
        Azimuth in (-pi, pi] and elevation in [-pi/2, pi/2], in radians.
    """
    d = np.asarray(directions, dtype=float)
    if rotation is not None:
        r = np.asarray(rotation, dtype=float)
        # local = R^T d
        d = np.einsum("...ji,...j->...i", r, d) if r.ndim > 2 else d @ r
    az = np.arctan2(d[..., 1], d[..., 0])
    el = np.arctan2(d[..., 2], np.hypot(d[..., 0], d[..., 1]))
    return np.stack([az, el], axis=-1)


def angles_to_directions(azimuth: np.ndarray, elevation: np.ndarray) -> np.ndarray:
    """Unit direction vectors ``(cos el cos az, cos el sin az, sin el)`` of shape (..., 3)."""
    az = np.asarray(azimuth, dtype=float)
    el = np.asarray(elevation, dtype=float)
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1)


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Wrap angles [rad] to [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi
