"""Conservative from-point visibility of facets: a hierarchical depth cube map built by ray casting.

Used by the tracer to drop reflectors that provably no path can use: the first facet of every path
must be visible from the BS (the segment BS -> first reflection point is unblocked), the last one
from the UE. "Visible" here is never decided by sampling; only *hidden* is proved, as follows.

1. Around the source, the six faces of a cube map are cut into ``N x N`` pixels (``N`` a power of
   two). Each pixel is a pyramid of directions spanned by its four corner rays. The corner rays are
   cast with Open3D (first hit), and each hit is recomputed exactly in float64 on the plane of the
   hit facet: ``t = (d_f - n_f . s) / (n_f . u)``.
2. A pixel is *covered* when its four corner rays cross the same *convex* facet (or, for a facet
   that is not convex, the same triangle), each crossing at least ``margin`` inside that polygon and
   farther than ``eps_m + margin`` from the source.
   Every direction of the pyramid is a positive combination of the corner directions, so it
   crosses the facet's plane at a convex combination of the four crossing points: inside the
   polygon (convex, and shrunk by ``margin`` it still holds the four points), at a distance no
   larger than the largest corner distance (distance is convex along the plane). That maximum is
   the pixel's occluder depth ``D``; an uncovered pixel has ``D = inf``.
3. Depths are max-pooled 2 x 2 into a pyramid (a hierarchical Z-buffer); any rectangle of pixels is
   covered by at most 2 x 2 texels of one level, whose maximum bounds every pixel in it.
4. A facet lies in its convex hull. On each cube face, the hull cut to the face's pyramid of
   directions is a convex polygon whose vertices are hull vertices inside the pyramid, crossings of
   hull edges with the pyramid's side planes, and points where the pyramid's edge rays pierce the
   hull; its directions lie in the pixel rectangle of the bounding box of those vertices'
   projections (:meth:`DepthCubeMap.hidden_facets`). The facet is *hidden* when, on
   every face it may touch, the rectangle's depth bound is below ``dmin - eps_m - margin``, with
   ``dmin`` a lower bound of the facet's distance (the larger of its plane distance and its bounding
   sphere's): every segment from the source to a point of the facet then crosses an occluder more
   than ``eps_m + margin`` from both of its ends, which the tracer's blockage test (and the
   brute-force reference's) reports as blocked. :meth:`DepthCubeMap.hidden_spheres` does the same
   for balls (a point scatterer or a diffuse tile inside a sphere) with tangent-plane rectangles:

Tangent planes: for a face with axis ``a`` and in-face coordinates ``u = q_b / x``, ``v = q_c / x``
(``x = s q_a``), the planes ``q_b = u x`` touching the sphere solve
``u^2 (x^2 - r^2) - 2 u x y + y^2 - r^2 = 0``, ``u = (x y +- r sqrt(x^2 + y^2 - r^2)) / (x^2 - r^2)``
with ``(x, y) = (s (c - src)_a, (c - src)_b)``; the same for ``v``.

A diffuse tile or point scatterer can use the same test (a sphere around it).
"""
from __future__ import annotations

import numpy as np

from ..geometry.facets import Facets
from ..geometry.raycast import RayCaster

__all__ = ["DepthCubeMap", "hidden_facets", "facet_distance_bound"]


def _in_triangle(fc: Facets, p: np.ndarray, tri: np.ndarray, facet: np.ndarray, margin: float) -> np.ndarray:
    """(N,) bool: points p (N, 3), on the planes of their facets, lie inside triangle ``tri`` by ``margin`` [m]."""
    v = fc.vertices[fc.triangles[tri]]  # (N, 3, 3)
    n = fc.normal[facet]
    n = n * np.sign(np.einsum("ij,ij->i", np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), n))[:, None]
    ok = np.ones(len(p), dtype=bool)
    for i0, i1 in ((0, 1), (1, 2), (2, 0)):
        e = v[:, i1] - v[:, i0]
        ok &= np.einsum("ij,ij->i", np.cross(e, p - v[:, i0]), n) >= margin * np.linalg.norm(e, axis=1)
    return ok


