"""Import paths from another tracer: Sionna RT's paths (or a CSV you write) into radiomap's path file, then map
and synthesise from it.

    python examples/import_paths.py --out out/examples/import
    radiomap map out/examples/import/sionna_paths.csv -o out/examples/import/map --scene t_junction
    radiomap simulate out/examples/import/scene --paths out/examples/import/sionna_paths.csv -o obs.npz

With Sionna RT installed, the arrays come from a live run instead of the recording used here::

    import sionna.rt as srt
    from radiomap.io import sionna as rs
    sp = srt.PathSolver()(sionna_scene, max_depth=2, synthetic_array=True)
    rs.write_sionna_paths(sp, "sionna_paths.csv", devices=radiomap_scene)

The recording (``tests/data/sionna_t_junction.npz``, from ``tools/record_sionna_fixture.py``) holds the arrays
of a real Sionna RT 2.2 run on the shipped t_junction (bs0 and bs1, every 9th UE sample, the ground kept).
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import radiomap as rm
from radiomap.channel import OFDMConfig, array_from_dict, synthesise_ofdm
from radiomap.io import load_npz
from radiomap.io.sionna import write_sionna_paths
from radiomap.mapping import MapConfig, Mapper, incidence_cloud
from radiomap.tracing.pathfile import read_path_file

REPO = Path(__file__).resolve().parents[1]


def fixture_scene() -> rm.Scene:
    """The devices of the recording on t_junction: bs0, bs1 and every 9th UE sample (one trajectory)."""
    full = rm.Scene.load(REPO / "scenes" / "t_junction")
    sc = rm.Scene(name="t_junction_import", frequency_hz=full.frequency_hz)
    for o in full.objects:
        sc.add_mesh(o.name, o.mesh, o.material)
    for b in full.base_stations[:2]:
        sc.add_base_station(b.position, orientation=b.orientation, array=dict(b.array), name=b.name)
    sc.add_trajectory(full.ue_positions[::9], name="ues")
    return sc


def hand_made_csv(path: Path) -> Path:
    """Two paths of one link as any program could write them: LoS and one wall bounce (world-frame angles)."""
    c = rm.tracing.SPEED_OF_LIGHT
    bs, ue, wall = np.array([0.0, 0.0, 15.0]), np.array([2.0, -40.0, 1.5]), np.array([15.0, -25.0, 6.0])
    rows = []
    for pts in ([], [wall]):
        chain = [bs, *pts, ue]
        length = sum(np.linalg.norm(b - a) for a, b in zip(chain[:-1], chain[1:]))
        d_dep, d_arr = chain[1] - bs, chain[-2] - ue
        az_d, el_d = np.arctan2(d_dep[1], d_dep[0]), np.arcsin(d_dep[2] / np.linalg.norm(d_dep))
        az_a, el_a = np.arctan2(d_arr[1], d_arr[0]), np.arcsin(d_arr[2] / np.linalg.norm(d_arr))
        power = 20 * np.log10(c / 27.2e9 / (4 * np.pi * length)) - 3.0 * len(pts)
        point = ",".join(map(repr, pts[0].tolist())) if pts else ",,"
        vals = [float(v) for v in (length / c, power, az_d, el_d, az_a, el_a)]
        rows.append("0,0," + ",".join(map(repr, vals)) + f",{0 if pts else -1},{point}")
    path.write_text("# frequency_hz = 27.2e9\n# bs_positions = [[0, 0, 15]]\n# ue_positions = [[2, -40, 1.5]]\n"
                    "bs,ue,delay_s,power_db,aod_az_rad,aod_el_rad,aoa_az_rad,aoa_el_rad,kind_0,point_0_x,point_0_y,"
                    "point_0_z\n" + "\n".join(rows) + "\n")
    return path


def main(out: Path, small: bool = False):
    out.mkdir(parents=True, exist_ok=True)
    scene = fixture_scene()
    scene.save(out / "scene")  # for `radiomap simulate` (its arrays) and `radiomap map --scene`
    z = load_npz(REPO / "tests" / "data" / "sionna_t_junction.npz", "radiomap.test.sionna_arrays")
    arrays = {k[4:]: v for k, v in z.items() if k.startswith("syn_")}  # the synthetic-array run
    f = write_sionna_paths(arrays, out / "sionna_paths.csv", devices=scene)  # device rotations from the scene
    paths = read_path_file(f)  # what `radiomap map / simulate / reproduce pilot-based --paths` read
    print(f"Sionna RT -> {f.name}: {paths.summary()}")

    hand = read_path_file(hand_made_csv(out / "hand.csv"))
    print(f"hand-made CSV: orders {hand.order.tolist()}, delays {np.round(hand.delay_s * 1e9, 3).tolist()} ns, "
          f"AoD (no rotations in the file: world frame) {np.round(np.rad2deg(hand.aod), 2).tolist()} deg")

    cloud = incidence_cloud(paths)  # the IP of every non-LoS path, with the true UE positions
    result = Mapper(MapConfig(eps_m=3.0, min_points=3))(cloud)
    print(f"{len(cloud)} incidence points -> {result.n_clusters} clusters, {int(result.kept.sum())} kept")

    bs0 = array_from_dict(scene.base_stations[0].array)
    obs = synthesise_ofdm(paths.select(paths.bs == 0), bs0, OFDMConfig(subcarrier_stride=8), rng=0)
    print(f"OFDM pilots of bs0 from the imported paths: {obs.Y.shape} (links, rows, columns, subcarriers)")
    return result


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("out/examples/import"))
    ap.add_argument("--small", action="store_true", help="(the example is small already)")
    a = ap.parse_args()
    main(a.out, a.small)
