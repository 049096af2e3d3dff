"""Diffuse scattering: surfaces cut into tiles, single diffuse bounces and diffuse-specular combinations.

Model (Sionna RT's and Wireless InSite's, after Degli-Esposti et al.)
---------------------------------------------------------------------
A material with scattering coefficient ``S`` > 0 (:class:`radiomap.scene.Material`) splits the
reflected power: a share ``1 - S^2`` is reflected specularly (the Fresnel coefficients of every
specular bounce on it are multiplied by ``R = sqrt(1 - S^2)``, in :class:`radiomap.tracing.Tracer`)
and a share ``S^2`` is scattered diffusely over the hemisphere in front of the surface.

Every facet of such a material is cut into square tiles of edge ``diffuse_tile_m``
(:func:`facet_tiles`: a grid over the facet's in-plane bounding box, tiles whose centre lies inside
the facet, the facet's area shared equally between them); each tile of area ``dA`` is one diffuse
interaction point, its centre ``q``. The field a tile scatters towards direction ``k_s`` is, after
the Sionna RT EM primer's equation ``scattered_field`` (Degli-Esposti et al. 2011, Eq. 9), with no
cross-polarisation (``K_x = 0``) and no random phases (``chi_1 = chi_2 = 0``, so that the same
command gives the same paths):

    E_s(r) = S Gamma sqrt(f_s(k_i, k_s, n) cos(theta_i) dA) / |r - q| * [E_i,v v(k_s) + E_i,h h(k_s)]

with ``E_i = E_i,v v(k_i) + E_i,h h(k_i)`` the incident field at the tile, ``v`` and ``h`` the
vertical and horizontal polarisation vectors of :func:`radiomap.tracing.gains.polarisation_vectors`
(``-theta_hat`` and ``phi_hat`` of the propagation direction: the field keeps its theta / phi
components), ``theta_i`` the angle of incidence from the normal ``n`` on the incident side and
``Gamma = sqrt(|r_TE E_i,TE|^2 + |r_TM E_i,TM|^2) / |E_i|`` the Fresnel reflection amplitude of the
tile's material for that field (:func:`radiomap.tracing.gains.fresnel_coefficients`).

The scattering pattern ``f_s`` integrates to 1 over the hemisphere (:func:`scattering_pattern`):

* ``lambertian``: ``f_s = cos(theta_s) / pi``;
* ``directive``: ``f_s = ((1 + k_r . k_s) / 2)^alpha_R / F_alpha_R(theta_i)`` around the specular
  direction ``k_r = k_i - 2 (k_i . n) n``;
* ``backscattering``: ``[Lambda ((1 + k_r . k_s) / 2)^alpha_R + (1 - Lambda) ((1 - k_i . k_s) / 2)^alpha_I]
  / (Lambda F_alpha_R + (1 - Lambda) F_alpha_I)``,

with ``F_alpha(theta_i) = 2^-alpha sum_k binom(alpha, k) I_k``, ``I_k = 2 pi / (k + 1)`` for even k and
``2 pi / (k + 1) cos(theta_i) sum_{w=0}^{(k-1)/2} binom(2w, w) sin^(2w)(theta_i) / 2^(2w)`` for odd k
(Degli-Esposti et al. 2007; Sionna RT's ``LambertianPattern``, ``DirectivePattern``,
``BackscatteringPattern``).

Path gain
---------
A path with one diffuse interaction is a specular chain BS -> tile of ``a`` bounces (unfolded length
``L_1``) and a specular chain tile -> UE of ``b`` bounces (``L_2``), ``a + b + 1 <= max_order``.
With radiomap's specular convention (``gain = lambda / (4 pi L) a exp(-j 2 pi L / lambda)``,
:mod:`radiomap.tracing.gains`) its gain is

    gain = lambda / (4 pi) * S Gamma sqrt(f_s cos(theta_i) dA) / (L_1 L_2) * (w . e_s) * exp(-j 2 pi (L_1 + L_2) / lambda)

where ``e_s = e_i,v v(k_s) + e_i,h h(k_s)``, ``e_i`` is the BS's polarisation vector carried through
the ``a`` bounces (Fresnel, times ``R`` of each bounce's material) and ``w`` the linear map that
carries a field leaving the tile through the ``b`` bounces and projects it on the UE's antenna
polarisation. A single diffuse bounce (``a = b = 0``) with vertical polarisation at both ends has
``w . e_s = 1`` and power ``(lambda / 4 pi)^2 S^2 Gamma^2 f_s cos(theta_i) dA / (d_1 d_2)^2``.
Summed over a large plate lit by a plane wave, the diffuse power leaving it is
``S^2 Gamma^2`` times the power incident on it, the specular one ``(1 - S^2) Gamma^2`` times it
(``tests/test_diffuse_energy.py``). On a tiled plate the total diffuse power at a receiver agrees
with Sionna RT 2.2's own diffuse reflection to 0.1 % (``tools/diffuse_vs_sionna.py``).

Geometry
--------
The specular legs are traced by the image-method tracer itself, with the tiles as receivers
(:meth:`radiomap.tracing.Tracer._evaluate`): BS -> tile chains from each BS, and UE -> tile chains from
each UE sample (reversed: reciprocity), both with the tracer's side, in-facet and blockage tests.
The direct legs (``a = 0`` or ``b = 0``) are single segments tested with Open3D ray casting. A leg
arriving at a tile and a leg leaving it join only on the same side of the tile's plane (the
normal side for closed objects, either side for open ones such as the ground). Everything is
vectorised over (source, tile) and (leg, leg) pairs; the loops run over BSs, UE samples (for legs
with bounces), orders and chunks of ``chunk`` joined rows.

Limits: the tile is a point (far field of each tile: tiles much smaller than the distances; its
phase is that of its centre); a tile is seen entirely or not at all; no diffraction; the diffuse
paths are not pruned by ``min_gain_db`` before they are computed (only filtered after), so their
cost grows with the number of tiles times UE samples; the visibility pruning of large scenes is
not used for the legs.

Each path records its interactions in ``Paths.kinds`` (1 at the tile, 0 at the specular bounces);
``order`` is the number of interactions; ``image`` is the tile mirrored through the planes of the
``b`` bounces after it (``|image - UE| = L_2``, as for a point scatterer).
"""
from __future__ import annotations

