"""Record the test fixture of :mod:`radiomap.io.sionna`: the arrays of a real Sionna RT 2.2 run on t_junction.

    DRJIT_LIBLLVM_PATH=/usr/lib/x86_64-linux-gnu/libLLVM-19.so python tools/record_sionna_fixture.py

1. ``radiomap scene convert scenes/t_junction OUT/xml`` writes the Mitsuba XML Sionna RT reads (every
   material with its thickness, so Sionna's slab is a half-space for radiomap's tracer);
2. Sionna RT's ``PathSolver`` (LoS + specular reflections, ``max_depth = 2``, isotropic single-antenna
   arrays, vertical polarisation) on the links of two BSs (bs0, bs1) and every 9th UE sample, once with
   ``synthetic_array=True`` and once with ``synthetic_array=False``; the raw arrays of each
   (``a`` real and imaginary, ``tau``, ``theta_t``, ``phi_t``, ``theta_r``, ``phi_r``, ``interactions``,
   ``vertices``, ``valid``, ``sources``, ``targets``, the frequency) go into
   ``tests/data/sionna_t_junction.npz`` (keys prefixed ``syn_`` and ``ant_``), trimmed to the paths
   that are valid somewhere;
3. radiomap's own trace of the same links (same scene, same devices, no scattering) goes into
   ``tests/data/sionna_t_junction_radiomap.npz`` (a ``Paths`` file).

``tests/test_sionna_convert.py`` checks that the converter reproduces radiomap's paths from the recorded
arrays without needing ``sionna-rt``. Run from the repository root; needs ``sionna-rt`` and LLVM 19.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from sionna_paths import export, solve  # noqa: E402  (the same export and solver settings as tools/sionna_paths.py)
BS = (0, 1)
UE_STEP = 9
MAX_DEPTH = 2


def radiomap_scene():
    """t_junction with bs0, bs1 and every 9th UE sample (as one trajectory of fixed points)."""
    import radiomap as rm

    full = rm.Scene.load(REPO / "scenes" / "t_junction")
    sc = rm.Scene(name="t_junction_fixture", frequency_hz=full.frequency_hz)
    for o in full.objects:
        sc.add_mesh(o.name, o.mesh, o.material)
    for b in BS:
        s = full.base_stations[b]
        sc.add_base_station(s.position, orientation=s.orientation, array=dict(s.array), name=s.name)
    sc.add_trajectory(full.ue_positions[::UE_STEP], name="ues")
    return sc


def recorded_arrays(xml: Path, sc, synthetic: bool) -> dict[str, np.ndarray]:
    """Sionna RT's arrays on the fixture's links, trimmed to the paths that are valid somewhere."""
    from radiomap.io.sionna import sionna_arrays

    out = sionna_arrays(solve(xml, sc, MAX_DEPTH, synthetic=synthetic))
    out.pop("synthetic_array")
    out["frequency_hz"] = np.float64(sc.frequency_hz)
    keep = np.flatnonzero(out["valid"].reshape(-1, out["valid"].shape[-1]).any(axis=0))
    for k in ("a_real", "a_imag", "tau", "theta_t", "phi_t", "theta_r", "phi_r", "valid", "interactions"):
        out[k] = np.ascontiguousarray(out[k][..., keep])
    out["vertices"] = np.ascontiguousarray(out["vertices"][..., keep, :])
    return out


def main(out_dir: Path) -> None:
    os.environ.setdefault("DRJIT_LIBLLVM_PATH", "/usr/lib/x86_64-linux-gnu/libLLVM-19.so")
    from radiomap.io import save_npz
    from radiomap.tracing import TraceConfig, Tracer

    sc = radiomap_scene()
    with tempfile.TemporaryDirectory() as tmp:
        xml = export(sc, Path(tmp))
        rec = {}
        for synthetic, prefix in ((True, "syn_"), (False, "ant_")):
            rec.update({prefix + k: v for k, v in recorded_arrays(xml, sc, synthetic).items()})
    paths = Tracer(TraceConfig(max_order=MAX_DEPTH, scatter=False, generate_scatterers=False))(sc)
    out_dir.mkdir(parents=True, exist_ok=True)
    save_npz(out_dir / "sionna_t_junction.npz", "radiomap.test.sionna_arrays", rec)
    paths.save(out_dir / "sionna_t_junction_radiomap.npz")
    n = int(rec["syn_valid"].sum())
    print(f"{len(sc.bs_positions)} BSs x {len(sc.ue_positions)} UEs: Sionna RT {n} paths, radiomap {len(paths)}; "
          f"wrote {out_dir}/sionna_t_junction.npz, sionna_t_junction_radiomap.npz")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=REPO / "tests" / "data")
    main(ap.parse_args().out)
