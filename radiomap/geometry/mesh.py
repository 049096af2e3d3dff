"""Triangle meshes: the geometry of every scene object."""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

__all__ = ["TriMesh", "merge_meshes"]

log = logging.getLogger(__name__)


@dataclass
class TriMesh:
    """An indexed triangle mesh.

    Parameters
    ----------
    vertices : (V, 3) float64
        Vertex positions [m] in the world frame.
    triangles : (F, 3) int64
        Vertex indices of each triangle, counter-clockwise seen from outside (normals point out).
    """

    vertices: np.ndarray
    triangles: np.ndarray

    def __post_init__(self) -> None:
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.float64)
        self.triangles = np.ascontiguousarray(self.triangles, dtype=np.int64)

    def validate(self, where: str = "mesh", drop_degenerate: bool = True) -> "TriMesh":
        """Check shapes and values; drop degenerate (zero-area) triangles with a warning.

        Parameters
        ----------
        where : str
            Name used in error messages (file or object name).
        drop_degenerate : bool
            Remove triangles with (near) zero area instead of raising.

        Returns
        -------
        TriMesh
            ``self`` or a copy without degenerate triangles.
        """
        v, f = self.vertices, self.triangles
        if v.ndim != 2 or v.shape[1] != 3:
            raise ValueError(f"{where}: vertices must be (V, 3); got {v.shape}")
        if f.ndim != 2 or f.shape[1] != 3:
            raise ValueError(f"{where}: triangles must be (F, 3) (a triangle mesh); got {f.shape}")
        if len(f) == 0:
            raise ValueError(f"{where}: mesh has no triangles; got 0 triangles and {len(v)} vertices")
        if not np.all(np.isfinite(v)):
            bad = int(np.argwhere(~np.isfinite(v).all(axis=1))[0, 0])
            raise ValueError(f"{where}: vertex {bad} is not finite; got {v[bad].tolist()}")
        if f.min() < 0 or f.max() >= len(v):
            raise ValueError(
                f"{where}: triangle indices must lie in [0, {len(v) - 1}]; got range [{f.min()}, {f.max()}]"
            )
        area2 = np.linalg.norm(self.raw_normals(), axis=1)
        scale = max(float(np.ptp(v, axis=0).max()), 1e-12)
        degenerate = area2 <= 1e-12 * scale * scale
        if degenerate.any():
            if not drop_degenerate:
                raise ValueError(f"{where}: {int(degenerate.sum())} degenerate triangles")
            log.warning("%s: skipping %d degenerate (zero-area) triangles of %d", where, int(degenerate.sum()), len(f))
            if degenerate.all():
                raise ValueError(f"{where}: every triangle is degenerate; got {len(f)} zero-area triangles")
            return TriMesh(v, f[~degenerate])
        return self

    def raw_normals(self) -> np.ndarray:
        """(F, 3) un-normalised triangle normals (twice the area)."""
        a, b, c = (self.vertices[self.triangles[:, i]] for i in range(3))
        return np.cross(b - a, c - a)

    def normals(self) -> np.ndarray:
        """(F, 3) unit triangle normals."""
        n = self.raw_normals()
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    def areas(self) -> np.ndarray:
        """(F,) triangle areas [m^2]."""
        return 0.5 * np.linalg.norm(self.raw_normals(), axis=1)

    @property
    def n_triangles(self) -> int:
        return int(len(self.triangles))

    def copy(self) -> "TriMesh":
        return TriMesh(self.vertices.copy(), self.triangles.copy())

    def transformed(self, transform: np.ndarray) -> "TriMesh":
        """Copy with vertices mapped by a (4, 4) homogeneous transform."""
        t = np.asarray(transform, dtype=float)
        if t.shape != (4, 4):
            raise ValueError(f"transform must be (4, 4); got {t.shape}")
        v = self.vertices @ t[:3, :3].T + t[:3, 3]
        f = self.triangles
        if np.linalg.det(t[:3, :3]) < 0:  # mirroring flips orientation
            f = f[:, [0, 2, 1]]
        return TriMesh(v, f.copy())


def merge_meshes(meshes: list[TriMesh]) -> tuple[TriMesh, np.ndarray]:
    """Concatenate meshes.

    Returns
    -------
    mesh : TriMesh
        All triangles in one mesh.
    owner : (F,) int64
        Index into ``meshes`` of each triangle.
    """
    if not meshes:
        return TriMesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)), np.zeros(0, dtype=np.int64)
    offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
    v = np.concatenate([m.vertices for m in meshes])
    f = np.concatenate([m.triangles + o for m, o in zip(meshes, offsets)])
    owner = np.concatenate([np.full(m.n_triangles, i, dtype=np.int64) for i, m in enumerate(meshes)])
    return TriMesh(v, f), owner
