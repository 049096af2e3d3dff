"""Build the ``t_junction`` scene (pilot-based positioning and mapping paper, 3D urban T-junction).

Usage::

    python scenes/t_junction/build.py -o scenes/t_junction
    radiomap scene build scenes/t_junction/build.py -o scenes/t_junction

Three brick buildings 30 m tall (closed boxes): A centred at (40, 0, 15), 50 m (x) by 140 m (y);
B and C, 60 m by 60 m, centred at (-40, 40, 15) and (-40, -40, 15) (the paper prints (40, +-40);
the signs must be negative or B and C would overlap A and block the roads). The main street runs
along y between A (x = 15..65) and B/C (x = -70..-10); the side street runs along x between B
(y = 10..70) and C (y = -70..-10).

Four BSs at 15 m with 8x8 URAs (boresight = local +x, no tilt), each turned to look along a street:

* bs0 (0, 0, 15) at the junction looks west down the side street (yaw = pi),
* bs1 (0, -70, 15) at the south end looks north up the main street (yaw = pi/2),
* bs2 (0, 70, 15) at the north end looks south (yaw = -pi/2),
* bs3 (-70, 0, 15) at the west end of the side street looks east (yaw = 0).

UEs (single antenna) at 1.5 m, one sample every 5 m of path: UE1 (2, -70) -> (2, 70);
UE2 (-70, -2) -> (-2, -2) -> (-2, -70); UE3 (-2, 70) -> (-2, 2) -> (-70, 2). A ground plane (object
``ground``, concrete: the ITU ground materials are only specified up to 10 GHz) covers x, y in
[-100, 100] m at z = 0; the paper does not mention one (``--no-ground`` leaves it out).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

import radiomap as rm

HERE = Path(__file__).resolve().parent
UE_Z_M = 1.5
BS_Z_M = 15.0
URA_8X8 = {"kind": "ura", "nx": 8, "nz": 8, "spacing_wl": 0.5}
SINGLE = {"kind": "ura", "nx": 1, "nz": 1, "spacing_wl": 0.5}


def build(ground: bool = True) -> rm.Scene:
    """The T-junction scene (27.2 GHz, three brick buildings, four BSs, three UE trajectories).

    Parameters
    ----------
    ground : bool
        Add the concrete ground plane (object ``ground``).
    """
    scene = rm.Scene(
        name="t_junction", frequency_hz=27.2e9,
        description=("Pilot-based positioning and mapping paper, urban T-junction: brick buildings A (40, 0), "
                     "B (-40, 40), C (-40, -40), 30 m tall; 4 BSs at 15 m with 8x8 URAs looking along the "
                     "streets; 3 UEs at 1.5 m sampled every 5 m"
                     + ("; concrete ground plane at z = 0 (not in the paper)" if ground else "")))
    scene.add_box("building_a", center=(40.0, 0.0, 15.0), size=(50.0, 140.0, 30.0), material="brick")
    scene.add_box("building_b", center=(-40.0, 40.0, 15.0), size=(60.0, 60.0, 30.0), material="brick")
    scene.add_box("building_c", center=(-40.0, -40.0, 15.0), size=(60.0, 60.0, 30.0), material="brick")
    if ground:
        scene.add_ground((-100.0, 100.0, -100.0, 100.0), z=0.0, material="concrete", name="ground")
    for name, pos, yaw in [("bs0", (0.0, 0.0), np.pi), ("bs1", (0.0, -70.0), np.pi / 2),
                           ("bs2", (0.0, 70.0), -np.pi / 2), ("bs3", (-70.0, 0.0), 0.0)]:
        scene.add_base_station((*pos, BS_Z_M), orientation=(yaw, 0.0, 0.0), array=URA_8X8, name=name)
    for name, wp in [("ue1", [(2.0, -70.0), (2.0, 70.0)]),
                     ("ue2", [(-70.0, -2.0), (-2.0, -2.0), (-2.0, -70.0)]),
                     ("ue3", [(-2.0, 70.0), (-2.0, 2.0), (-70.0, 2.0)])]:
        wp3 = np.column_stack([np.asarray(wp), np.full(len(wp), UE_Z_M)])
        scene.add_trajectory(wp3, spacing_m=5.0, array=SINGLE, name=name)
    scene.metadata = {
        "paper": "pilot-based-positioning-and-mapping-extended-landmarks",
        "bandwidth_hz": 400e6, "subcarrier_spacing_hz": 120e3, "ofdm_symbols": 12, "tx_power_dbm": 10.0,
        "noise_psd_dbm_hz": -174.0, "noise_figure_db": 8.0, "bs_coverage_m": 70.0,
        "dbscan_eps_m": 3.0, "dbscan_min_points": 5, "monte_carlo_runs": 100,
    }
    return scene


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("-o", "--output", default=str(HERE), help="scene folder to write")
    p.add_argument("--no-ground", action="store_true", help="leave out the ground plane")
    args = p.parse_args(argv)
    scene = build(ground=not args.no_ground)
    scene.save(args.output)
    print(scene.summary())
    return 0


if __name__ == "__main__":
    sys.exit(main())