import logging
from contextlib import contextmanager
from dataclasses import dataclass, fields

import numpy as np
from scipy.special import comb

from ..constants import SPEED_OF_LIGHT
from ..geometry.facets import Facets
from ..geometry.frames import directions_to_angles
from ..geometry.raycast import RayCaster
from .gains import bounce_fields, fresnel_coefficients, polarisation_vectors, unit_vectors
from .paths import KIND_DIFFUSE, KIND_SPECULAR, Paths, strongest_mask

__all__ = ["Tiles", "facet_tiles", "scattering_pattern", "pattern_normalisation", "trace_diffuse",
           "reflection_reduction", "SCATTERING_PATTERNS"]

log = logging.getLogger(__name__)

SCATTERING_PATTERNS = ("lambertian", "directive", "backscattering")  # as radiomap.scene.Material names them


@dataclass
class Tiles:
    """Diffuse interaction points: square tiles of the scattering facets.

    Attributes
    ----------
    center : (T, 3) float64
        Tile centres [m], world frame, on their facet's plane.
    facet : (T,) int64
        Facet of each tile.
    area : (T,) float64
        Tile area [m^2] (the facet's area shared equally between its tiles).
    """

    center: np.ndarray
    facet: np.ndarray
    area: np.ndarray

    def __len__(self) -> int:
        return int(len(self.facet))


