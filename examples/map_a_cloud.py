"""Map a radio point cloud you bring: incidence points in a PLY with per-point attributes, DBSCAN, hulls,
occlusion-based outlier removal. Here the cloud is made from noisy traced paths of t_junction first.

    python examples/map_a_cloud.py --out out/examples/map
    radiomap map out/examples/map/ips.ply -o out/examples/map/result      # the same from the command line
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import radiomap as rm
from radiomap.constants import SPEED_OF_LIGHT
from radiomap.mapping import MapConfig, Mapper, RadioCloud, directions_from_bs_angles, incidence_points

SCENES = Path(__file__).resolve().parents[1] / "scenes"


def make_cloud(small: bool, rng: np.random.Generator) -> RadioCloud:
    """Incidence points of the non-LoS traced paths, with 1 ns / 1 deg noise, as a saved cloud would hold."""
    scene = rm.Scene.load(SCENES / "t_junction")
    scene.objects = [o for o in scene.objects if o.name != "ground"]  # the buildings only, as the paper
    p = rm.trace(scene, max_order=2)
    p = p.select((p.order != 0) & (np.linalg.norm(scene.bs_positions[p.bs] - scene.ue_positions[p.ue], axis=1) <= 70))
    az = p.aod[:, 0] + rng.normal(0, np.deg2rad(1.0), len(p))
    el = p.aod[:, 1] + rng.normal(0, np.deg2rad(1.0), len(p))
    delay = p.delay_s + rng.normal(0, 1e-9, len(p))
    rot = np.stack([b.rotation for b in scene.base_stations])[p.bs]
    bs_pos, ue_pos = scene.bs_positions[p.bs], scene.ue_positions[p.ue]
    ips = incidence_points(bs_pos, ue_pos, directions_from_bs_angles(az, el, rot), delay_s=delay)
    v = ips.valid
    print(f"{len(p)} NLoS paths -> {v.sum()} incidence points ({ips.n_dropped} dropped); "
          f"mean range {np.mean(delay[v]) * SPEED_OF_LIGHT:.1f} m")
    return RadioCloud(ips.points[v], bs=p.bs[v], ue=p.ue[v], delay_s=delay[v], power_db=p.power_db[v],
                      bs_position=bs_pos[v], ue_position=ue_pos[v], order=p.order[v])


def main(out: Path, small: bool = False):
    f = make_cloud(small, np.random.default_rng(0)).save(out / "ips.ply")  # Open3D tensor PLY, (N, 1) attributes
    cloud = RadioCloud.load(f)  # what a user with their own PLY starts from
    result = Mapper(MapConfig(eps_m=3.0, min_points=5))(cloud)
    print(f"{len(cloud)} IPs: {result.n_clusters} clusters, {result.kept.sum()} kept, "
          f"{result.discard_rate:.1%} discarded (DBSCAN noise and occluded)")
    result.save(out / "result")
    return result


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("out/examples/map"))
    ap.add_argument("--small", action="store_true", help="(the example is small already)")
    a = ap.parse_args()
    main(a.out, a.small)
