#!/usr/bin/env python
"""radiomap's diffuse scattering against Sionna RT 2.2 on a tiled plate: the total diffuse power at each receiver.

Scene: a 20 m x 20 m plate at z = 0 (permittivity 5.24, conductivity 0.0462 f_GHz^0.7822 S/m, S = 0.5,
Lambertian), one BS at (-15, 3, 8) m, three UEs, 28 GHz, vertical polarisation at both ends, single
interactions only (order 1, no LoS). radiomap sums |gain|^2 over its diffuse paths (one per tile,
``--tiles`` edges); Sionna RT's ``PathSolver`` (``diffuse_reflection=True``, ``samples_per_src``
rays) sums |a|^2 over its diffuse paths; the specular reflection (scaled by sqrt(1 - S^2) in both) is
compared too. A second table adds a smooth concrete wall at y = 12 m (order 2) and compares the
paths with one diffuse and one specular interaction, split by their order: specular then diffuse
(BS -> wall -> plate -> UE) and diffuse then specular (BS -> plate -> wall -> UE). The scene goes to
Sionna RT through ``Scene.to_mitsuba``. Needs ``sionna-rt`` and
``DRJIT_LIBLLVM_PATH`` pointing at ``libLLVM-19.so`` (set to Debian's path when unset).

    python tools/diffuse_vs_sionna.py [--tiles 1 0.5] [--samples 1000000]

``tests/test_diffuse_reference.py`` checks radiomap against the figures this printed (recorded).
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import radiomap as rm  # noqa: E402
from radiomap.scene.materials import Material  # noqa: E402

BS = (-15.0, 3.0, 8.0)
UES = np.array([[12.0, -4.0, 5.0], [3.0, 9.0, 12.0], [-2.0, -14.0, 3.0]])


def plate_scene(s: float = 0.5, wall: bool = False) -> rm.Scene:
    """The compared scene (module docstring)."""
    sc = rm.Scene(name="plate", frequency_hz=28e9)
    sc.add_material(Material("rough", 5.24, 0.0, 0.0462, 0.7822, scattering_coefficient=s))
    v = np.array([[-10, -10, 0], [10, -10, 0], [10, 10, 0], [-10, 10, 0]], float)
    sc.add_mesh("plate", (v, np.array([[0, 1, 2], [0, 2, 3]])), "rough")
    if wall:
        w = np.array([[-30, 12, 0], [30, 12, 0], [30, 12, 30], [-30, 12, 30]], float)
        sc.add_mesh("wall", (w, np.array([[0, 1, 2], [0, 2, 3]])), "concrete")
    sc.add_base_station(BS)
    sc.add_trajectory(UES)
    return sc


def radiomap_powers(sc: rm.Scene, tile_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(3,) diffuse and (3,) specular power sums per UE."""
    p = rm.tracing.trace(sc, max_order=1, include_los=False, diffuse_tile_m=tile_m, progress=False)
    dif = np.any(p.kinds == 1, axis=1)
    pw = np.abs(p.gain) ** 2
    return (np.array([pw[dif & (p.ue == u)].sum() for u in range(len(UES))]),
            np.array([pw[~dif & (p.ue == u)].sum() for u in range(len(UES))]))


def radiomap_mixed(sc: rm.Scene, tile_m: float) -> dict:
    """Order 2: power sums per UE of the paths specular -> diffuse and diffuse -> specular."""
    p = rm.tracing.trace(sc, max_order=2, include_los=False, diffuse_tile_m=tile_m, progress=False)
    pw = np.abs(p.gain) ** 2
    out = {}
    for name, (k0, k1) in (("specular -> diffuse", (0, 1)), ("diffuse -> specular", (1, 0))):
        m = (p.order == 2) & (p.kinds[:, 0] == k0) & (p.kinds[:, 1] == k1)
        out[name] = np.array([pw[m & (p.ue == u)].sum() for u in range(len(UES))])
    return out


