"""Dense diffuse multipath for mapping tests: radio point clouds from the tracer's diffuse paths, and a reference.

:func:`tracer_cloud` (what ``main`` measures): radiomap's tracer with diffuse scattering
(:mod:`radiomap.tracing.diffuse`: S on brick and concrete, Lambertian, tiles, single diffuse bounces
and diffuse-specular combinations up to the trace order, the strongest ``max_paths`` per link), on
the pilot-based reproduction's served links, with the ground kept or not; measurement noise as in
the pilot-based pipeline's ``true-noisy`` mode; IPs by :func:`radiomap.mapping.incidence_points`.

:func:`synth_cloud` is the independent generator written before the tracer had diffuse scattering,
kept as a reference (``tests/test_diffuse_reference.py`` checks that its single diffuse bounces are
the tracer's, ``tests/test_mapping_multipath.py`` maps its clouds), on any scene made of planar
rectangular facets (t_junction):

* **specular** paths: radiomap's own tracer (LoS, 1 and 2 bounces), the ground kept or not;
* **single diffuse bounces** BS -> tile -> UE: every scene facet is tiled (``tile_m``), a tile counts
  when both devices are on its front side and both segments are free (Open3D ray casting); power
  after the Lambertian model ``(lambda / 4 pi)^2 S^2 A cos(theta_i) cos(theta_s) / (pi d1^2 d2^2)``;
* **diffuse-specular ghosts** (two interactions): BS -> tile -> specular facet -> UE and
  BS -> specular facet -> tile -> UE by the image of the UE (or the BS) in each facet plane, the
  specular point inside its facet (in-plane bounding box: exact for rectangular facets) and every
  segment free; power of the diffuse leg times ``reflection_amplitude^2`` over the unfolded length;
* per link, the ``max_paths`` strongest of all of these (Wireless InSite keeps 50; None keeps all);
* measurement noise as in the pilot-based pipeline's ``true-noisy`` mode (delay, BS azimuth and
  elevation) and a UE position error (its LoS fix); IPs by :func:`radiomap.mapping.incidence_points`.

Each IP carries ``order`` (number of interactions; LoS paths give no IP), ``kind`` (first
interaction: 0 specular, 1 diffuse, 2 point scatterer), ``n_interactions``, ``power_db``, ``bs``,
``ue``, ``bs_position`` and ``ue_position``.

``python tools/synth_multipath.py`` prints the mapping's figures (planar elements and the paper's
hulls) on the tracer's diffuse multipath of t_junction for the cases of issue 11, as a table
(``--no-cap``: also every diffuse path, no ground; ``--reference``: the reference generator's cloud),
then for each planar case the single-bounce IPs it discards, by mapping step.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from radiomap.constants import SPEED_OF_LIGHT  # noqa: E402
from radiomap.geometry.facets import scene_facets  # noqa: E402
from radiomap.geometry.frames import directions_to_angles, angles_to_directions  # noqa: E402
from radiomap.geometry.raycast import RayCaster  # noqa: E402
from radiomap.mapping import RadioCloud, incidence_points  # noqa: E402

__all__ = ["facet_tiles", "synth_cloud", "tracer_cloud", "evaluate", "main"]


def facet_tiles(facets, tile_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Tile centres (M, 3), their facet (M,), unit normals (M, 3) and areas (M,) on a grid in each facet's
    in-plane bounding box (rectangular facets)."""
    cs, fs, ns, areas = [], [], [], []
    for k in range(len(facets.normal)):
        u0, u1, v0, v1 = facets.bbox[k]
        nu, nv = max(1, int(np.ceil((u1 - u0) / tile_m))), max(1, int(np.ceil((v1 - v0) / tile_m)))
        du, dv = (u1 - u0) / nu, (v1 - v0) / nv
        uu, vv = np.meshgrid(u0 + du * (np.arange(nu) + 0.5), v0 + dv * (np.arange(nv) + 0.5), indexing="ij")
        n = facets.normal[k]
        c = (uu.ravel()[:, None] * facets.basis_u[k] + vv.ravel()[:, None] * facets.basis_v[k]
             + facets.offset[k] * n)
        cs.append(c)
        fs.append(np.full(len(c), k))
        ns.append(np.tile(n, (len(c), 1)))
        areas.append(np.full(len(c), du * dv))
    return np.concatenate(cs), np.concatenate(fs), np.concatenate(ns), np.concatenate(areas)


