"""Trace a radiomap scene with Sionna RT 2.x and write the paths as radiomap's tracer-neutral path file.

    DRJIT_LIBLLVM_PATH=/usr/lib/x86_64-linux-gnu/libLLVM-19.so \\
        python tools/sionna_paths.py t_junction -o out/sionna/tj.csv --drop ground [--max-depth 2] [--diffuse]
    radiomap reproduce pilot-based -o out/pb_sionna --paths out/sionna/tj.csv --measurements true-noisy

The scene (a folder, Mitsuba XML or shipped name) is exported with ``radiomap scene convert`` (materials
with their thickness and scattering coefficient), every BS becomes a Sionna transmitter and every UE sample
a receiver (isotropic single antennas, vertical polarisation, synthetic arrays), and
:func:`radiomap.io.sionna.write_sionna_paths` writes the result with the scene's device rotations. Needs
``sionna-rt`` and, on CPUs, LLVM 19 (``DRJIT_LIBLLVM_PATH``).
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def export(scene, folder: Path) -> Path:
    """``radiomap scene convert`` of ``scene`` into ``folder``; the XML file's path."""
    scene.save(folder / "scene")
    subprocess.run([str(Path(sys.executable).parent / "radiomap"), "scene", "convert", str(folder / "scene"),
                    str(folder / "xml")], check=True, stdout=subprocess.DEVNULL)
    return next((folder / "xml").glob("*.xml"))


def solve(xml: Path, scene, max_depth: int = 2, diffuse: bool = False, synthetic: bool = True, samples: int = 10 ** 6):
    """Sionna RT's ``PathSolver`` on every BS x UE-sample link of ``scene`` (loaded from its export ``xml``)."""
    os.environ.setdefault("DRJIT_LIBLLVM_PATH", "/usr/lib/x86_64-linux-gnu/libLLVM-19.so")
    import sionna.rt as srt

    s = srt.load_scene(str(xml), merge_shapes=False)
    s.frequency = float(scene.frequency_hz)
    # Sionna RT 2.2 reads each bsdf's thickness from the XML but not its scattering_coefficient (measured: 0
    # after loading an export that says 0.3), so the coefficients are set again from radiomap's materials
    for name, m in s.radio_materials.items():
        mine = scene.material(name[4:] if name.startswith("itu_") else name)
        m.scattering_coefficient = float(mine.scattering_coefficient)
    s.tx_array = srt.PlanarArray(num_rows=1, num_cols=1, pattern="iso", polarization="V")
    s.rx_array = srt.PlanarArray(num_rows=1, num_cols=1, pattern="iso", polarization="V")
    for i, p in enumerate(scene.bs_positions):
        s.add(srt.Transmitter(f"tx{i}", position=[float(x) for x in p]))
    for i, q in enumerate(scene.ue_positions):
        s.add(srt.Receiver(f"rx{i}", position=[float(x) for x in q]))
    return srt.PathSolver()(s, max_depth=max_depth, samples_per_src=samples, los=True, specular_reflection=True,
                            diffuse_reflection=diffuse, refraction=False, synthetic_array=synthetic, seed=1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene", help="scene folder, Mitsuba XML or shipped name")
    ap.add_argument("-o", "--output", required=True, help="path file to write (.csv or .npz)")
    ap.add_argument("--max-depth", type=int, default=2)
    ap.add_argument("--drop", nargs="*", default=(), help="scene objects to leave out (e.g. ground)")
    ap.add_argument("--diffuse", action="store_true", help="also Sionna RT's diffuse reflections")
    a = ap.parse_args()
    from radiomap import scenes
    from radiomap.io.sionna import write_sionna_paths
    from radiomap.tracing.pathfile import read_path_file

    scene = scenes.load(a.scene).copy()
    scene.objects = [o for o in scene.objects if o.name not in set(a.drop)]
    with tempfile.TemporaryDirectory() as tmp:
        xml = export(scene, Path(tmp))
        t0 = time.perf_counter()
        sp = solve(xml, scene, a.max_depth, a.diffuse)
        sec = time.perf_counter() - t0
    f = write_sionna_paths(sp, a.output, devices=scene, drop_unsupported=True)
    print(read_path_file(f).summary())
    print(f"Sionna RT {sec:.1f} s for {len(scene.bs_positions)} BS x {len(scene.ue_positions)} UE samples; wrote {f}")


if __name__ == "__main__":
    main()