def _sionna_scene(sc: rm.Scene):
    os.environ.setdefault("DRJIT_LIBLLVM_PATH", "/usr/lib/x86_64-linux-gnu/libLLVM-19.so")
    import sionna.rt as srt

    with tempfile.TemporaryDirectory() as tmp:
        sc.to_mitsuba(Path(tmp) / "plate")
        xml = next((Path(tmp) / "plate").glob("*.xml"))
        scene = srt.load_scene(str(xml), merge_shapes=False)
    scene.frequency = sc.frequency_hz
    scene.tx_array = srt.PlanarArray(num_rows=1, num_cols=1, pattern="iso", polarization="V")
    scene.rx_array = srt.PlanarArray(num_rows=1, num_cols=1, pattern="iso", polarization="V")
    scene.add(srt.Transmitter("tx", position=list(BS)))
    for i, q in enumerate(UES):
        scene.add(srt.Receiver(f"rx{i}", position=q.tolist()))
    return srt, scene


def sionna_mixed(sc: rm.Scene, samples: int, seed: int = 0) -> dict:
    """Sionna RT's order-2 paths with one specular and one diffuse interaction, split like :func:`radiomap_mixed`."""
    srt, scene = _sionna_scene(sc)
    paths = srt.PathSolver()(scene, max_depth=2, samples_per_src=samples, los=False, specular_reflection=True,
                             diffuse_reflection=True, refraction=False, synthetic_array=True, seed=seed)
    a_re, a_im = paths.a
    a = (np.asarray(a_re.numpy()) + 1j * np.asarray(a_im.numpy()))[:, 0, 0, 0, :]
    it = np.asarray(paths.interactions.numpy())[:, :, 0, :]  # (depth, rx, path)
    spec, dif = int(srt.InteractionType.SPECULAR), int(srt.InteractionType.DIFFUSE)
    out = {}
    for name, (k0, k1) in (("specular -> diffuse", (spec, dif)), ("diffuse -> specular", (dif, spec))):
        m = (it[0] == k0) & (it[1] == k1)
        out[name] = np.array([np.sum(np.abs(a[u][m[u]]) ** 2) for u in range(len(UES))])
    return out


def sionna_powers(sc: rm.Scene, samples: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Sionna RT's total diffuse and specular power per UE (order 1)."""
    srt, scene = _sionna_scene(sc)
    out = []
    for spec, diff in ((False, True), (True, False)):
        paths = srt.PathSolver()(scene, max_depth=1, samples_per_src=samples, los=False, specular_reflection=spec,
                                 diffuse_reflection=diff, refraction=False, synthetic_array=True, seed=seed)
        a_re, a_im = paths.a
        a = np.asarray(a_re.numpy()) + 1j * np.asarray(a_im.numpy())
        out.append(np.array([np.sum(np.abs(a[u]) ** 2) for u in range(len(UES))]))
    return out[0], out[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tiles", type=float, nargs="+", default=[1.0, 0.5], help="radiomap tile edges [m]")
    ap.add_argument("--samples", type=int, default=10 ** 6, help="Sionna RT rays per source")
    a = ap.parse_args(argv)
    sc = plate_scene()
    s_dif, s_spec = sionna_powers(sc, a.samples)
    print("| UE | Sionna RT 2.2 diffuse | " + " | ".join(f"radiomap {t:g} m tiles (ratio)" for t in a.tiles)
          + " | specular: Sionna RT | radiomap (ratio) |")
    print("| --- " * (4 + len(a.tiles)) + "|")
    rows = [radiomap_powers(sc, t) for t in a.tiles]
    for u in range(len(UES)):
        cells = [f"{r[0][u]:.5g} ({r[0][u] / s_dif[u]:.4f})" for r in rows]
        print(f"| {u} | {s_dif[u]:.5g} | " + " | ".join(cells)
              + f" | {s_spec[u]:.5g} | {rows[0][1][u]:.5g} ({rows[0][1][u] / s_spec[u]:.5f}) |")
    sw = plate_scene(wall=True)
    mine, theirs = radiomap_mixed(sw, a.tiles[-1]), sionna_mixed(sw, a.samples)
    print()
    print(f"| order 2, plate + wall | UE | Sionna RT 2.2 | radiomap {a.tiles[-1]:g} m tiles (ratio) |")
    print("| --- | --- | --- | --- |")
    for name in mine:
        for u in range(len(UES)):
            print(f"| {name} | {u} | {theirs[name][u]:.4g} | {mine[name][u]:.4g} ({mine[name][u] / theirs[name][u]:.3g}) |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
