"""Exact image-method ray tracing: LoS, specular reflections up to order 3, point scattering.

Long module: the candidate-chain engine (extension with its exact pruning, the per-UE back-trace,
blockage) and the stages that feed it (LoS, shadow and visibility pruning, scattering, gains and
angles) share one record layout and the per-call state (length bound, UE visibility lists).

Method
------
Reflectors are planar *facets* (:mod:`radiomap.geometry.facets`): a wall cut into many coplanar triangles
reflects once. For each BS the candidate reflection sequences (*chains*) are grown once and reused
for every UE sample:

* order 1: facet ``i`` with the BS strictly on a reflecting side; its image ``I_i`` is the BS mirrored
  in the plane of ``i``;
* order n + 1: a chain ``(f_1 .. f_n)`` with image ``I_n`` is extended by facet ``k``
  (:meth:`Tracer._extend`), the image ``I_(n+1)`` being ``I_n`` mirrored in the plane of ``k``;
* for a UE sample ``u`` the chain is traced back: the point on ``f_n`` is where ``I_n -> u`` crosses
  its plane (``u`` strictly on the reflecting side, the point inside the facet), then the point on
  ``f_(n-1)`` is where ``I_(n-1) -> p_n`` crosses that plane, and so on to ``f_1``;
* every segment of every candidate path is tested for blockage with Open3D's ``RaycastingScene``
  (:class:`radiomap.geometry.raycast.RayCaster`), stepping ``eps_m`` off the segment's own end points.

Exact pruning: each step below removes only candidates that provably give no path.

1. *Sides*: a path reflects on facet ``f`` only if the incoming image is strictly on a reflecting side
   of its plane; facets of closed objects reflect on their normal side only (the other side is
   inside the solid, where the segment before the bounce would be blocked).
2. *Length*: with ``max_length_m`` or ``min_gain_db`` every specular path is at most ``L`` long
   (``|gain| <= lambda / (4 pi L)``); a chain whose bounding-sphere gaps already exceed ``L`` is cut.
3. *Beam* (extension): the next point lies on the ray from ``I_n`` through the point on ``f_n``, so
   inside the convex cone from ``I_n`` through ``f_n``'s hull; facet ``k`` must meet that cone:
   first the circular cone around it (axis to the hull centroid, half-angle of the widest hull
   vertex, angles by ``atan2`` on direct differences) against ``k``'s bounding sphere, then each side
   plane against the sphere, then against ``k``'s hull vertices.
4. *Reach* (extension): ``k`` must reach into the half-space in front of ``f_n`` where the reflected
   wave travels, and ``f_n`` to the side of plane ``k`` facing ``I_n`` (the point on ``f_n`` lies
   strictly between ``I_n`` and the point on ``k``); both are tested with a ``-side_tol_m`` slack. Compiled,
   the first one's bounding-sphere form also runs in the join of step 3 (:meth:`Tracer._front`), so tree nodes
   behind the last facet are not opened (on Munich x 100 UEs 22 % fewer pairs leave the join).
5. *Shadows*: a first reflector whose hull vertices are all behind one convex closed building seen
   from the BS is hidden everywhere (the shadow of a convex body is convex): :meth:`Tracer._shadowed`.
6. *Visibility* (``visibility``; on by default from ``visibility_min_facets`` facets): the first
   facet of every path must be visible from the BS and the last one from the UE (the first and last
   segments are unblocked). Conservative depth cube maps (:mod:`radiomap.tracing.visibility`) prove
   facets hidden from a point: every pixel of the facet's footprint is covered by one convex facet
   nearer than the facet's nearest point. Hidden first facets are dropped per BS; with
   ``visibility_ue_resolution > 0`` per UE sample only the facets not proved hidden are joined as
   last facets, and the last extension only looks at facets some UE may see.
7. *UE beams* (with ``visibility`` on): the UE lies on the ray from ``I_n`` through the point on
   ``f_n``, so inside the chain's last beam; (chain, UE) candidates come from the same circular-cone
   test on a spatial index of the UE samples (a sparse join instead of the dense chain x UE matrix).
   Compiled, at the last order, the join runs while the chains are extended (:func:`_ue_loop_pairs` or
   :func:`_child_ue_walk`, on the polygon cut by step 8), and only chains with a candidate UE are built (on Munich x
   100 UEs, 77k of 1.36 M second-order chains).
8. *Lit polygons* (compiled kernels, ``inside_tol_m <= 1e-9``; :func:`_lit_rows_kernel`): the point ``p_m`` on ``f_m`` lies
   in a convex polygon ``A_m``: ``A_1`` is ``f_1``'s hull, and ``A_(m+1)`` is ``f_(m+1)``'s hull cut
   (Sutherland-Hodgman) to the beam from ``I_m`` through ``A_m``: the side planes through ``I_m``
   and each edge of ``A_m``, and the side of plane ``f_m`` that the reflected wave enters. Safe by
   induction: ``p_(m+1) = I_m + t (p_m - I_m)`` with ``t > 1`` lies in that beam and on ``f_(m+1)``.
   Hence a chain whose ``A_n`` is empty is dropped (extension: facet ``k``'s hull cut to the whole
   beam must keep a vertex, which is stronger than 3 and 4 one plane at a time), the next facet must
   meet the beam through ``A_n`` rather than through ``f_n``'s hull, and a UE must lie in the beam
   through ``A_n`` (step 7): on Munich x 100 UEs this removes 94 % of the (chain, UE) candidate pairs
   (4.2 M -> 0.24 M; most of them had the back-traced point on ``f_1`` outside ``f_1``) and 9 % of
   the second-order chains. Margins:
   a ``p_m`` accepted ``inside_tol_m`` (1e-9 m) outside ``A_m`` is at most ``t <= D / a`` times as
   far off a side plane at distance ``D`` from the apex (``a``: the apex's distance to plane
   ``f_m``, which ``p_m`` lies on), so every cut keeps ``side_tol_m + 1e-8 (1 + D) max(1, D / a)``
   (:func:`_beam_slack`, also covering float64 rounding), the circular cones around the lit beams
   are widened by ``1e-8 max(1, 1 / a)`` rad, a side plane that cannot be oriented reliably (an
   edge shorter than 1e-6 of its distance, the apex nearly in the polygon's plane, a vertex on its
   negative side) is left out, and a sliver ``A_m`` (fewer than 3 vertices after the cut) or one
   too large for the buffers is replaced by ``f_m``'s hull: each of these only enlarges the region.
9. *UE-side regions* (compiled, at the last order, ``ue_side_regions``; :func:`_ue_side_regions`): a path whose
   last reflection is at ``p`` on facet ``k`` reaches a UE sample ``u`` strictly on the reflecting side of plane
   ``k`` that faces the chain's image ``I_n``; mirrored in plane ``k`` (``u'``), the segment ``u' -> I_n`` crosses
   the plane at ``p``, so ``I_n = p + s d`` with ``s >= 0`` and ``d`` the unit direction from ``u'`` to ``p``. Per
   facet and side one circular cone of directions (axis ``A``, half-angle below 90 deg, else every direction)
   holds every direction from the mirrored UE samples on that side to ``k``'s hull, so ``I_n`` lies within
   ``k``'s bounding radius of the cone from ``k``'s centre; the join of step 3 keeps a (chain, facet) pair only
   then (the apex on a reflecting side of plane ``k``, step 1, tested there too), with the exact distance to
   the cone (:func:`_in_region`), and opens a tree node only when its ball and one cone per side holding its
   members' cones hold ``I_n`` (:func:`_node_regions`; each member's region lies in them). A facet with no UE
   sample on a side has no region there. Margins: a UE sample counts on a side from ``tol - 1e-12 (1 + |u|_1
   + |offset|)`` (rounding of the side test of :meth:`Tracer._evaluate`), the half-angle is widened by ``1e-7 +
   1e-8 max(1, 1 / d)`` rad (``d``: the nearest such UE sample's distance to the plane; a point ``1e-9`` m
   outside the hull turns the direction by at most ``1e-9 / d``), the distance test by ``tol + 1e-9 (1 +
   |I_n - centre|)``. On Munich x 100 UEs (order <= 2) it keeps 0.84 M of the 3.89 M (chain, facet) pairs
   of the last extension; 76,905 chains with a candidate UE come out instead of 76,910 (the 5 others give no
   path) and the paths are the same, element for element.
   The last extension's join without step 9 depends on the parent chains, the facets and the configuration
   only (not on the UE samples); for at most ``_PAIRS_MAX_ROWS`` parents it is made once, kept
   (:func:`_keep_pairs`, keyed by a digest of the parents, the column set, the geometry and the configuration,
   within ``_PAIRS_MAX_BYTES``), and step 9 then runs on its pairs alone (:func:`_region_pairs_kernel`, the tree
   walk's member test in the same formulas; a node's regions hold its members', so the walk with step 9 drops
   only pairs that fail it): the same pairs as the join with step 9, on this trace and on a later one from the
   same BS with any UE samples (Munich x 100, order 2: a later trace's join 0.34 -> 0.08 s on one thread; the
   first trace's 0.34 -> 0.49 s).

The circular-cone joins (steps 3 and 7, :meth:`Tracer._cone_pairs`, with the beam's side planes
against the bounding spheres), the extension's per-pair tests (the sides, reach and exact beam tests
of :meth:`Tracer._extend`, :func:`_extend_tests_kernel`) and step 8 run as compiled loops
(:mod:`radiomap.jit`, numba) where numba is installed, the joins and tests on contiguous parts of their rows
(four per thread, taken in turn) on ``nthreads`` threads (:func:`_in_parts`; the kernels release the GIL; the
parts' results joined in order, so the same as one call). The compiled join walks a balanced tree of
balls (:func:`_ball_tree`; a node is opened when its ball passes the member tests, each 1-Lipschitz in
the ball's centre, with the node's radius and distance in the slacks, so no passing member is missed)
and gives the numpy two-level join's pairs (tests compare both); the numpy code (``RADIOMAP_JIT=0`` or
without numba) runs steps 1-7 without step 8, so it keeps a superset of the compiled candidates and
finds the same paths (tests compare both). The leaves' cheap member tests and the few-UE joins run as branch-free
loops over coordinates stored by axis (the UE pass compiles to SIMD instructions), then the exact tests on the members
that pass. At the last order the (chain, UE) pairs' side, length and in-facet tests are compiled too
(:func:`_ue_crossings_kernel`, summing as numpy's ``einsum`` does: :func:`_dot3`).

Chains are produced and evaluated in chunks of ``chunk`` rows (memory stays bounded whatever the
number of chains), sorted by facet sequence, so within a link the paths come out in the same order
whatever the chunking; the (chain, UE) candidates of a chunk are traced back and tested for blockage one
join chunk at a time (:meth:`Tracer._trace_back`), the segments one after the other (the UE's first,
before the back-trace), each cast only for the candidates still unblocked: the same per-ray test, fewer
rays. A scene's facets and
Open3D scene are kept for the next trace of the same meshes (:func:`_scene_geometry`, keyed by a digest
of the meshes), and with them what depends on them and on the BS only (:func:`_kept`): each BS's hidden
facets (step 6; a later trace from the same BS position, e.g. a new set of UE samples, reuses them), the
facets' join trees and the last extension's join without step 9 (step 9 above).

Nothing is sampled: every geometrically valid, unblocked path of order <= ``max_order`` (at most 3)
is found (up to the tolerances of :class:`TraceConfig`). Facets of open objects (thin walls, ground)
reflect on both sides. The candidate loops run over BSs and chunks only; everything inside is
vectorised over (UE sample, candidate) pairs with numpy. Interactions are kept per path in arrays
of width ``max(2, max_order)``. Diffuse scattering (materials with a scattering coefficient, tiled
surfaces, paths with one diffuse interaction joining two specular chains traced by this engine with
the tiles as receivers): :mod:`radiomap.tracing.diffuse`; ``max_paths_per_link`` keeps the strongest
paths of every link.

Point scattering (order -1): single-bounce paths through point scatterers, either the scene's
explicit ``scene.scatterers`` (both segments unblocked) or, with ``generate_scatterers``, points
generated per UE sample: rays are cast from the UE on an angular grid of ``scatter_azimuths``
azimuths (``2 pi / scatter_azimuths`` apart, starting at 0) at elevation
``scatter_elevation_rad`` (world frame, or the UE's local frame with ``scatter_frame = "ue"``), and
the first surface hit that the BS also sees becomes a scatterer of that UE sample (at most one per
angular bin). This is how the radio point cloud paper places its reflection points. Generated
points are listed in :attr:`Tracer.generated_scatterers`; ``Paths.scatterer`` indexes explicit
scatterers first, then generated ones.

Gains and polarisation: :mod:`radiomap.tracing.gains`.

Angles: ``aod`` (azimuth, elevation) [rad] of the departure direction in the BS's local frame
(``BaseStation.rotation``); ``aoa`` of the direction from the UE towards the last interaction point
(where the wave comes from) in the UE's local frame (``scene.ue_rotations``).
"""
from __future__ import annotations

import hashlib
import logging
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass, replace

import numpy as np

from ..constants import SPEED_OF_LIGHT
from ..geometry.facets import Facets, scene_facets
from ..geometry.frames import angles_to_directions, directions_to_angles
from ..geometry.raycast import RayCaster
from ..jit import jit_enabled, njit
from .config import TraceConfig
from .diffuse import object_materials, reflection_reduction, trace_diffuse
from .gains import specular_polarisation_factor, unit_vectors
from .paths import ORDER_SCATTER, Paths
from .visibility import DepthCubeMap, hidden_facets

__all__ = ["Tracer", "trace", "clear_geometry_cache"]

log = logging.getLogger(__name__)


@dataclass
class _Rec:
    """Raw paths of one kind before gains and angles are computed."""

    bs: np.ndarray
    ue: np.ndarray
    order: np.ndarray
    points: np.ndarray  # (N, W, 3)
    facets: np.ndarray  # (N, W)
    objects: np.ndarray  # (N, W)
    scatterer: np.ndarray
    image: np.ndarray


@dataclass
class _Chains:
    """Candidate reflection sequences of one order n from one source (rows sorted by facet sequence).

    fac : (Q, n) int64 facet ids f_1 .. f_n; img : (Q, n, 3) images I_1 .. I_n of the source;
    sg : (Q, n) sign of I_(m-1) with respect to plane f_m (the reflecting side); a : (Q, n) distance
    |I_(m-1) - plane f_m| [m]; dist : (Q,) lower bound [m] of the length from the source to f_n;
    ue_pairs : optional (chain row (P,), UE sample (P,)) candidates of step 7 already joined (sorted by row).
    """

    fac: np.ndarray
    img: np.ndarray
    sg: np.ndarray
    a: np.ndarray
    dist: np.ndarray
    ue_pairs: tuple | None = None

    def __len__(self) -> int:
        return int(len(self.fac))

    @classmethod
    def concat(cls, items: list["_Chains"]) -> "_Chains":
        if len(items) == 1:
            return items[0]
        out = cls(*(np.concatenate([getattr(c, k) for c in items]) for k in ("fac", "img", "sg", "a", "dist")))
        if all(c.ue_pairs is not None for c in items):
            start = np.cumsum([0] + [len(c) for c in items[:-1]])
            out.ue_pairs = (np.concatenate([c.ue_pairs[0] + s0 for c, s0 in zip(items, start)]),
                            np.concatenate([c.ue_pairs[1] for c in items]))
        return out


_BUCKETS = ((0, 3), (3, 4), (4, 8), (8, 1 << 30))  # hull-size classes: tests run on each class's own width


@njit
def _beam_cone_kernel(hull: np.ndarray, hull_count: np.ndarray, center: np.ndarray, facet: np.ndarray,
                      apex: np.ndarray):
    """Compiled :func:`_beam_cone` (unit axes (R, 3) and half-angles (R,) [rad], the same formulas)."""
    n = facet.shape[0]
    axis = np.zeros((n, 3))
    half = np.zeros(n)
    for i in range(n):
        f = facet[i]
        x0, x1, x2 = center[f, 0] - apex[i, 0], center[f, 1] - apex[i, 1], center[f, 2] - apex[i, 2]
        nn = np.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
        if nn > 0:
            x0, x1, x2 = x0 / nn, x1 / nn, x2 / nn
        axis[i, 0], axis[i, 1], axis[i, 2] = x0, x1, x2
        h = 0.0
        for j in range(hull_count[f]):
            a0, a1, a2 = hull[f, j, 0] - apex[i, 0], hull[f, j, 1] - apex[i, 1], hull[f, j, 2] - apex[i, 2]
            c0, c1, c2 = a1 * x2 - a2 * x1, a2 * x0 - a0 * x2, a0 * x1 - a1 * x0
            ang = np.arctan2(np.sqrt(c0 * c0 + c1 * c1 + c2 * c2), a0 * x0 + a1 * x1 + a2 * x2)
            if ang > h:
                h = ang
        half[i] = h
    return axis, half


