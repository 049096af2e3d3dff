"""Ray casting on a scene with Open3D's ``RaycastingScene`` (Embree): blockage, first hits, inside tests.

Open3D works in float32. To keep its rounding small, the caster moves the scene so that the centre
of its bounding box is the origin (float32 resolution is then about 1e-5 m at 200 m from the
centre). A segment from ``a`` to ``b`` is *blocked* when a triangle crosses it strictly between
``a + eps d`` and ``b - eps d`` (``d`` the unit direction, ``eps`` = ``eps_m``): the offsets step off
the facets that the segment starts and ends on (reflection points, scattering points), so a path is
never blocked by its own reflectors. Every ray handed to Open3D is counted in :attr:`RayCaster.n_rays`, per calling
thread (a caster shared by traces running in several threads counts each thread's rays apart).
"""
from __future__ import annotations

import logging
import threading

import numpy as np

from ..jit import jit_enabled, njit

__all__ = ["RayCaster", "points_inside", "points_enclosed"]

log = logging.getLogger(__name__)


def _o3d():
    import open3d as o3d

    return o3d


class RayCaster:
    """Blocked-segment tests and first-hit casting on a triangle soup.

    Parameters
    ----------
    vertices : (V, 3) float64
        Vertex positions [m], world frame.
    triangles : (T, 3) int64
        Triangles; hits report indices into this array.
    nthreads : int
        Open3D threads (0 = all cores).

    Examples
    --------
    >>> rc = RayCaster.from_scene(scene)
    >>> blocked = rc.blocked(origins, targets, eps_m=1e-3)
    """

    def __init__(self, vertices: np.ndarray, triangles: np.ndarray, nthreads: int = 0) -> None:
        vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
        triangles = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
        self.n_triangles = int(len(triangles))
        self.nthreads = int(nthreads)
        self._counts = threading.local()
        self.center = 0.5 * (vertices.min(axis=0) + vertices.max(axis=0)) if len(vertices) else np.zeros(3)
        self._scene = None
        if self.n_triangles:
            o3d = _o3d()
            self._scene = o3d.t.geometry.RaycastingScene()
            self._scene.add_triangles(o3d.core.Tensor((vertices - self.center).astype(np.float32)),
                                      o3d.core.Tensor(triangles.astype(np.uint32)))

    @classmethod
    def from_scene(cls, scene, nthreads: int = 0) -> "RayCaster":
        """Caster over every object of a :class:`radiomap.Scene` (triangles in ``scene.merged_mesh()`` order)."""
        mesh, _ = scene.merged_mesh()
        return cls(mesh.vertices, mesh.triangles, nthreads=nthreads)

    @property
    def n_rays(self) -> int:
        """Rays handed to Open3D so far by the calling thread."""
        return getattr(self._counts, "n", 0)

    def _rays(self, origins: np.ndarray, directions: np.ndarray):
        return self._counted(np.concatenate([origins - self.center, directions], axis=1).astype(np.float32))

    def _counted(self, rays: np.ndarray):
        """Open3D tensor of the rays (R, 6) float32 (origin in the recentred frame, direction), counted."""
        self._counts.n = self.n_rays + len(rays)
        return _o3d().core.Tensor(rays)

    def blocked(self, origins: np.ndarray, targets: np.ndarray, eps_m: float = 1e-3) -> np.ndarray:
        """Whether each segment ``origins[i] -> targets[i]`` is blocked by a triangle.

        Parameters
        ----------
        origins, targets : (N, 3) float64
            Segment ends [m], world frame.
        eps_m : float
            Length [m] cut from both ends (steps off the start and end facets).

        Returns
        -------
        (N,) bool
            True where a triangle crosses the segment; segments no longer than ``2 eps_m`` are free.
        """
        origins = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
        targets = np.asarray(targets, dtype=np.float64).reshape(-1, 3)
        if origins.shape != targets.shape:
            raise ValueError(f"origins and targets must have the same shape; got {origins.shape} and {targets.shape}")
        out = np.zeros(len(origins), dtype=bool)
        if self._scene is None or len(origins) == 0:
            return out
        if jit_enabled():  # the same rays in one compiled pass (the numpy steps below cost more than the cast)
            todo, r = _segment_rays_kernel(np.ascontiguousarray(origins), np.ascontiguousarray(targets),
                                           float(eps_m), self.center.astype(np.float64))
            if len(todo) == 0:
                return out
            rays = self._counted(r)
        else:
            d = targets - origins
            length = np.linalg.norm(d, axis=1)
            todo = np.flatnonzero(length > 2.0 * eps_m)
            if len(todo) == 0:
                return out
            u = d[todo] / length[todo, None]
            o = origins[todo] + eps_m * u
            dirs = u * (length[todo] - 2.0 * eps_m)[:, None]
            rays = self._rays(o, dirs)
        hit = self._scene.test_occlusions(rays, tnear=0.0, tfar=1.0, nthreads=self.nthreads).numpy()
        out[todo] = hit.astype(bool)
        return out

    def all_hits(self, origins: np.ndarray, directions: np.ndarray):
        """Every triangle crossing of each ray (Open3D ``list_intersections``).

        Parameters
        ----------
        origins, directions : (N, 3) float64
            Rays [m], world frame; hit parameters ``t`` are in units of ``|direction|``.

        Returns
        -------
        ray : (H,) int64
            Ray index of each hit.
        t : (H,) float64
            Ray parameter of each hit.
        triangle : (H,) int64
            Triangle index of each hit.
        """
        origins = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
        directions = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
        if self._scene is None or len(origins) == 0:
            z = np.zeros(0, dtype=np.int64)
            return z, np.zeros(0), z
        res = self._scene.list_intersections(self._rays(origins, directions), nthreads=self.nthreads)
        return (res["ray_ids"].numpy().astype(np.int64), res["t_hit"].numpy().astype(np.float64),
                res["primitive_ids"].numpy().astype(np.int64))

    def first_hit(self, origins: np.ndarray, directions: np.ndarray, tnear_m: float = 0.0):
        """First triangle hit by each ray.

        Parameters
        ----------
        origins : (N, 3) float64
            Ray origins [m], world frame.
        directions : (N, 3) float64
            Ray directions (normalised here).
        tnear_m : float
            Hits closer than this [m] are ignored (the origin is moved forward by it).

        Returns
        -------
        distance : (N,) float64
            Distance [m] from the origin to the hit (inf where nothing is hit).
        triangle : (N,) int64
            Hit triangle index, -1 where nothing is hit.
        """
        origins = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
        directions = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
        n = len(origins)
        if self._scene is None or n == 0:
            return np.full(n, np.inf), np.full(n, -1, dtype=np.int64)
        u = directions / np.linalg.norm(directions, axis=1, keepdims=True)
        res = self._scene.cast_rays(self._rays(origins + tnear_m * u, u), nthreads=self.nthreads)
        t = res["t_hit"].numpy().astype(np.float64)
        ok = np.isfinite(t)
        tri = np.where(ok, res["primitive_ids"].numpy().astype(np.int64), -1)
        return np.where(ok, t + tnear_m, np.inf), tri


