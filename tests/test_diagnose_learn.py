"""tools/diagnose_learn.py: its figures agree with the evaluation they decompose (shipped model, two_buildings)."""
import importlib
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")


def _load():
    tools = str(Path(__file__).resolve().parents[1] / "tools")
    if tools not in sys.path:
        sys.path.insert(0, tools)
    return importlib.import_module("diagnose_learn")


def test_diagnosis_decomposes_the_shipped_models_chamfer(capsys):
    from radiomap.learning import RangeEstimator, generate_dataset
    from radiomap.pipelines.radio_point_cloud import load_scene, trajectory_config

    mod = _load()
    est = RangeEstimator.pretrained(threads=1, device="cpu")
    ds = generate_dataset(load_scene("two_buildings"), trajectory_config(est.checkpoint["data_info"]), progress=False)
    d = mod.diagnose(est, ds)
    # the Chamfer distance is the mean of its two halves; the detection counts add up to the true bins
    assert d["chamfer_final_m"] == pytest.approx(0.5 * (d["est_to_true_m"] + d["true_to_est_m"]), rel=1e-9)
    assert d["rp_detected"] + d["rp_missed"] == d["reference_points"] == int(ds.rp_mask.sum())
    assert sum(d["per_direction"]["true"]) == d["reference_points"]
    assert sum(d["per_direction"]["false_alarms"]) == d["rp_false_alarms"]
    assert sum(n for n, _, _ in d["bands"].values()) == d["rp_detected"]
    assert 0 <= d["share_within_1m"] <= 1 and d["abs_quantiles_m"]["50"] == pytest.approx(d["rp_range_median_m"])
    # the model's own read-out (argmax, p_empty < 0.5) reproduces the model's figure in the grid
    own = d["readout_grid"][f"{est.cfg.bins_decode}, p_empty < 0.5"]
    assert own[0] == pytest.approx(d["chamfer_final_m"], abs=1e-9)
    assert own[1] == d["n_points"] and own[2] == d["rp_false_alarms"]
    assert np.isfinite(d["worst_step_mean_m"]) and 0 <= d["worst_step"] < 40
    # what-if: the labels sit on their bins' rays; the true ranges on every detected bin without the false
    # alarms leave only the missed bins (a few cm); the true BS range barely moves a map aligned to a good BS
    wi = d["what_if"]
    assert wi["label check: largest |RP - (UE + range u)| [m]"] < 1e-3
    assert wi["true ranges, no false alarms"] < min(0.1, wi["true ranges on detected bins"] + 1e-9)
    assert wi["true ranges on detected bins"] < wi["range errors x 0.25"] < wi["range errors x 0.5"] < d["chamfer_final_m"]
    assert wi["true BS range"] == pytest.approx(d["chamfer_final_m"], abs=0.05)
    mod._print("two_buildings", d)
    assert "Chamfer halves" in capsys.readouterr().out


def test_peak_precision_on_isolated_and_overlapping_paths():
    mod = _load()
    from radiomap.channel.cir import cir_response

    beta = 100e6 / 245.76e6
    fs = 245.76e6

    def cir(delays, gains):
        ph = np.exp(1j * np.arange(4) * np.arange(1, len(delays) + 1)[:, None])      # (P, A) distinct phases
        return cir_response(np.asarray(delays, float) / fs, np.asarray(gains, float), ph, fs, beta * fs, 96).T

    # example 0: LoS at 10.3 and two RPs far from everything; example 1: two RPs half a sample apart
    c = np.stack([cir([10.3, 40.6, 70.2], [1.0, 0.6, 0.6]), cir([10.3, 50.0, 50.5], [1.0, 0.6, 0.6])])
    rp = np.array([[40.6, 70.2], [50.0, 50.5]])
    d = mod.peak_precision(c, rp, np.ones((2, 2), bool), np.array([10.3, 10.3]), beta)
    assert d["rp_err"].shape == (4,) and np.all(d["rp_err"][:2] < 0.05) and np.all(d["rp_own"][:2])
    np.testing.assert_allclose(d["rp_gap"][2:], 0.5)
    assert d["rp_own"][2:].sum() <= 1                  # two paths, one merged peak: at most one owns it
    assert np.all(d["los_err"] < 0.05) and d["peaks_per_cir"] > 2
    # no LoS and no RP: empty outputs, no error
    e = mod.peak_precision(c[:1], rp[:1], np.zeros((1, 2), bool), np.array([np.nan]), beta)
    assert e["rp_err"].size == 0 and e["los_err"].size == 0