def _beam_cone(fc: Facets, facet: np.ndarray, apex: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Circular cone around each beam from ``apex`` (R, 3) through facet ``facet`` (R,): unit axis (R, 3) towards
    the hull centroid, half-angle (R,) [rad] of the widest hull vertex (angles by atan2), and whether the beam is
    wide (half-angle >= 90 deg: the cone would not hold it; no pruning)."""
    if jit_enabled() and len(facet):  # the same formulas compiled, without the (R, M, 3) temporaries
        c = np.ascontiguousarray
        axis, half = _beam_cone_kernel(c(fc.hull), c(fc.hull_count, dtype=np.int64), c(fc.center),
                                       c(facet, dtype=np.int64), c(apex, dtype=float))
        return axis, half, half >= 0.5 * np.pi
    me = int(fc.hull_count[facet].max()) if len(facet) else 1
    a = fc.hull[facet, :me] - apex[:, None, :]
    axis, _ = unit_vectors(fc.center[facet] - apex)
    ang = np.arctan2(np.linalg.norm(np.cross(a, axis[:, None, :]), axis=2), np.einsum("rmk,rk->rm", a, axis))
    half = np.max(np.where(np.arange(me)[None, :] < fc.hull_count[facet][:, None], ang, 0.0), axis=1)
    return axis, half, half >= 0.5 * np.pi


def _poly_cone(poly: np.ndarray, cnt: np.ndarray, mean: np.ndarray, apex: np.ndarray, dist_a: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_beam_cone` of the beams from ``apex`` (R, 3) through convex polygons ``poly`` (R, W, 3) with ``cnt`` (R,)
    >= 1 vertices, the axis towards ``mean`` (R, 3), a point of the polygon (compiled). The half-angle is widened by
    ``1e-8 max(1, 1 / a)`` [rad] (``a`` = ``dist_a`` (R,), the apex's distance to the polygon's plane): a point 1e-9 m
    outside the polygon (the in-facet tolerance) is at most 1e-9 / a off its cone, plus rounding."""
    c = np.ascontiguousarray
    axis, half = _beam_cone_kernel(c(poly), c(cnt, dtype=np.int64), c(mean), np.arange(len(cnt), dtype=np.int64),
                                   c(apex, dtype=float))
    half = half + 1e-8 * np.maximum(1.0, 1.0 / np.maximum(dist_a, 1e-300))
    return axis, half, half >= 0.5 * np.pi


def _sphere_groups(ctr: np.ndarray, rad: np.ndarray, per_group: int = 8):
    """Spatial groups of balls (centres (K, 3), radii (K,)) for two-level cone tests.

    Balls are binned on a uniform grid sized for about ``per_group`` per occupied cell; balls larger than
    a cell stay alone. Returns group centres (G, 3), radii (G,) (each group's ball holds its members'
    balls), and a CSR ``indptr`` (G + 1,), ``members`` (K,) of column indices.
    """
    k = len(ctr)
    if k == 0:
        return np.zeros((0, 3)), np.zeros(0), np.zeros(1, np.int64), np.zeros(0, np.int64)
    lo, hi = ctr.min(axis=0), ctr.max(axis=0)
    ext = np.maximum(hi - lo, 1e-9)
    cell = float(ext.max()) + 1.0
    if k > per_group:  # about k / per_group occupied cells; a flat (or thin) set is one cell thick in its thin axes
        thick = np.ones(3, dtype=bool)
        for _ in range(3):
            cell = float((np.prod(ext[thick]) * per_group / k) ** (1.0 / thick.sum()))
            thin = thick & (ext < cell)
            if not thin.any() or thin.sum() == thick.sum():
                break
            thick &= ~thin
    cell = max(cell, float(ext.max()) / 1e5)
    idx = np.floor((ctr - lo) / cell).astype(np.int64)
    dims = idx.max(axis=0) + 1
    key = (idx[:, 0] * dims[1] + idx[:, 1]) * dims[2] + idx[:, 2]
    big = rad > cell
    key = np.where(big, key.max(initial=0) + 1 + np.arange(k), key)
    members = np.argsort(key, kind="stable")
    _, start, counts = np.unique(key[members], return_index=True, return_counts=True)
    indptr = np.concatenate([start, [k]]).astype(np.int64)
    owner = np.repeat(np.arange(len(start)), counts)
    g_ctr = np.zeros((len(start), 3))
    np.add.at(g_ctr, owner, ctr[members])
    g_ctr /= counts[:, None]
    g_rad = np.zeros(len(start))
    np.maximum.at(g_rad, owner, np.linalg.norm(ctr[members] - g_ctr[owner], axis=1) + rad[members])
    return g_ctr, g_rad * (1.0 + 1e-12) + 1e-12, indptr, members.astype(np.int64)


@njit
def _cone_meets(dx: float, dy: float, dz: float, ax: float, ay: float, az: float, r: float, c: float, s: float,
                tol: float) -> bool:
    """Scalar form of the lenient ball-meets-cone test of :meth:`Tracer._cone_pairs` (same operations, same order):
    ``d`` apex-to-centre, unit ``axis``, ball radius ``r``, cone ``cos``/``sin`` of the half-angle."""
    d2 = dx * dx + dy * dy + dz * dz
    x = dx * ax + dy * ay + dz * az
    y = np.sqrt(max(d2 - x * x, 0.0))
    slack = 1e-9 * (1.0 + np.sqrt(d2))
    return (y * c - x * s <= r + tol + slack) or (d2 <= (r + tol + slack) ** 2)


def _ball_tree(ctr: np.ndarray, rad: np.ndarray, leaf: int = 4):
    """Balanced binary tree of balls (centres (K, 3), radii (K,)) for the compiled cone join.

    Heap layout: node ``j`` has children ``2 j + 1``, ``2 j + 2``; the root covers every ball, each node's range
    of ``members`` is halved at its middle after sorting its balls along the node's longest extent, down to at
    most ``leaf`` balls (``depth`` levels below the root). Each node's ball (centre (N, 3), radius (N,)) holds
    its members' balls (computed from the members, inflated by 1e-12 relative and absolute for rounding; empty
    nodes get radius -1). Returns node centres, radii, range starts (N,), ends (N,), ``members`` (K,) and depth.
    """
    k = len(ctr)
    depth = 0
    while k > leaf << depth:
        depth += 1
    n_nodes = (1 << (depth + 1)) - 1
    lo = np.zeros(n_nodes, np.int64)
    hi = np.zeros(n_nodes, np.int64)
    hi[0] = k
    order = np.arange(k, dtype=np.int64)
    for d in range(depth + 1):
        first = (1 << d) - 1
        nodes = np.arange(first, first + (1 << d))
        if d < depth:
            mid = (lo[nodes] + hi[nodes]) // 2
            lo[2 * nodes + 1], hi[2 * nodes + 1] = lo[nodes], mid
            lo[2 * nodes + 2], hi[2 * nodes + 2] = mid, hi[nodes]
        if d == depth or k == 0:
            continue
        # sort each node's members along its longest extent (stable: deterministic)
        owner = np.repeat(nodes, hi[nodes] - lo[nodes])
        pts = ctr[order]
        big = np.full((len(nodes), pts.shape[1]), -np.inf)
        small = np.full((len(nodes), pts.shape[1]), np.inf)
        np.maximum.at(big, owner - first, pts)
        np.minimum.at(small, owner - first, pts)
        ax = np.argmax(big - small, axis=1)
        along = pts[np.arange(k), ax[owner - first]]
        order = order[np.lexsort((along, owner))]
    n_ctr = np.zeros((n_nodes, 3))
    n_rad = np.full(n_nodes, -1.0)
    cnt = hi - lo
    for d in range(depth + 1):
        first = (1 << d) - 1
        nodes = np.arange(first, first + (1 << d))
        nodes = nodes[cnt[nodes] > 0]
        if len(nodes) == 0:
            continue
        owner = np.repeat(nodes, cnt[nodes])
        c_m, r_m = ctr[order], rad[order]
        s = np.zeros((n_nodes, 3))
        np.add.at(s, owner, c_m)
        n_ctr[nodes] = s[nodes] / cnt[nodes][:, None]
        r = np.full(n_nodes, -np.inf)
        np.maximum.at(r, owner, np.linalg.norm(c_m - n_ctr[owner], axis=1) + r_m)
        n_rad[nodes] = r[nodes] * (1.0 + 1e-12) + 1e-12
    return n_ctr, n_rad, lo, hi, order, depth


_NO_TREE = _ball_tree(np.zeros((0, 3)), np.zeros(0))  # no UE samples (the extensions before the last)
_NO_REG = np.zeros((0, 2, 6))  # no UE-side regions (the joins other than the last extension's)
_NO_PL = np.zeros((0, 4))
_NO_TWO = np.zeros(0, np.bool_)


@njit
def _in_region(reg: np.ndarray, k: int, side: int, a0: float, a1: float, a2: float, c0: float, c1: float, c2: float,
               r: float, tol: float) -> bool:
    """Whether the point ``a`` lies in the UE-side region ``reg[k, side]`` (:func:`_ue_side_regions`) of a ball of
    centre ``c`` and radius ``r``: within ``r`` (plus ``tol`` and a
    ``1e-9 (1 + |a - c|)`` rounding slack) of the cone of directions from ``c`` (exact distance to the cone: with ``x`` along the axis and ``y`` across,
    inside when ``y cos - x sin <= 0``, else ``y cos - x sin`` where the nearest point is on the cone's surface
    (``x cos + y sin >= 0``), else the distance to the apex); a side without UE samples holds nothing."""
    if not reg[k, side, 5] > 0.0:
        return False
    d0, d1, d2 = a0 - c0, a1 - c1, a2 - c2
    dd = d0 * d0 + d1 * d1 + d2 * d2
    x = d0 * reg[k, side, 0] + d1 * reg[k, side, 1] + d2 * reg[k, side, 2]
    y = np.sqrt(max(dd - x * x, 0.0))
    c, s = reg[k, side, 3], reg[k, side, 4]
    f = y * c - x * s
    if f <= 0.0:
        return True
    lim = r + tol + 1e-9 * (1.0 + np.sqrt(dd))
    if x * c + y * s >= 0.0:
        return f <= lim
    return dd <= lim * lim


@njit
def _cone_record(reg: np.ndarray, k: int, side: int, sx: float, sy: float, sz: float, theta: float) -> None:
    """Write a direction cone (axis ``s`` (not unit), half-angle ``theta`` [rad], widened by 1e-9 for rounding;
    ``theta >= pi`` or a vanishing axis: every direction) into ``reg[k, side]`` as axis, cos, sin, 1."""
    sn = np.sqrt(sx * sx + sy * sy + sz * sz)
    theta += 1e-9
    if not sn > 0.0 or theta >= np.pi:
        sx, sy, sz, sn, theta = 1.0, 0.0, 0.0, 1.0, np.pi
    reg[k, side, 0], reg[k, side, 1], reg[k, side, 2] = sx / sn, sy / sn, sz / sn
    reg[k, side, 3], reg[k, side, 4] = np.cos(theta), np.sin(theta)
    if theta >= np.pi:
        reg[k, side, 3], reg[k, side, 4] = -1.0, 0.0
    reg[k, side, 5] = 1.0


@njit
def _angle_to(ax: float, ay: float, az: float, b: np.ndarray) -> float:
    """Angle [rad] between ``a`` and ``b[:3]`` (atan2 of the cross and dot products)."""
    c0, c1, c2 = ay * b[2] - az * b[1], az * b[0] - ax * b[2], ax * b[1] - ay * b[0]
    return np.arctan2(np.sqrt(c0 * c0 + c1 * c1 + c2 * c2), ax * b[0] + ay * b[1] + az * b[2])


@njit
def _ue_side_regions(ue: np.ndarray, cols: np.ndarray, normal: np.ndarray, offset: np.ndarray, hull: np.ndarray,
                     hull_count: np.ndarray, center: np.ndarray, tol: float) -> np.ndarray:
    """UE-side regions of the last facets (module docstring, step 9): for each facet ``cols[i]`` and each side
    (0: the positive side of its plane, 1: the negative one) a circular cone of directions holding every direction
    from the mirror image ``u'`` (in the facet's plane) of a UE sample on that side to a point of the facet's hull.
    Axis: the sum of the unit directions from each ``u'`` to the facet's centre; half-angle: the widest angle from it
    to a hull vertex seen from a ``u'`` (the directions into the hull from one ``u'`` are the convex cone of its
    vertex directions, which a circular cone under 90 deg holding the vertex directions holds), widened by
    ``1e-7 + 1e-8 max(1, 1 / d)`` rad (``acos`` rounding, the in-facet tolerance; ``d`` the nearest such UE's
    distance to the plane); 90 deg or more: every direction. Returns (C, 2, 6): unit axis, cos, sin of the
    half-angle, and 1 where the side has UE samples (else all 0). UE samples count on a side from
    ``tol - 1e-12 (1 + |u|_1 + |offset|)``, a little lenient for rounding."""
    n_c, n_u = cols.shape[0], ue.shape[0]
    reg = np.zeros((n_c, 2, 6))
    side = np.zeros(n_u, np.int64)  # per UE sample: bit 0 / 1 set when it counts on side 0 / 1
    sds = np.zeros(n_u)
    sx, sy, sz, dmin, cmin = np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2)  # per side
    m = np.zeros(2, np.int64)
    for i in range(n_c):
        k = cols[i]
        for g in range(2):
            sx[g] = sy[g] = sz[g] = 0.0
            m[g] = 0
            dmin[g] = np.inf
            cmin[g] = 1.0  # the smallest cos^2 below, then its cos
        for u in range(n_u):  # which side, and the sum of the unit directions from u' to the facet's centre
            sd = ue[u, 0] * normal[k, 0] + ue[u, 1] * normal[k, 1] + ue[u, 2] * normal[k, 2] - offset[k]
            lim = tol - 1e-12 * (1.0 + abs(ue[u, 0]) + abs(ue[u, 1]) + abs(ue[u, 2]) + abs(offset[k]))
            sds[u] = sd
            side[u] = (1 if sd > lim else 0) | (2 if -sd > lim else 0)  # both only for a UE in the plane, tol = 0
            if side[u] == 0:
                continue
            x0 = center[k, 0] - ue[u, 0] + 2.0 * sd * normal[k, 0]
            x1 = center[k, 1] - ue[u, 1] + 2.0 * sd * normal[k, 1]
            x2 = center[k, 2] - ue[u, 2] + 2.0 * sd * normal[k, 2]
            nn = np.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
            for g in range(2):
                if side[u] & (1 << g):
                    if nn > 0.0:
                        sx[g], sy[g], sz[g] = sx[g] + x0 / nn, sy[g] + x1 / nn, sz[g] + x2 / nn
                    dmin[g] = min(dmin[g], sd if g == 0 else -sd)
                    m[g] += 1
        for g in range(2):
            sn = np.sqrt(sx[g] * sx[g] + sy[g] * sy[g] + sz[g] * sz[g])
            if m[g] > 0 and not (sn > 1e-6 * m[g] and dmin[g] > 0.0):
                cmin[g] = -2.0  # every direction
            elif m[g] > 0:
                sx[g], sy[g], sz[g] = sx[g] / sn, sy[g] / sn, sz[g] / sn
        for u in range(n_u):  # the widest angle from the axis to a hull vertex seen from u'
            if side[u] == 0:
                continue
            p0 = ue[u, 0] - 2.0 * sds[u] * normal[k, 0]
            p1 = ue[u, 1] - 2.0 * sds[u] * normal[k, 1]
            p2 = ue[u, 2] - 2.0 * sds[u] * normal[k, 2]
            for g in range(2):
                if not side[u] & (1 << g) or cmin[g] < 0.0:  # no side, or already every direction
                    continue
                for j in range(hull_count[k]):  # the smallest cos^2 (no sqrt); a vertex at 90 deg or more: -1
                    b0, b1, b2 = hull[k, j, 0] - p0, hull[k, j, 1] - p1, hull[k, j, 2] - p2
                    dot = b0 * sx[g] + b1 * sy[g] + b2 * sz[g]
                    if not dot > 0.0:
                        cmin[g] = -1.0
                        break
                    cmin[g] = min(cmin[g], dot * dot / (b0 * b0 + b1 * b1 + b2 * b2))
        for g in range(2):
            if m[g] == 0:
                continue
            if cmin[g] >= 0.0:
                cmin[g] = np.sqrt(cmin[g])
            if cmin[g] < -1.0:
                _cone_record(reg, i, g, 1.0, 0.0, 0.0, np.pi)
                continue
            theta = np.arccos(max(-1.0, min(1.0, cmin[g]))) + 1e-7 + 1e-8 * max(1.0, 1.0 / dmin[g])
            if not theta < 0.5 * np.pi:
                theta = np.pi
            _cone_record(reg, i, g, sx[g], sy[g], sz[g], theta)
    return reg


@njit
def _node_regions(reg: np.ndarray, lo: np.ndarray, hi: np.ndarray, members: np.ndarray, n_rad: np.ndarray,
                  mod: int, r0: int, r1: int, out: np.ndarray) -> None:
    """UE-side regions of the nodes ``j`` with ``r0 <= j % mod < r1`` of a :func:`_ball_tree` over the columns of
    ``reg``, written to ``out[j]`` ((N, 2, 6), zero; calls with disjoint residues may run at once; each level has
    about the same work, and below the sixth a level's nodes spread over every residue): per side, one cone
    holding the cones of the node's members (as in :func:`_ue_side_regions`); a point in a member's region of one
    side lies within the node's radius of the node's cone of that side (the node's ball holds the member's)."""
    for j in range(lo.shape[0]):
        if not (r0 <= j % mod < r1 and n_rad[j] >= 0.0):
            continue
        for side in range(2):
            sx = sy = sz = 0.0
            m = 0
            wide = False
            for jj in range(lo[j], hi[j]):
                k = members[jj]
                if not reg[k, side, 5] > 0.0:
                    continue
                if reg[k, side, 3] <= -1.0:
                    wide = True
                    break
                sx, sy, sz = sx + reg[k, side, 0], sy + reg[k, side, 1], sz + reg[k, side, 2]
                m += 1
            if wide:
                _cone_record(out, j, side, 1.0, 0.0, 0.0, np.pi)
                continue
            if m == 0:
                continue
            sn = np.sqrt(sx * sx + sy * sy + sz * sz)
            theta = np.pi
            if sn > 1e-6 * m:
                theta = 0.0
                for jj in range(lo[j], hi[j]):
                    k = members[jj]
                    if reg[k, side, 5] > 0.0:
                        th = np.arctan2(reg[k, side, 4], reg[k, side, 3])
                        theta = max(theta, _angle_to(sx / sn, sy / sn, sz / sn, reg[k, side]) + th)
            _cone_record(out, j, side, sx, sy, sz, theta)


@njit
def _grown(out_r: np.ndarray, out_k: np.ndarray, n: int, need: int):
    """Pair arrays with room for at least ``need`` entries (doubled), their first ``n`` copied."""
    cap = max(2 * out_r.shape[0], need)
    grown_r = np.empty(cap, np.int64)
    grown_k = np.empty(cap, np.int64)
    grown_r[:n] = out_r[:n]
    grown_k[:n] = out_k[:n]
    return grown_r, grown_k


