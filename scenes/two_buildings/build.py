"""Build the ``two_buildings`` scene (radio point cloud paper, 2D urban scenario, lifted to 3D).

Usage::

    python scenes/two_buildings/build.py -o scenes/two_buildings
    radiomap scene build scenes/two_buildings/build.py -o scenes/two_buildings

The paper is 2D: Building 1 is a vertical line segment around x = -45 m, Building 2 one around
x = 40 m. In 3D each building is one thin wall (a single quad, 2 triangles) 30 m tall standing on
z = 0, with its normal facing the road, so the tracer finds for every UE sample exactly the LoS
path, one reflection per facade and the two double bounces between the facades. BS and UE are both
at 1.5 m and there is no ground, so every path is horizontal. The paper gives no wall extent along
y: we take y = 0 to 110 m.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

import radiomap as rm

HERE = Path(__file__).resolve().parent
HEIGHT_M = 30.0
Y_RANGE_M = (0.0, 110.0)
DEVICE_Z_M = 1.5


def build() -> rm.Scene:
    """The two-buildings scene (28 GHz, concrete walls, BS at (0, 100, 1.5), 40 UE samples)."""
    scene = rm.Scene(
        name="two_buildings", frequency_hz=28e9,
        description=("Radio point cloud paper, 2D urban scenario in 3D: two thin concrete walls 30 m tall at "
                     "x = -45 m (Building 1) and x = 40 m (Building 2), spanning y = 0..110 m (assumed: the "
                     "paper gives no extent along y), no ground; BS and UE at 1.5 m so every path is "
                     "horizontal."))
    y0, y1 = Y_RANGE_M
    # Wall normals face the road (segment direction chosen so its right-hand side is the road).
    scene.add_walls("building1", [[[-45.0, y0], [-45.0, y1]]], HEIGHT_M, material="concrete")
    scene.add_walls("building2", [[[40.0, y1], [40.0, y0]]], HEIGHT_M, material="concrete")
    # Single-element BS, boresight towards the UE track (-y).
    scene.add_base_station((0.0, 100.0, DEVICE_Z_M), orientation=(-np.pi / 2, 0.0, 0.0),
                           array={"kind": "ura", "nx": 1, "nz": 1, "spacing_wl": 0.5}, name="bs0")
    # 40 samples evenly spaced from (0, 50) to (0, 10); heading = direction of motion (-y).
    scene.add_trajectory([[0.0, 50.0, DEVICE_Z_M], [0.0, 10.0, DEVICE_Z_M]], count=40,
                         array={"kind": "ura", "nx": 2, "nz": 2, "spacing_wl": 0.5}, name="ue0")
    scene.metadata = {
        "paper": "radio-point-cloud-positioning-and-mapping",
        "sampling_rate_hz": 245.76e6, "bandwidth_hz": 100e6, "cir_samples": 400,
        "rp_angular_step_deg": 10.0,
    }
    return scene


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("-o", "--output", default=str(HERE), help="scene folder to write")
    args = p.parse_args(argv)
    scene = build()
    scene.save(args.output)
    print(scene.summary())
    return 0


if __name__ == "__main__":
    sys.exit(main())