class DepthCubeMap:
    """Hierarchical occluder-depth cube map around one point (see the module docstring).

    Parameters
    ----------
    caster : RayCaster
        Ray caster over the scene's triangles (``fc.triangles`` order).
    fc : Facets
        The scene's facets.
    src : (3,) float64
        Source point [m], world frame.
    resolution : int
        Pixels per cube-face edge (a power of two, >= 2).
    eps_m : float
        The tracer's blockage end cut [m].
    margin_m : float
        Extra distance [m] kept inside occluders and between occluder and facet (float32 safety).
    """

    def __init__(self, caster: RayCaster, fc: Facets, src: np.ndarray, resolution: int = 256, eps_m: float = 1e-3,
                 margin_m: float = 1e-3) -> None:
        n = int(resolution)
        if n < 2 or n & (n - 1):
            raise ValueError(f"resolution must be a power of two >= 2; got {resolution}")
        self.n = n
        self.src = np.asarray(src, dtype=np.float64).reshape(3)
        self.eps_m = float(eps_m)
        self.margin_m = float(margin_m)
        g = np.linspace(-1.0, 1.0, n + 1)
        uu, vv = np.meshgrid(g, g, indexing="ij")  # corner (i, j): u = g[i], v = g[j]
        dirs = np.zeros((6, n + 1, n + 1, 3))
        for face in range(6):
            a, s = face // 2, 1.0 - 2.0 * (face % 2)
            dirs[face, :, :, a] = s
            dirs[face, :, :, (a + 1) % 3] = uu
            dirs[face, :, :, (a + 2) % 3] = vv
        d = dirs.reshape(-1, 3)
        d = d / np.linalg.norm(d, axis=1, keepdims=True)
        _, tri = caster.first_hit(np.broadcast_to(self.src, d.shape), d)
        key = np.full(len(d), -1, dtype=np.int64)  # occluder per corner: facet id, or -2 - triangle id, -1 none
        depth = np.full(len(d), np.inf)
        hit = np.flatnonzero(tri >= 0)
        if len(hit):
            f = fc.tri_facet[tri[hit]]
            den = np.einsum("ij,ij->i", fc.normal[f], d[hit])
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (fc.offset[f] - fc.normal[f] @ self.src) / den
            good = np.isfinite(t) & (t > self.eps_m + self.margin_m)
            k, f, t, tr = hit[good], f[good], t[good], tri[hit][good]
            p = self.src + t[:, None] * d[k]
            margin = self.margin_m + 1e-6 * t.max(initial=0.0)
            cv = fc.convex[f]
            # convex facets: the crossing inside the facet's polygon by the margin
            inside = np.zeros(len(k), dtype=bool)
            inside[cv] = fc.contains(p[cv], f[cv], -margin)
            key[k[inside]] = f[inside]
            depth[k[inside]] = t[inside]
            # other facets: the crossing inside the hit triangle by the margin (the triangle is the convex occluder)
            nc = np.flatnonzero(~cv)
            if len(nc):
                ok = _in_triangle(fc, p[nc], tr[nc], f[nc], margin)
                key[k[nc[ok]]] = -2 - tr[nc[ok]]
                depth[k[nc[ok]]] = t[nc[ok]]
        key = key.reshape(6, n + 1, n + 1)
        depth = depth.reshape(6, n + 1, n + 1)
        k00, k10, k01, k11 = key[:, :-1, :-1], key[:, 1:, :-1], key[:, :-1, 1:], key[:, 1:, 1:]
        covered = (k00 != -1) & (k00 == k10) & (k00 == k01) & (k00 == k11)
        dmax = np.maximum(np.maximum(depth[:, :-1, :-1], depth[:, 1:, :-1]), np.maximum(depth[:, :-1, 1:],
                                                                                         depth[:, 1:, 1:]))
        level = np.where(covered, dmax, np.inf)
        self.covered_fraction = float(covered.mean())
        self.levels = [level]
        while level.shape[1] > 1:
            level = np.maximum(np.maximum(level[:, 0::2, 0::2], level[:, 1::2, 0::2]),
                               np.maximum(level[:, 0::2, 1::2], level[:, 1::2, 1::2]))
            self.levels.append(level)
        self.n_rays = len(d)

    def _rect_depth(self, face: np.ndarray, i0: np.ndarray, i1: np.ndarray, j0: np.ndarray, j1: np.ndarray
                    ) -> np.ndarray:
        """Upper bound of the occluder depth over pixel rectangles ``[i0, i1] x [j0, j1]`` of cube faces (Q,).

        Each rectangle is read at the finest pyramid level where it spans at most ``W = 4`` texels per
        axis, as the maximum of those texels (they cover the rectangle).
        """
        w = 4
        out = np.full(len(face), np.inf)
        todo = np.ones(len(face), dtype=bool)
        for lev, arr in enumerate(self.levels):
            a0, a1, b0, b1 = i0 >> lev, i1 >> lev, j0 >> lev, j1 >> lev
            q = np.flatnonzero(todo & (a1 - a0 < w) & (b1 - b0 < w))
            if len(q):
                fq, a0q, a1q, b0q, b1q = face[q], a0[q], a1[q], b0[q], b1[q]
                best = np.full(len(q), -np.inf)
                for da in range(w):
                    ia = np.minimum(a0q + da, a1q)
                    for db in range(w):
                        best = np.maximum(best, arr[fq, ia, np.minimum(b0q + db, b1q)])
                out[q] = best
                todo[q] = False
            if not todo.any():
                break
        return out

    def _hidden_rects(self, hidden: np.ndarray, dmin: np.ndarray, rects) -> np.ndarray:
        """Apply per-face pixel rectangles: ``rects`` yields (face, index, u0, u1, v0, v1) of what may touch a face."""
        n = self.n
        slack = self.eps_m + self.margin_m + 1e-9 * np.abs(dmin)

        def pix(w):
            return np.clip(np.floor((np.clip(w, -1.0, 1.0) + 1.0) * (0.5 * n)), 0, n - 1).astype(np.int64)

        for face, q, u0, u1, v0, v1 in rects:
            touch = (u1 >= -1.0) & (u0 <= 1.0) & (v1 >= -1.0) & (v0 <= 1.0)
            q, u0, u1, v0, v1 = q[touch], u0[touch], u1[touch], v0[touch], v1[touch]
            if len(q) == 0:
                continue
            dep = self._rect_depth(np.full(len(q), face), pix(u0), pix(u1), pix(v0), pix(v1))
            hidden[q] &= dep < dmin[q] - slack[q]
        return hidden

    def hidden_spheres(self, center: np.ndarray, radius: np.ndarray) -> np.ndarray:
        """(C,) bool: every point of each ball (centre (C, 3), radius (C,) [m]) is provably hidden from the source."""
        rel = np.asarray(center, dtype=np.float64).reshape(-1, 3) - self.src
        r = np.asarray(radius, dtype=np.float64).reshape(-1)
        dist = np.linalg.norm(rel, axis=1)
        dmin = dist - r
        hidden = dmin > self.eps_m + self.margin_m + 1e-9 * np.abs(dmin)
        cap = np.arcsin(np.clip(r / np.maximum(dist, 1e-300), 0.0, 1.0))

        def rects():
            for face in range(6):
                a, s = face // 2, 1.0 - 2.0 * (face % 2)
                x = s * rel[:, a]
                # a ball crossing this face's base plane proves nothing here, unless its cap stays away from the
                # face's pyramid (within atan(sqrt 2) of the face axis) by more than the cap's half-angle
                far = np.arccos(np.clip(x / np.maximum(dist, 1e-300), -1.0, 1.0)) > np.arctan(np.sqrt(2.0)) + cap + 1e-9
                hidden[(x <= r) & (x >= -r) & ~far] = False
                q = np.flatnonzero(hidden & (x > r))
                xq, rq = x[q], r[q]
                den = xq * xq - rq * rq
                bounds = []
                for axis in ((a + 1) % 3, (a + 2) % 3):
                    y = rel[q, axis]
                    root = rq * np.sqrt(np.maximum(xq * xq + y * y - rq * rq, 0.0))
                    lo, hi = (xq * y - root) / den, (xq * y + root) / den
                    pad = 1e-9 * (1.0 + np.abs(lo) + np.abs(hi))
                    bounds.extend([lo - pad, hi + pad])
                yield (face, q, *bounds)

        return self._hidden_rects(hidden, dmin, rects())

    def hidden_facets(self, fc: Facets, cand: np.ndarray, dmin: np.ndarray) -> np.ndarray:
        """(C,) bool: every point of each candidate facet is provably hidden from the source.

        Parameters
        ----------
        fc : Facets
        cand : (C,) int64
            Facet ids.
        dmin : (C,) float64
            A lower bound [m] of each facet's distance from the source.

        On each cube face the facet's hull is cut to the face's pyramid of directions
        ``{x >= |u x|, x >= |v x|}``: the cut polygon's vertices are hull vertices inside the
        pyramid, crossings of hull edges with the pyramid's four side planes, and the pyramid's four
        edge rays where they pierce the hull; the bounding box of their projections bounds the
        facet's pixels on that face (central projection keeps the convexity of the cut polygon).
        """
        cand = np.asarray(cand, dtype=np.int64).reshape(-1)
        dmin = np.asarray(dmin, dtype=np.float64).reshape(-1)
        # the bounding-sphere proof first (cheap); the hull proof for the rest
        hidden = self.hidden_spheres(fc.center[cand], fc.radius[cand])
        rest = np.flatnonzero(~hidden)
        # facets in groups of similar hull size, each with its own padded width (most hulls have 3 or 4 vertices)
        cnt = fc.hull_count[cand[rest]]
        lo = 0
        for hi in (3, 4, 6, 8, 16, int(fc.hull.shape[1])):
            g = rest[(cnt > lo) & (cnt <= hi)]
            if len(g):
                hidden[g] = self._hidden_group(fc, cand[g], dmin[g], min(hi, int(fc.hull.shape[1])))
            lo = hi
        return hidden

    def _hidden_group(self, fc: Facets, cand: np.ndarray, dmin: np.ndarray, m: int) -> np.ndarray:
        """:meth:`hidden_facets` for facets of at most ``m`` hull vertices."""
        hidden = dmin > self.eps_m + self.margin_m + 1e-9 * np.abs(dmin)
        rel = fc.hull[cand, :m] - self.src  # (C, m, 3)
        valid = np.arange(m)[None, :] < fc.hull_count[cand][:, None]
        nxt = np.where(np.arange(m)[None, :] + 1 < fc.hull_count[cand][:, None], np.arange(1, m + 1)[None, :] % m, 0)
        rel_b = np.take_along_axis(rel, nxt[:, :, None], axis=1)  # the other end of each hull edge
        nrm, off = fc.normal[cand], fc.offset[cand] - fc.normal[cand] @ self.src
        ctr, rad = fc.center[cand] - self.src, fc.radius[cand]

        def rects():
            for face in range(6):
                a, s = face // 2, 1.0 - 2.0 * (face % 2)
                b, c = (a + 1) % 3, (a + 2) % 3
                us, vs = [], []  # candidate (u, v) of the cut polygon's vertices, NaN where absent
                x, y, z = s * rel[:, :, a], rel[:, :, b], rel[:, :, c]
                with np.errstate(divide="ignore", invalid="ignore"):
                    inside = valid & (x > 0) & (np.abs(y) <= x * (1 + 1e-12)) & (np.abs(z) <= x * (1 + 1e-12))
                    us.append(np.where(inside, y / x, np.nan)), vs.append(np.where(inside, z / x, np.nan))
                    xb, yb, zb = s * rel_b[:, :, a], rel_b[:, :, b], rel_b[:, :, c]
                    for w, wb, other, ob, is_u in ((y, yb, z, zb, True), (z, zb, y, yb, False)):
                        for sign in (1.0, -1.0):  # side plane w = sign x
                            fa, fb = w - sign * x, wb - sign * xb
                            t = fa / (fa - fb)
                            ok = valid & (fa * fb <= 0) & (fa != fb)
                            px = x + t * (xb - x)
                            po = other + t * (ob - other)
                            ok &= (px > 0) & (np.abs(po) <= px * (1 + 1e-9))
                            if is_u:
                                us.append(np.where(ok, sign, np.nan)), vs.append(np.where(ok, po / px, np.nan))
                            else:
                                us.append(np.where(ok, po / px, np.nan)), vs.append(np.where(ok, sign, np.nan))
                    # the pyramid's edge rays piercing the facet (lenient in-facet test: conservative)
                    for su in (1.0, -1.0):
                        for sv in (1.0, -1.0):
                            d = np.zeros(3)
                            d[a], d[b], d[c] = s, su, sv
                            den = nrm @ d
                            with np.errstate(divide="ignore", invalid="ignore"):
                                t = off / den
                            # only where the ray passes the facet's bounding sphere
                            dn = d / np.linalg.norm(d)
                            along = ctr @ dn
                            near = np.einsum("ij,ij->i", ctr, ctr) - along ** 2 <= (rad * (1 + 1e-9) + 1e-9) ** 2
                            ok = (t > 0) & np.isfinite(t) & near & (along > -rad)
                            hit = np.zeros(len(cand), dtype=bool)
                            k = np.flatnonzero(ok)
                            if len(k):
                                hit[k] = fc.contains(self.src + t[k, None] * d, cand[k], 1e-6 * (1.0 + float(t[k].max())))
                            us.append(np.where(hit, su, np.nan)[:, None]), vs.append(np.where(hit, sv, np.nan)[:, None])
                uu = np.concatenate(us, axis=1)
                vv = np.concatenate(vs, axis=1)
                any_pt = np.any(np.isfinite(uu), axis=1)
                q = np.flatnonzero(hidden & any_pt)
                if len(q) == 0:
                    continue
                u0, u1 = np.nanmin(uu[q], axis=1), np.nanmax(uu[q], axis=1)
                v0, v1 = np.nanmin(vv[q], axis=1), np.nanmax(vv[q], axis=1)
                pad = 1e-9
                yield (face, q, u0 - pad, u1 + pad, v0 - pad, v1 + pad)

        return self._hidden_rects(hidden, dmin, rects())