@njit
def _segment_rays_kernel(origins: np.ndarray, targets: np.ndarray, eps: float, center: np.ndarray):
    """:meth:`RayCaster.blocked`'s rays in its numpy formulas: the segments longer than ``2 eps`` (indices (M,)) and
    their rays (M, 6) float32 (origin moved by ``-center`` and stepped ``eps`` in, direction spanning the rest)."""
    n = origins.shape[0]
    todo = np.empty(n, np.int64)
    m = 0
    for i in range(n):
        d0, d1, d2 = targets[i, 0] - origins[i, 0], targets[i, 1] - origins[i, 1], targets[i, 2] - origins[i, 2]
        if np.sqrt(d0 * d0 + d1 * d1 + d2 * d2) > 2.0 * eps:
            todo[m] = i
            m += 1
    r = np.empty((m, 6), np.float32)
    for j in range(m):
        i = todo[j]
        d0, d1, d2 = targets[i, 0] - origins[i, 0], targets[i, 1] - origins[i, 1], targets[i, 2] - origins[i, 2]
        length = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        u0, u1, u2 = d0 / length, d1 / length, d2 / length
        rest = length - 2.0 * eps
        r[j, 0] = (origins[i, 0] + eps * u0) - center[0]
        r[j, 1] = (origins[i, 1] + eps * u1) - center[1]
        r[j, 2] = (origins[i, 2] + eps * u2) - center[2]
        r[j, 3], r[j, 4], r[j, 5] = u0 * rest, u1 * rest, u2 * rest
    return todo[:m], r