@njit
def _tree_walk(row: int, a0: float, a1: float, a2: float, x0: float, x1: float, x2: float, c: float, s: float,
               w: bool, ctr: np.ndarray, rad: np.ndarray, n_ctr: np.ndarray, n_rad: np.ndarray, lo: np.ndarray,
               hi: np.ndarray, members: np.ndarray, depth: int, tol: float, pl: np.ndarray, po: np.ndarray, pc: int,
               pa: float, out_r: np.ndarray, out_k: np.ndarray, n: int, stack: np.ndarray, hn: np.ndarray,
               ho: float, creg: np.ndarray, nreg: np.ndarray, cpl: np.ndarray, ctwo: np.ndarray, soa: np.ndarray,
               msk: np.ndarray):
    """One row of :func:`_tree_pairs_kernel` (apex ``a``, unit axis ``x``, cone cos / sin, ``wide``; side planes
    ``pl[:pc]`` with offsets ``po``; a column must also lie strictly in the half-space ``hn . x - ho > tol``, a ball
    reach into it; ``hn = 0``, ``ho = -inf``: none). With UE-side regions (``creg`` (K, 2, 6) per column and
    ``nreg`` (N, 2, 6) per node, :func:`_ue_side_regions`; empty: none) a column must also have the apex strictly on
    a reflecting side of its plane ``cpl`` (K, 4) (two-sided ``ctwo``) and in its region of that side, a node in one
    of its two regions (:func:`_in_region`). Appends (row, column) pairs at ``n`` (the arrays must hold ``n`` plus
    every column: no arrays are returned, which costs in numba); ``soa`` (4, K): the columns' centres and radii in
    the order of ``members``; ``msk``: scratch of at least a leaf's size. Returns the new count and the member tests."""
    tests = 0
    start = n
    first_leaf = (1 << depth) - 1
    top = 0
    node_tol = tol  # the nodes' side-plane slack: the margin at the farthest point of the root's ball (one sqrt)
    if n_rad.shape[0] and n_rad[0] >= 0.0:
        stack[0] = 0
        top = 1
        if pa > 0.0 and pc > 0:
            node_tol = _beam_slack(np.sqrt((n_ctr[0, 0] - a0) ** 2 + (n_ctr[0, 1] - a1) ** 2 + (n_ctr[0, 2] - a2) ** 2)
                                   + n_rad[0], pa, tol)
    while top > 0:
        top -= 1
        j = stack[top]
        r = n_rad[j]
        if not hn[0] * n_ctr[j, 0] + hn[1] * n_ctr[j, 1] + hn[2] * n_ctr[j, 2] - ho + r * (1.0 + 1e-9) > tol:
            continue
        ok = True
        for e in range(pc):  # the ball not entirely outside a side plane (the cheapest test first)
            v = pl[e, 0] * n_ctr[j, 0] + pl[e, 1] * n_ctr[j, 1] + pl[e, 2] * n_ctr[j, 2] - po[e]
            if not v >= -r - node_tol:
                ok = False
                break
        if not ok:
            continue
        if not (w or _cone_meets(n_ctr[j, 0] - a0, n_ctr[j, 1] - a1, n_ctr[j, 2] - a2, x0, x1, x2, r * (1.0 + 1e-9),
                                 c, s, tol)):
            continue
        if nreg.shape[0] and not (_in_region(nreg, j, 0, a0, a1, a2, n_ctr[j, 0], n_ctr[j, 1], n_ctr[j, 2],
                                             r * (1.0 + 1e-9), tol)
                                  or _in_region(nreg, j, 1, a0, a1, a2, n_ctr[j, 0], n_ctr[j, 1], n_ctr[j, 2],
                                                r * (1.0 + 1e-9), tol)):
            continue
        if j < first_leaf:
            for ch_j in (2 * j + 2, 2 * j + 1):
                if n_rad[ch_j] >= 0.0:
                    stack[top] = ch_j
                    top += 1
            continue
        m0, m1 = lo[j], hi[j]
        tests += m1 - m0
        # the cheap member tests branch-free on the leaf's balls in tree order (soa: x, y, z, radius; the compiler
        # vectorises these loops), in _cone_meets' formulas: the half-space, the cone, then the side planes with the
        # row's largest slack (no sqrt; drops only what the exact slack below drops too)
        for jj in range(m0, m1):
            cx, cy, cz, rk = soa[0, jj], soa[1, jj], soa[2, jj], soa[3, jj]
            ok = hn[0] * cx + hn[1] * cy + hn[2] * cz - ho + rk > tol
            dx, dy, dz = cx - a0, cy - a1, cz - a2
            d2 = dx * dx + dy * dy + dz * dz
            xx = dx * x0 + dy * x1 + dz * x2
            yy = np.sqrt(max(d2 - xx * xx, 0.0))
            lim = rk + tol + 1e-9 * (1.0 + np.sqrt(d2))
            msk[jj - m0] = ok & (w | (yy * c - xx * s <= lim) | (d2 <= lim * lim))
        for e in range(pc):
            p0, p1, p2, pe = pl[e, 0], pl[e, 1], pl[e, 2], po[e]
            for jj in range(m0, m1):
                msk[jj - m0] &= not (p0 * soa[0, jj] + p1 * soa[1, jj] + p2 * soa[2, jj] - pe < -soa[3, jj] - node_tol)
        for jj in range(m0, m1):
            if not msk[jj - m0]:
                continue
            k = members[jj]
            if creg.shape[0]:  # the apex on a reflecting side of plane k (step 2), in k's UE-side region (step 9)
                sk = a0 * cpl[k, 0] + a1 * cpl[k, 1] + a2 * cpl[k, 2] - cpl[k, 3]
                if not (abs(sk) > tol and (ctwo[k] or sk > 0)):
                    continue
                if not _in_region(creg, k, 0 if sk > 0 else 1, a0, a1, a2, ctr[k, 0], ctr[k, 1], ctr[k, 2], rad[k],
                                  tol):
                    continue
            inside = True
            ptol = tol
            if pa > 0.0 and pc > 0:
                dd = np.sqrt((ctr[k, 0] - a0) ** 2 + (ctr[k, 1] - a1) ** 2 + (ctr[k, 2] - a2) ** 2) + rad[k]
                ptol = _beam_slack(dd, pa, tol)
            for e in range(pc):  # the ball not entirely outside one side plane of the beam
                v = pl[e, 0] * ctr[k, 0] + pl[e, 1] * ctr[k, 1] + pl[e, 2] * ctr[k, 2] - po[e]
                if not v >= -rad[k] - ptol:
                    inside = False
                    break
            if not inside:
                continue
            out_r[n] = row
            out_k[n] = k
            n += 1
    if n - start > 32:
        out_k[start:n] = np.sort(out_k[start:n])
    else:  # a few: insertion sort in place (np.sort allocates, and most rows of the UE walks have none)
        for i in range(start + 1, n):
            v = out_k[i]
            j = i - 1
            while j >= start and out_k[j] > v:
                out_k[j + 1] = out_k[j]
                j -= 1
            out_k[j + 1] = v
    return n, tests


@njit
def _tree_pairs_kernel(ap: np.ndarray, axis: np.ndarray, ch: np.ndarray, sh: np.ndarray, wide: np.ndarray,
                       ctr: np.ndarray, rad: np.ndarray, n_ctr: np.ndarray, n_rad: np.ndarray, lo: np.ndarray,
                       hi: np.ndarray, members: np.ndarray, depth: int, tol: float, pl: np.ndarray, po: np.ndarray,
                       pc: np.ndarray, pa: np.ndarray, creg: np.ndarray, nreg: np.ndarray, cpl: np.ndarray,
                       ctwo: np.ndarray, hs: np.ndarray):
    """Compiled cone join of :meth:`Tracer._cone_pairs` down a :func:`_ball_tree`: for each row (apex ``ap``, unit
    ``axis``, cos / sin of the half-angle, ``wide``) a node is opened when its ball passes the lenient cone test
    (:func:`_cone_meets`) and lies not entirely outside one of the row's ``pc`` side planes ``pl``, ``po`` (by more
    than ``tol``, or the :func:`_beam_slack` margin where ``pa`` > 0), with the node's radius and distance in the
    slacks: each test is 1-Lipschitz in the centre, so a node whose ball holds a passing member ball passes. The
    members of the leaves reached get the same tests on their own balls; UE-side regions ``creg``, ``nreg`` with the
    columns' planes ``cpl`` and ``ctwo`` as in :func:`_tree_walk` (empty: none); with ``hs`` (R, 4) (empty: none) a
    ball must also reach into the row's half-space ``hs[:3] . x - hs[3] > tol``. Returns rows (P,), columns (P,)
    sorted by row then column (without regions and half-spaces: the numpy two-level join's pairs), and the number of
    member tests."""
    n_r = ap.shape[0]
    out_r = np.empty(max(16, 4 * n_r), np.int64)
    out_k = np.empty(max(16, 4 * n_r), np.int64)
    stack = np.empty(2 * depth + 4, np.int64)
    soa, msk = _tree_soa(ctr, rad, members)
    n = 0
    tests = 0
    hn = np.zeros(3)
    for i in range(n_r):
        ho = -np.inf
        if hs.shape[0]:
            hn[0], hn[1], hn[2], ho = hs[i, 0], hs[i, 1], hs[i, 2], hs[i, 3]
        if n + ctr.shape[0] > out_r.shape[0]:  # room for every column of this row
            out_r, out_k = _grown(out_r, out_k, n, n + ctr.shape[0])
        n, t = _tree_walk(i, ap[i, 0], ap[i, 1], ap[i, 2], axis[i, 0], axis[i, 1], axis[i, 2], ch[i], sh[i], wide[i],
                          ctr, rad, n_ctr, n_rad, lo, hi, members, depth, tol, pl[i], po[i], pc[i], pa[i], out_r, out_k,
                          n, stack, hn, ho, creg, nreg, cpl, ctwo, soa, msk)
        tests += t
    return out_r[:n], out_k[:n], tests


@njit
def _region_pairs_kernel(rr: np.ndarray, kk: np.ndarray, ap: np.ndarray, creg: np.ndarray, cpl: np.ndarray,
                         ctwo: np.ndarray, ctr: np.ndarray, rad: np.ndarray, tol: float, out_r: np.ndarray,
                         out_k: np.ndarray) -> int:
    """Step 9 on (row, column) pairs ``rr``, ``kk`` of a join made without UE-side regions (:meth:`Tracer._extend`'s
    kept pairs): a pair passes when row ``rr[p]``'s apex ``ap`` lies strictly on a reflecting side of column
    ``kk[p]``'s plane ``cpl`` (two-sided ``ctwo``) and in its UE-side region of that side (``creg``, balls ``ctr``,
    ``rad``), the member test of :func:`_tree_walk` in the same formulas, so the pairs that pass are those of the
    join with regions. Writes them in order into ``out_r``, ``out_k`` (at least as long) and returns their count."""
    n = 0
    for p in range(rr.shape[0]):
        r, k = rr[p], kk[p]
        a0, a1, a2 = ap[r, 0], ap[r, 1], ap[r, 2]
        sk = a0 * cpl[k, 0] + a1 * cpl[k, 1] + a2 * cpl[k, 2] - cpl[k, 3]
        if not (abs(sk) > tol and (ctwo[k] or sk > 0)):
            continue
        if _in_region(creg, k, 0 if sk > 0 else 1, a0, a1, a2, ctr[k, 0], ctr[k, 1], ctr[k, 2], rad[k], tol):
            out_r[n] = r
            out_k[n] = k
            n += 1
    return n


@njit
def _tree_soa(ctr: np.ndarray, rad: np.ndarray, members: np.ndarray):
    """The balls' centres and radii (4, K) in the order of a :func:`_ball_tree`'s ``members``, and a scratch mask
    (K,) for :func:`_tree_walk`."""
    k = members.shape[0]
    soa = np.empty((4, k))
    for jj in range(k):
        m = members[jj]
        soa[0, jj], soa[1, jj], soa[2, jj], soa[3, jj] = ctr[m, 0], ctr[m, 1], ctr[m, 2], rad[m]
    return soa, np.zeros(max(k, 1), np.bool_)


@njit
def _lit_cone(buf: np.ndarray, c: int, k: int, ap: np.ndarray, a_new: float, hull: np.ndarray,
              hull_count: np.ndarray):
    """The circular cone around the beam from a new chain's image ``ap`` (at ``a_new`` from plane k) through its lit
    polygon ``buf[:c]`` (facet k's hull cut to the parent's beam by :func:`_beam_cut`, ``c != 0``; a sliver or an
    overflow, ``c < 3``, is replaced in ``buf`` by k's hull): returns the vertex count, the unit axis (to the
    vertex mean) and the half-angle [rad] (the widest vertex by its cosine, one acos, 1e-7 rad more for its rounding
    at small angles and ``1e-8 max(1, 1 / a_new)`` for the in-facet tolerance)."""
    if c < 3:  # a sliver or an overflow: k's hull
        c = hull_count[k]
        for j in range(c):
            buf[j, 0], buf[j, 1], buf[j, 2] = hull[k, j, 0], hull[k, j, 1], hull[k, j, 2]
    m0 = m1 = m2 = 0.0
    for j in range(c):
        m0 += buf[j, 0] / c
        m1 += buf[j, 1] / c
        m2 += buf[j, 2] / c
    x0, x1, x2 = m0 - ap[0], m1 - ap[1], m2 - ap[2]
    nn = np.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
    if nn > 0:
        x0, x1, x2 = x0 / nn, x1 / nn, x2 / nn
    cmin = 1.0
    for j in range(c):
        b0, b1, b2 = buf[j, 0] - ap[0], buf[j, 1] - ap[1], buf[j, 2] - ap[2]
        bn = np.sqrt(b0 * b0 + b1 * b1 + b2 * b2)
        cmin = min(cmin, (b0 * x0 + b1 * x1 + b2 * x2) / bn if bn > 0.0 else -1.0)
    return c, x0, x1, x2, np.arccos(max(-1.0, cmin)) + 1e-7 + 1e-8 * max(1.0, 1.0 / max(a_new, 1e-300))


@njit
def _in_lit_beam(buf: np.ndarray, c: int, ap: np.ndarray, a_new: float, ue: np.ndarray, zero: np.ndarray,
                 pl: np.ndarray, po: np.ndarray, out_k: np.ndarray, n0: int, n: int, tol: float) -> int:
    """Of the UE samples ``out_k[n0:n]`` found in a new chain's circular cone, those inside the side planes of the
    beam from ``ap`` through its lit polygon ``buf[:c]`` (:func:`_poly_planes`, with the :func:`_beam_slack`
    margins; the planes into ``pl``, ``po``), kept in order at ``n0``; returns the new end."""
    _poly_planes(buf, c, ap, pl)
    for e in range(c):
        po[e] = pl[e, 0] * ap[0] + pl[e, 1] * ap[1] + pl[e, 2] * ap[2]
    m = n0
    for jj in range(n0, n):
        u = out_k[jj]
        ptol = tol
        if a_new > 0.0 and c > 0:
            dd = np.sqrt((ue[u, 0] - ap[0]) ** 2 + (ue[u, 1] - ap[1]) ** 2 + (ue[u, 2] - ap[2]) ** 2) + zero[u]
            ptol = _beam_slack(dd, a_new, tol)
        inside = True
        for e in range(c):
            v = pl[e, 0] * ue[u, 0] + pl[e, 1] * ue[u, 1] + pl[e, 2] * ue[u, 2] - po[e]
            if not v >= -zero[u] - ptol:
                inside = False
                break
        if inside:
            out_k[m] = u
            m += 1
    return m


@njit
def _ue_loop_pairs(p: int, a0: float, a1: float, a2: float, x0: float, x1: float, x2: float, half: float, h0: float,
                   h1: float, h2: float, ho: float, ue_t: np.ndarray, rmax: float, tol: float, msk: np.ndarray,
                   out_r: np.ndarray, out_k: np.ndarray, n: int) -> int:
    """:func:`_tree_walk`'s member tests (the side ``hn . u - ho > tol``, the circular cone from ``ap``, axis ``x``)
    on every UE sample in index order (the same members, sorted): first the side and a pre-test for all of them in
    one branch-free pass over ``ue_t`` (3, U), the coordinates by axis, into ``msk`` (U,) (the compiler vectorises
    it; the pre-test drops only what :func:`_cone_meets` drops, a NaN fails both), then the exact cone test on those
    that pass; ``rmax``: the largest margin of :func:`_cone_meets` over the UE samples, a UE whose ``y cos - x sin``
    exceeds it fails it). Appends (p, UE) pairs at ``n``; returns the new count."""
    ch_, sh_, w_ = np.cos(half), np.sin(half), half >= 0.5 * np.pi
    r2, c2 = rmax * rmax * 1.0001, ch_ * ch_
    ux, uy, uz = ue_t[0], ue_t[1], ue_t[2]
    hits = 0
    for u in range(ux.shape[0]):
        side = h0 * ux[u] + h1 * uy[u] + h2 * uz[u] - ho > tol  # (a UE sample is a ball of radius 0)
        d0, d1, d2 = ux[u] - a0, uy[u] - a1, uz[u] - a2
        dd = d0 * d0 + d1 * d1 + d2 * d2
        xx = d0 * x0 + d1 * x1 + d2 * x2
        bound = xx * sh_ + rmax
        near = (dd <= r2) | ((bound >= 0.0) & ((dd - xx * xx) * c2 <= bound * bound * 1.0001))
        ok = side & (w_ | near)
        msk[u] = ok
        hits += ok
    if hits:
        for u in range(ux.shape[0]):
            if not msk[u]:
                continue
            if not (w_ or _cone_meets(ux[u] - a0, uy[u] - a1, uz[u] - a2, x0, x1, x2, 0.0, ch_, sh_, tol)):
                continue
            out_r[n] = p
            out_k[n] = u
            n += 1
    return n


@njit
def _child_ue_walk(p: int, buf: np.ndarray, c: int, k: int, ap: np.ndarray, a_new: float, sk: float,
                   hull: np.ndarray, hull_count: np.ndarray, normal: np.ndarray, offset: np.ndarray, tol: float,
                   ue: np.ndarray, zero: np.ndarray, n_ctr: np.ndarray, n_rad: np.ndarray, lo: np.ndarray,
                   hi: np.ndarray, members: np.ndarray, depth: int, pl: np.ndarray, po: np.ndarray, hn: np.ndarray,
                   out_r: np.ndarray, out_k: np.ndarray, n: int, stack: np.ndarray, ue_soa: np.ndarray,
                   ue_msk: np.ndarray):
    """Step 7 with 8 for one new chain p of the last order before it is built, for many UE samples (else the caller
    runs :func:`_ue_loop_pairs`): the circular cone (:func:`_lit_cone`) and side planes (:func:`_in_lit_beam`) of
    the beam from its image ``ap`` through its lit polygon ``buf[:c]``, and the UE samples of the :func:`_ball_tree`
    ``n_*`` inside them (:func:`_tree_walk`) that lie strictly on the reflecting side ``sk`` of plane k, the side of
    the parent's image (the side test of :meth:`Tracer._evaluate`, here also on the tree's balls). The walk runs with
    the circular cone and the side only; the side planes (costlier to build) are then tested on the members it found
    (the same members as one walk with the planes: the node tests only prune; most new chains have none). Appends
    (p, UE) pairs at ``n`` (the arrays must hold ``n`` plus every UE sample); returns the new count and the member
    tests."""
    c, x0, x1, x2, half = _lit_cone(buf, c, k, ap, a_new, hull, hull_count)
    for d in range(3):
        hn[d] = sk * normal[k, d]
    n0 = n
    n, t = _tree_walk(p, ap[0], ap[1], ap[2], x0, x1, x2, np.cos(half), np.sin(half), half >= 0.5 * np.pi, ue,
                      zero, n_ctr, n_rad, lo, hi, members, depth, tol, pl, po, 0, a_new, out_r, out_k, n, stack, hn,
                      sk * offset[k], _NO_REG, _NO_REG, _NO_PL, _NO_TWO, ue_soa, ue_msk)
    if n == n0:
        return n, t
    return _in_lit_beam(buf, c, ap, a_new, ue, zero, pl, po, out_k, n0, n, tol), t