def hidden_facets(caster: RayCaster, fc: Facets, src: np.ndarray, cand: np.ndarray, resolution: int = 256,
                  eps_m: float = 1e-3) -> tuple[np.ndarray, int]:
    """Which candidate facets are provably hidden from ``src`` (see the module docstring).

    Parameters
    ----------
    caster : RayCaster
    fc : Facets
    src : (3,) float64
        Source [m], world frame.
    cand : (C,) int64
        Facet ids to test.
    resolution : int
        Cube-map pixels per face edge (power of two).
    eps_m : float
        The tracer's blockage end cut [m].

    Returns
    -------
    hidden : (C,) bool
    n_rays : int
        Rays cast to build the map.
    """
    cand = np.asarray(cand, dtype=np.int64).reshape(-1)
    if len(cand) == 0 or fc.n_triangles == 0:
        return np.zeros(len(cand), dtype=bool), 0
    cube = DepthCubeMap(caster, fc, src, resolution, eps_m)
    return cube.hidden_facets(fc, cand, facet_distance_bound(fc, src, cand)), cube.n_rays


def facet_distance_bound(fc: Facets, src: np.ndarray, cand: np.ndarray) -> np.ndarray:
    """(C,) lower bound [m] of the distance from ``src`` to each facet: its plane distance, its bounding sphere's."""
    rel = fc.center[cand] - src
    sphere = np.linalg.norm(rel, axis=1) - fc.radius[cand]
    return np.maximum(sphere, np.abs(fc.normal[cand] @ src - fc.offset[cand]))
