"""``radiomap reproduce pilot-based --paths FILE``: given paths instead of a trace, in both measurement modes."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import radiomap as rm
from radiomap.cli import main
from radiomap.pipelines.pilot_based import PilotBasedConfig, prepare, run_once
from radiomap.tracing.pathfile import write_path_file

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """t_junction without the ground, bs0 + bs2 and every 7th UE sample; its trace as a CSV path file."""
    full = rm.Scene.load(ROOT / "scenes" / "t_junction")
    sc = rm.Scene(name="tj_small", frequency_hz=full.frequency_hz)
    for o in full.objects:
        if o.name != "ground":
            sc.add_mesh(o.name, o.mesh, o.material)
    for b in (full.base_stations[0], full.base_stations[2]):
        sc.add_base_station(b.position, orientation=b.orientation, array=dict(b.array), name=b.name)
    sc.add_trajectory(full.ue_positions[::7], name="ues")
    csv = write_path_file(rm.trace(sc, max_order=2), tmp_path_factory.mktemp("pb") / "paths.csv")
    return sc, csv


@pytest.mark.parametrize("mode", ["true-noisy", "estimated"])
def test_given_paths_give_the_traced_run(small, mode):
    sc, csv = small
    base = PilotBasedConfig(measurements=mode, runs=1, drop_objects=())
    traced = prepare(base, scene=sc)
    given = prepare(PilotBasedConfig(measurements=mode, runs=1, drop_objects=(), paths=str(csv)), scene=sc)
    assert given.paths == traced.paths and np.array_equal(given.links, traced.links)
    a, b = run_once(traced, base, 0), run_once(given, base, 0)
    assert a["ips_total"] > 20 and np.array_equal(a["errors_m"], b["errors_m"])
    for k in ("ips_total", "ips_kept", "n_measured_paths", "outlier_precision", "outlier_recall", "chamfer_m"):
        assert a[k] == b[k] or (np.isnan(a[k]) and np.isnan(b[k])), k


def test_given_paths_must_be_on_the_scenes_devices(small, tmp_path):
    sc, csv = small
    with pytest.raises(ValueError, match=r"its bs devices \(2\) are not the scene's \(4"):
        prepare(PilotBasedConfig(measurements="true-noisy", runs=1, paths=str(csv)))  # the full t_junction
    with pytest.raises(ValueError, match="ue_stride applies to traced paths"):
        PilotBasedConfig(paths=str(csv), ue_stride=3)


def test_cli_with_paths(tmp_path):
    """The whole command on a path file of the full t_junction (no ground): results.md says where the paths came
    from; a changed file is a different configuration for the resumable runs."""
    sc = rm.Scene.load(ROOT / "scenes" / "t_junction")
    sc.objects = [o for o in sc.objects if o.name != "ground"]
    f = write_path_file(rm.trace(sc, max_order=2), tmp_path / "tj_paths.npz")
    out = tmp_path / "pb"
    args = ["reproduce", "pilot-based", "-o", str(out), "--runs", "1", "--measurements", "true-noisy",
            "--scheduler", "sync", "--no-progress", "--no-figures", "--paths", str(f)]
    assert main(args) == 0
    res = json.loads((out / "results.json").read_text())
    assert res["submeter_rate"] > 0.9 and res["ips_total"] > 500
    assert f"paths from `{f}` (not traced" in (out / "results.md").read_text()
    f.write_bytes(f.read_bytes())  # same content: the runs are reused
    assert main(args) == 0
    write_path_file(rm.trace(sc, max_order=1), f)  # other paths under the same name: refused
    assert main(args) == 2
