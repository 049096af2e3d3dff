"""The pilot-based reproduction's --multipath diffuse (reduced: every 4th UE sample, 6 m tiles, one run)."""
import json

import numpy as np
import pytest

from radiomap.cli import main
from radiomap.pipelines.pilot_based import PilotBasedConfig, prepare


def test_prepare_with_diffuse_multipath_keeps_the_strongest_paths_per_link():
    spec = prepare(PilotBasedConfig(measurements="true-noisy", ue_stride=4, runs=1))
    cfg = PilotBasedConfig(measurements="true-noisy", ue_stride=4, runs=1, multipath="diffuse", diffuse_tile_m=6.0,
                           drop_objects=(), trace_max_paths=30)
    dif = prepare(cfg)
    assert np.array_equal(dif.links, spec.links)
    p = dif.paths
    per_link = np.bincount(p.bs * p.n_ue + p.ue)
    assert per_link.max() == 30 and np.median(per_link[per_link > 0]) == 30
    assert np.any(p.kinds == 1) and not np.any(spec.paths.kinds == 1)
    # the truth's single-bounce points include the diffuse single bounces (tile centres on the surfaces)
    assert len(dif.true_ips) == int(np.sum(p.order == 1))
    with pytest.raises(ValueError, match="multipath"):
        PilotBasedConfig(multipath="rough")
    with pytest.raises(ValueError, match="trace_max_paths"):
        PilotBasedConfig(trace_max_paths=-2)


def test_cli_multipath_diffuse_says_what_was_run(tmp_path):
    cfg = tmp_path / "pb.toml"
    cfg.write_text("[pilot_based]\ndiffuse_tile_m = 8.0\n")
    out = tmp_path / "pb"
    args = ["reproduce", "pilot-based", "--out", str(out), "--runs", "1", "--measurements", "true-noisy",
            "--scheduler", "sync", "--ue-stride", "6", "--no-progress", "--no-figures", "--multipath", "diffuse",
            "--ground", "keep", "--config", str(cfg)]
    assert main(args) == 0
    md = (out / "results.md").read_text()
    assert "specular + diffuse scattering (S = 0.3 on brick, concrete, lambertian pattern, 8 m tiles, the strongest " \
           "50 paths per link" in md
    assert "the ground plane is kept" in md
    res = json.loads((out / "results.json").read_text())
    assert res["paths_per_link"] > 20
