"""Script a scene: buildings, walls, ground, a base station and a UE trajectory; save, reload, inspect.

    python examples/scene_scripting.py --out out/examples/scene
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import radiomap as rm


def main(out: Path, small: bool = False) -> rm.Scene:
    scene = rm.Scene(name="street", frequency_hz=28e9, description="one street canyon")
    # a brick block, a thin concrete wall and a concrete ground plane (metres, ENU, z up)
    scene.add_box("block", center=(40, 0, 15), size=(50, 140, 30), material="brick")
    scene.add_walls("wall", segments=[[[-45, -70], [-45, 70]]], height=30, material="concrete")
    scene.add_ground(extent=(-60, 70, -80, 80), material="concrete")
    # an 8x8 URA looking down the street (yaw -90 deg: towards -y) and a UE walking towards it
    bs = scene.add_base_station((0, 60, 10), orientation=(-np.pi / 2, 0, 0), array={"kind": "ura", "nx": 8, "nz": 8})
    ue = scene.add_trajectory([[0, 40, 1.5], [0, -40, 1.5]], count=8 if small else 40)
    folder = scene.save(out / "street")
    again = rm.Scene.load(folder)  # exact round trip: scene.toml + meshes/*.ply
    print(f"BS {bs}, trajectory {ue}: {len(again.ue_positions)} UE samples, {again.n_triangles} triangles, "
          f"materials {sorted({o.material for o in again.objects})}; saved to {folder}")
    return again


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("out/examples/scene"))
    ap.add_argument("--small", action="store_true", help="fewer UE samples (the tests use this)")
    a = ap.parse_args()
    main(a.out, a.small)
