"""The learned network's device choice (CUDA falls back to the CPU with a message), checkpoint provenance
(command, seed, versions, weights SHA-256, evaluation figures; tampered and foreign files refused) and the
range-bin head (decoding, loss, learning)."""
from __future__ import annotations

import json
import logging

import numpy as np
import pytest

torch = pytest.importorskip("torch")
torch.set_num_threads(1)

from radiomap.learning import (PRETRAINED_CHECKPOINT, LearnModelConfig, LearnTrainConfig, RangeEstimator,  # noqa: E402
                               train)
from radiomap.learning.checkpoint import (ARCHITECTURE, PROVENANCE_FIELDS, CheckpointError,  # noqa: E402
                                          export_checkpoint, load_checkpoint, record_evaluation, weights_sha256)
from radiomap.learning.device import DevicePlan, resolve_device  # noqa: E402
from radiomap.learning.model import bins_loss, decode_bins  # noqa: E402

from test_learned import _cfg, _toy_data  # noqa: E402


@pytest.fixture
def no_cuda(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)


def test_cuda_without_gpu_falls_back_to_cpu_with_message(no_cuda, caplog):
    with caplog.at_level(logging.WARNING, logger="radiomap.learning.device"):
        assert resolve_device("cuda").type == "cpu"
    assert "no CUDA GPU" in caplog.text and "running on the CPU" in caplog.text
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="radiomap.learning.device"):
        assert resolve_device("auto").type == "cpu" and resolve_device("cpu").type == "cpu"
    assert caplog.text == ""  # auto and cpu choose the CPU silently
    plan = DevicePlan.make("cuda")
    assert plan.amp_dtype is None and plan.scaler is None and not plan.is_cuda  # no mixed precision on the CPU
    with pytest.raises(ValueError, match="device must be one of"):
        resolve_device("tpu")


def test_train_and_cli_with_cuda_fall_back(no_cuda, caplog, tmp_path):
    with caplog.at_level(logging.WARNING):
        res = train(_toy_data(8), _cfg(), LearnTrainConfig.preset("tiny", epochs=2), tmp_path / "m.pt",
                    progress=False, device="cuda")
    assert "running on the CPU" in caplog.text
    assert next(res.model.parameters()).device.type == "cpu" and len(res.history) == 2
    est = RangeEstimator.from_checkpoint(tmp_path / "m.pt", device="cuda", threads=1)
    assert est.device.type == "cpu" and len(est(_toy_data(3)["cir"])) == 3


def test_checkpoint_carries_provenance(tmp_path):
    tcfg = LearnTrainConfig.preset("tiny", epochs=2, seed=7)
    train(_toy_data(8), _cfg(), tcfg, tmp_path / "m.pt", progress=False)
    ck = load_checkpoint(tmp_path / "m.pt")
    prov = ck["provenance"]
    assert set(PROVENANCE_FIELDS) <= set(prov) and prov["seed"] == 7
    assert prov["weights_sha256"] == weights_sha256(ck["model"]) and len(prov["weights_sha256"]) == 64
    import radiomap

    assert prov["radiomap"] == radiomap.__version__ and prov["torch"] == torch.__version__
    # the digest depends on every value: one changed weight changes it
    m = {k: v.clone() for k, v in ck["model"].items()}
    k0 = sorted(m)[0]
    m[k0].view(-1)[0] += 1e-6
    assert weights_sha256(m) != prov["weights_sha256"]
    # evaluation figures are added without touching the weights; the export drops the optimiser only
    record_evaluation(tmp_path / "m.pt", {"ue_rmse_m": 0.5, "command": "test"})
    ck2 = load_checkpoint(tmp_path / "m.pt")
    assert ck2["evaluation"] == {"ue_rmse_m": 0.5, "command": "test"}
    assert ck2["provenance"]["weights_sha256"] == prov["weights_sha256"]
    assert ck2["provenance"]["command"] == prov["command"]
    export_checkpoint(tmp_path / "m.pt", tmp_path / "small.pt")
    ck3 = load_checkpoint(tmp_path / "small.pt")
    assert ck3["optimizer"]["state"] == {} and ck3["provenance"]["weights_sha256"] == prov["weights_sha256"]
    assert (tmp_path / "small.pt").stat().st_size < 0.6 * (tmp_path / "m.pt").stat().st_size