@njit
def _hull_reaches(hull: np.ndarray, hull_count: np.ndarray, f: int, normal: np.ndarray, offset: np.ndarray, g: int,
                  sgn: float, tol: float) -> bool:
    """Whether some hull vertex of facet ``f`` lies on side ``sgn`` of facet ``g``'s plane (``> -tol``)."""
    for j in range(hull_count[f]):
        v = hull[f, j, 0] * normal[g, 0] + hull[f, j, 1] * normal[g, 1] + hull[f, j, 2] * normal[g, 2] - offset[g]
        if v * sgn > -tol:
            return True
    return False


@njit
def _extend_tests_kernel(q: np.ndarray, rr: np.ndarray, kk: np.ndarray, last: np.ndarray, apex: np.ndarray,
                         sg_last: np.ndarray, cone: np.ndarray, normal: np.ndarray, offset: np.ndarray,
                         two_sided: np.ndarray, center: np.ndarray, radius: np.ndarray, hull: np.ndarray,
                         hull_count: np.ndarray, tol: float, ecnt: np.ndarray, dist_a: np.ndarray, cut: bool,
                         ue_join: bool, ue: np.ndarray, n_ctr: np.ndarray, n_rad: np.ndarray, lo: np.ndarray,
                         hi: np.ndarray, members: np.ndarray, depth: int, ue_loop: bool):
    """Compiled steps 2-6 of :meth:`Tracer._extend` for each (parent ``q``, beam row ``rr``, facet ``kk``) pair:
    ``k != f_n``, the apex on a reflecting side of plane k, the sphere and hull reach tests and the exact beam test on
    k's hull, in the numpy code's formulas (each a necessary condition with the ``tol`` slack).
    With ``cut`` (``cone`` then holds the side planes of the beams through the parents' lit polygons, ``ecnt`` (R,) of
    them per row, ``dist_a`` (Q,) the apexes' distances to the last facet's plane), step 6 becomes the lit-polygon cut
    of step 8 of the module docstring: k's hull cut to the whole beam must keep a vertex; with ``ue_join`` too (the
    last order) the cut polygon goes on to step 7 (:func:`_lit_cone`, then :func:`_ue_loop_pairs` on each UE sample
    with ``ue_loop``, else :func:`_child_ue_walk` on the UE tree ``n_*``; then :func:`_in_lit_beam`) and a pair is
    kept only with a candidate UE. Returns the kept mask (P,), the apex's signed distance to plane k (P,), the (pair, UE)
    candidates (sorted), the pairs through the cut and the UE member tests."""
    n = q.shape[0]
    keep = np.zeros(n, np.bool_)
    s_out = np.zeros(n)
    cap_b = hull.shape[1] + cone.shape[1] + 4
    buf = np.zeros((cap_b, 3))
    tmp = np.zeros_like(buf)
    pl = np.zeros((cap_b, 3))
    po = np.zeros(cap_b)
    zero = np.zeros(ue.shape[0])
    ue_t = np.ascontiguousarray(ue.T)  # by axis, for the vectorised pass of _ue_loop_pairs
    msk = np.zeros(ue.shape[0], np.bool_)
    ue_soa, ue_msk = _tree_soa(ue, zero, members)  # for the tree walk of many UE samples
    root_c = n_ctr[0] if n_ctr.shape[0] else np.zeros(3)
    root_r = n_rad[0] if n_rad.shape[0] else -1.0
    ap = np.zeros(3)
    hn = np.zeros(3)
    pr = np.empty(16, np.int64)
    pu = np.empty(16, np.int64)
    stack = np.empty(2 * depth + 4, np.int64)
    n_pairs = 0
    joined = 0
    tests = 0
    for p in range(n):
        k, i, r = kk[p], q[p], rr[p]
        lf = last[i]
        if k == lf:
            continue
        a0, a1, a2 = apex[i, 0], apex[i, 1], apex[i, 2]
        s = a0 * normal[k, 0] + a1 * normal[k, 1] + a2 * normal[k, 2] - offset[k]
        if not (abs(s) > tol and (two_sided[k] or s > 0)):
            continue
        sg = sg_last[i]
        sk = 1.0 if s > 0 else -1.0
        v = center[k, 0] * normal[lf, 0] + center[k, 1] * normal[lf, 1] + center[k, 2] * normal[lf, 2] - offset[lf]
        if not (v * sg + radius[k] > -tol):
            continue
        v = center[lf, 0] * normal[k, 0] + center[lf, 1] * normal[k, 1] + center[lf, 2] * normal[k, 2] - offset[k]
        if not (v * sk + radius[lf] > -tol):
            continue
        # 4. k reaches in front of the last facet; 5. the last facet reaches to the apex's side of plane k
        if not (_hull_reaches(hull, hull_count, k, normal, offset, lf, sg, tol)
                and _hull_reaches(hull, hull_count, lf, normal, offset, k, sk, tol)):
            continue
        if cut:  # 8. k's hull cut to the beam through the parent's lit polygon keeps a vertex
            c = _beam_cut(hull, hull_count, k, cone[r], ecnt[r], apex[i], dist_a[i], normal[lf], offset[lf], sg, tol,
                          buf, tmp)
            if c == 0:
                continue
            if ue_join:  # 7. a UE in the beam through the new chain's lit polygon (that cut polygon)
                joined += 1
                ap[0] = a0 - 2.0 * s * normal[k, 0]
                ap[1] = a1 - 2.0 * s * normal[k, 1]
                ap[2] = a2 - 2.0 * s * normal[k, 2]
                n0 = n_pairs
                if n_pairs + ue.shape[0] > pr.shape[0]:  # room for every UE sample of this pair
                    pr, pu = _grown(pr, pu, n_pairs, n_pairs + ue.shape[0])
                # the UE strictly on the reflecting side of plane k, the side of the parent's image (I_n, the apex): sk
                if ue_loop:  # few UE samples: each one tested
                    c, x0, x1, x2, half = _lit_cone(buf, c, k, ap, abs(s), hull, hull_count)
                    # the largest margin of _cone_meets over the UE samples (in their tree's root ball)
                    rmax = tol + 1e-9 * (1.0 + np.sqrt((root_c[0] - ap[0]) ** 2 + (root_c[1] - ap[1]) ** 2
                                                       + (root_c[2] - ap[2]) ** 2) + max(root_r, 0.0))
                    n_pairs = _ue_loop_pairs(p, ap[0], ap[1], ap[2], x0, x1, x2, half, sk * normal[k, 0],
                                             sk * normal[k, 1], sk * normal[k, 2], sk * offset[k], ue_t, rmax, tol,
                                             msk, pr, pu, n_pairs)
                    tests += ue.shape[0]
                    if n_pairs > n0:
                        n_pairs = _in_lit_beam(buf, c, ap, abs(s), ue, zero, pl, po, pu, n0, n_pairs, tol)
                else:
                    n_pairs, t = _child_ue_walk(p, buf, c, k, ap, abs(s), sk, hull, hull_count, normal, offset, tol,
                                                ue, zero, n_ctr, n_rad, lo, hi, members, depth, pl, po, hn, pr, pu,
                                                n_pairs, stack, ue_soa, ue_msk)
                    tests += t
                if n_pairs == n0:
                    continue
            keep[p] = True
            s_out[p] = s
            continue
        outside = False
        for e in range(hull_count[lf]):  # 6. k's hull entirely outside one side plane of the beam
            allout = True
            for j in range(hull_count[k]):
                r0, r1, r2 = hull[k, j, 0] - a0, hull[k, j, 1] - a1, hull[k, j, 2] - a2
                val = cone[r, e, 0] * r0 + cone[r, e, 1] * r1 + cone[r, e, 2] * r2
                if not (val < -1e-9 * np.sqrt(r0 * r0 + r1 * r1 + r2 * r2) - tol):
                    allout = False
                    break
            if allout:
                outside = True
                break
        if outside:
            continue
        keep[p] = True
        s_out[p] = s
    return keep, s_out, pr[:n_pairs], pu[:n_pairs], joined, tests


# ---------------------------------------------------------------- lit polygons (compiled only; module docstring, step 8)
@njit
def _clip_into(src: np.ndarray, ns: int, dst: np.ndarray, nx: float, ny: float, nz: float, d: float, tol: float) -> int:
    """Sutherland-Hodgman: the convex polygon ``src[:ns]`` cut to ``n . x - d >= -tol``, written to ``dst``; returns
    the new vertex count (0: empty; -1: ``dst`` too short)."""
    m = 0
    cap = dst.shape[0]
    for i in range(ns):
        j = i + 1 if i + 1 < ns else 0
        vi = nx * src[i, 0] + ny * src[i, 1] + nz * src[i, 2] - d + tol
        vj = nx * src[j, 0] + ny * src[j, 1] + nz * src[j, 2] - d + tol
        if vi >= 0.0:
            if m == cap:
                return -1
            dst[m, 0], dst[m, 1], dst[m, 2] = src[i, 0], src[i, 1], src[i, 2]
            m += 1
        if (vi >= 0.0) != (vj >= 0.0) and ns > 1:
            if m == cap:
                return -1
            t = vi / (vi - vj)
            for c in range(3):
                dst[m, c] = src[i, c] + t * (src[j, c] - src[i, c])
            m += 1
    return m


@njit
def _poly_planes(poly: np.ndarray, cnt: int, apex: np.ndarray, planes: np.ndarray) -> None:
    """Unit side planes (through ``apex``, interior positive) of the beam from ``apex`` through the convex polygon
    ``poly[:cnt]``, one per edge into ``planes[:cnt]``; a plane that cannot be oriented reliably (short edge,
    apex nearly in the polygon's plane, a polygon vertex on its negative side) is left zero (no constraint)."""
    c0 = c1 = c2 = 0.0
    for i in range(cnt):
        c0 += poly[i, 0]
        c1 += poly[i, 1]
        c2 += poly[i, 2]
    c0, c1, c2 = c0 / cnt - apex[0], c1 / cnt - apex[1], c2 / cnt - apex[2]
    cn = np.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
    for e in range(planes.shape[0]):
        planes[e, 0] = planes[e, 1] = planes[e, 2] = 0.0
    if cnt < 3:
        return
    for e in range(cnt):
        f = e + 1 if e + 1 < cnt else 0
        a0, a1, a2 = poly[e, 0] - apex[0], poly[e, 1] - apex[1], poly[e, 2] - apex[2]
        b0, b1, b2 = poly[f, 0] - apex[0], poly[f, 1] - apex[1], poly[f, 2] - apex[2]
        la = np.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
        lb = np.sqrt(b0 * b0 + b1 * b1 + b2 * b2)
        le = np.sqrt((a0 - b0) ** 2 + (a1 - b1) ** 2 + (a2 - b2) ** 2)
        if not le > 1e-6 * max(la, lb):
            continue
        n0, n1, n2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
        nn = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
        if not nn > 1e-12 * la * lb:
            continue
        s = n0 * c0 + n1 * c1 + n2 * c2
        if not abs(s) > 1e-9 * nn * cn:
            continue
        if s < 0:
            n0, n1, n2 = -n0, -n1, -n2
        n0, n1, n2 = n0 / nn, n1 / nn, n2 / nn
        ok = True
        for i in range(cnt):
            r0, r1, r2 = poly[i, 0] - apex[0], poly[i, 1] - apex[1], poly[i, 2] - apex[2]
            if n0 * r0 + n1 * r1 + n2 * r2 < -1e-9 * np.sqrt(r0 * r0 + r1 * r1 + r2 * r2):
                ok = False
                break
        if ok:
            planes[e, 0], planes[e, 1], planes[e, 2] = n0, n1, n2


@njit
def _beam_slack(dist: float, a: float, tol: float) -> float:
    """Lenient margin [m] of the lit-polygon cuts at ``dist`` [m] from an apex ``a`` [m] from the beam's base plane:
    a point within 1e-9 m of the base polygon (``inside_tol_m``, at most 1e-9 where step 8 runs) moves at most
    ``dist / a`` times as far off a side plane at ``dist``; ``1e-8 (1 + dist)`` covers that (twice: the hull point
    next to it too) and float64 rounding of coordinates up to ``dist``."""
    return tol + 1e-8 * (1.0 + dist) * max(1.0, dist / max(a, 1e-300))


@njit
def _beam_cut(hull: np.ndarray, hull_count: np.ndarray, k: int, planes: np.ndarray, ne: int, apex: np.ndarray,
              a: float, nf: np.ndarray, of: float, sgf: float, tol: float, buf: np.ndarray, tmp: np.ndarray) -> int:
    """Facet ``k``'s hull cut to the beam (side ``planes[:ne]`` through ``apex``, then the side ``sgf`` of the base plane
    ``nf . x = of`` that the reflected wave enters) with :func:`_beam_slack` margins; the polygon in ``buf``, returns
    its vertex count (0: the beam misses the hull; -1: a buffer overflowed, no cut)."""
    n = hull_count[k]
    dk = 0.0
    for j in range(n):
        buf[j, 0], buf[j, 1], buf[j, 2] = hull[k, j, 0], hull[k, j, 1], hull[k, j, 2]
        r0, r1, r2 = hull[k, j, 0] - apex[0], hull[k, j, 1] - apex[1], hull[k, j, 2] - apex[2]
        dk = max(dk, np.sqrt(r0 * r0 + r1 * r1 + r2 * r2))
    sl = _beam_slack(dk, a, tol)
    n = _clip_into(buf, n, tmp, sgf * nf[0], sgf * nf[1], sgf * nf[2], sgf * of, sl)
    if n <= 0:
        return n
    for j in range(n):
        buf[j, 0], buf[j, 1], buf[j, 2] = tmp[j, 0], tmp[j, 1], tmp[j, 2]
    for e in range(ne):
        p0, p1, p2 = planes[e, 0], planes[e, 1], planes[e, 2]
        if p0 == 0.0 and p1 == 0.0 and p2 == 0.0:
            continue
        n = _clip_into(buf, n, tmp, p0, p1, p2, p0 * apex[0] + p1 * apex[1] + p2 * apex[2], sl)
        if n <= 0:
            return n
        for j in range(n):
            buf[j, 0], buf[j, 1], buf[j, 2] = tmp[j, 0], tmp[j, 1], tmp[j, 2]
    return n


@njit
def _lit_rows_kernel(fac: np.ndarray, img: np.ndarray, sg: np.ndarray, dist_a: np.ndarray, hull: np.ndarray,
                     hull_count: np.ndarray, normal: np.ndarray, offset: np.ndarray, tol: float, width: int):
    """Lit polygon of each chain's last facet and its beam's side planes (module docstring, step 8).

    ``A_1`` is facet f_1's hull; ``A_(m+1)`` is f_(m+1)'s hull cut to the beam from image ``I_m`` through ``B_m``
    (:func:`_beam_cut`), where ``B_m`` is ``A_m``, or f_m's hull when ``A_m`` has fewer than 3 vertices (a sliver
    whose side planes are unreliable) or a cut overflowed. Returns ``B_n`` (R, width, 3), its vertex count (R,)
    (0: empty, the chain gives no path) and the unit side planes (R, width, 3) of the beam from ``I_n`` through it
    (:func:`_poly_planes`; zero rows: no constraint), and the vertex mean (R, 3) of ``B_n``."""
    n_r, n = fac.shape[0], fac.shape[1]
    cap = n * hull.shape[1] + 8
    poly = np.zeros((n_r, width, 3))
    cnt = np.zeros(n_r, np.int64)
    planes = np.zeros((n_r, width, 3))
    mean = np.zeros((n_r, 3))
    cur = np.zeros((cap, 3))
    nxt = np.zeros((cap, 3))
    tmp = np.zeros((cap, 3))
    pl = np.zeros((cap, 3))
    for i in range(n_r):
        f = fac[i, 0]
        c = hull_count[f]
        for j in range(c):
            cur[j, 0], cur[j, 1], cur[j, 2] = hull[f, j, 0], hull[f, j, 1], hull[f, j, 2]
        for m in range(n - 1):
            _poly_planes(cur, c, img[i, m], pl)
            g = fac[i, m + 1]
            c2 = _beam_cut(hull, hull_count, g, pl, c, img[i, m], dist_a[i, m], normal[fac[i, m]], offset[fac[i, m]],
                           sg[i, m], tol, nxt, tmp)
            if c2 == 0:
                c = 0
                break
            if c2 < 3:  # a sliver or an overflow: the facet's hull (a superset) carries the beam on
                c2 = hull_count[g]
                for j in range(c2):
                    nxt[j, 0], nxt[j, 1], nxt[j, 2] = hull[g, j, 0], hull[g, j, 1], hull[g, j, 2]
            c = c2
            for j in range(c):
                cur[j, 0], cur[j, 1], cur[j, 2] = nxt[j, 0], nxt[j, 1], nxt[j, 2]
        if c > width:  # does not fit: the last facet's hull (a superset)
            f = fac[i, n - 1]
            c = hull_count[f]
            for j in range(c):
                cur[j, 0], cur[j, 1], cur[j, 2] = hull[f, j, 0], hull[f, j, 1], hull[f, j, 2]
        cnt[i] = c
        if c == 0:
            continue
        for j in range(c):
            poly[i, j, 0], poly[i, j, 1], poly[i, j, 2] = cur[j, 0], cur[j, 1], cur[j, 2]
            for d in range(3):
                mean[i, d] += cur[j, d] / c
        _poly_planes(cur, c, img[i, n - 1], pl)
        for j in range(c):
            planes[i, j, 0], planes[i, j, 1], planes[i, j, 2] = pl[j, 0], pl[j, 1], pl[j, 2]
    return poly, cnt, planes, mean