def facet_tiles(fc: Facets, tile_m: float, facets: np.ndarray | None = None) -> Tiles:
    """Cut facets into square tiles of edge about ``tile_m`` (see the module docstring).

    Each facet's in-plane bounding box is cut into ``ceil(width / tile_m) x ceil(height / tile_m)``
    equal cells; the cells whose centre lies inside the facet are its tiles and share its area. A
    facet with no cell centre inside (smaller than a tile, or thin) gets one tile at the centroid of
    its first triangle.

    Parameters
    ----------
    fc : Facets
    tile_m : float
        Tile edge [m], > 0.
    facets : (K,) int, optional
        Facets to tile (default all).

    Returns
    -------
    Tiles
    """
    if not (np.isfinite(tile_m) and tile_m > 0):
        raise ValueError(f"tile_m must be a finite number > 0 [m]; got {tile_m}")
    fi = np.arange(len(fc)) if facets is None else np.asarray(facets, dtype=np.int64).reshape(-1)
    if len(fi) == 0:
        return Tiles(np.zeros((0, 3)), np.zeros(0, np.int64), np.zeros(0))
    bb = fc.bbox[fi]
    nu = np.maximum(1, np.ceil((bb[:, 1] - bb[:, 0]) / tile_m - 1e-9)).astype(np.int64)
    nv = np.maximum(1, np.ceil((bb[:, 3] - bb[:, 2]) / tile_m - 1e-9)).astype(np.int64)
    cnt = nu * nv
    if int(cnt.sum()) > 50_000_000:
        raise ValueError(f"diffuse_tile_m = {tile_m} m cuts the scattering surfaces into {int(cnt.sum())} tiles; "
                         f"expected at most 50,000,000 (use larger tiles)")
    own = np.repeat(np.arange(len(fi)), cnt)
    local = np.arange(len(own)) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    i, j = local // nv[own], local % nv[own]
    u = bb[own, 0] + (bb[own, 1] - bb[own, 0]) * (i + 0.5) / nu[own]
    v = bb[own, 2] + (bb[own, 3] - bb[own, 2]) * (j + 0.5) / nv[own]
    f = fi[own]
    inside = fc.contains_uv(u, v, f, 0.0)
    n_in = np.bincount(own[inside], minlength=len(fi))
    own, u, v, f = own[inside], u[inside], v[inside], f[inside]
    ctr = fc.basis_u[f] * u[:, None] + fc.basis_v[f] * v[:, None] + fc.normal[f] * fc.offset[f, None]
    empty = np.flatnonzero(n_in == 0)
    if len(empty):  # one tile at the centroid of the facet's first triangle
        tri = fc.tri_index[fc.tri_indptr[fi[empty]]]
        c = fc.vertices[fc.triangles[tri]].mean(axis=1)
        ctr = np.concatenate([ctr, c])
        f = np.concatenate([f, fi[empty]])
        own = np.concatenate([own, empty])
        n_in[empty] = 1
    order = np.argsort(own, kind="stable")
    f, ctr, own = f[order], ctr[order], own[order]
    return Tiles(ctr, f.astype(np.int64), fc.area[f] / n_in[own])


def pattern_normalisation(alpha: int, cos_theta_i: np.ndarray) -> np.ndarray:
    """``F_alpha(theta_i)`` of the directive pattern (module docstring): the integral of
    ``((1 + k_r . k_s) / 2)^alpha`` over the hemisphere, (N,) float for cosines (N,)."""
    c = np.clip(np.asarray(cos_theta_i, dtype=np.float64), 0.0, 1.0)
    s2 = 1.0 - c * c
    total = np.zeros_like(c)
    kn = np.zeros_like(c)
    for k in range(int(alpha) + 1):
        if k % 2 == 0:
            ik = 2.0 * np.pi / (k + 1)
        else:
            w = (k - 1) // 2
            kn = kn + comb(2 * w, w) * s2 ** w / 4.0 ** w
            ik = c * kn * 2.0 * np.pi / (k + 1)
        total = total + comb(int(alpha), k) * ik
    return total / 2.0 ** int(alpha)


def scattering_pattern(k_i: np.ndarray, k_s: np.ndarray, normal: np.ndarray, pattern: str = "lambertian",
                       alpha_r: int = 1, alpha_i: int = 1, lambda_: float = 1.0) -> np.ndarray:
    """Scattering pattern ``f_s`` (module docstring), normalised to 1 over the hemisphere.

    Parameters
    ----------
    k_i : (N, 3) float
        Unit propagation direction of the incident wave (towards the surface).
    k_s : (N, 3) float
        Unit direction of the scattered wave (away from the surface).
    normal : (N, 3) float
        Unit surface normal on the incident side (``normal . k_i < 0``).
    pattern : {"lambertian", "directive", "backscattering"}
    alpha_r, alpha_i : int
        Lobe exponents (>= 1) around the specular and the incident direction.
    lambda_ : float
        Share of the specular lobe (backscattering pattern).

    Returns
    -------
    (N,) float [1/sr]
    """
    if pattern not in SCATTERING_PATTERNS:
        raise ValueError(f"pattern must be one of {list(SCATTERING_PATTERNS)}; got {pattern!r}")
    cos_s = np.einsum("ij,ij->i", k_s, normal)
    if pattern == "lambertian":
        return np.maximum(cos_s, 0.0) / np.pi
    cos_i = -np.einsum("ij,ij->i", k_i, normal)
    k_r = k_i + 2.0 * cos_i[:, None] * normal
    lobe_r = (0.5 * (1.0 + np.einsum("ij,ij->i", k_r, k_s))) ** int(alpha_r)
    if pattern == "directive":
        return lobe_r / pattern_normalisation(alpha_r, cos_i)
    lobe_i = (0.5 * (1.0 - np.einsum("ij,ij->i", k_i, k_s))) ** int(alpha_i)
    lam = float(lambda_)
    return ((lam * lobe_r + (1.0 - lam) * lobe_i)
            / (lam * pattern_normalisation(alpha_r, cos_i) + (1.0 - lam) * pattern_normalisation(alpha_i, cos_i)))