def _front(n: np.ndarray, p: np.ndarray, x: np.ndarray, two_sided: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Signed side of x w.r.t. the plane through p with normal n; normals flipped for two-sided facets so that
    x is in front when possible. Returns (n_eff, side > 0)."""
    s = np.einsum("ij,ij->i", x - p, n)
    flip = two_sided & (s < 0)
    n2 = np.where(flip[:, None], -n, n)
    return n2, np.where(flip, -s, s) > 0


def _specular_point(a: np.ndarray, b: np.ndarray, facets, k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Specular point on facet k between a and b (image of b), and whether it lies inside the facet with a and b
    on the same side."""
    n, d = facets.normal[k], facets.offset[k]
    sa = np.einsum("ij,ij->i", a, n) - d
    sb = np.einsum("ij,ij->i", b, n) - d
    img = b - 2.0 * sb[:, None] * n
    t = sa / np.where(np.abs(sa - (-sb)) > 1e-12, sa + sb, np.nan)
    q = a + t[:, None] * (img - a)
    qu = np.einsum("ij,ij->i", q, facets.basis_u[k])
    qv = np.einsum("ij,ij->i", q, facets.basis_v[k])
    bb = facets.bbox[k]
    inside = (qu >= bb[:, 0]) & (qu <= bb[:, 1]) & (qv >= bb[:, 2]) & (qv <= bb[:, 3])
    ok = inside & (sa * sb > 0) & np.isfinite(t) & (t > 0) & (t < 1)
    if not facets.two_sided.all():
        ok &= (sa > 0) | facets.two_sided[k]
    return q, ok


def synth_cloud(scene, links: np.ndarray, tile_m: float = 2.0, scattering: float = 0.3,
                reflection_amplitude: float = 0.5, max_paths: int | None = 50, ghosts_per_link: int = 400,
                sigma_delay_s: float = 0.1e-9, sigma_angle_rad: float = float(np.deg2rad(0.2)),
                sigma_ue_m: float = 0.1, specular_paths=None, seed: int = 0) -> RadioCloud:
    """A diffuse-like IP cloud on ``scene`` for the (L, 2) (bs, ue) ``links`` (see the module docstring).

    Parameters
    ----------
    scene : radiomap.Scene
        Planar, rectangular facets (t_junction); its ground is used when present.
    links : (L, 2) int
        Served links (BS index, UE sample index).
    tile_m : float
        Tile size [m].
    scattering : float
        Scattering coefficient S (the specular paths are scaled by sqrt(1 - S^2)).
    max_paths : int or None
        Strongest paths kept per link (None: all).
    ghosts_per_link : int
        Tiles per link (drawn among those the BS sees) tried for diffuse-specular ghosts.
    specular_paths : radiomap.Paths, optional
        Traced specular paths of the same scene (default: traced here, order <= 2).
    seed : int

    Returns
    -------
    RadioCloud
    """
    from radiomap.tracing import trace

    rng = np.random.default_rng(seed)
    lam = SPEED_OF_LIGHT / scene.frequency_hz
    fac = scene_facets(scene)
    caster = RayCaster.from_scene(scene)
    tiles, tf, tn, ta = facet_tiles(fac, tile_m)
    bsp, uep = scene.bs_positions, scene.ue_positions
    rows = []  # (link, direction (3,), length, power, order, kind)
    # specular paths of the tracer
    sp = specular_paths if specular_paths is not None else trace(scene, max_order=2)
    link_id = -np.ones((len(bsp), len(uep)), dtype=np.int64)
    link_id[links[:, 0], links[:, 1]] = np.arange(len(links))
    lid = link_id[sp.bs, sp.ue]
    m = (lid >= 0) & (sp.order != 0)
    first = sp.points[m, 0]
    rows.append(dict(link=lid[m], dir=first - bsp[sp.bs[m]], length=sp.delay_s[m] * SPEED_OF_LIGHT,
                     power=np.abs(sp.gain[m]) ** 2 * (1 - scattering ** 2) ** np.abs(sp.order[m]),
                     order=np.abs(sp.order[m]), kind=np.where(sp.order[m] < 0, 2, 0)))
    for li, (b, u) in enumerate(links):
        B, U = bsp[b], uep[u]
        n_b, front_b = _front(tn, tiles, np.tile(B, (len(tiles), 1)), fac.two_sided[tf])
        ok_b = front_b & (np.einsum("ij,j->i", n_b, U) - np.einsum("ij,ij->i", n_b, tiles) > 0)
        idx = np.flatnonzero(front_b)
        vis_b = np.zeros(len(tiles), dtype=bool)
        vis_b[idx] = ~caster.blocked(np.tile(B, (len(idx), 1)), tiles[idx])
        # single diffuse bounce
        cand = np.flatnonzero(ok_b & vis_b)
        cand = cand[~caster.blocked(tiles[cand], np.tile(U, (len(cand), 1)))]
        d1 = np.linalg.norm(tiles[cand] - B, axis=1)
        d2 = np.linalg.norm(tiles[cand] - U, axis=1)
        ci = np.abs(np.einsum("ij,ij->i", n_b[cand], B - tiles[cand])) / d1
        cs = np.abs(np.einsum("ij,ij->i", n_b[cand], U - tiles[cand])) / d2
        pw = (lam / (4 * np.pi)) ** 2 * scattering ** 2 * ta[cand] * ci * cs / (np.pi * d1 ** 2 * d2 ** 2)
        rows.append(dict(link=np.full(len(cand), li), dir=tiles[cand] - B, length=d1 + d2, power=pw,
                         order=np.ones(len(cand), dtype=np.int64), kind=np.ones(len(cand), dtype=np.int64)))
        # diffuse-specular ghosts: tiles the BS sees, each facet as the specular leg, both orders
        seen = np.flatnonzero(vis_b)
        if len(seen) == 0:
            continue
        pick = rng.choice(seen, size=min(ghosts_per_link, len(seen)), replace=False)
        nf = len(fac.normal)
        tp = np.repeat(pick, nf)
        kf = np.tile(np.arange(nf), len(pick))
        keep = tf[tp] != kf
        tp, kf = tp[keep], kf[keep]
        P = tiles[tp]
        for mode in ("diffuse_first", "specular_first"):
            if mode == "diffuse_first":  # B -> P (diffuse) -> Q (specular on kf) -> U
                q, ok = _specular_point(P, np.tile(U, (len(P), 1)), fac, kf)
                segs = [(P, q), (q, np.tile(U, (len(P), 1)))]
                a_dir = P - B
                dd1 = np.linalg.norm(P - B, axis=1)
                dd2 = np.linalg.norm(q - P, axis=1) + np.linalg.norm(U - q, axis=1)
                cos_i = np.abs(np.einsum("ij,ij->i", n_b[tp], B - P)) / dd1
                cos_s = np.abs(np.einsum("ij,ij->i", n_b[tp], q - P)) / np.maximum(np.linalg.norm(q - P, axis=1), 1e-9)
            else:  # B -> Q (specular on kf) -> P (diffuse) -> U
                q, ok = _specular_point(np.tile(B, (len(P), 1)), P, fac, kf)
                segs = [(np.tile(B, (len(P), 1)), q), (q, P), (P, np.tile(U, (len(P), 1)))]
                a_dir = q - B
                dd1 = np.linalg.norm(q - B, axis=1) + np.linalg.norm(P - q, axis=1)
                dd2 = np.linalg.norm(U - P, axis=1)
                nrm = fac.normal[tf[tp]]
                cos_i = np.abs(np.einsum("ij,ij->i", nrm, q - P)) / np.maximum(np.linalg.norm(q - P, axis=1), 1e-9)
                cos_s = np.abs(np.einsum("ij,ij->i", nrm, U - P)) / dd2
            ok = ok & np.all(np.isfinite(q), axis=1)
            for a, c in segs:
                w = np.flatnonzero(ok)
                if len(w):
                    ok[w] = ~caster.blocked(a[w], c[w])
            w = np.flatnonzero(ok)
            pw = ((lam / (4 * np.pi)) ** 2 * scattering ** 2 * reflection_amplitude ** 2 * ta[tp[w]] * cos_i[w]
                  * cos_s[w] / (np.pi * dd1[w] ** 2 * dd2[w] ** 2))
            rows.append(dict(link=np.full(len(w), li), dir=a_dir[w], length=dd1[w] + dd2[w], power=pw,
                             order=np.full(len(w), 2), kind=np.full(len(w), 0 if mode == "specular_first" else 1)))
    cat = {k: np.concatenate([r[k] for r in rows]) for k in rows[0]}
    cat = {k: v[cat["power"] > 0] for k, v in cat.items()}
    if max_paths is not None:  # strongest per link
        o = np.lexsort((-cat["power"], cat["link"]))
        rank = np.empty(len(o), dtype=np.int64)
        first = np.r_[0, np.flatnonzero(np.diff(cat["link"][o])) + 1]
        rank[o] = np.arange(len(o)) - np.repeat(first, np.diff(np.r_[first, len(o)]))
        sel = rank < int(max_paths)
        cat = {k: v[sel] for k, v in cat.items()}
    return _noisy_cloud(bsp, uep, links[cat["link"], 0], links[cat["link"], 1], cat["dir"], cat["length"],
                        10 * np.log10(cat["power"]), cat["order"], cat["kind"], rng, sigma_delay_s, sigma_angle_rad,
                        sigma_ue_m)


def _noisy_cloud(bsp, uep, b, u, dirs, length, power_db, order, kind, rng, sigma_delay_s, sigma_angle_rad,
                 sigma_ue_m) -> RadioCloud:
    """IPs of paths (BS b, UE u, departure direction, length) with true-noisy measurement noise and a UE fix error."""
    n = len(b)
    az_el = directions_to_angles(dirs)
    az = az_el[:, 0] + rng.normal(0, sigma_angle_rad, n)
    el = np.clip(az_el[:, 1] + rng.normal(0, sigma_angle_rad, n), -np.pi / 2, np.pi / 2)
    delay = length / SPEED_OF_LIGHT + rng.normal(0, sigma_delay_s, n)
    ue_fix = uep + np.column_stack([rng.normal(0, sigma_ue_m, (len(uep), 2)), np.zeros(len(uep))])
    ips = incidence_points(bsp[b], ue_fix[u], angles_to_directions(az, el), delay_s=delay)
    v = ips.valid
    return RadioCloud(ips.points[v], bs=b[v], ue=u[v], delay_s=delay[v], power_db=power_db[v],
                      bs_position=bsp[b[v]], ue_position=ue_fix[u[v]], order=order[v], kind=kind[v],
                      n_interactions=order[v])


def tracer_cloud(scene, links: np.ndarray, tile_m: float = 2.0, scattering: float = 0.3, max_order: int = 3,
                 max_paths: int | None = 50, ground: bool = True, sigma_delay_s: float = 0.1e-9,
                 sigma_angle_rad: float = float(np.deg2rad(0.2)), sigma_ue_m: float = 0.1,
                 seed: int = 0) -> tuple[RadioCloud, dict]:
    """The IP cloud of the tracer's specular + diffuse paths of ``links`` (see the module docstring).

    Parameters
    ----------
    scene : radiomap.Scene
        Its brick and concrete materials get scattering coefficient ``scattering`` (Lambertian).
    links : (L, 2) int
        Served links (BS index, UE sample index).
    tile_m : float
        Tile edge [m].
    max_order : int
        Trace order (interactions per path).
    max_paths : int or None
        Strongest paths kept per link (None: all).
    ground : bool
        Keep the scene's ``ground`` object.
    seed : int

    Returns
    -------
    cloud : RadioCloud
    info : dict
        ``paths_per_link`` (mean over the links), ``trace_seconds``, ``n_paths``.
    """
    import dataclasses

    from radiomap.tracing import trace

    sc = scene.copy()
    if not ground:
        sc.objects = [o for o in sc.objects if o.name != "ground"]
    for m in ("brick", "concrete"):
        sc.add_material(dataclasses.replace(sc.material(m), name=m, scattering_coefficient=scattering))
    t0 = time.perf_counter()
    p = trace(sc, max_order=max_order, diffuse_tile_m=tile_m, max_paths_per_link=max_paths or 0, progress=False)
    dt = time.perf_counter() - t0
    served = np.zeros((p.n_bs, p.n_ue), dtype=bool)
    served[links[:, 0], links[:, 1]] = True
    p = p.select(served[p.bs, p.ue])
    info = {"paths_per_link": len(p) / max(len(links), 1), "trace_seconds": dt, "n_paths": len(p)}
    p = p.select(p.order != 0)  # LoS paths give no IP
    with np.errstate(divide="ignore"):
        power_db = p.power_db
    cloud = _noisy_cloud(p.bs_positions, p.ue_positions, p.bs, p.ue, p.points[:, 0] - p.bs_positions[p.bs],
                         p.length_m, power_db, np.abs(p.order), p.kinds[:, 0], np.random.default_rng(seed),
                         sigma_delay_s, sigma_angle_rad, sigma_ue_m)
    return cloud, info


def evaluate(scene, cloud: RadioCloud, method: str = "planar") -> dict:
    """The mapping's figures on a synthetic cloud (kept precision / recall vs single-bounce points, facade
    and ground checks, spanning elements)."""
    from radiomap.mapping import MapConfig, Mapper
    from radiomap.metrics.elements import element_kind_checks, horizontal_mesh, surface_point_scores
    from radiomap.metrics.maps import distances_to_mesh, facade_mesh

    res = Mapper(MapConfig(method=method))(cloud)
    order = cloud.attr("n_interactions")[:, 0]
    sp = surface_point_scores(res.kept, order, cloud.attr("kind")[:, 0])
    fac = facade_mesh(scene)
    hor = horizontal_mesh(scene)
    out = {"n_ips": len(cloud), "n_kept": int(res.kept.sum()), "precision": sp["precision"], "recall": sp["recall"],
           "per_kind": sp["per_kind"]}
    d = distances_to_mesh(cloud.points[res.kept], *fac)
    out["kept_within_2m_facade"] = float(np.mean(d <= 2.0)) if len(d) else float("nan")
    if method == "planar":
        chk = element_kind_checks(cloud.points, res.element_kinds, order, fac, hor, res.elements)
        out.update(facade_element_within_2m=chk["facade_within_fraction"],
                   ground_in_ground=chk["ground_in_ground_fraction"], n_ground_true=chk["ground_ips_true"],
                   spanning=chk["n_elements_spanning"], n_elements=res.n_elements)
        from radiomap.mapping.mapper import DISCARD_REASONS

        c = np.bincount(res.discard_reason[order == 1], minlength=len(DISCARD_REASONS))
        out["true_discarded_by_step"] = {n: int(v) for n, v in zip(DISCARD_REASONS[1:], c[1:]) if v}
    return out


def _served_links(scene, coverage_m: float = 70.0) -> np.ndarray:
    bsp, uep = scene.bs_positions, scene.ue_positions
    bi, ui = np.meshgrid(np.arange(len(bsp)), np.arange(len(uep)), indexing="ij")
    links = np.column_stack([bi.ravel(), ui.ravel()])
    return links[np.linalg.norm(bsp[links[:, 0]] - uep[links[:, 1]], axis=1) <= coverage_m]


def main(argv=None) -> int:
    from radiomap.scene import Scene

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", default="scenes/t_junction")
    ap.add_argument("--tile", type=float, default=2.0, help="tile size [m]")
    ap.add_argument("--order", type=int, default=3, help="trace order (interactions per path)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-cap", action="store_true", help="also every diffuse path, no ground (tiles 2x larger)")
    ap.add_argument("--reference", action="store_true", help="also the reference generator's cloud (synth_cloud)")
    a = ap.parse_args(argv)
    scene = Scene.load(a.scene)
    links = _served_links(scene)
    cases = [(f"tracer: specular + diffuse S=0.3 (Lambertian), order <= {a.order}, strongest 50 per link, with the "
              f"ground", dict(tile_m=a.tile, max_order=a.order, max_paths=50, ground=True))]
    if a.no_cap:
        cases.append((f"tracer: the same, every path ({2 * a.tile:g} m tiles), no ground",
                      dict(tile_m=2 * a.tile, max_order=a.order, max_paths=None, ground=False)))
    if a.reference:
        cases.append(("reference generator (synth_cloud): S=0.3, 2 interactions, strongest 50, with the ground", None))
    print("| multipath (t_junction, served links %d) | paths per link | method | IPs | kept | precision / recall vs "
          "single bounce | diffuse single bounces: recall | kept within 2 m of a facade | facade-element IPs within "
          "2 m | ground IPs in ground elements | elements spanning | seconds |" % len(links))
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    lost = []
    for name, kw in cases:
        t0 = time.perf_counter()
        if kw is None:
            cloud, per = synth_cloud(scene, links, tile_m=a.tile, max_paths=50, seed=a.seed), "<= 50"
        else:
            cloud, info = tracer_cloud(scene, links, seed=a.seed, **kw)
            per = f"{info['paths_per_link']:.0f}"
        t_gen = time.perf_counter() - t0
        for method in ("planar", "hulls"):
            t0 = time.perf_counter()
            r = evaluate(scene, cloud, method)
            dt = time.perf_counter() - t0
            dif = r["per_kind"].get("diffuse", {}).get("recall", float("nan"))
            print(f"| {name} | {per} | {method} | {r['n_ips']} | {r['n_kept']} | {r['precision']:.3f} / "
                  f"{r['recall']:.3f} | {dif:.3f} | {100 * r['kept_within_2m_facade']:.1f} % | "
                  f"{100 * r.get('facade_element_within_2m', float('nan')):.1f} % | "
                  f"{100 * r.get('ground_in_ground', float('nan')):.1f} % | {r.get('spanning', 'n/a')} | "
                  f"{dt:.1f} (generation {t_gen:.1f}) |")
            if "true_discarded_by_step" in r:
                lost.append(f"{name}, {method}: " + (", ".join(f"{k.replace('_', ' ')} {v}" for k, v in
                                                           r["true_discarded_by_step"].items()) or "none"))
    print("\nSingle-bounce IPs the planar map discards, by step (radiomap.mapping.mapper.DISCARD_REASONS):")
    for line in lost:
        print(f"- {line}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
