"""The shipped pretrained range network: its provenance holds, and it still gives the figures recorded in it
on the 40-step two_buildings trajectory (network alone, heading known)."""
from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from radiomap.learning import (PRETRAINED_CHECKPOINT, RangeEstimator, evaluate_sequence,  # noqa: E402
                               generate_dataset, load_checkpoint, weights_sha256)
from radiomap.pipelines.radio_point_cloud import load_scene, trajectory_config, variant_scene  # noqa: E402

TOL_M = 0.02
"""Recorded figures must hold to 2 cm: the same weights on another CPU or thread count may differ in the
last float32 bits, which can move a range by a fraction of a millimetre or (rarely) flip one detection."""


def test_shipped_checkpoint_is_small_and_carries_provenance():
    assert PRETRAINED_CHECKPOINT.is_file() and PRETRAINED_CHECKPOINT.stat().st_size < 8e6
    ck = load_checkpoint(PRETRAINED_CHECKPOINT)  # checks the weights' SHA-256 and the provenance fields
    prov = ck["provenance"]
    assert "reproduce radio-point-cloud" in prov["command"] and isinstance(prov["seed"], int)
    assert prov["weights_sha256"] == weights_sha256(ck["model"])
    ev = ck["evaluation"]
    for scene in ("two_buildings", "curved", "moved"):
        assert {"ue_rmse_m", "chamfer_final_m", "baseline_chamfer_final_m"} <= set(ev[scene])
    assert {"icp_ue_rmse_m", "icp_heading_rmse_deg"} <= set(ev["two_buildings"])
    assert ev["train_seconds"] == pytest.approx(ck["train_seconds"])


@pytest.mark.parametrize("scene", ["two_buildings", "curved"])
def test_shipped_model_still_gives_its_recorded_figures(scene):
    est = RangeEstimator.pretrained(threads=1, device="cpu")
    rec = est.checkpoint["evaluation"][scene]
    base = load_scene("two_buildings")
    sc = base if scene == "two_buildings" else variant_scene(base, scene)
    ds = generate_dataset(sc, trajectory_config(est.checkpoint["data_info"]), progress=False)
    assert len(ds) == 40
    res = evaluate_sequence(est(ds.cir), ds, with_icp=False)
    for k in ("ue_rmse_m", "chamfer_first_m", "chamfer_final_m"):
        assert abs(res[k] - rec[k]) <= TOL_M, (k, res[k], rec[k])
    assert np.isfinite(res["ue_errors_m"]).all()
