"""`radiomap map --scheduler` and `radiomap chunk`: labels on a local Dask cluster of 2 workers equal the
single-machine ones."""
from __future__ import annotations

import json
import os

import numpy as np

from radiomap.cli import main
from radiomap.mapping import MapConfig, Mapper, RadioCloud
from radiomap.mapping.chunked import ChunkedCloud

from test_chunked_cloud import _cloud


def test_map_scheduler_on_a_local_dask_cluster_of_two_workers(tmp_path, capsys):
    """`radiomap map --scheduler local --workers 2`: chunked and file clouds, labels identical to one machine."""
    c = _cloud(seed=5, n=5000)
    cfg = MapConfig(eps_m=2.5, min_points=5, occlusion=False, backend="grid", method="hulls")
    ref = Mapper(cfg)(c)
    c.save(tmp_path / "c.npz")
    assert main(["chunk", str(tmp_path / "c.npz"), "-o", str(tmp_path / "cc"), "--tile-m", "10",
                 "--batch-points", "2500"]) == 0
    assert main(["map", str(tmp_path / "cc"), "-o", str(tmp_path / "out"), "--eps", "2.5", "--scheduler", "local",
                 "--workers", "2", "--clusters-only"]) == 0
    got = ChunkedCloud(tmp_path / "out" / "cloud").load()
    assert np.array_equal(got.attr("label")[:, 0], ref.labels)
    assert json.loads((tmp_path / "out" / "summary.json").read_text())["n_clusters"] == ref.n_clusters
    # the whole chain from the cloud file, DBSCAN over in-memory tiles on the local cluster
    assert main(["map", str(tmp_path / "c.npz"), "-o", str(tmp_path / "out2"), "--eps", "2.5", "--scheduler",
                 "local", "--tile-m", "12", "--method", "hulls", "--no-occlusion", "--no-figure"]) == 0
    full = RadioCloud.load(tmp_path / "out2" / "cloud.ply")
    assert np.array_equal(full.attr("label")[:, 0], ref.labels)
    assert np.array_equal(full.attr("kept")[:, 0].astype(bool), ref.kept)
    assert json.loads((tmp_path / "out2" / "summary.json").read_text())["backend"] == "tiled"
    assert "tiled DBSCAN" in capsys.readouterr().out


def test_chunk_command_refuses_to_replace_what_it_did_not_write(tmp_path, capsys):
    c = _cloud(seed=7, n=300)
    c.save(tmp_path / "c.npz")
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep me")
    assert main(["chunk", str(tmp_path / "c.npz"), "-o", str(tmp_path / "mine"), "--force"]) != 0
    assert "exists and is not a chunked cloud" in capsys.readouterr().err
    assert os.listdir(tmp_path / "mine") == ["notes.txt"]
    assert main(["chunk", str(tmp_path / "c.npz"), "-o", str(tmp_path / "cc"), "--tile-m", "10"]) == 0
    assert main(["chunk", str(tmp_path / "c.npz"), "-o", str(tmp_path / "cc"), "--tile-m", "10"]) != 0  # no --force
    assert main(["chunk", str(tmp_path / "c.npz"), "-o", str(tmp_path / "cc"), "--tile-m", "20", "--force"]) == 0
    assert ChunkedCloud(tmp_path / "cc").tile_m == 20.0
    # the whole map chain on a chunked folder (tiles in this process), labels as the single-machine run's
    cfg = MapConfig(eps_m=2.5, occlusion=False, backend="grid", method="hulls")
    assert main(["map", str(tmp_path / "cc"), "-o", str(tmp_path / "out"), "--eps", "2.5", "--method", "hulls",
                 "--no-occlusion", "--no-figure"]) == 0
    got = RadioCloud.load(tmp_path / "out" / "cloud.ply").attr("label")[:, 0]
    assert np.array_equal(got, Mapper(cfg)(c).labels)


def test_dask_is_quiet_unless_verbose(tmp_path):
    """Issue 16: a command on a local Dask cluster prints no INFO lines of `distributed` by default; -v shows them."""
    import subprocess
    import sys

    _cloud(seed=3, n=400).save(tmp_path / "c.npz")
    env = {k: v for k, v in os.environ.items() if not k.startswith("DASK_")}

    def run(*extra):
        cmd = [sys.executable, "-c", "import sys; from radiomap.cli import main; sys.exit(main())", "map", str(tmp_path / "c.npz"), "-o", str(tmp_path / f"o{len(extra)}"),
               "--scheduler", "local", "--workers", "2", "--clusters-only", *extra]
        cp = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
        assert cp.returncode == 0, cp.stderr
        return cp.stderr

    assert "INFO distributed" not in run()
    assert "INFO distributed" in run("-v")