def points_inside(scene, points: np.ndarray, nrays: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Whether points lie inside a closed object of a scene.

    A point is inside an object when the object is closed and consistently oriented with outward
    normals (positive signed volume) and a majority of ``nrays`` rays from the point in fixed,
    generic directions cross the object's surface an odd number of times. Open surfaces (walls,
    ground) never contain a point; a closed object with inward normals (a room) is free space
    inside, and is not reported either.

    Parameters
    ----------
    scene : radiomap.Scene
        The scene.
    points : (N, 3) float64
        Query points [m], world frame.
    nrays : int
        Odd number of parity rays per point.

    Returns
    -------
    inside : (N,) bool
        Point lies inside some closed object.
    object_index : (N,) int64
        Index of the (first) containing object, -1 where none.
    """
    from .facets import object_is_closed, signed_volume

    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be (N, 3); got {points.shape}")
    if nrays < 1 or nrays % 2 == 0:
        raise ValueError(f"nrays must be a positive odd number; got {nrays}")
    n = len(points)
    inside = np.zeros(n, dtype=bool)
    obj = np.full(n, -1, dtype=np.int64)
    if n == 0:
        return inside, obj
    o3d = _o3d()
    dirs = np.array([[0.5773, 0.3141, 0.7539], [-0.6180, 0.2718, -0.7377], [0.1234, -0.9511, 0.2837],
                     [0.8912, 0.0417, -0.4517], [-0.3090, -0.5878, 0.7477]])[:nrays] if nrays <= 5 else \
        np.random.default_rng(0).normal(size=(nrays, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    for k, o in enumerate(scene.objects):
        m = o.mesh
        lo, hi = m.vertices.min(axis=0), m.vertices.max(axis=0)
        cand = np.flatnonzero(~inside & np.all((points >= lo) & (points <= hi), axis=1))
        if len(cand) == 0 or not object_is_closed(m) or signed_volume(m) <= 0:
            continue
        c = 0.5 * (lo + hi)
        rs = o3d.t.geometry.RaycastingScene()
        rs.add_triangles(o3d.core.Tensor((m.vertices - c).astype(np.float32)),
                         o3d.core.Tensor(m.triangles.astype(np.uint32)))
        p = points[cand] - c
        rays = np.concatenate([np.repeat(p, len(dirs), axis=0), np.tile(dirs, (len(p), 1))], axis=1)
        cnt = rs.count_intersections(o3d.core.Tensor(rays.astype(np.float32))).numpy().reshape(len(p), len(dirs))
        odd = (cnt % 2 == 1).sum(axis=1) * 2 > len(dirs)
        inside[cand[odd]] = True
        obj[cand[odd]] = k
    return inside, obj


def _sphere_directions(n_ring: int = 8) -> np.ndarray:
    """Unit directions: straight up and down, and rings of ``n_ring`` azimuths at -45, 0 and 45 degrees."""
    az = 2 * np.pi * (np.arange(n_ring) + 0.5) / n_ring
    rings = [np.column_stack([np.cos(e) * np.cos(az), np.cos(e) * np.sin(az), np.full(n_ring, np.sin(e))])
             for e in (-np.pi / 4, 0.0, np.pi / 4)]
    return np.concatenate([[[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]], *rings])


def points_enclosed(scene, points: np.ndarray, max_range_m: float = 1e4) -> np.ndarray:
    """Whether points are shut in by the scene's surfaces seen from behind: inside a building made of open
    meshes (separate wall and roof objects, as in OpenStreetMap extrusions), which :func:`points_inside`
    cannot see.

    From each point, 26 rays (up, down, and three rings of eight) are cast against all triangles. A point is
    enclosed when every ray hits a surface within ``max_range_m`` and most first hits are back faces (the
    surface's normal points away from the point): the outside of outward-facing walls and roofs. A point in
    a street has open sky above it; a point in a room whose surfaces face inwards sees their front faces.

    Parameters
    ----------
    scene : radiomap.Scene
    points : (N, 3) float64
        Query points [m], world frame.
    max_range_m : float
        Rays longer than this count as escaping.

    Returns
    -------
    (N,) bool
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be (N, 3); got {points.shape}")
    out = np.zeros(len(points), dtype=bool)
    tris = [o.mesh for o in scene.objects if o.mesh.n_triangles]
    if not len(points) or not tris:
        return out
    o3d = _o3d()
    verts = np.concatenate([m.vertices for m in tris])
    offs = np.cumsum([0] + [len(m.vertices) for m in tris[:-1]])
    faces = np.concatenate([m.triangles + k for m, k in zip(tris, offs)])
    c = 0.5 * (verts.min(axis=0) + verts.max(axis=0))
    rs = o3d.t.geometry.RaycastingScene()
    rs.add_triangles(o3d.core.Tensor((verts - c).astype(np.float32)), o3d.core.Tensor(faces.astype(np.uint32)))
    d = _sphere_directions()
    p = points - c
    rays = np.concatenate([np.repeat(p, len(d), axis=0), np.tile(d, (len(p), 1))], axis=1).astype(np.float32)
    hit = rs.cast_rays(o3d.core.Tensor(rays))
    t = hit["t_hit"].numpy().reshape(len(p), len(d))
    nrm = hit["primitive_normals"].numpy().reshape(len(p), len(d), 3)
    closed_in = np.all(np.isfinite(t) & (t <= max_range_m), axis=1)
    back = np.einsum("pdk,dk->pd", nrm, d) > 0  # the ray leaves through the surface's front: we see its back
    return closed_in & (back.sum(axis=1) * 2 > len(d))