def object_materials(scene) -> list:
    """Each object's :class:`~radiomap.scene.Material` (n_objects,), looked up once per distinct name (a city read
    with ``merge_shapes=False`` has thousands of objects and a few materials)."""
    names = [o.material for o in scene.objects]
    found = {n: scene.material(n) for n in dict.fromkeys(names)}
    return [found[n] for n in names]


def reflection_reduction(scene) -> np.ndarray:
    """(n_objects,) ``R = sqrt(1 - S^2)`` of each object's material (1 where S = 0)."""
    s = np.array([m.scattering_coefficient for m in object_materials(scene)], dtype=np.float64)
    return np.sqrt(1.0 - s * s).reshape(-1)


@dataclass
class _Leg:
    """Specular legs between a source (BS or UE sample) and tiles.

    For BS legs ``pts`` run from the BS to the tile, ``vec`` is the field vector arriving at the tile,
    ``k`` its unit propagation direction there and ``end`` the direction from the BS to the first
    interaction. For UE legs ``pts`` run from the tile to the UE, ``vec`` is the map ``w`` (a field
    leaving the tile -> UE antenna output), ``k`` the unit direction leaving the tile, ``end`` the
    direction from the UE to the last interaction and ``image`` the tile's virtual position.
    """

    src: np.ndarray     # (R,) BS or UE index
    tile: np.ndarray    # (R,)
    side: np.ndarray    # (R,) +1 / -1: side of the tile's plane the leg is on
    n: int              # bounces
    pts: np.ndarray     # (R, n, 3)
    facets: np.ndarray  # (R, n)
    length: np.ndarray  # (R,)
    vec: np.ndarray     # (R, 3) complex
    k: np.ndarray       # (R, 3)
    end: np.ndarray     # (R, 3)
    image: np.ndarray | None = None

    def __len__(self) -> int:
        return int(len(self.tile))

    def take(self, idx: np.ndarray) -> "_Leg":
        return _Leg(self.src[idx], self.tile[idx], self.side[idx], self.n, self.pts[idx], self.facets[idx],
                    self.length[idx], self.vec[idx], self.k[idx], self.end[idx],
                    None if self.image is None else self.image[idx])


@contextmanager
def _dense(tracer, lmax: float):
    """Run the tracer's chain evaluation densely (receivers are tiles, not UE samples) under the length bound
    ``lmax``; the tracer's per-call state is restored afterwards."""
    saved = {k: getattr(tracer, k, None) for k in ("_use_vis", "_ue_csr", "_ue_groups", "_lmax", "_src")}
    tracer._use_vis, tracer._ue_csr, tracer._ue_groups, tracer._lmax = False, None, None, lmax
    try:
        yield
    finally:
        for k, v in saved.items():
            setattr(tracer, k, v)


def _source_chains(tracer, p: np.ndarray, fc: Facets, caster: RayCaster, n_max: int) -> list:
    """Candidate chains of orders 1 .. n_max from a source at ``p`` (the tracer's sides, length and shadow pruning)."""
    cfg = tracer.cfg
    sd = fc.normal @ p - fc.offset
    ok = (np.abs(sd) > cfg.side_tol_m) & (fc.two_sided | (sd > 0))
    ok &= np.linalg.norm(fc.center - p, axis=1) - fc.radius <= tracer._lmax
    if cfg.shadow_prune and ok.any():
        cand = np.flatnonzero(ok)
        ok[cand[tracer._shadowed(p, cand, fc, caster)]] = False
    tracer._src = p
    out = [tracer._first_chains(p, fc, sd, ok, p - 2.0 * sd[:, None] * fc.normal)]
    for _ in range(2, n_max + 1):
        parts = list(tracer._extend(out[-1], fc)) if len(out[-1]) else []
        w = out[-1].fac.shape[1] + 1
        chains = type(out[-1])  # the tracer's chain record
        out.append(chains.concat(parts) if parts else
                   chains(np.zeros((0, w), np.int64), np.zeros((0, w, 3)), np.zeros((0, w)), np.zeros((0, w)),
                          np.zeros(0)))
    return out