def _rewrite(src, dst, edit):
    """Copy a checkpoint npz with ``edit(arrays)`` applied (the way a tampering tool would)."""
    with np.load(src, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    edit(arrays)
    np.savez(dst, **arrays)


def test_tampered_and_foreign_checkpoints_are_refused(tmp_path):
    train(_toy_data(8), _cfg(), LearnTrainConfig.preset("tiny", epochs=1), tmp_path / "m.pt", progress=False)
    src = tmp_path / "m.pt"

    def tamper(a):
        k = next(k for k in a if k.startswith("model:"))
        a[k] = a[k] + np.float32(0.01)

    _rewrite(src, tmp_path / "t.npz", tamper)
    with pytest.raises(CheckpointError, match="SHA-256.*tampered"):
        load_checkpoint(tmp_path / "t.npz")

    def header_edit(fn):
        def edit(a):
            h = json.loads(str(a["header"]))
            fn(h)
            a["header"] = np.array(json.dumps(h))
        return edit

    cases = {"no_prov": (lambda h: h.pop("provenance"), "foreign checkpoint.*provenance"),
             "no_digest": (lambda h: h["provenance"].pop("weights_sha256"), "foreign checkpoint.*weights_sha256"),
             "no_command": (lambda h: h["provenance"].pop("command"), "foreign checkpoint.*command"),
             "bad_seed": (lambda h: h["provenance"].update(seed="zero"), "provenance field 'seed' must be an integer"),
             "other_arch": (lambda h: h.update(architecture="somebody.ResNet/2"), "foreign checkpoint.*architecture")}
    for name, (fn, msg) in cases.items():
        _rewrite(src, tmp_path / f"{name}.npz", header_edit(fn))
        with pytest.raises(CheckpointError, match=msg):
            load_checkpoint(tmp_path / f"{name}.npz")

    def other_net(a):  # tensors of another network under the same names: shapes differ
        k = next(k for k in a if k.startswith("model:") and a[k].ndim == 2)
        a[k] = np.zeros((a[k].shape[0] + 1, a[k].shape[1]), np.float32)

    _rewrite(src, tmp_path / "shape.npz", other_net)
    with pytest.raises(CheckpointError, match="must have shape"):
        load_checkpoint(tmp_path / "shape.npz")
    assert ARCHITECTURE in str(np.load(src)["header"])


def test_bins_decode_and_loss_by_hand():
    cfg = LearnModelConfig.preset("tiny", n_samples=32, n_directions=4, max_range_m=10.0, head="bins", range_bin_m=2.0)
    k = cfg.n_range_bins
    assert k == 5 and cfg.head_outputs == 11
    out = torch.full((1, 2, 4, 2 * k + 1), -20.0)
    out[..., k + 1:] = 0.0
    out[0, :, :, 0] = 20.0            # every direction empty ...
    out[0, 0, 2, 0] = 0.0             # ... except BS direction 2: bin 3 ([6, 8) m), offset +0.25 bins -> 7.5 m
    out[0, 0, 2, 1 + 3] = 20.0
    out[0, 0, 2, k + 1 + 3] = 0.25
    out[0, 1, 1, 0] = -20.0           # RP direction 1: bin 0 ([0, 2) m), offset -0.3 -> 0.4 m
    out[0, 1, 1, 1] = 20.0
    out[0, 1, 1, k + 1] = -0.3
    r = decode_bins(out, cfg)
    np.testing.assert_allclose(r[0, 0].numpy(), [0, 0, 7.5, 0], atol=1e-6)
    np.testing.assert_allclose(r[0, 1].numpy(), [0, 0.4, 0, 0], atol=1e-6)
    # the loss of this output against those targets: only the offset terms of the neighbour bins remain
    target = torch.tensor([[[0, 0, 7.5, 0], [0, 0.4, 0, 0]]])
    mask = target > 0
    loss, parts = bins_loss(out, target, mask, cfg, 0.5, 1.0)
    assert parts["bs"] < 1e-6 and parts["empty_rp"] < 1e-6
    # BS: true bin 3 offset target 0.25 (hit), neighbours 2 and 4 targets 1.25 and -0.75 with outputs 0
    sl1 = lambda d: abs(d) - 0.05 if abs(d) >= 0.1 else 0.5 * d * d / 0.1  # noqa: E731
    np.testing.assert_allclose(parts["offset_bs"], (0 + sl1(1.25) + sl1(-0.75)) / 3, rtol=1e-5)
    # RP: bin 0, neighbours clamp to bins 0, 0, 1: targets -0.3, -0.3, -1.3 against outputs -0.3, -0.3, 0
    np.testing.assert_allclose(parts["offset_rp"], sl1(-1.3) / 3, rtol=1e-5)
    with pytest.raises(ValueError, match="out must be"):
        bins_loss(out[..., :-1], target, mask, cfg)
    with pytest.raises(ValueError, match="head must be one of"):
        LearnModelConfig(head="mixture")


def test_bins_mean_decode_is_the_posterior_mean():
    cfg = LearnModelConfig.preset("tiny", n_samples=32, n_directions=2, max_range_m=10.0, head="bins", range_bin_m=2.0,
                                  bins_decode="mean")
    k = cfg.n_range_bins
    out = torch.full((1, 2, 2, 2 * k + 1), -30.0)
    out[..., k + 1:] = 0.0
    out[0, :, :, 0] = -30.0                       # nothing empty
    # direction 0 of the RP head: bins 1 and 2 with probabilities 1/4 and 3/4, offsets +0.2 and -0.4
    out[0, 1, 0, 1 + 1], out[0, 1, 0, 1 + 2] = 0.0, float(np.log(3.0))
    out[0, 1, 0, k + 1 + 1], out[0, 1, 0, k + 1 + 2] = 0.2, -0.4
    out[0, :, 1, 1 + 4] = 10.0                    # direction 1: bin 4 alone, offset 0
    r = decode_bins(out, cfg)
    expect = 2.0 * (0.25 * (1.5 + 0.2) + 0.75 * (2.5 - 0.4))
    assert float(r[0, 1, 0]) == pytest.approx(expect, abs=1e-5)
    assert float(r[0, 1, 1]) == pytest.approx(9.0, abs=1e-3)
    # argmax reads bin 2 with its offset
    r_arg = decode_bins(out, LearnModelConfig.preset("tiny", n_samples=32, n_directions=2, max_range_m=10.0,
                                                     head="bins", range_bin_m=2.0))
    assert float(r_arg[0, 1, 0]) == pytest.approx(2.0 * 2.1, abs=1e-5)
    with pytest.raises(ValueError, match="bins_decode must be one of"):
        LearnModelConfig(bins_decode="median")


def test_bins_head_learns_the_toy_ranges(tmp_path):
    cfg = _cfg(head="bins", range_bin_m=4.0)
    data = _toy_data(16)
    res = train(data, cfg, LearnTrainConfig.preset("tiny", epochs=150), tmp_path / "b.pt", progress=False)
    assert res.history[-1]["train_loss"] < 0.2 * res.history[0]["train_loss"]
    est = RangeEstimator.from_checkpoint(tmp_path / "b.pt", threads=1)
    e = est(data["cir"])
    assert np.array_equal(e.bs_valid, data["bs_mask"])
    np.testing.assert_allclose(np.sum(e.bs_range_m * e.bs_valid, 1), np.sum(data["bs_range_m"], 1), atol=1.0)


def test_resumed_checkpoint_names_every_command(tmp_path):
    from radiomap.results import command_context

    tiny = LearnTrainConfig.preset("tiny", epochs=1)
    with command_context(["learn", "train", "d.npz", "-o", "m.pt"], {}):
        train(_toy_data(8), _cfg(), tiny, tmp_path / "m.pt", progress=False)
    assert load_checkpoint(tmp_path / "m.pt")["provenance"]["command"] == "radiomap learn train d.npz -o m.pt"
    with command_context(["learn", "train", "d.npz", "-o", "m.pt", "--resume", "--epochs", "2"], {}):
        res = train(_toy_data(8), _cfg(), LearnTrainConfig.preset("tiny", epochs=2), tmp_path / "m.pt", resume=True,
                    progress=False)
    assert len(res.history) == 2
    assert load_checkpoint(tmp_path / "m.pt")["provenance"]["command"] == (
        "radiomap learn train d.npz -o m.pt; resumed by radiomap learn train d.npz -o m.pt --resume --epochs 2")


def test_learn_eval_defaults_to_the_shipped_model_and_device_falls_back(no_cuda, tmp_path, capsys, caplog):
    from radiomap.cli import main
    from radiomap.learning import generate_dataset
    from radiomap.pipelines.radio_point_cloud import load_scene, trajectory_config

    ds = generate_dataset(load_scene("two_buildings"), trajectory_config({}), progress=False)
    ds.save(tmp_path / "eval.npz")
    with caplog.at_level(logging.WARNING):
        assert main(["learn", "eval", str(tmp_path / "eval.npz"), "--device", "cuda"]) == 0
    assert "running on the CPU" in caplog.text
    out = json.loads(capsys.readouterr().out)
    rec = load_checkpoint(PRETRAINED_CHECKPOINT)
    assert out["checkpoint"] == "shipped pretrained model"
    assert out["weights_sha256"] == rec["provenance"]["weights_sha256"]
    assert abs(out["ue_rmse_m"] - rec["evaluation"]["two_buildings"]["ue_rmse_m"]) < 0.02
    with pytest.raises(SystemExit):
        main(["learn", "eval"])


def test_reproduction_training_overrides():
    """`radiomap reproduce radio-point-cloud --batch-size --lr --epochs --max-train-seconds --threads` reach the
    training configuration; 0 keeps the preset's value; an invalid one is refused with the value named."""
    import pytest

    from radiomap.cli import build_parser
    from radiomap.learning import LearnTrainConfig
    from radiomap.pipelines.radio_point_cloud import train_config

    def cfg(*extra):
        return train_config(build_parser().parse_args(["reproduce", "radio-point-cloud", "-o", "x", *extra]))

    base = LearnTrainConfig.preset("cpu-peaks", threads=2)
    assert cfg("--preset", "cpu-peaks") == base
    got = cfg("--preset", "cpu-peaks", "--batch-size", "32", "--lr", "2.5e-3", "--epochs", "7", "--threads", "1",
              "--max-train-seconds", "60")
    assert (got.batch_size, got.lr, got.epochs, got.threads, got.max_seconds) == (32, 2.5e-3, 7, 1, 60.0)
    assert got.warmup_epochs == base.warmup_epochs and base.batch_size == 16
    with pytest.raises(ValueError, match="batch_size must be >= 1; got 7 and -4"):
        cfg("--preset", "cpu-peaks", "--batch-size", "-4", "--epochs", "7")
    with pytest.raises(ValueError, match="lr must be > 0; got -0.1"):
        cfg("--lr", "-0.1")