@njit
def _dot3(a0: float, a1: float, a2: float, b0: float, b1: float, b2: float) -> float:
    """``a . b`` summed as numpy's ``einsum("ij,ij->i")`` sums three terms, ``(a0 b0 + a2 b2) + a1 b1`` (its paired
    loop; a test checks it), so that a compiled twin of numpy code gives the same bits."""
    return (a0 * b0 + a2 * b2) + a1 * b1


@njit
def _ue_crossings_kernel(kk: np.ndarray, uu: np.ndarray, last: np.ndarray, i_n: np.ndarray, i_u: np.ndarray,
                         i_v: np.ndarray, a_last: np.ndarray, sg_n: np.ndarray, ue: np.ndarray, normal: np.ndarray,
                         offset: np.ndarray, basis_u: np.ndarray, basis_v: np.ndarray, tol: float, lmax2: float):
    """The first tests of :meth:`Tracer._evaluate` on (chain ``kk``, UE ``uu``) pairs, compiled, in its numpy code's
    formulas and summation order (:func:`_dot3`): the UE strictly on the reflecting side of the last facet's plane
    (``su > tol``), within the length bound (``|I_n - u|^2 <= lmax2``; inf: no test), and where ``I_n -> u`` crosses
    that plane (fraction ``t = a / (a + su)``, in-plane coordinates). Returns the pairs that pass (chains, UEs),
    their ``t`` and crossing ``u``, ``v``."""
    n = kk.shape[0]
    k_out = np.empty(n, np.int64)
    u_out = np.empty(n, np.int64)
    t_out = np.empty(n)
    cu = np.empty(n)
    cv = np.empty(n)
    bounded = lmax2 < np.inf
    m = 0
    for p in range(n):
        k, u = kk[p], uu[p]
        f = last[k]
        u0, u1, u2 = ue[u, 0], ue[u, 1], ue[u, 2]
        su = (_dot3(u0, u1, u2, normal[f, 0], normal[f, 1], normal[f, 2]) - offset[f]) * sg_n[k]
        if not su > tol:
            continue
        if bounded:
            d0, d1, d2 = i_n[k, 0] - u0, i_n[k, 1] - u1, i_n[k, 2] - u2
            if not _dot3(d0, d1, d2, d0, d1, d2) <= lmax2:
                continue
        a = a_last[k]
        t = a / (a + su)
        du = _dot3(u0, u1, u2, basis_u[f, 0], basis_u[f, 1], basis_u[f, 2])
        dv = _dot3(u0, u1, u2, basis_v[f, 0], basis_v[f, 1], basis_v[f, 2])
        k_out[m], u_out[m], t_out[m] = k, u, t
        cu[m] = i_u[k] + t * (du - i_u[k])
        cv[m] = i_v[k] + t * (dv - i_v[k])
        m += 1
    return k_out[:m], u_out[:m], t_out[:m], cu[:m], cv[:m]


