"""Map accuracy: distances between point sets (Chamfer) and from points to surfaces."""
from __future__ import annotations

import numpy as np

__all__ = ["nearest_distances", "chamfer_distance"]


def _points(p: np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(p, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] not in (2, 3):
        raise ValueError(f"{name} must be (N, 2) or (N, 3); got {a.shape}")
    if a.shape[1] == 2:
        a = np.concatenate([a, np.zeros((len(a), 1))], axis=1)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite; got {int((~np.isfinite(a).all(1)).sum())} non-finite rows")
    return a


def nearest_distances(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Distance from each source point to its nearest target point (Open3D KD-tree).

    Parameters
    ----------
    source : (N, 3) or (N, 2) float
        Query points [m].
    target : (M, 3) or (M, 2) float
        Reference points [m], M >= 1.

    Returns
    -------
    (N,) float
        Distances [m].
    """
    import open3d as o3d

    s, t = _points(source, "source"), _points(target, "target")
    if len(t) == 0:
        raise ValueError("target must hold at least one point; got 0")
    if len(s) == 0:
        return np.zeros(0)
    ps = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(s))
    pt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(t))
    return np.asarray(ps.compute_point_cloud_distance(pt), dtype=np.float64)


def chamfer_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Symmetric Chamfer distance: mean of the two mean nearest-neighbour distances (not squared) [m].

    ``0.5 * (mean_a min_b |a - b| + mean_b min_a |a - b|)``, the radio point cloud paper's eq. 19.
    """
    a, b = _points(a, "a"), _points(b, "b")
    if len(a) == 0 or len(b) == 0:
        raise ValueError(f"Chamfer distance needs two non-empty sets; got {len(a)} and {len(b)} points")
    da = nearest_distances(a, b)
    db = nearest_distances(b, a)
    return float(0.5 * (da.mean() + db.mean()))
