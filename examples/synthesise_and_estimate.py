"""Synthesise an uplink OFDM pilot tensor for one traced link and estimate its paths (ESPRIT and beamspace).

    python examples/synthesise_and_estimate.py
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import radiomap as rm
from radiomap.channel import OFDMConfig, array_from_dict, synthesise_ofdm
from radiomap.constants import SPEED_OF_LIGHT
from radiomap.estimation import estimate_paths
from radiomap.estimation.evaluate import match_paths

SCENES = Path(__file__).resolve().parents[1] / "scenes"


def main(out: Path | None = None, small: bool = False) -> dict:
    scene = rm.Scene.load(SCENES / "t_junction")
    paths = rm.trace(scene, max_order=2)
    bs = 0
    front = paths.select((paths.bs == bs) & (np.cos(paths.aod[:, 0]) >= 0))  # in front of the URA (it cannot tell
    ue = int(np.bincount(front.ue).argmax())                                 # the back): the richest such link
    link = front.link(bs, ue)
    array = array_from_dict(scene.base_stations[bs].array)
    # the pilot-based paper's link budget, every 8th of 3333 subcarriers: S = 417, unambiguous range 312 m
    obs = synthesise_ofdm(link, array, OFDMConfig(subcarrier_stride=8), rng=0)
    Y, nv = obs.Y[0], float(obs.noise_var[0])
    result = {}
    for method in ("esprit", "beamspace"):
        est = estimate_paths(Y, obs.subcarrier_spacing_hz, array, noise_var=nv, method=method)
        m = match_paths(est, link.delay_s, link.aod[:, 0], link.aod[:, 1])
        found = m.est_index >= 0
        print(f"{method:9s}: {len(est)} estimates, {found.sum()} of {len(link)} true paths matched; range error "
              f"{np.nanmax(np.abs(m.range_err_m)) if found.any() else np.nan:.3f} m at most")
        result[method] = est
    los = link.select(link.order == 0)
    print(f"true LoS range {los.delay_s[0] * SPEED_OF_LIGHT:.2f} m; ESPRIT's first path "
          f"{np.sort(result['esprit'].delay_s)[0] * SPEED_OF_LIGHT:.2f} m")
    return result


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None, help="unused (all results are printed)")
    ap.add_argument("--small", action="store_true")
    a = ap.parse_args()
    main(a.out, a.small)
