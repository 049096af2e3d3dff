"""Exact image-method ray tracing: LoS, first- and second-order specular reflections, point scattering.

Method
------
Reflectors are planar *facets* (:mod:`radiomap.geometry.facets`): a wall cut into many coplanar triangles
reflects once. For each BS the images are computed once and reused for every UE sample:

* order 1: the image ``I_i`` of the BS in the plane of facet ``i``; for a UE sample ``u`` on the same
  side of the plane as the BS, the reflection point is where the segment ``I_i -> u`` crosses the
  plane, and the path exists if that point lies inside facet ``i``'s polygon;
* order 2: the image ``I_ij`` of ``I_i`` in the plane of facet ``j``. Candidate pairs ``(i, j)`` are
  pruned per BS, exactly (no path is ever lost): ``I_i`` must be on the reflecting side of ``j``,
  facet ``j`` must reach into the half-space in front of ``i`` where the reflected wave travels,
  facet ``i`` must reach to the side of ``j`` that faces ``I_i``, and facet ``j`` must meet the beam
  (the cone from ``I_i`` through facet ``i``'s convex hull). For a UE the point ``p_j`` on the
  segment ``I_ij -> u`` must lie in facet ``j``, then the point ``p_i`` on ``I_i -> p_j`` in facet
  ``i``;
* every segment of every candidate path is tested for blockage with Open3D's ``RaycastingScene``
  (:class:`radiomap.geometry.raycast.RayCaster`), stepping ``eps_m`` off the segment's own end points.

Nothing is sampled: every geometrically valid, unblocked path of order <= ``max_order`` is found
(up to the tolerances of :class:`TraceConfig`). Facets of closed objects reflect only on their
normal side (the other side is inside the solid, where every path would be blocked anyway); facets
of open objects (thin walls, ground) reflect on both sides. The candidate loops run over BSs and
chunks only; everything inside is vectorised over (UE sample, candidate) pairs with numpy.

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

import logging
import time
from dataclasses import dataclass, replace

import numpy as np

from ..constants import SPEED_OF_LIGHT
from ..geometry.facets import Facets, scene_facets
from ..geometry.frames import angles_to_directions, directions_to_angles
from ..geometry.raycast import RayCaster
from .config import TraceConfig
from .gains import specular_polarisation_factor, unit_vectors
from .paths import ORDER_SCATTER, Paths

__all__ = ["Tracer", "trace"]

log = logging.getLogger(__name__)


@dataclass
class _Rec:
    """Raw paths of one kind before gains and angles are computed."""

    bs: np.ndarray
    ue: np.ndarray
    order: np.ndarray
    points: np.ndarray  # (N, 2, 3)
    facets: np.ndarray  # (N, 2)
    objects: np.ndarray  # (N, 2)
    scatterer: np.ndarray
    image: np.ndarray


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


class Tracer:
    """Configured exact image-method tracer.

    Parameters
    ----------
    cfg : TraceConfig, optional
        Settings (defaults: order <= 2, LoS on, explicit scatterers on, generated ones off).

    Attributes (after a call)
    -------------------------
    n_rays : int
        Rays handed to Open3D in the last call.
    generated_scatterers : (S, 3) float64
        Scatterer points generated in the last call (world frame).
    generated_scatterer_ue : (S,) int64
        UE sample each generated scatterer belongs to.
    stats : dict
        Counts and timings of the last call (facets, candidate pairs, shadowed facets, rays, seconds
        per stage).
    facets : Facets
        Planar facets of the last traced scene (``Paths.facets`` indexes them).

    Examples
    --------
    >>> tracer = Tracer(TraceConfig(max_order=2))
    >>> paths = tracer(scene)
    >>> paths.save("paths.npz")
    """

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
        fc = scene_facets(scene)
        self.facets = fc
        caster = RayCaster(fc.vertices, fc.triangles, nthreads=cfg.nthreads)
        self.stats["n_facets"] = len(fc)
        self.stats["t_setup_s"] = time.perf_counter() - t0
        eta_obj = np.array([scene.material(o.material).complex_permittivity(scene.frequency_hz)
                            for o in scene.objects], dtype=np.complex128).reshape(-1)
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
        t_stage = {"los": 0.0, "order1": 0.0, "order2": 0.0, "scatter": 0.0}
        # pruning bound, a little loose so that rounding never drops a path; the exact filters run in _finish
        self._lmax = self.specular_length_bound(scene.frequency_hz) * (1.0 + 1e-9) + 1e-9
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
                    self.stats["facets_shadowed"] = self.stats.get("facets_shadowed", 0) + int(hidden.sum())
                recs.append(self._order1(b, p, ue, fc, caster, sd, ok, img))
                t_stage["order1"] += time.perf_counter() - t
                t = time.perf_counter()
                if cfg.max_order >= 2:
                    recs.append(self._order2(b, p, ue, fc, caster, sd, ok, img))
                t_stage["order2"] += time.perf_counter() - t
            t = time.perf_counter()
            if len(sc):
                recs.append(self._explicit_scatter(b, p, ue, sc, sc_ue_free, caster))
            if gen_pts is not None and len(gen_pts):
                free = ~caster.blocked(np.broadcast_to(p, gen_pts.shape), gen_pts, cfg.eps_m)
                k = np.flatnonzero(free)
                n = len(k)
                pts = np.full((n, 2, 3), np.nan)
                pts[:, 0] = gen_pts[k]
                fac = np.full((n, 2), -1, dtype=np.int64)
                obj = np.full((n, 2), -1, dtype=np.int64)
                fac[:, 0] = fc.tri_facet[gen_tri[k]]
                obj[:, 0] = fc.tri_object[gen_tri[k]]
                recs.append(_Rec(np.full(n, b), gen_ue[k], np.full(n, ORDER_SCATTER), pts, fac, obj,
                                 len(sc) + k, gen_pts[k]))
            t_stage["scatter"] += time.perf_counter() - t
        recs = [r for r in recs if len(r.bs)]
        t = time.perf_counter()
        out = self._finish(recs, scene, fc, eta_obj, meta)
        self.n_rays = caster.n_rays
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
    @staticmethod
    def _empty_rec() -> _Rec:
        z = np.zeros(0, dtype=np.int64)
        return _Rec(z, z, z, np.zeros((0, 2, 3)), np.zeros((0, 2), np.int64), np.zeros((0, 2), np.int64), z,
                    np.zeros((0, 3)))

    def _los(self, b: int, p: np.ndarray, ue: np.ndarray, caster: RayCaster) -> _Rec:
        cfg = self.cfg
        length = np.linalg.norm(ue - p, axis=1)
        if np.any(length <= cfg.eps_m):
            log.warning("BS %d coincides with %d UE samples: no LoS path for them", b, int((length <= cfg.eps_m).sum()))
        u = np.flatnonzero((length > cfg.eps_m) & (length <= self._lmax))
        u = u[~caster.blocked(np.broadcast_to(p, (len(u), 3)), ue[u], cfg.eps_m)]
        n = len(u)
        return _Rec(np.full(n, b), u, np.zeros(n, np.int64), np.full((n, 2, 3), np.nan), np.full((n, 2), -1, np.int64),
                    np.full((n, 2), -1, np.int64), np.full(n, -1, np.int64), np.broadcast_to(p, (n, 3)).copy())

    def _order1(self, b, p, ue, fc: Facets, caster, sd, ok, img) -> _Rec:
        cfg = self.cfg
        fi_all = np.flatnonzero(ok)
        if len(fi_all) == 0:
            return self._empty_rec()
        sgn = np.sign(sd[fi_all])
        img_u = np.einsum("ij,ij->i", img, fc.basis_u)
        img_v = np.einsum("ij,ij->i", img, fc.basis_v)
        us, fs, pts = [], [], []
        step = max(1, cfg.chunk // max(len(fi_all), 1))
        for u0 in range(0, len(ue), step):
            s = (ue[u0:u0 + step] @ fc.normal[fi_all].T - fc.offset[fi_all]) * sgn  # > 0: UE on the BS side
            uu, kk = np.nonzero(s > cfg.side_tol_m)
            f = fi_all[kk]
            uu = uu + u0
            if np.isfinite(self._lmax):
                near = np.einsum("ij,ij->i", img[f] - ue[uu], img[f] - ue[uu]) <= self._lmax ** 2
                uu, kk, f = uu[near], kk[near], f[near]
            a = np.abs(sd[f])
            t = a / (a + s[uu - u0, kk])
            inside, q = _crossing_in_facet(fc, img[f], img_u[f], img_v[f], ue[uu], t, f, cfg.inside_tol_m)
            uu, f = uu[inside], f[inside]
            us.append(uu), fs.append(f), pts.append(q)
        uu, f, q = np.concatenate(us), np.concatenate(fs), np.concatenate(pts)
        n = len(uu)
        blocked = caster.blocked(np.concatenate([np.broadcast_to(p, q.shape), q]), np.concatenate([q, ue[uu]]),
                                 cfg.eps_m)
        free = ~(blocked[:n] | blocked[n:])
        uu, f, q = uu[free], f[free], q[free]
        n = len(uu)
        pts = np.full((n, 2, 3), np.nan)
        pts[:, 0] = q
        fac = np.full((n, 2), -1, np.int64)
        fac[:, 0] = f
        obj = np.full((n, 2), -1, np.int64)
        obj[:, 0] = fc.object[f]
        return _Rec(np.full(n, b), uu, np.ones(n, np.int64), pts, fac, obj, np.full(n, -1, np.int64), img[f])

    def order2_pairs(self, p: np.ndarray, fc: Facets, sd: np.ndarray, ok: np.ndarray, img: np.ndarray):
        """Candidate facet pairs (i, j) for second-order paths from a source at ``p`` (exact pruning).

        Returns
        -------
        ii, jj : (Q,) int64
            First and second facet of each candidate pair.
        """
        cfg = self.cfg
        tol = cfg.side_tol_m
        k = len(fc)
        fi = np.flatnonzero(ok)
        if len(fi) == 0 or k < 2:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        m = fc.hull.shape[1]
        hull = fc.hull
        # beam side planes of each first facet: through img_i and each hull edge, interior side positive
        a = hull[fi] - img[fi][:, None, :]
        cone = np.cross(a, np.roll(a, -1, axis=1))  # (F1, M, 3); padded edges give zero vectors
        cone, cn = unit_vectors(cone)
        ctr = fc.center[fi] - img[fi]
        sgn = np.sign(np.einsum("fmk,fk->fm", cone, ctr))
        cone *= np.where(sgn == 0, 1.0, sgn)[:, :, None]
        cone[cn < 1e-12] = 0.0
        out_i, out_j = [], []
        # second facets: only those within reach of a path no longer than the length bound
        lmax = getattr(self, "_lmax", float("inf"))
        bounded = np.isfinite(lmax)
        dist_bs = np.maximum(np.linalg.norm(fc.center - p, axis=1) - fc.radius, 0.0)
        cols = np.flatnonzero(dist_bs <= lmax) if bounded else np.arange(k)
        ctr_c, rad_c = fc.center[cols], fc.radius[cols]
        rows = max(1, cfg.chunk // max(len(cols) * max(m, 1), 1))
        for r0 in range(0, len(fi), rows):
            ri = fi[r0:r0 + rows]
            # 1. beam test on bounding spheres (the most selective test, on the full (R, K) matrix):
            #    facet j entirely outside one side plane of the cone img_i -> facet i
            cr = cone[r0:r0 + rows]  # (R, M, 3)
            off = np.einsum("rmk,rk->rm", cr, img[ri])  # (R, M)
            good = np.ones((len(ri), len(cols)), dtype=bool)
            for e in range(m):
                good &= (cr[:, e] @ ctr_c.T) - off[:, e:e + 1] >= -rad_c[None, :] - tol
            if bounded:  # |BS - p_i| + |p_i - p_j| <= lmax
                gap = np.linalg.norm(fc.center[ri][:, None, :] - ctr_c[None, :, :], axis=2) - fc.radius[ri][:, None] \
                    - rad_c[None, :]
                good &= (dist_bs[ri][:, None] + np.maximum(gap, 0.0)) <= lmax
            rr, jj = np.nonzero(good)
            ii = ri[rr]
            jj = cols[jj]
            keep = ii != jj
            ii, jj = ii[keep], jj[keep]
            # 2. img_i on the reflecting side of plane j
            s_ij = np.einsum("pk,pk->p", img[ii], fc.normal[jj]) - fc.offset[jj]
            keep = (np.abs(s_ij) > tol) & (fc.two_sided[jj] | (s_ij > 0))
            # 3. bounding-sphere versions of the reach tests below
            sg_i = np.sign(sd[ii])
            keep &= (np.einsum("pk,pk->p", fc.center[jj], fc.normal[ii]) - fc.offset[ii]) * sg_i + fc.radius[jj] > tol
            keep &= (np.einsum("pk,pk->p", fc.center[ii], fc.normal[jj]) - fc.offset[jj]) * np.sign(s_ij) \
                + fc.radius[ii] > tol
            ii, jj, s_ij = ii[keep], jj[keep], s_ij[keep]
            # 4. facet j reaches into the half-space in front of facet i (where the reflected wave travels)
            sg_i = np.sign(sd[ii])
            vj = np.einsum("pmk,pk->pm", hull[jj], fc.normal[ii]) - fc.offset[ii][:, None]
            keep = np.max(vj * sg_i[:, None], axis=1) > tol
            ii, jj, s_ij = ii[keep], jj[keep], s_ij[keep]
            # 5. facet i reaches to the side of plane j that faces img_i
            sg_j = np.sign(s_ij)
            vi = np.einsum("pmk,pk->pm", hull[ii], fc.normal[jj]) - fc.offset[jj][:, None]
            keep = np.max(vi * sg_j[:, None], axis=1) > tol
            ii, jj = ii[keep], jj[keep]
            # 6. exact beam test: facet j's hull not entirely outside one side plane of the cone
            ci = np.searchsorted(fi, ii)
            rel = hull[jj] - img[ii][:, None, :]  # (P, M, 3)
            vals = np.einsum("pek,pmk->pem", cone[ci], rel)  # (P, E, M)
            outside = np.any(np.all(vals < -1e-9 * np.linalg.norm(rel, axis=2)[:, None, :] - tol, axis=2), axis=1)
            out_i.append(ii[~outside]), out_j.append(jj[~outside])
        return np.concatenate(out_i), np.concatenate(out_j)

    def _order2(self, b, p, ue, fc: Facets, caster, sd, ok, img) -> _Rec:
        cfg = self.cfg
        tol = cfg.side_tol_m
        ii, jj = self.order2_pairs(p, fc, sd, ok, img)
        self.stats["pairs_order2"] = self.stats.get("pairs_order2", 0) + len(ii)
        if len(ii) == 0:
            return self._empty_rec()
        i1 = img[ii]
        s1 = np.einsum("pk,pk->p", i1, fc.normal[jj]) - fc.offset[jj]  # side of img_i w.r.t. plane j
        i2 = i1 - 2.0 * s1[:, None] * fc.normal[jj]
        sg_j = np.sign(s1)
        sg_i = np.sign(sd[ii])
        a_i = np.abs(sd[ii])
        i2u = np.einsum("ij,ij->i", i2, fc.basis_u[jj])
        i2v = np.einsum("ij,ij->i", i2, fc.basis_v[jj])
        us, ks, pjs = [], [], []
        pstep = max(1, min(len(ii), cfg.chunk))
        ustep = max(1, cfg.chunk // pstep)
        for k0 in range(0, len(ii), pstep):
            ksl = slice(k0, k0 + pstep)
            for u0 in range(0, len(ue), ustep):
                s = (ue[u0:u0 + ustep] @ fc.normal[jj[ksl]].T - fc.offset[jj[ksl]]) * sg_j[ksl]
                uu, kk = np.nonzero(s > tol)
                su = s[uu, kk]
                kk = kk + k0
                uu = uu + u0
                if np.isfinite(self._lmax):  # the path length is |img_ij - UE|
                    near = np.einsum("ij,ij->i", i2[kk] - ue[uu], i2[kk] - ue[uu]) <= self._lmax ** 2
                    uu, kk, su = uu[near], kk[near], su[near]
                a = np.abs(s1[kk])
                t = a / (a + su)
                j = jj[kk]
                inside, pj = _crossing_in_facet(fc, i2[kk], i2u[kk], i2v[kk], ue[uu], t, j, cfg.inside_tol_m)
                uu, kk = uu[inside], kk[inside]
                us.append(uu), ks.append(kk), pjs.append(pj)
        uu, kk, pj = np.concatenate(us), np.concatenate(ks), np.concatenate(pjs)
        # p_i on the segment img_i -> p_j
        c = (np.einsum("pk,pk->p", pj, fc.normal[ii[kk]]) - fc.offset[ii[kk]]) * sg_i[kk]
        keep = c > tol
        uu, kk, pj, c = uu[keep], kk[keep], pj[keep], c[keep]
        t = a_i[kk] / (a_i[kk] + c)
        pi = i1[kk] + t[:, None] * (pj - i1[kk])
        inside = fc.contains(pi, ii[kk], cfg.inside_tol_m)
        uu, kk, pj, pi = uu[inside], kk[inside], pj[inside], pi[inside]
        n = len(uu)
        blocked = caster.blocked(np.concatenate([np.broadcast_to(p, pi.shape), pi, pj]),
                                 np.concatenate([pi, pj, ue[uu]]), cfg.eps_m).reshape(3, n)
        free = ~blocked.any(axis=0)
        uu, kk, pj, pi = uu[free], kk[free], pj[free], pi[free]
        n = len(uu)
        pts = np.stack([pi, pj], axis=1)
        fac = np.stack([ii[kk], jj[kk]], axis=1)
        return _Rec(np.full(n, b), uu, np.full(n, 2, np.int64), pts, fac, fc.object[fac], np.full(n, -1, np.int64),
                    i2[kk])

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
        pts = np.full((n, 2, 3), np.nan)
        pts[:, 0] = sc[ss]
        order = np.lexsort((ss, uu))
        ss, uu, pts = ss[order], uu[order], pts[order]
        return _Rec(np.full(n, b), uu, np.full(n, ORDER_SCATTER), pts, np.full((n, 2), -1, np.int64),
                    np.full((n, 2), -1, np.int64), ss.astype(np.int64), sc[ss])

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
        last = np.where((nb == 2)[:, None], pts[:, 1], np.where((nb == 1)[:, None], pts[:, 0], bs_pos))
        length = np.linalg.norm(first - bs_pos, axis=1)
        length[nb > 0] += np.linalg.norm(ue_pos[nb > 0] - last[nb > 0], axis=1)
        m2 = nb == 2
        length[m2] += np.linalg.norm(pts[m2, 1] - pts[m2, 0], axis=1)
        lam = SPEED_OF_LIGHT / scene.frequency_hz
        gain = np.zeros(n, dtype=np.complex128)
        spec = order >= 0
        if spec.any():
            gain[spec] = specular_polarisation_factor(bs_pos[spec], ue_pos[spec], pts[spec], cat["facets"][spec],
                                                            order[spec], fc, eta_obj, cfg.polarization) * lam / (4.0 * np.pi * length[spec])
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