def _direct_pairs(src: np.ndarray, tiles: Tiles, fc: Facets, caster: RayCaster, cfg, lmax: float):
    """Unblocked direct segments source -> tile for sources (S, 3): source index, tile index, side (each (Q,))."""
    nrm = fc.normal[tiles.facet]
    two = fc.two_sided[tiles.facet]
    out_s, out_t, out_side = [], [], []
    step = max(1, cfg.chunk // max(len(tiles), 1))
    for s0 in range(0, len(src), step):
        sd = (src[s0:s0 + step] @ nrm.T) - np.einsum("ij,ij->i", nrm, tiles.center)[None, :]  # (S', T)
        ok = (np.abs(sd) > cfg.side_tol_m) & (two[None, :] | (sd > 0))
        ss, tt = np.nonzero(ok)
        d = np.linalg.norm(tiles.center[tt] - src[s0 + ss], axis=1)
        keep = (d > cfg.eps_m) & (d <= lmax)
        ss, tt = ss[keep], tt[keep]
        free = ~caster.blocked(src[s0 + ss], tiles.center[tt], cfg.eps_m)
        out_s.append(ss[free] + s0), out_t.append(tt[free]), out_side.append(np.sign(sd[ss[free], tt[free]]))
    cat = (lambda a, dt: np.concatenate(a).astype(dt) if a else np.zeros(0, dt))
    return cat(out_s, np.int64), cat(out_t, np.int64), cat(out_side, np.float64)


def _mirror(x: np.ndarray, fc: Facets, f: np.ndarray) -> np.ndarray:
    return x - 2.0 * (np.einsum("ij,ij->i", x, fc.normal[f]) - fc.offset[f])[:, None] * fc.normal[f]


def _bs_legs(tracer, b: int, p: np.ndarray, tiles: Tiles, fc: Facets, caster, eta_obj, red_obj, n_max: int,
             lmax: float) -> list[_Leg]:
    """Legs BS -> tile with 0 .. n_max bounces."""
    cfg = tracer.cfg
    _, tt, side = _direct_pairs(p[None, :], tiles, fc, caster, cfg, lmax)
    d = tiles.center[tt] - p
    k0, length = unit_vectors(d)
    legs = [_Leg(np.full(len(tt), b), tt, side, 0, np.zeros((len(tt), 0, 3)), np.zeros((len(tt), 0), np.int64),
                 length, polarisation_vectors(k0, cfg.polarization).astype(np.complex128), k0, d)]
    if n_max >= 1:
        for n, ch in enumerate(_source_chains(tracer, p, fc, caster, n_max), start=1):
            rec = tracer._evaluate(b, p, tiles.center, fc, caster, ch)
            legs.append(_chain_leg(rec, n, p[None, :].repeat(len(rec.ue), 0), tiles, fc, eta_obj, red_obj,
                                   cfg.polarization, to_tile=True))
    return legs


def _chain_leg(rec, n: int, src_pos: np.ndarray, tiles: Tiles, fc: Facets, eta_obj, red_obj, polarization: str,
               to_tile: bool) -> _Leg:
    """A leg from a tracer record of n bounces from a source to tiles (``rec.ue`` = tile index)."""
    front = fc.two_sided[tiles.facet[rec.ue]] | (np.einsum(
        "ij,ij->i", rec.points[:, n - 1] - tiles.center[rec.ue], fc.normal[tiles.facet[rec.ue]]) > 0)
    if not front.all():  # a closed object's tile scatters on its outer side only
        k = np.flatnonzero(front)
        rec = type(rec)(*(getattr(rec, f.name)[k] for f in fields(rec)))
        src_pos = src_pos[k]
    tt = rec.ue
    r = len(tt)
    pts = rec.points[:, :n]
    fac = rec.facets[:, :n]
    tc = tiles.center[tt]
    seg = np.concatenate([src_pos[:, None], pts, tc[:, None]], axis=1)  # source .. tile
    length = np.linalg.norm(np.diff(seg, axis=1), axis=2).sum(axis=1)
    side = np.sign(np.einsum("ij,ij->i", pts[:, -1] - tc, fc.normal[tiles.facet[tt]]))
    red = np.prod(red_obj[fc.object[fac]], axis=1) if n else np.ones(r)
    order = np.full(r, n)
    if to_tile:  # the BS's field through the bounces to the tile
        k0 = unit_vectors(seg[:, 1] - seg[:, 0])[0]
        e = bounce_fields(polarisation_vectors(k0, polarization).astype(np.complex128), k0, seg, fac, order, fc,
                          eta_obj)
        return _Leg(rec.bs, tt, side, n, pts, fac, length, e * red[:, None],
                    unit_vectors(seg[:, -1] - seg[:, -2])[0], seg[:, 1] - seg[:, 0])
    rev = seg[:, ::-1]  # tile .. UE
    fac_r = fac[:, ::-1]
    k0 = unit_vectors(rev[:, 1] - rev[:, 0])[0]
    e_rx = polarisation_vectors(unit_vectors(rev[:, -1] - rev[:, -2])[0], polarization)
    w = np.stack([np.einsum("ij,ij->i", bounce_fields(np.broadcast_to(np.eye(3)[j].astype(np.complex128), (r, 3)),
                                                      k0, rev, fac_r, order, fc, eta_obj), e_rx) for j in range(3)],
                 axis=1)
    img = tc.copy()
    for m in range(n):
        img = _mirror(img, fc, fac_r[:, m])
    return _Leg(rec.bs, tt, side, n, rev[:, 1:-1], fac_r, length, w * red[:, None], k0, rev[:, -2] - rev[:, -1], img)


def _ue_legs(tracer, ue: np.ndarray, tiles: Tiles, fc: Facets, caster, eta_obj, red_obj, n_max: int,
             lmax: float) -> list[_Leg]:
    """Legs tile -> UE sample with 0 .. n_max bounces (traced from the UE samples, reversed)."""
    cfg = tracer.cfg
    uu, tt, side = _direct_pairs(ue, tiles, fc, caster, cfg, lmax)
    d = ue[uu] - tiles.center[tt]
    k0, length = unit_vectors(d)
    w = polarisation_vectors(k0, cfg.polarization).astype(np.complex128)
    legs = [_Leg(uu, tt, side, 0, np.zeros((len(tt), 0, 3)), np.zeros((len(tt), 0), np.int64), length, w, k0, -d,
                 tiles.center[tt].copy())]
    if n_max >= 1:
        recs: list[list] = [[] for _ in range(n_max)]
        it = range(len(ue))
        if cfg.progress:
            from tqdm.auto import tqdm

            it = tqdm(it, desc="diffuse legs", unit="UE", leave=False, disable=None)
        for u in it:
            for n, ch in enumerate(_source_chains(tracer, ue[u], fc, caster, n_max), start=1):
                rec = tracer._evaluate(u, ue[u], tiles.center, fc, caster, ch)
                if len(rec.ue):
                    recs[n - 1].append(_chain_leg(rec, n, ue[u][None, :].repeat(len(rec.ue), 0), tiles, fc, eta_obj,
                                                  red_obj, cfg.polarization, to_tile=False))
        for n in range(1, n_max + 1):
            if recs[n - 1]:
                parts = recs[n - 1]
                legs.append(_Leg(*(np.concatenate([getattr(q, k) for q in parts]) if k != "n" else n
                                   for k in ("src", "tile", "side", "n", "pts", "facets", "length", "vec", "k", "end",
                                             "image"))))
    return legs


def _join(l1: _Leg, l2: _Leg, chunk: int):
    """Index pairs (i into l1, j into l2) of legs meeting at the same tile on the same side, in chunks of about
    ``chunk`` pairs."""
    key1 = l1.tile * 2 + (l1.side > 0)
    key2 = l2.tile * 2 + (l2.side > 0)
    o2 = np.argsort(key2, kind="stable")
    k2 = key2[o2]
    lo = np.searchsorted(k2, key1, "left")
    cnt = np.searchsorted(k2, key1, "right") - lo
    cum = np.cumsum(cnt)
    start = 0
    while start < len(l1):
        base = cum[start - 1] if start else 0
        stop = max(start + 1, int(np.searchsorted(cum, base + chunk, "right")))
        c = cnt[start:stop]
        ii = np.repeat(np.arange(start, stop), c)
        local = np.arange(len(ii)) - np.repeat(np.cumsum(c) - c, c)
        jj = o2[np.repeat(lo[start:stop], c) + local]
        if len(ii):
            yield ii, jj
        start = stop


def _gains(l1: _Leg, l2: _Leg, ii, jj, tiles: Tiles, fc: Facets, mat: dict, lam: float):
    """Complex gains (module docstring) and lengths [m] of the joined legs (ii, jj), each (N,)."""
    t = l1.tile[ii]
    f = tiles.facet[t]
    obj = fc.object[f]
    nrm = fc.normal[f] * l1.side[ii][:, None]  # on the incident side
    k_i, k_s = l1.k[ii], l2.k[jj]
    e_i = l1.vec[ii]
    cos_i = np.clip(-np.einsum("ij,ij->i", k_i, nrm), 0.0, 1.0)
    # Gamma: Fresnel amplitude of the tile's material for the incident field
    s, sn = unit_vectors(np.cross(k_i, nrm))
    bad = sn < 1e-12
    if bad.any():
        s[bad] = polarisation_vectors(k_i[bad], "horizontal")
    p_in = np.cross(s, k_i)
    r_te, r_tm = fresnel_coefficients(cos_i, mat["eta"][obj])
    e_norm = np.sqrt(np.sum(np.abs(e_i) ** 2, axis=1))
    gamma = np.sqrt(np.abs(r_te * np.einsum("ij,ij->i", e_i, s)) ** 2
                    + np.abs(r_tm * np.einsum("ij,ij->i", e_i, p_in)) ** 2) / np.where(e_norm > 0, e_norm, 1.0)
    fs = np.zeros(len(ii))
    for m in np.unique(obj):
        sel = obj == m
        fs[sel] = scattering_pattern(k_i[sel], k_s[sel], nrm[sel], *mat["pattern"][m])
    v_i, h_i = polarisation_vectors(k_i, "vertical"), polarisation_vectors(k_i, "horizontal")
    v_s, h_s = polarisation_vectors(k_s, "vertical"), polarisation_vectors(k_s, "horizontal")
    e_s = (np.einsum("ij,ij->i", e_i, v_i)[:, None] * v_s + np.einsum("ij,ij->i", e_i, h_i)[:, None] * h_s)
    pol = np.einsum("ij,ij->i", l2.vec[jj], e_s)
    l1_len, l2_len = l1.length[ii], l2.length[jj]
    length = l1_len + l2_len
    gain = (lam / (4.0 * np.pi) * mat["s"][obj] * gamma * np.sqrt(fs * cos_i * tiles.area[t]) / (l1_len * l2_len)
            * pol * np.exp(-2j * np.pi * length / lam))
    return gain, length


def _records(l1: _Leg, l2: _Leg, ii, jj, gain, length, tiles: Tiles, fc: Facets, meta: dict, width: int) -> Paths:
    """Paths of the joined legs (ii, jj) with their gains and lengths: angles and interaction records."""
    a, b = l1.n, l2.n
    t = l1.tile[ii]
    f = tiles.facet[t]
    n = len(ii)
    pts = np.full((n, width, 3), np.nan)
    facets = np.full((n, width), -1, np.int64)
    kinds = np.full((n, width), -1, np.int64)
    pts[:, :a], facets[:, :a], kinds[:, :a] = l1.pts[ii], l1.facets[ii], KIND_SPECULAR
    pts[:, a], facets[:, a], kinds[:, a] = tiles.center[t], f, KIND_DIFFUSE
    pts[:, a + 1:a + 1 + b], facets[:, a + 1:a + 1 + b] = l2.pts[jj], l2.facets[jj]
    kinds[:, a + 1:a + 1 + b] = KIND_SPECULAR
    objects = np.where(facets >= 0, fc.object[np.maximum(facets, 0)], -1)
    bsi, uei = l1.src[ii], l2.src[jj]
    return Paths(bs=bsi, ue=uei, order=np.full(n, a + b + 1, np.int64), delay_s=length / SPEED_OF_LIGHT,
                 length_m=length, points=pts, facets=facets, objects=objects, scatterer=np.full(n, -1, np.int64),
                 aod=directions_to_angles(l1.end[ii], meta["bs_rotations"][bsi]),
                 aoa=directions_to_angles(l2.end[jj], meta["ue_rotations"][uei]), image=l2.image[jj], gain=gain,
                 kinds=kinds, **meta)


def trace_diffuse(tracer, scene, fc: Facets, caster: RayCaster, eta_obj: np.ndarray, meta: dict) -> Paths:
    """Every path with one diffuse interaction (module docstring), as :class:`Paths` (not sorted).

    Parameters
    ----------
    tracer : Tracer
        The calling tracer (its configuration, chain growth and chain evaluation).
    scene : radiomap.Scene
    fc : Facets
        The scene's facets.
    caster : RayCaster
        Blockage tests on the scene.
    eta_obj : (n_objects,) complex
        Complex relative permittivity of each object's material.
    meta : dict
        The device metadata of :class:`Paths`.

    Returns
    -------
    Paths
        Filtered by ``max_length_m`` and ``min_gain_db``, and to the ``max_paths_per_link`` strongest
        per link of these paths when that is set.
    """
    cfg = tracer.cfg
    width = max(2, cfg.max_order)
    mats = object_materials(scene)
    s_obj = np.array([m.scattering_coefficient for m in mats], dtype=np.float64).reshape(-1)
    empty = Paths(points=np.zeros((0, width, 3)), facets=np.zeros((0, width), np.int64),
                  objects=np.zeros((0, width), np.int64), kinds=np.zeros((0, width), np.int64), **meta)
    if not cfg.diffuse or cfg.max_order < 1 or not np.any(s_obj > 0) or len(fc) == 0:
        return empty
    tiles = facet_tiles(fc, cfg.diffuse_tile_m, np.flatnonzero(s_obj[fc.object] > 0))
    mat = {"s": s_obj, "eta": eta_obj,
           "pattern": [(m.scattering_pattern, m.scattering_alpha_r, m.scattering_alpha_i, m.scattering_lambda)
                       for m in mats]}
    red_obj = np.sqrt(1.0 - s_obj * s_obj)
    lam = SPEED_OF_LIGHT / scene.frequency_hz
    lmax = float(cfg.max_length_m) * (1.0 + 1e-9) + 1e-9
    n_max = cfg.max_order - 1  # bounces of one leg
    n_ue = len(scene.ue_positions)
    out: list[Paths] = []
    with _dense(tracer, lmax):
        ue_legs = _ue_legs(tracer, scene.ue_positions, tiles, fc, caster, eta_obj, red_obj, n_max, lmax)
        n_pairs = 0
        for b, p in enumerate(scene.bs_positions):
            for l1 in _bs_legs(tracer, b, p, tiles, fc, caster, eta_obj, red_obj, n_max, lmax):
                for l2 in ue_legs:
                    if l1.n + l2.n + 1 > cfg.max_order or not len(l1) or not len(l2):
                        continue
                    for ii, jj in _join(l1, l2, max(1000, cfg.chunk // 4)):
                        n_pairs += len(ii)
                        gain, length = _gains(l1, l2, ii, jj, tiles, fc, mat, lam)
                        keep = length <= cfg.max_length_m
                        if cfg.min_gain_db is not None:
                            with np.errstate(divide="ignore"):
                                keep &= 20.0 * np.log10(np.abs(gain)) >= cfg.min_gain_db
                        if cfg.max_paths_per_link:  # the chunk's strongest per link (the final cap picks among them)
                            keep &= strongest_mask(l1.src[ii] * n_ue + l2.src[jj], np.abs(gain), cfg.max_paths_per_link)
                        k = np.flatnonzero(keep)
                        out.append(_records(l1, l2, ii[k], jj[k], gain[k], length[k], tiles, fc, meta, width))
                if cfg.max_paths_per_link and len(out) > 1:  # bounded memory: the strongest so far
                    out = [Paths.concatenate(out).strongest(cfg.max_paths_per_link)]
    tracer.stats.update(diffuse_tiles=len(tiles), diffuse_pairs=n_pairs)
    res = Paths.concatenate([empty] + out)
    log.info("diffuse scattering: %d tiles, %d paths", len(tiles), len(res))
    return res