def _crossing_in_facet(fc: Facets, src: np.ndarray, src_u: np.ndarray, src_v: np.ndarray, dst: np.ndarray,
                       t: np.ndarray, f: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Where segments src -> dst cross the planes of facets ``f`` at fraction ``t``, and whether inside.

    Parameters
    ----------
    src, dst : (K, 3) float
        Segment ends [m] (an image and a UE sample).
    src_u, src_v : (K,) float
        ``src`` in facet ``f``'s in-plane coordinates.
    t : (K,) float
        Fraction along the segment at which it meets the plane.
    f : (K,) int
        Facet ids.

    Returns
    -------
    inside : (K,) bool
        The crossing lies inside its facet (within ``tol`` [m]).
    points : (M, 3) float
        The crossing points of the segments that are inside.
    """
    dst_u = np.einsum("ij,ij->i", dst, fc.basis_u[f])
    dst_v = np.einsum("ij,ij->i", dst, fc.basis_v[f])
    inside = fc.contains_uv(src_u + t * (dst_u - src_u), src_v + t * (dst_v - src_v), f, tol)
    return inside, src[inside] + t[inside, None] * (dst[inside] - src[inside])


def _usable_cpus() -> int:
    """CPUs this process may run on (its affinity mask, e.g. a container's or ``taskset``'s limit), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


_POOL: list = []  # one thread pool, made on first use (dropped in a forked child, whose copy has no threads)


_PARTS_PER_THREAD = 4  # rows differ in cost: more parts than threads keep the threads busy to the end


def _in_parts(fn, n: int, threads: int, min_part: int, call):
    """``call(slice)`` on ``_PARTS_PER_THREAD`` contiguous parts of ``range(n)`` per thread (one part with one
    thread; each at least ``min_part`` long), ``threads`` at once (the compiled kernels release the GIL), results in
    part order, and each part's first index (its offset for row-relative results); the calling thread and
    ``threads - 1`` tasks of a pool (one thread per CPU) take the parts in turn."""
    k = max(1, min(threads * (_PARTS_PER_THREAD if threads > 1 else 1), n // max(min_part, 1)))
    bounds = np.linspace(0, n, k + 1).astype(np.int64)
    parts = [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]
    starts = bounds[:-1]
    if k == 1:
        return [call(parts[0])], starts
    if not _POOL:
        from concurrent.futures import ThreadPoolExecutor

        _POOL.append(ThreadPoolExecutor(max_workers=_usable_cpus(), thread_name_prefix="radiomap-trace"))
    fn.compiled()  # compile (or load) once, before the threads call it
    results: list = [None] * k
    todo = iter(range(k))  # shared by the threads (a list iterator's next is atomic under the GIL)

    def work() -> None:
        for i in todo:
            results[i] = call(parts[i])

    futures = [_POOL[0].submit(work) for _ in range(min(threads, k) - 1)]  # at most `threads` at once
    work()
    for f in futures:
        f.result()
    return results, starts


_GEOMETRY: dict[bytes, tuple[Facets, RayCaster]] = {}  # the last traced mesh's facets and ray caster
_DERIVED: dict[tuple, object] = {}  # results derived from the kept geometry alone (:func:`_kept`), dropped with it
_DERIVED_MAX = 64


def _kept(key: tuple, make):
    """``make()``, kept for the next trace of the same geometry under ``key`` (a tuple of bytes and numbers that
    determines the result together with the kept facets and ray caster; at most ``_DERIVED_MAX`` kept, the oldest
    dropped first)."""
    if key in _DERIVED:
        return _DERIVED[key]
    value = make()
    _read_only(value if isinstance(value, tuple) else (value,))  # shared by later traces
    while len(_DERIVED) >= _DERIVED_MAX:
        _DERIVED.pop(next(iter(_DERIVED), None), None)  # another thread may have dropped it already
    _DERIVED[key] = value
    return value


_PAIRS: dict[tuple, list] = {}  # the last extensions' joins without step 9 (:meth:`Tracer._extend`), oldest first
_PAIRS_MAX_BYTES = 512 << 20  # their total size
_PAIRS_MAX_ROWS = 1 << 16  # parents of a join that may be kept (Munich order 2: 18,690; order 3: 1.4 M, not kept)


def _nbytes(items: tuple) -> int:
    """Bytes of the arrays in a tuple."""
    return sum(a.nbytes for a in items if isinstance(a, np.ndarray))


def _keep_pairs(key: tuple, batches: list) -> None:
    """Keep a join's pairs per parent batch under ``key`` (the least recently used dropped first while all of them
    would hold more than ``_PAIRS_MAX_BYTES``; dropped with :func:`clear_geometry_cache`)."""
    size = sum(_nbytes(b) for b in batches)
    if size > _PAIRS_MAX_BYTES:
        return
    while _PAIRS and sum(_nbytes(b) for v in list(_PAIRS.values()) for b in v) + size > _PAIRS_MAX_BYTES:
        _PAIRS.pop(next(iter(_PAIRS), None), None)  # another thread may have dropped it already
    _PAIRS[key] = batches


def _kept_pairs(key: tuple) -> list | None:
    """The join's pairs kept under ``key`` by :func:`_keep_pairs` (now the most recently used), or None."""
    hit = _PAIRS.pop(key, None)
    if hit is not None:
        _PAIRS[key] = hit
    return hit


def _read_only(items: tuple) -> None:
    """Mark the arrays in a (nested) tuple read only."""
    for a in items:
        if isinstance(a, np.ndarray):
            a.setflags(write=False)
        elif isinstance(a, tuple):
            _read_only(a)


def _digest(*arrays: np.ndarray) -> bytes:
    """BLAKE2 digest of arrays' dtypes, shapes and bytes (a :func:`_kept` key part)."""
    h = hashlib.blake2b(digest_size=20)
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(str((a.dtype.str, a.shape)).encode())
        h.update(a.tobytes())
    return h.digest()


def _forget_in_child() -> None:
    """After ``os.fork``: the child's copy of the pool has no worker threads (a split trace would wait forever on
    it) and its Open3D scene was built by the parent's threads; both are made again on first use."""
    _POOL.clear()
    _GEOMETRY.clear()
    _DERIVED.clear()
    _PAIRS.clear()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_in_child)


def clear_geometry_cache(keep_facets: bool = False) -> None:
    """Drop the kept facets and ray caster of the last traced scene and what was derived from them (the facets'
    join trees, the BSs' hidden facets; memory; the next trace computes them again). With ``keep_facets`` only the
    derived results are dropped (the next trace of the same meshes still reuses the facets and the ray caster)."""
    if not keep_facets:
        _GEOMETRY.clear()
    _DERIVED.clear()
    _PAIRS.clear()


def _scene_geometry(scene, nthreads: int) -> tuple[Facets, RayCaster, bytes]:
    """Facets (:func:`radiomap.geometry.facets.scene_facets`) and Open3D ray caster of a scene's meshes, kept for the
    next trace of the same meshes, and their key: a BLAKE2 digest of every object's vertices and triangles (in object
    order) and ``nthreads``, so an edited mesh (even in place) is grouped again. One scene is kept. The facets are
    shared by those traces (:attr:`Tracer.facets`), so their arrays are read-only. The key is also part of the keys
    of what :func:`_kept` derives from the ray caster (two scenes traced in two threads cannot mix them up)."""
    objs = scene.objects
    verts = [np.asarray(o.mesh.vertices, dtype=np.float64).reshape(-1) for o in objs]
    tris = [np.asarray(o.mesh.triangles, dtype=np.int64).reshape(-1) for o in objs]
    sizes = np.array([[len(v) // 3, len(f) // 3] for v, f in zip(verts, tris)], np.int64).reshape(-1, 2)
    key = _digest(np.int64(nthreads), sizes, np.concatenate(verts) if objs else np.zeros(0),
                  np.concatenate(tris) if objs else np.zeros(0, np.int64))
    hit = _GEOMETRY.get(key)
    if hit is None:
        fc = scene_facets(scene)
        _read_only(tuple(vars(fc).values()))  # shared by later traces: a caller's write would change their paths
        hit = (fc, RayCaster(fc.vertices, fc.triangles, nthreads=nthreads))
        _GEOMETRY.clear()
        _DERIVED.clear()
        _GEOMETRY[key] = hit
    return hit + (key,)


class Tracer:
    """Configured exact image-method tracer.

    Parameters
    ----------
    cfg : TraceConfig, optional
        Settings (defaults: order <= 2, LoS on, explicit scatterers on, generated ones off).

    Attributes (after a call)
    -------------------------
    n_rays : int
        Rays handed to Open3D in the last call (by this thread; a later trace from the same BS reuses its hidden
        facets and casts none of their cube-map rays, so it counts fewer).
    generated_scatterers : (S, 3) float64
        Scatterer points generated in the last call (world frame).
    generated_scatterer_ue : (S,) int64
        UE sample each generated scatterer belongs to.
    stats : dict
        Counts and timings of the last call (facets, candidate pairs, shadowed facets, rays, seconds
        per stage).
    facets : Facets
        Planar facets of the last traced scene (``Paths.facets`` indexes them; shared with later traces of the same
        meshes, which reuse the facet grouping and the Open3D scene: read only).

    Examples
    --------
    >>> tracer = Tracer(TraceConfig(max_order=2))
    >>> paths = tracer(scene)
    >>> paths.save("paths.npz")
    """

    _UE_LOOP_MAX = 128  # the last order's UE join loops over at most this many UE samples, else walks their tree

    def __init__(self, cfg: TraceConfig | None = None) -> None:
        self.cfg = cfg or TraceConfig()
        self.n_rays = 0
        self.generated_scatterers = np.zeros((0, 3))
        self.generated_scatterer_ue = np.zeros(0, dtype=np.int64)
        self.stats: dict = {}

    # ------------------------------------------------------------------ entry
    def __call__(self, scene) -> Paths:
        cfg = self.cfg
        t0 = time.perf_counter()
        bs = scene.bs_positions
        ue = scene.ue_positions
        ue_rot = scene.ue_rotations
        meta = dict(frequency_hz=scene.frequency_hz, bs_positions=bs,
                    bs_rotations=np.array([b.rotation for b in scene.base_stations]).reshape(-1, 3, 3),
                    ue_positions=ue, ue_rotations=ue_rot, ue_trajectory=scene.ue_trajectory_index,
                    ue_times_s=scene.ue_times_s)
        self.n_rays = 0
        self.generated_scatterers = np.zeros((0, 3))
        self.generated_scatterer_ue = np.zeros(0, dtype=np.int64)
        self.stats = {"n_triangles": scene.n_triangles, "n_facets": 0, "pairs_order2": 0}
        if len(bs) == 0 or len(ue) == 0:
            return Paths(**meta)
        fc, caster, self._geometry_key = _scene_geometry(scene, cfg.nthreads)
        rays0 = caster.n_rays
        self.facets = fc
        self.stats["n_facets"] = len(fc)
        self.stats["t_setup_s"] = time.perf_counter() - t0
        # one lookup per distinct material (a city read with merge_shapes=False has thousands of objects)
        mats = object_materials(scene)
        eta_mat = {k: m.complex_permittivity(scene.frequency_hz) for k, m in {id(m): m for m in mats}.items()}
        eta_obj = np.array([eta_mat[id(m)] for m in mats], dtype=np.complex128).reshape(-1)
        recs: list[_Rec] = []
        gen_pts = gen_ue = None
        if cfg.generate_scatterers and fc.n_triangles:
            gen_pts, gen_ue, gen_tri = self._grid_hits(ue, ue_rot, caster, fc)
            self.generated_scatterers, self.generated_scatterer_ue = gen_pts, gen_ue
        # explicit scatterers: UE-side visibility is shared by all BSs
        sc = scene.scatterers if cfg.scatter else np.zeros((0, 3))
        sc_ue_free = None
        if len(sc):
            su = np.repeat(np.arange(len(sc)), len(ue))
            uu = np.tile(np.arange(len(ue)), len(sc))
            sc_ue_free = ~caster.blocked(sc[su], ue[uu], cfg.eps_m).reshape(len(sc), len(ue))
            sc_ue_free &= np.linalg.norm(sc[su] - ue[uu], axis=1).reshape(len(sc), len(ue)) > cfg.eps_m
        t_stage = {"los": 0.0, "order1": 0.0, "order2": 0.0, "order3": 0.0, "scatter": 0.0}
        self._width = max(2, cfg.max_order)
        self._use_vis = cfg.visibility == "on" or (cfg.visibility == "auto" and len(fc) >= cfg.visibility_min_facets)
        self._ue_csr = None
        self._ue_groups = None
        self._regions = None
        if self._use_vis and cfg.visibility_ue_resolution > 0 and cfg.max_order >= 1 and len(fc):
            t = time.perf_counter()
            self._ue_csr = self._ue_visibility(ue, fc, caster)
            self.stats["t_ue_visibility_s"] = time.perf_counter() - t
        # pruning bound, a little loose so that rounding never drops a path; the exact filters run in _finish
        self._lmax = self.specular_length_bound(scene.frequency_hz) * (1.0 + 1e-9) + 1e-9
        self._bar = None
        if cfg.progress and cfg.max_order >= 2:
            from tqdm.auto import tqdm

            self._bar = tqdm(desc="candidate chains", unit=" chains", disable=None, leave=False)
        for b in range(len(bs)):
            p = bs[b]
            t = time.perf_counter()
            if cfg.include_los:
                recs.append(self._los(b, p, ue, caster))
            t_stage["los"] += time.perf_counter() - t
            t = time.perf_counter()
            if cfg.max_order >= 1 and len(fc):
                sd = fc.normal @ p - fc.offset
                ok = (np.abs(sd) > cfg.side_tol_m) & (fc.two_sided | (sd > 0))
                # every path via facet f is at least as long as the distance from the BS to f
                ok &= np.linalg.norm(fc.center - p, axis=1) - fc.radius <= self._lmax
                img = p - 2.0 * sd[:, None] * fc.normal
                if cfg.shadow_prune and ok.any():
                    cand = np.flatnonzero(ok)
                    hidden = self._shadowed(p, cand, fc, caster)
                    ok = ok.copy()
                    ok[cand[hidden]] = False
                    self._count("facets_shadowed", hidden.sum())
                if self._use_vis and ok.any():
                    cand = np.flatnonzero(ok)
                    tv = time.perf_counter()
                    res, eps = int(cfg.visibility_resolution), float(cfg.eps_m)
                    hidden = _kept(("hidden", self._geometry_key, _digest(p, cand), res, eps),  # kept: the same BS again
                                   lambda: hidden_facets(caster, fc, p, cand, res, eps)[0])
                    self._add_time("t_hidden_bs_s", tv)
                    ok = ok.copy()
                    ok[cand[hidden]] = False
                    self._count("facets_hidden_bs", hidden.sum())
                self._src = p
                chains = self._first_chains(p, fc, sd, ok, img)
                recs.append(self._evaluate(b, p, ue, fc, caster, chains))
                t_stage["order1"] += time.perf_counter() - t
                if cfg.max_order >= 2:
                    recs.extend(self._higher_orders(b, p, ue, fc, caster, chains, 2, t_stage))
            t = time.perf_counter()
            if len(sc):
                recs.append(self._explicit_scatter(b, p, ue, sc, sc_ue_free, caster))
            if gen_pts is not None and len(gen_pts):
                free = ~caster.blocked(np.broadcast_to(p, gen_pts.shape), gen_pts, cfg.eps_m)
                k = np.flatnonzero(free)
                n = len(k)
                pts = np.full((n, self._width, 3), np.nan)
                pts[:, 0] = gen_pts[k]
                fac = np.full((n, self._width), -1, dtype=np.int64)
                obj = np.full((n, self._width), -1, dtype=np.int64)
                fac[:, 0] = fc.tri_facet[gen_tri[k]]
                obj[:, 0] = fc.tri_object[gen_tri[k]]
                recs.append(_Rec(np.full(n, b), gen_ue[k], np.full(n, ORDER_SCATTER), pts, fac, obj,
                                 len(sc) + k, gen_pts[k]))
            t_stage["scatter"] += time.perf_counter() - t
        if self._bar is not None:
            self._bar.close()
        recs = [r for r in recs if len(r.bs)]
        t = time.perf_counter()
        out = self._finish(recs, scene, fc, eta_obj, meta)
        if cfg.diffuse and cfg.max_order >= 1:  # materials with S > 0 only (none by default): radiomap.tracing.diffuse
            td = time.perf_counter()
            dif = trace_diffuse(self, scene, fc, caster, eta_obj, meta)
            if len(dif):
                out = Paths.concatenate([out, dif]).sorted()
            self.stats["t_diffuse_s"] = time.perf_counter() - td
        if cfg.max_paths_per_link:
            out = out.strongest(cfg.max_paths_per_link)
        self.n_rays = caster.n_rays - rays0
        self.stats.update({f"t_{k}_s": v for k, v in t_stage.items()})
        self.stats.update(t_finish_s=time.perf_counter() - t, t_total_s=time.perf_counter() - t0, n_rays=self.n_rays,
                          n_paths=len(out))
        log.info("traced %d paths (%d BS x %d UE samples, %d facets) in %.3f s, %d rays", len(out), len(bs), len(ue),
                 len(fc), self.stats["t_total_s"], self.n_rays)
        return out

    def specular_length_bound(self, frequency_hz: float) -> float:
        """Longest specular path [m] that can pass ``max_length_m`` and ``min_gain_db`` (inf if none)."""
        cfg = self.cfg
        lmax = float(cfg.max_length_m)
        if cfg.min_gain_db is not None:
            lam = SPEED_OF_LIGHT / frequency_hz
            lmax = min(lmax, lam / (4.0 * np.pi * 10.0 ** (cfg.min_gain_db / 20.0)))
        return lmax

    # ------------------------------------------------------------------ stages
    def _empty_rec(self) -> _Rec:
        z = np.zeros(0, dtype=np.int64)
        w = self._width
        return _Rec(z, z, z, np.zeros((0, w, 3)), np.zeros((0, w), np.int64), np.zeros((0, w), np.int64), z,
                    np.zeros((0, 3)))

    def _batches(self, chunks: Iterator[_Chains]) -> Iterator[_Chains]:
        """Chain chunks joined into batches of at least ``cfg.chunk`` rows (the last one smaller)."""
        buf: list[_Chains] = []
        size = 0
        for ch in chunks:
            buf.append(ch)
            size += len(ch)
            if size >= self.cfg.chunk:
                yield _Chains.concat(buf)
                buf, size = [], 0
        if buf:
            yield _Chains.concat(buf)

    def _higher_orders(self, b, p, ue, fc: Facets, caster, parents: _Chains, order: int, t_stage: dict) -> list[_Rec]:
        """Records of orders ``order .. max_order`` grown from ``parents`` chunk by chunk (bounded memory)."""
        recs = []
        cols = None
        if self._ue_csr is not None and order == self.cfg.max_order:  # the last facet must be seen by some UE
            cols = np.flatnonzero(np.diff(self._ue_csr[0]) > 0)
        ue_join = self._use_vis and self._lit_on() and order == self.cfg.max_order
        for ch in self._batches(self._extend(parents, fc, cols, ue if ue_join else None)):
            if self._bar is not None:
                self._bar.update(len(ch))
            t = time.perf_counter()
            self._count(f"chains_order{order}", len(ch))
            if order == 2:
                self.stats["pairs_order2"] += len(ch)
            recs.append(self._evaluate(b, p, ue, fc, caster, ch))
            t_stage[f"order{order}"] += time.perf_counter() - t
            if order < self.cfg.max_order:
                recs.extend(self._higher_orders(b, p, ue, fc, caster, ch, order + 1, t_stage))
        return recs

    def _count(self, key: str, n: int) -> None:
        self.stats[key] = self.stats.get(key, 0) + int(n)

    def _add_time(self, key: str, t0: float) -> float:
        """Add the seconds since ``t0`` to ``stats[key]``; returns the time now."""
        t = time.perf_counter()
        self.stats[key] = self.stats.get(key, 0.0) + t - t0
        return t

    def _los(self, b: int, p: np.ndarray, ue: np.ndarray, caster: RayCaster) -> _Rec:
        cfg = self.cfg
        length = np.linalg.norm(ue - p, axis=1)
        if np.any(length <= cfg.eps_m):
            log.warning("BS %d coincides with %d UE samples: no LoS path for them", b, int((length <= cfg.eps_m).sum()))
        u = np.flatnonzero((length > cfg.eps_m) & (length <= self._lmax))
        u = u[~caster.blocked(np.broadcast_to(p, (len(u), 3)), ue[u], cfg.eps_m)]
        n = len(u)
        w = self._width
        return _Rec(np.full(n, b), u, np.zeros(n, np.int64), np.full((n, w, 3), np.nan), np.full((n, w), -1, np.int64),
                    np.full((n, w), -1, np.int64), np.full(n, -1, np.int64), np.broadcast_to(p, (n, 3)).copy())

    # ------------------------------------------------------------------ specular chains (orders 1 .. 3)
    def _first_chains(self, p: np.ndarray, fc: Facets, sd: np.ndarray, ok: np.ndarray, img: np.ndarray) -> _Chains:
        """Order-1 chains: every facet ``ok`` from a source at ``p`` (sorted by facet id)."""
        fi = np.flatnonzero(ok)
        dist = np.maximum(np.linalg.norm(fc.center[fi] - p, axis=1) - fc.radius[fi], 0.0)
        return _Chains(fi[:, None], img[fi][:, None, :], np.sign(sd[fi])[:, None], np.abs(sd[fi])[:, None], dist)

    def _extend(self, ch: _Chains, fc: Facets, cols: np.ndarray | None = None,
                ue: np.ndarray | None = None) -> Iterator[_Chains]:
        """Chains one reflection longer, in parent chunks, sorted lexicographically by facet sequence.

        A chain ``(f_1 .. f_n)`` with image ``I_n`` is extended by facet ``k`` only if (all exact: a
        path through ``k`` next must satisfy each): ``k != f_n``; ``I_n`` is on a reflecting side of
        plane ``k`` (not within ``side_tol_m``); facet ``k`` meets the beam, the cone from ``I_n``
        through facet ``f_n``'s convex hull (the next point lies on the ray from ``I_n`` through
        the point on ``f_n``; tested on bounding spheres, then on ``k``'s hull vertices); facet ``k``
        reaches into the half-space in front of ``f_n`` where the reflected wave travels; facet
        ``f_n`` reaches to the side of plane ``k`` that faces ``I_n`` (the point on ``f_n`` lies
        between ``I_n`` and the point on ``k``); and the chain's length lower bound (bounding-sphere
        gaps) stays within the length bound. ``cols`` restricts the facets ``k`` (a superset of
        every facet that can be next; default all). With ``ue`` (UE samples (U, 3); compiled, last order) step 7
        runs here on each new chain's lit beam (in :func:`_extend_tests_kernel`, on the lit polygon cut there) and only chains with a candidate UE are built, with their pairs in ``ue_pairs``.
        """
        n_f = len(fc)
        if len(ch) == 0 or n_f < 2:
            return
        m = fc.hull.shape[1]
        last = np.ascontiguousarray(ch.fac[:, -1])
        apex = np.ascontiguousarray(ch.img[:, -1])
        sg_last = np.ascontiguousarray(ch.sg[:, -1])
        lmax = self._lmax
        bounded = np.isfinite(lmax)
        if cols is None:
            cols = np.arange(n_f)
        if bounded and len(cols):
            cols = cols[np.maximum(np.linalg.norm(fc.center[cols] - self._src, axis=1) - fc.radius[cols], 0.0) <= lmax]
        if len(cols) == 0:
            return
        ctr_c, rad_c = fc.center[cols], fc.radius[cols]
        # leaves of 16 facets: fewer nodes opened along the thin beams (20 % less join time on Munich than 4)
        groups = _kept(("join", jit_enabled(), _digest(ctr_c, rad_c)), lambda: self._join_index(ctr_c, rad_c, 16))
        rows = self._join_rows(groups, 1 << 10)  # parents per join: their (parent, facet) pairs stay small
        lit = self._lit_on()
        regions = None
        if ue is not None and lit and self.cfg.ue_side_regions:  # 9. the last facet's UE-side regions
            t = time.perf_counter()
            key = _digest(cols, ue)
            if self._regions is None or self._regions[0] != key:  # the same for every parent batch of a call
                self._regions = (key, self._ue_regions(fc, cols, ue, groups[1]))
            regions = self._regions[1]
            self._add_time("t_ue_regions_s", t)
        # the last extension's join without step 9 depends on the parents and the BS only: kept for a later trace
        # of the same chains (e.g. new UE samples from the same BS), which then runs step 9 on its pairs alone
        cached = store = pkey = None
        stored = 0  # bytes in store
        if regions is not None and len(ch) <= _PAIRS_MAX_ROWS:
            pkey = ("pairs", self._geometry_key, repr(self.cfg),
                    _digest(ch.fac, ch.img, ch.sg, ch.a, ch.dist, cols, np.float64(lmax)))
            cached = _kept_pairs(pkey)
            store = [] if cached is None else None
            self._count("join_pairs_kept" if cached is not None else "join_pairs_made", 1)
        for bi, r0 in enumerate(range(0, len(ch), rows)):
            t = time.perf_counter()
            rs = slice(r0, r0 + rows)
            li, ap = last[rs], apex[rs]
            in_regions = cached is not None or store is not None  # step 9 on the pairs below
            dead = 0  # parents whose lit polygon is empty (counted by _lit_polygons; kept with the pairs)
            if cached is not None:
                rr, kk, cone, cnt, me, dead = cached[bi]
                self._count(f"lit_empty_order{ch.fac.shape[1]}", dead)
            elif lit:  # 8. the beams through the parents' lit polygons (compiled only)
                poly, cnt, cone, mean, live = self._lit_polygons(fc, ch, rs)
                me = int(cnt.max())
                axis, half, wide = _poly_cone(poly, cnt, mean, ap, ch.a[rs, -1])
                off = np.einsum("rmk,rk->rm", cone[:, :me], ap)
                rr, kk = self._cone_pairs(ap, axis, half, wide, ctr_c, rad_c, groups, (cone[:, :me], off, cnt),
                                          ch.a[rs, -1], None if in_regions else regions,
                                          self._front(fc, li, sg_last[rs], ctr_c, rad_c))
                keep = live[rr]
                rr, kk = rr[keep], kk[keep]
                dead = int((~live).sum())
            else:
                me = int(fc.hull_count[li].max())
                cone, cnt = self._hull_planes(fc, li, ap, me, m)
                # 1a. the circular cone around the beam (apex, axis to the hull centroid, widest hull vertex: it holds
                #     the convex beam) against the bounding spheres. With x along the axis and y across, a ball of
                #     radius r meets the cone of half-angle h iff y cos h - x sin h <= r or |d| <= r (the first is
                #     also true for some balls beyond the apex: lenient)
                # 1b. (in the same join) beam test on bounding spheres: facet k entirely outside one side plane
                axis, half, wide = _beam_cone(fc, li, ap)
                off = np.einsum("rmk,rk->rm", cone[:, :me], ap)
                rr, kk = self._cone_pairs(ap, axis, half, wide, ctr_c, rad_c, groups, (cone[:, :me], off, cnt))
            if bounded and cached is None:
                gap = np.linalg.norm(fc.center[li[rr]] - ctr_c[kk], axis=1) - fc.radius[li[rr]] - rad_c[kk]
                keep = (ch.dist[rs][rr] + np.maximum(gap, 0.0)) <= lmax
                rr, kk = rr[keep], kk[keep]
            if store is not None:  # kept as a later trace reads them (the kernels see the same array types)
                batch = (rr.astype(np.int32), kk.astype(np.int32), cone, cnt, me, dead)
                _read_only(batch)
                store.append(batch)
                rr, kk = batch[0], batch[1]
                stored += _nbytes(batch)
                if stored > _PAIRS_MAX_BYTES // 4:  # too many to keep: the rest as before
                    store = None
            if in_regions:
                rr, kk = self._in_regions(ap, rr, kk, regions, ctr_c, rad_c)
            self._count("extend_cone_kept", len(rr))
            t = self._add_time("t_extend_join_s", t)
            kk = cols[kk]
            q = rr + r0
            ue_tree = None
            if ue is not None and lit:
                ue_tree = (ue, self._ue_index(ue)[1])
            q, kk, s_k, pairs = self._extend_tests(fc, q, rr, kk, last, apex, sg_last, cone, me,
                                                   (cnt, ch.a[:, -1]) if lit else None, ue_tree, ch.fac.shape[1] + 1)
            self._add_time("t_extend_tests_s", t)
            if len(q) == 0:
                continue
            new_img = apex[q] - 2.0 * s_k[:, None] * fc.normal[kk]
            gap = np.linalg.norm(fc.center[last[q]] - fc.center[kk], axis=1) - fc.radius[last[q]] - fc.radius[kk]
            yield _Chains(np.column_stack([ch.fac[q], kk]), np.concatenate([ch.img[q], new_img[:, None]], axis=1),
                          np.column_stack([ch.sg[q], np.sign(s_k)]), np.column_stack([ch.a[q], np.abs(s_k)]),
                          ch.dist[q] + np.maximum(gap, 0.0), pairs)
        if store is not None:
            _keep_pairs(pkey, store)

    def _in_regions(self, ap: np.ndarray, rr: np.ndarray, kk: np.ndarray, regions: tuple, ctr: np.ndarray,
                    rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The (row, column) pairs ``rr``, ``kk`` of a join without step 9 that pass it (:func:`_region_pairs_kernel`
        on ``nthreads`` threads; ``regions``: :meth:`_ue_regions`; ``ap`` (R, 3) the rows' apexes, ``ctr``, ``rad``
        the columns' balls), in their order: the pairs of the join with step 9."""
        creg, _, cpl, two = regions
        c = np.ascontiguousarray
        rr_, kk_, ap_, ctr_, rad_ = c(rr), c(kk), c(ap, dtype=float), c(ctr, dtype=float), c(rad, dtype=float)
        out_r, out_k = np.empty(len(rr), np.int64), np.empty(len(rr), np.int64)
        tol = float(self.cfg.side_tol_m)
        counts, starts = _in_parts(_region_pairs_kernel, len(rr), self._threads(), 1 << 15,
                                   lambda sl: _region_pairs_kernel(rr_[sl], kk_[sl], ap_, creg, cpl, two, ctr_, rad_,
                                                                   tol, out_r[sl], out_k[sl]))
        if len(counts) == 1:
            return out_r[:counts[0]], out_k[:counts[0]]
        return (np.concatenate([out_r[s0:s0 + n] for n, s0 in zip(counts, starts)]),
                np.concatenate([out_k[s0:s0 + n] for n, s0 in zip(counts, starts)]))

    def _front(self, fc: Facets, li: np.ndarray, sg: np.ndarray, ctr: np.ndarray, rad: np.ndarray) -> np.ndarray:
        """Per parent row the half-space (R, 4) in front of its last facet ``li`` (the side ``sg`` where the reflected
        wave travels) that a next facet's bounding sphere must reach into (the sphere test of step 4 of
        :meth:`_extend_tests`, ``sg (n . c - d) + r > -tol``, in the join's form ``n' . c - d' + r > tol``; lenient by
        ``1e-12 (1 + |d| + the balls' extent)`` for the different rounding)."""
        tol = self.cfg.side_tol_m
        scale = float(np.abs(ctr).max(initial=0.0) + rad.max(initial=0.0))
        n = sg[:, None] * fc.normal[li]
        d = sg * fc.offset[li] - 2.0 * tol - 1e-12 * (1.0 + np.abs(fc.offset[li]) + scale)
        return np.column_stack([n, d])

    def _ue_regions(self, fc: Facets, cols: np.ndarray, ue: np.ndarray, tree) -> tuple:
        """Step 9's arguments of :meth:`_cone_pairs` for the last facets ``cols`` (C,) and UE samples ``ue`` (U, 3):
        the columns' UE-side regions (:func:`_ue_side_regions`, on ``nthreads`` threads), the regions of the nodes of
        their :func:`_ball_tree` ``tree`` (:func:`_node_regions`), their planes (C, 4) and two-sidedness (C,)."""
        c = np.ascontiguousarray
        cols_ = c(cols, dtype=np.int64)
        rest = (c(ue, dtype=float), c(fc.normal), c(fc.offset), c(fc.hull), c(fc.hull_count, dtype=np.int64),
                c(fc.center), float(self.cfg.side_tol_m))
        out, _ = _in_parts(_ue_side_regions, len(cols_), self._threads(), 512,
                           lambda sl: _ue_side_regions(rest[0], cols_[sl], *rest[1:]))
        creg = np.concatenate(out)
        _, n_rad, lo, hi, members, _ = tree
        nreg = np.zeros((len(lo), 2, 6))
        mod = 64  # node residues, shared by the threads (each writes its own rows)
        _in_parts(_node_regions, mod, self._threads(), 1,
                  lambda sl: _node_regions(creg, lo, hi, members, n_rad, mod, sl.start, sl.stop, nreg))
        cpl = c(np.column_stack([fc.normal[cols], fc.offset[cols]]))
        return creg, nreg, cpl, c(fc.two_sided[cols], dtype=np.bool_)

    @staticmethod
    def _hull_planes(fc: Facets, li: np.ndarray, ap: np.ndarray, me: int, m: int) -> tuple[np.ndarray, np.ndarray]:
        """Unit side planes (R, m, 3) (interior positive, zero: padding) of the beams from ``ap`` (R, 3) through the
        hulls of facets ``li`` (R,), and their counts (R,)."""
        hull = fc.hull
        a = hull[li, :me] - ap[:, None, :]
        # edge e joins hull vertex e to e + 1 (the last one back to vertex 0): edges beyond the count are padding
        cnt = fc.hull_count[li]
        ar = np.arange(me)[None, :]
        nxt = np.where(ar + 1 < cnt[:, None], ar + 1, 0)
        cone = np.cross(a, np.take_along_axis(a, nxt[:, :, None], axis=1))  # (R, M, 3)
        cone[ar >= cnt[:, None]] = 0.0
        cone, cn = unit_vectors(cone)
        sgn = np.sign(np.einsum("fmk,fk->fm", cone, fc.center[li] - ap))
        cone *= np.where(sgn == 0, 1.0, sgn)[:, :, None]
        cone[cn < 1e-12] = 0.0
        if me < m:
            cone = np.concatenate([cone, np.zeros((len(li), m - me, 3))], axis=1)
        return cone, cnt

    def _threads(self) -> int:
        """Threads for the compiled joins and tests (``nthreads``, 0: every CPU)."""
        return int(self.cfg.nthreads) or _usable_cpus()

    def _lit_on(self) -> bool:
        """Whether step 8 (lit polygons) runs: compiled kernels, and its margins hold (``inside_tol_m <= 1e-9``)."""
        return jit_enabled() and self.cfg.inside_tol_m <= 1e-9

    def _lit_polygons(self, fc: Facets, ch: _Chains, rs: slice):
        """Lit polygons of chains ``ch[rs]`` (:func:`_lit_rows_kernel`): polygons (R, W, 3), vertex counts (R,), side
        planes of their beams (R, W, 3), and which rows are live (a chain whose lit polygon is empty gives no path;
        its row gets its last facet's hull and no planes, and the caller drops its pairs)."""
        c = np.ascontiguousarray
        width = max(12, int(fc.hull_count[ch.fac[rs, -1]].max(initial=0)))  # larger polygons: the hull (fits)
        poly, cnt, planes, mean = _lit_rows_kernel(c(ch.fac[rs], dtype=np.int64), c(ch.img[rs], dtype=float),
                                             c(ch.sg[rs], dtype=float), c(ch.a[rs], dtype=float), c(fc.hull),
                                             c(fc.hull_count, dtype=np.int64), c(fc.normal), c(fc.offset),
                                             float(self.cfg.side_tol_m), width)
        live = cnt > 0
        if not live.all():
            dead = np.flatnonzero(~live)
            f = ch.fac[rs][dead, -1]
            h = fc.hull.shape[1]
            poly[dead] = 0.0
            poly[dead, :min(h, width)] = fc.hull[f, :width]
            cnt[dead] = fc.hull_count[f]
            mean[dead] = fc.center[f]
            planes[dead] = 0.0
        self._count(f"lit_empty_order{ch.fac.shape[1]}", int((~live).sum()))
        return poly, cnt, planes, mean, live

    def _extend_tests(self, fc: Facets, q, rr, kk, last, apex, sg_last, cone, me: int, lit=None, ue_tree=None,
                      order: int = 0):
        """Steps 2-6 of :meth:`_extend` on (parent ``q``, beam row ``rr``, facet ``kk``) pairs; returns the kept
        parents, facets, the apex's signed distance ``s_k`` to plane k and the (kept pair, UE) candidates or None
        (numpy, or the compiled :func:`_extend_tests_kernel`: the same tests; with ``lit`` = (edges per beam row (R,),
        the apexes' distances to their last facet's plane (Q,)) the kernel runs step 8 on the lit-polygon beams
        ``cone`` instead of 6, and with ``ue_tree`` = (UE samples (U, 3), their :func:`_ball_tree`) step 7 on each new
        chain: only pairs with a candidate UE are kept; ``order``: the new chains' order, for the counters)."""
        tol = self.cfg.side_tol_m
        hull, m = fc.hull, fc.hull.shape[1]
        if jit_enabled() and len(q):
            c = np.ascontiguousarray
            ecnt, dist_a = lit if lit is not None else (np.zeros(1, np.int64), np.zeros(1))
            ue, tree = ue_tree if ue_tree is not None else (np.zeros((0, 3)), _NO_TREE)
            n_ctr, n_rad, lo, hi, members, depth = tree
            q_, rr_, kk_ = c(q, dtype=np.int64), c(rr, dtype=np.int64), c(kk, dtype=np.int64)
            rest = (c(last, dtype=np.int64), c(apex, dtype=float), c(sg_last, dtype=float), c(cone, dtype=float),
                    c(fc.normal), c(fc.offset), c(fc.two_sided), c(fc.center), c(fc.radius), c(hull),
                    c(fc.hull_count, dtype=np.int64), float(tol), c(ecnt, dtype=np.int64), c(dist_a, dtype=float),
                    lit is not None, ue_tree is not None, c(ue, dtype=float), n_ctr, n_rad, lo, hi, members, int(depth),
                    len(ue) <= self._UE_LOOP_MAX)
            out, starts = _in_parts(_extend_tests_kernel, len(q), self._threads(), 4096,
                                    lambda sl: _extend_tests_kernel(q_[sl], rr_[sl], kk_[sl], *rest))
            keep, s_all = np.concatenate([o[0] for o in out]), np.concatenate([o[1] for o in out])
            pq = np.concatenate([o[2] + s0 for o, s0 in zip(out, starts)])
            pu = np.concatenate([o[3] for o in out])
            joined, tests = sum(o[4] for o in out), sum(o[5] for o in out)
            pairs = None
            if ue_tree is not None:
                self._count(f"chains_order{order}_joined", joined)
                self._count("cone_member_tests", tests)
                pairs = ((np.cumsum(keep) - 1)[pq], pu)
            return q[keep], kk[keep], s_all[keep], pairs
        keep = kk != last[q]
        q, rr, kk = q[keep], rr[keep], kk[keep]
        # 2. the apex on a reflecting side of plane k
        s_k = np.einsum("pk,pk->p", apex[q], fc.normal[kk]) - fc.offset[kk]
        keep = (np.abs(s_k) > tol) & (fc.two_sided[kk] | (s_k > 0))
        # 3. bounding-sphere versions of the reach tests 4 and 5
        lq = last[q]
        keep &= (np.einsum("pk,pk->p", fc.center[kk], fc.normal[lq]) - fc.offset[lq]) * sg_last[q] \
            + fc.radius[kk] > -tol
        keep &= (np.einsum("pk,pk->p", fc.center[lq], fc.normal[kk]) - fc.offset[kk]) * np.sign(s_k) \
            + fc.radius[lq] > -tol
        q, rr, kk, s_k = q[keep], rr[keep], kk[keep], s_k[keep]
        lq = last[q]
        # 4. facet k reaches into the half-space in front of the last facet (where the reflected wave travels)
        if len(q) == 0:
            return q, kk, np.zeros(0), None
        mk = int(fc.hull_count[kk].max())  # padded hull vertices repeat the last one: slicing keeps every test
        vk = np.einsum("pmk,pk->pm", hull[kk, :mk], fc.normal[lq]) - fc.offset[lq][:, None]
        keep = np.max(vk * sg_last[q][:, None], axis=1) > -tol
        # 5. the last facet reaches to the side of plane k that faces the apex
        vl = np.einsum("pmk,pk->pm", hull[lq, :me], fc.normal[kk]) - fc.offset[kk][:, None]
        keep &= np.max(vl * np.sign(s_k)[:, None], axis=1) > -tol
        q, rr, kk, s_k = q[keep], rr[keep], kk[keep], s_k[keep]
        if len(q) == 0:
            return q, kk, np.zeros(0), None
        # 6. exact beam test: facet k's hull not entirely outside one side plane of the cone
        outside = np.zeros(len(q), dtype=bool)
        ce, cv = fc.hull_count[last[q]], fc.hull_count[kk]
        for e_lo, e_hi in _BUCKETS:
            for v_lo, v_hi in _BUCKETS:
                sel = np.flatnonzero((ce > e_lo) & (ce <= e_hi) & (cv > v_lo) & (cv <= v_hi))
                if len(sel) == 0:
                    continue
                rel = hull[kk[sel], :min(v_hi, m)] - apex[q[sel]][:, None, :]
                vals = np.einsum("pek,pmk->pem", cone[rr[sel], :min(e_hi, m)], rel)
                outside[sel] = np.any(np.all(vals < -1e-9 * np.linalg.norm(rel, axis=2)[:, None, :] - tol,
                                             axis=2), axis=1)
        q, kk, s_k = q[~outside], kk[~outside], s_k[~outside]
        return q, kk, s_k, None

    def _ue_index(self, ue: np.ndarray):
        """:meth:`_join_index` of the UE samples (U, 3) as balls of radius 0, leaves of 8: made once per call."""
        if self._ue_groups is None:
            self._ue_groups = self._join_index(ue, np.zeros(len(ue)), 8)
        return self._ue_groups

    @staticmethod
    def _join_index(ctr: np.ndarray, rad: np.ndarray, leaf: int = 4):
        """Spatial index of balls (centres (K, 3), radii (K,)) for :meth:`_cone_pairs`: ``("tree", _ball_tree)`` (at
        most ``leaf`` balls a leaf) where the compiled kernels run, else ``("groups", _sphere_groups)``."""
        return ("tree", _ball_tree(ctr, rad, leaf)) if jit_enabled() else ("groups", _sphere_groups(ctr, rad))

    def _join_rows(self, groups, compiled_rows: int) -> int:
        """Rows per :meth:`_cone_pairs` call: ``compiled_rows`` for a tree, else as many as keep the (R, G) matrix
        within ``chunk`` entries."""
        if groups[0] == "tree":
            return compiled_rows
        return max(1, self.cfg.chunk // max(len(groups[1][0]), 1))

    def _cone_pairs(self, ap, axis, half, wide, ctr, rad, groups, planes=None,
                    pa=None, regions=None, halfspace=None) -> tuple[np.ndarray, np.ndarray]:
        """(row, column) pairs whose ball (``ctr``, ``rad``) may meet row's circular cone, sorted by row then column.

        With ``planes`` = (unit normals (R, M, 3), offsets (R, M), counts (R,)) of each row's beam side planes
        (interior positive), a pair is also dropped when the ball lies entirely outside one of the row's first
        ``counts`` planes by more than ``side_tol_m`` (the bounding-sphere beam test of :meth:`_extend`), or by more
        than :func:`_beam_slack` for rows with ``pa`` (R,) > 0 (beams through lit polygons, compiled only: ``pa`` is
        the apex's distance to the polygon's plane). With ``regions`` = (column regions (K, 2, 6), node regions
        (N, 2, 6), column planes (K, 4), two-sided (K,)) (compiled only, the last extension) a pair also needs the
        apex on a reflecting side of the column's plane and in its UE-side region (step 9, :func:`_tree_walk`). With
        ``halfspace`` (R, 4) (compiled only) a ball must also reach into the row's half-space ``n . x - d > tol``.

        ``groups`` is :meth:`_join_index` of the balls. Tested first on the balls of spatial groups of columns (one
        (R, G) matrix), then on the members of the groups that pass (compiled: down a :func:`_ball_tree`). With
        ``x`` along the axis and ``y`` across, a ball of radius ``r`` meets the cone of half-angle ``h`` iff ``y cos h - x sin h <= r`` or ``|d| <= r`` (the first also holds for
        some balls behind the apex: lenient, never losing one). Angles and distances come from direct
        differences; a ``1e-9`` relative slack covers rounding.
        """
        tol = self.cfg.side_tol_m
        kind, index = groups
        ch, sh = np.cos(half), np.sin(half)
        st = self.stats
        if planes is None:
            planes = (np.zeros((len(ap), 1, 3)), np.zeros((len(ap), 1)), np.zeros(len(ap), np.int64))
        if kind == "tree":  # compiled: the tree gives the two-level join's pairs (tests compare both)
            if len(ap) == 0 or len(ctr) == 0:
                return np.zeros(0, np.int64), np.zeros(0, np.int64)
            c = np.ascontiguousarray
            n_ctr, n_rad, lo, hi, members, depth = index
            args = [c(ap, dtype=float), c(axis, dtype=float), c(ch), c(sh), c(wide, dtype=bool), c(planes[0], dtype=float),
                    c(planes[1], dtype=float), c(planes[2], dtype=np.int64),
                    c(np.zeros(len(ap)) if pa is None else pa, dtype=float)]

            reg = regions if regions is not None else (_NO_REG, _NO_REG, _NO_PL, _NO_TWO)
            hs = _NO_PL if halfspace is None else c(halfspace, dtype=float)

            def rows(sl):  # rows sl: their pairs, rows counted from 0 in the slice
                a = [x[sl] for x in args]
                return _tree_pairs_kernel(a[0], a[1], a[2], a[3], a[4], c(ctr, dtype=float), c(rad, dtype=float),
                                          n_ctr, n_rad, lo, hi, members, int(depth), float(tol), a[5], a[6], a[7],
                                          a[8], *reg, hs[sl] if len(hs) else hs)

            out, starts = _in_parts(_tree_pairs_kernel, len(ap), self._threads(), 64, rows)
            st["cone_member_tests"] = st.get("cone_member_tests", 0) + int(sum(o[2] for o in out))
            return (np.concatenate([o[0] + s0 for o, s0 in zip(out, starts)]),
                    np.concatenate([o[1] for o in out]))
        g_ctr, g_rad, indptr, members = index
        st["cone_group_tests"] = st.get("cone_group_tests", 0) + len(ap) * len(g_ctr)

        def meets(d, x, r, c, s_, w):
            d2 = np.einsum("...j,...j->...", d, d)
            y = np.sqrt(np.maximum(d2 - x * x, 0.0))
            slack = 1e-9 * (1.0 + np.sqrt(d2))
            return (y * c - x * s_ <= r + tol + slack) | (d2 <= (r + tol + slack) ** 2) | w

        d = g_ctr[None, :, :] - ap[:, None, :]  # (R, G, 3)
        x = np.einsum("rgj,rj->rg", d, axis)
        rg, gg = np.nonzero(meets(d, x, g_rad[None, :], ch[:, None], sh[:, None], wide[:, None]))
        del d, x
        cnt = indptr[gg + 1] - indptr[gg]
        rr = np.repeat(rg, cnt)
        local = np.arange(len(rr)) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        kk = members[np.repeat(indptr[gg], cnt) + local]
        st["cone_member_tests"] = st.get("cone_member_tests", 0) + len(kk)
        d = ctr[kk] - ap[rr]
        keep = meets(d, np.einsum("pj,pj->p", d, axis[rr]), rad[kk], ch[rr], sh[rr], wide[rr])
        rr, kk = rr[keep], kk[keep]
        pl, po, pc = planes
        inb = np.ones(len(rr), dtype=bool)
        ecnt = pc[rr]
        for e in range(int(pc.max(initial=0))):
            sel = np.flatnonzero(ecnt > e)  # padded edges always pass
            inb[sel] &= np.einsum("pk,pk->p", pl[rr[sel], e], ctr[kk[sel]]) - po[rr[sel], e] >= -rad[kk[sel]] - tol
        rr, kk = rr[inb], kk[inb]
        order = np.lexsort((kk, rr))
        return rr[order], kk[order]

    def order2_pairs(self, p: np.ndarray, fc: Facets, sd: np.ndarray, ok: np.ndarray, img: np.ndarray):
        """Candidate facet pairs (i, j) for second-order paths from a source at ``p`` (exact pruning).

        Returns
        -------
        ii, jj : (Q,) int64
            First and second facet of each candidate pair.
        """
        self._src = p
        if not hasattr(self, "_lmax"):
            self._lmax = float("inf")
        parts = [c.fac for c in self._extend(self._first_chains(p, fc, sd, ok, img), fc)]
        if not parts:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        fac = np.concatenate(parts)
        return fac[:, 0], fac[:, 1]

    def _evaluate(self, b: int, p: np.ndarray, ue: np.ndarray, fc: Facets, caster: RayCaster, ch: _Chains) -> _Rec:
        """Paths of the chains ``ch`` (order n) to every UE sample: back-trace from the UE, then blockage.

        For UE ``u`` the point on the last facet is where ``I_n -> u`` crosses its plane (``u`` strictly
        on the reflecting side, within the length bound, inside the facet); then for m = n - 1 .. 1 the
        point on facet ``f_m`` is where ``I_m -> p_(m+1)`` crosses plane ``f_m``, with the same side
        and in-facet tests. Every one of the n + 1 segments is then tested for blockage.
        """
        cfg = self.cfg
        tol = cfg.side_tol_m
        n = ch.fac.shape[1]
        if len(ch) == 0:
            return self._empty_rec()
        last = ch.fac[:, -1]
        i_n = ch.img[:, -1]
        sg_n = ch.sg[:, -1]
        i_u = np.einsum("ij,ij->i", i_n, fc.basis_u[last])
        i_v = np.einsum("ij,ij->i", i_n, fc.basis_v[last])
        recs: list[_Rec] = []

        def crossing(uu, kk, su):
            if np.isfinite(self._lmax):  # the path length is |I_n - UE|
                near = np.einsum("ij,ij->i", i_n[kk] - ue[uu], i_n[kk] - ue[uu]) <= self._lmax ** 2
                uu, kk, su = uu[near], kk[near], su[near]
            a = ch.a[kk, -1]
            t = a / (a + su)
            inside, q = _crossing_in_facet(fc, i_n[kk], i_u[kk], i_v[kk], ue[uu], t, last[kk], cfg.inside_tol_m)
            self._count(f"o{n}_pairs_side", len(kk))
            self._count(f"o{n}_pairs_in_last", len(q))
            if len(q):  # traced back and tested at once: the pairs of one join chunk at a time (bounded memory)
                recs.append(self._trace_back(b, p, ue, fc, caster, ch, uu[inside], kk[inside], q))

        if self._use_vis:  # sparse: only UE samples inside the chain's beam (and not hidden from the last facet)
            self._ue_index(ue)
            if self._ue_csr is not None:
                indptr, ue_list = self._ue_csr
                seen = np.repeat(np.arange(len(fc), dtype=np.int64), np.diff(indptr)) * len(ue) + ue_list  # sorted
            lit = self._lit_on() and n >= 2  # 8. UE samples inside the beam through the chain's lit polygon
            rows = self._join_rows(self._ue_groups, 1 << 14)
            cross_args = None
            if ch.ue_pairs is not None:
                bounds = np.searchsorted(ch.ue_pairs[0], np.arange(0, len(ch) + rows, rows))
            for j, k0 in enumerate(range(0, len(ch), rows)):
                sl = slice(k0, k0 + rows)
                if ch.ue_pairs is not None:  # joined while the chains were built (_extend with ue), sorted by chain
                    pr = slice(bounds[j], bounds[j + 1])
                    rr, uu = ch.ue_pairs[0][pr] - k0, ch.ue_pairs[1][pr]
                elif lit:
                    poly, cnt, planes, mean, live = self._lit_polygons(fc, ch, sl)
                    axis, half, wide = _poly_cone(poly, cnt, mean, i_n[sl], ch.a[sl, -1])
                    me = int(cnt.max())
                    off = np.einsum("rmk,rk->rm", planes[:, :me], i_n[sl])
                    rr, uu = self._cone_pairs(i_n[sl], axis, half, wide, ue, np.zeros(len(ue)), self._ue_groups,
                                              (planes[:, :me], off, cnt), ch.a[sl, -1])
                    keep = live[rr]
                    rr, uu = rr[keep], uu[keep]
                else:
                    axis, half, wide = _beam_cone(fc, last[sl], i_n[sl])
                    rr, uu = self._cone_pairs(i_n[sl], axis, half, wide, ue, np.zeros(len(ue)), self._ue_groups)
                kk = rr + k0
                self._count(f"o{n}_pairs_cone", len(kk))
                if self._ue_csr is not None:
                    key = last[kk] * len(ue) + uu
                    pos = np.minimum(np.searchsorted(seen, key), max(len(seen) - 1, 0))
                    keep = (seen[pos] == key) if len(seen) else np.zeros(len(key), dtype=bool)
                    kk, uu = kk[keep], uu[keep]
                if jit_enabled():  # compiled, the numpy code's formulas (below) and bits
                    if cross_args is None:  # the chains' arrays, once per call
                        c = np.ascontiguousarray
                        lmax2 = self._lmax ** 2 if np.isfinite(self._lmax) else np.inf
                        cross_args = (c(last, dtype=np.int64), c(i_n), c(i_u), c(i_v), c(ch.a[:, -1]), c(sg_n),
                                      c(ue, dtype=float), c(fc.normal), c(fc.offset), c(fc.basis_u), c(fc.basis_v),
                                      float(tol), float(lmax2))
                    self._ue_crossings(b, p, ue, fc, caster, ch, kk, uu, cross_args, recs)
                    continue
                f = last[kk]
                su = (np.einsum("ij,ij->i", ue[uu], fc.normal[f]) - fc.offset[f]) * sg_n[kk]
                keep = su > tol
                crossing(uu[keep], kk[keep], su[keep])
        else:
            pstep = max(1, min(len(ch), cfg.chunk))
            ustep = max(1, cfg.chunk // pstep)
            for k0 in range(0, len(ch), pstep):
                ksl = slice(k0, k0 + pstep)
                for u0 in range(0, len(ue), ustep):
                    s = (ue[u0:u0 + ustep] @ fc.normal[last[ksl]].T - fc.offset[last[ksl]]) * sg_n[ksl]
                    uu, kk = np.nonzero(s > tol)
                    crossing(uu + u0, kk + k0, s[uu, kk])
        if not recs:
            return self._empty_rec()
        if len(recs) == 1:
            return recs[0]
        return _Rec(*(np.concatenate([getattr(r, k) for r in recs]) for k in _Rec.__dataclass_fields__))

    def _ue_crossings(self, b: int, p: np.ndarray, ue: np.ndarray, fc: Facets, caster: RayCaster, ch: _Chains,
                      kk: np.ndarray, uu: np.ndarray, args: tuple, recs: list) -> None:
        """:meth:`_evaluate`'s side, length and in-facet tests on (chain ``kk``, UE ``uu``) pairs (compiled,
        :func:`_ue_crossings_kernel` on ``nthreads`` threads, with its per-chain and scene arguments ``args``), then
        :meth:`_trace_back` of those inside the last facet; appends its record to ``recs``."""
        n = ch.fac.shape[1]
        c = np.ascontiguousarray
        kk_, uu_ = c(kk, dtype=np.int64), c(uu, dtype=np.int64)
        out, _ = _in_parts(_ue_crossings_kernel, len(kk_), self._threads(), 8192,
                           lambda sl: _ue_crossings_kernel(kk_[sl], uu_[sl], *args))
        kk, uu, t, cu, cv = (np.concatenate([o[i] for o in out]) for i in range(5))
        self._count(f"o{n}_pairs_side", len(kk))
        inside = fc.contains_uv(cu, cv, ch.fac[kk, -1], self.cfg.inside_tol_m)
        src, dst = ch.img[kk[inside], -1], ue[uu[inside]]
        q = src + t[inside, None] * (dst - src)
        self._count(f"o{n}_pairs_in_last", len(q))
        if len(q):
            recs.append(self._trace_back(b, p, ue, fc, caster, ch, uu[inside], kk[inside], q))

    def _trace_back(self, b: int, p: np.ndarray, ue: np.ndarray, fc: Facets, caster: RayCaster, ch: _Chains,
                    uu: np.ndarray, kk: np.ndarray, q: np.ndarray) -> _Rec:
        """Paths of (UE ``uu``, chain ``kk``) pairs whose crossing ``q`` (P, 3) lies inside the chain's last facet
        (:meth:`_evaluate`): the UE's segment cast first (it blocks most candidates), then the points on the earlier
        facets back to the first for the rest, then the other segments' blockage."""
        cfg = self.cfg
        tol = cfg.side_tol_m
        n = ch.fac.shape[1]
        width = self._width
        free = ~caster.blocked(q, ue[uu], cfg.eps_m)  # the same ray as among the segments below
        uu, kk, q = uu[free], kk[free], q[free]
        pts = [q]  # points from the last facet back to the first
        for m in range(n - 2, -1, -1):
            x = pts[-1]
            f = ch.fac[kk, m]
            c = (np.einsum("pk,pk->p", x, fc.normal[f]) - fc.offset[f]) * ch.sg[kk, m]
            keep = c > tol
            uu, kk, x, c = uu[keep], kk[keep], x[keep], c[keep]
            pts = [q[keep] for q in pts]
            im = ch.img[kk, m]
            a = ch.a[kk, m]
            t = a / (a + c)
            pm = im + t[:, None] * (x - im)
            inside = fc.contains(pm, ch.fac[kk, m], cfg.inside_tol_m)
            uu, kk = uu[inside], kk[inside]
            pts = [q[inside] for q in pts] + [pm[inside]]
        pts = pts[::-1]  # from the BS side
        self._count(f"o{n}_pairs_traced", len(uu))  # of those with the UE's segment free
        # every segment unblocked: cast one segment after the other (the UE's was first), each only for the paths
        # that are still free (per ray, the same test as casting them all)
        ends = [np.broadcast_to(p, (len(uu), 3))] + pts + [ue[uu]]
        free = np.ones(len(uu), dtype=bool)
        for s in range(n - 1, -1, -1):
            j = np.flatnonzero(free)
            if len(j) == 0:
                break
            free[j] = ~caster.blocked(ends[s][j], ends[s + 1][j], cfg.eps_m)
        uu, kk = uu[free], kk[free]
        cnt = len(uu)
        out = np.full((cnt, width, 3), np.nan)
        out[:, :n] = np.stack([q[free] for q in pts], axis=1)
        fac = np.full((cnt, width), -1, np.int64)
        fac[:, :n] = ch.fac[kk]
        obj = np.where(fac >= 0, fc.object[np.maximum(fac, 0)], -1)
        return _Rec(np.full(cnt, b), uu, np.full(cnt, n, np.int64), out, fac, obj, np.full(cnt, -1, np.int64),
                    ch.img[kk, -1])

    def _ue_visibility(self, ue: np.ndarray, fc: Facets, caster: RayCaster) -> tuple[np.ndarray, np.ndarray]:
        """CSR (indptr (K + 1,), UE ids) of the UE samples each facet may be the last reflector for.

        A UE sample is listed for a facet when it is strictly on a reflecting side of the facet's plane
        and the facet's bounding sphere is not provably hidden from it
        (:meth:`radiomap.tracing.visibility.DepthCubeMap.hidden_spheres`, about 10x cheaper per UE than
        the hull proof used from the BS); every other (UE, last facet) combination gives no path.
        """
        cfg = self.cfg
        rows, cols = [], []
        it = range(len(ue))
        if cfg.progress:
            from tqdm.auto import tqdm

            it = tqdm(it, desc="UE visibility", unit="UE", leave=False, disable=None)
        for u in it:
            sd = fc.normal @ ue[u] - fc.offset
            cand = np.flatnonzero((np.abs(sd) > cfg.side_tol_m) & (fc.two_sided | (sd > 0)))
            if len(cand) == 0:
                continue
            cube = DepthCubeMap(caster, fc, ue[u], cfg.visibility_ue_resolution, cfg.eps_m)
            cand = cand[~cube.hidden_spheres(fc.center[cand], fc.radius[cand])]  # the cheap proof (10x faster per UE)
            rows.append(np.full(len(cand), u, dtype=np.int64))
            cols.append(cand)
        uu = np.concatenate(rows) if rows else np.zeros(0, np.int64)
        ff = np.concatenate(cols) if cols else np.zeros(0, np.int64)
        order = np.lexsort((uu, ff))
        indptr = np.concatenate([[0], np.cumsum(np.bincount(ff, minlength=len(fc)))]).astype(np.int64)
        self.stats["ue_facet_pairs"] = int(len(ff))
        return indptr, uu[order]

    def _shadowed(self, src: np.ndarray, cand: np.ndarray, fc: Facets, caster: RayCaster) -> np.ndarray:
        """(C,) bool: facet ``cand[c]`` lies entirely in the shadow of one convex closed object seen from ``src``.

        The shadow of a convex object seen from a point is convex, so a facet whose hull vertices are
        all behind the same convex occluder (strictly, ``eps_m`` away from the vertex) is hidden
        everywhere: no path can reflect on it first. Exact pruning; objects that are not convex never
        prune. Stage 1 uses the first hit of each vertex ray (cheap); stage 2 lists every hit of the
        rays of the facets stage 1 kept.
        """
        cfg = self.cfg
        n_obj = len(fc.object_convex)
        hidden = np.zeros(len(cand), dtype=bool)
        if not fc.object_convex.any() or len(cand) == 0:
            return hidden
        cnt = fc.hull_count[cand]
        rf = np.repeat(np.arange(len(cand)), cnt)  # local facet of each ray
        col = np.arange(len(rf)) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        verts = fc.hull[cand[rf], col]
        dirs = verts - src
        length = np.linalg.norm(dirs, axis=1)
        own = fc.object[cand[rf]]
        # stage 1: every vertex ray's first hit is the same convex occluder
        dist, tri = caster.first_hit(np.broadcast_to(src, dirs.shape), dirs)
        ob = np.where(tri >= 0, fc.tri_object[np.maximum(tri, 0)], -1)
        valid = (tri >= 0) & (dist > cfg.eps_m) & (dist < length - cfg.eps_m)
        valid &= fc.object_convex[np.maximum(ob, 0)] & (ob != own)
        ob = np.where(valid, ob, -1)
        first = ob[np.cumsum(cnt) - cnt]
        same = np.ones(len(cand), dtype=bool)
        np.logical_and.at(same, rf, ob == first[rf])
        hidden = same & (first >= 0)
        # stage 2: all hits, for the facets not yet known hidden
        todo_ray = np.flatnonzero(~hidden[rf])
        if len(todo_ray) == 0:
            return hidden
        ray, t, tri = caster.all_hits(np.broadcast_to(src, (len(todo_ray), 3)), dirs[todo_ray])
        ray = todo_ray[ray]
        ob = fc.tri_object[tri]
        lim = cfg.eps_m / np.maximum(length[ray], 1e-300)
        keep = (t > lim) & (t < 1.0 - lim) & fc.object_convex[ob] & (ob != own[ray])
        key = np.unique(ray[keep] * n_obj + ob[keep])  # distinct (ray, occluder)
        fkey, n_blocked = np.unique(rf[key // n_obj] * n_obj + key % n_obj, return_counts=True)
        full = n_blocked == cnt[fkey // n_obj]
        hidden[(fkey // n_obj)[full]] = True
        return hidden

    def _explicit_scatter(self, b, p, ue, sc, sc_ue_free, caster) -> _Rec:
        cfg = self.cfg
        bs_free = ~caster.blocked(np.broadcast_to(p, sc.shape), sc, cfg.eps_m)
        bs_free &= np.linalg.norm(sc - p, axis=1) > cfg.eps_m  # a scatterer on the BS gives no path
        ss, uu = np.nonzero(bs_free[:, None] & sc_ue_free)
        n = len(ss)
        w = self._width
        pts = np.full((n, w, 3), np.nan)
        pts[:, 0] = sc[ss]
        order = np.lexsort((ss, uu))
        ss, uu, pts = ss[order], uu[order], pts[order]
        return _Rec(np.full(n, b), uu, np.full(n, ORDER_SCATTER), pts, np.full((n, w), -1, np.int64),
                    np.full((n, w), -1, np.int64), ss.astype(np.int64), sc[ss])

    def _grid_hits(self, ue, ue_rot, caster: RayCaster, fc: Facets):
        """First surface hit of every grid ray from every UE sample: points (S, 3), UE (S,), triangle (S,)."""
        cfg = self.cfg
        na = int(cfg.scatter_azimuths)
        az = 2.0 * np.pi * np.arange(na) / na
        d = angles_to_directions(az, np.full(na, cfg.scatter_elevation_rad))  # (A, 3)
        if cfg.scatter_frame == "ue":
            dirs = np.einsum("uij,aj->uai", ue_rot, d).reshape(-1, 3)
        else:
            dirs = np.tile(d, (len(ue), 1))
        org = np.repeat(ue, na, axis=0)
        dist, tri = caster.first_hit(org, dirs)
        hit = (tri >= 0) & (dist <= cfg.scatter_max_range_m) & (dist > cfg.eps_m)
        k = np.flatnonzero(hit)
        pts = org[k] + dist[k, None] * dirs[k]
        # snap onto the hit triangle's plane (Open3D's float32 distance is a few micrometres off)
        f = fc.tri_facet[tri[k]]
        pts -= (np.einsum("ij,ij->i", pts, fc.normal[f]) - fc.offset[f])[:, None] * fc.normal[f]
        return pts, (k // na).astype(np.int64), tri[k]

    # ------------------------------------------------------------------ gains, angles, output
    def _finish(self, recs: list[_Rec], scene, fc: Facets, eta_obj: np.ndarray, meta: dict) -> Paths:
        cfg = self.cfg
        if not recs:
            return Paths(**meta)
        cat = {k: np.concatenate([getattr(r, k) for r in recs]) for k in _Rec.__dataclass_fields__}
        bsi, uei, order, pts = cat["bs"], cat["ue"], cat["order"], cat["points"]
        n = len(bsi)
        bs_pos, ue_pos = meta["bs_positions"][bsi], meta["ue_positions"][uei]
        nb = np.where(order > 0, order, np.where(order == ORDER_SCATTER, 1, 0))
        first = np.where((nb > 0)[:, None], pts[:, 0], ue_pos)
        last = np.where((nb > 0)[:, None], pts[np.arange(n), np.maximum(nb - 1, 0)], bs_pos)
        length = np.linalg.norm(first - bs_pos, axis=1)
        length[nb > 0] += np.linalg.norm(ue_pos[nb > 0] - last[nb > 0], axis=1)
        for m in range(1, pts.shape[1]):
            mm = nb > m
            length[mm] += np.linalg.norm(pts[mm, m] - pts[mm, m - 1], axis=1)
        lam = SPEED_OF_LIGHT / scene.frequency_hz
        gain = np.zeros(n, dtype=np.complex128)
        spec = order >= 0
        if spec.any():
            gain[spec] = specular_polarisation_factor(bs_pos[spec], ue_pos[spec], pts[spec], cat["facets"][spec],
                                                            order[spec], fc, eta_obj, cfg.polarization) * lam / (4.0 * np.pi * length[spec])
            red = reflection_reduction(scene)  # sqrt(1 - S^2) per bounce on a scattering material (1 at S = 0)
            if np.any(red < 1.0):
                ob = cat["objects"][spec]
                gain[spec] *= np.prod(np.where(ob >= 0, red[np.maximum(ob, 0)], 1.0), axis=1)
        scat = order == ORDER_SCATTER
        if scat.any():
            d1 = np.linalg.norm(pts[scat, 0] - bs_pos[scat], axis=1)
            d2 = np.linalg.norm(ue_pos[scat] - pts[scat, 0], axis=1)
            gain[scat] = lam * np.sqrt(cfg.scatter_rcs_m2) / ((4.0 * np.pi) ** 1.5 * d1 * d2)
        gain *= np.exp(-2j * np.pi * length / lam)
        rot_bs = meta["bs_rotations"][bsi]
        rot_ue = meta["ue_rotations"][uei]
        aod = directions_to_angles(first - bs_pos, rot_bs)
        aoa = directions_to_angles(last - ue_pos, rot_ue)
        out = Paths(bs=bsi, ue=uei, order=order, delay_s=length / SPEED_OF_LIGHT, length_m=length, points=pts,
                    facets=cat["facets"], objects=cat["objects"], scatterer=cat["scatterer"], aod=aod, aoa=aoa,
                    image=cat["image"], gain=gain, **meta)
        if np.isfinite(cfg.max_length_m):
            out = out.select(out.length_m <= cfg.max_length_m)
        if cfg.min_gain_db is not None:
            with np.errstate(divide="ignore"):
                out = out.select(20.0 * np.log10(np.abs(out.gain)) >= cfg.min_gain_db)
        return out.sorted()

def trace(scene, max_order: int | None = None, config: TraceConfig | None = None, **overrides) -> Paths:
    """Trace every BS x UE-sample link of a scene (see the module docstring for the method).

    Parameters
    ----------
    scene : radiomap.Scene
        Scene with objects, base stations, trajectories and optional scatterers.
    max_order : int, optional
        Highest number of specular reflections (0, 1, 2); overrides ``config.max_order`` (default 2).
    config : TraceConfig, optional
        Settings; keyword ``overrides`` replace single fields (``trace(scene, generate_scatterers=True)``).

    Returns
    -------
    Paths
        Sorted by (bs, ue, delay); angles in the BS and UE local frames.
    """
    cfg = config or TraceConfig()
    try:
        if max_order is not None:
            overrides["max_order"] = max_order
        cfg = replace(cfg, **overrides)
    except TypeError as e:
        raise ValueError(f"unknown trace option: {e}") from None
    return Tracer(cfg)(scene)
