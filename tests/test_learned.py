"""Learned range network: shapes, loss (eqs. 16-18), overfitting, checkpoints, resume, bad input."""
from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
torch.set_num_threads(1)

from radiomap.learning import (CheckpointError, LearnModelConfig, LearnTrainConfig,  # noqa: E402
                               RangeEstimates, RangeEstimator, RangeNet, cir_features, load_checkpoint, range_loss,
                               train)

Z, M = 32, 8


def _cfg(**kw):
    return LearnModelConfig.preset("tiny", n_samples=Z, n_directions=M, max_range_m=80.0, **kw)


def _toy_data(n=16, seed=0):
    """One path per CIR at delay sample d in {6, 12, 18, 24} with random antenna phases; labels: BS range
    2 d + 20 [m] in bin d / 3 - 2 (0, 2, 4, 6), RP range d + 10 [m] in the next bin."""
    rng = np.random.default_rng(seed)
    d = np.resize(np.array([6, 12, 18, 24]), n)
    t = np.arange(Z)
    cir = np.sinc(t[None, :] - d[:, None])[..., None] * np.exp(1j * rng.uniform(0, 2 * np.pi, (n, 1, 4)))
    b = d // 3 - 2
    bs_r = np.zeros((n, M), np.float32)
    rp_r = np.zeros((n, M), np.float32)
    bs_r[np.arange(n), b] = 2 * d + 20
    rp_r[np.arange(n), b + 1] = d + 10
    return {"cir": cir.astype(np.complex64), "bs_range_m": bs_r, "bs_mask": bs_r > 0, "rp_range_m": rp_r,
            "rp_mask": rp_r > 0}


def test_shapes_and_range():
    cfg = _cfg()
    net = RangeNet(cfg)
    x = torch.from_numpy(cir_features(_toy_data(3)["cir"], cfg))
    assert x.shape == (3, Z // cfg.patch, cfg.patch * 8)
    y = net(x)
    assert y.shape == (3, 2, M)
    assert torch.all(y > 0) and torch.all(y < cfg.max_range_m)
    with pytest.raises(ValueError, match="input must be"):
        net(torch.zeros(3, Z, 8))


def test_features_layout_and_normalisation():
    cfg = LearnModelConfig(n_samples=4, n_antennas=2, input_mode="reim", patch=2, d_model=8, n_heads=2)
    c = np.array([[[1 + 2j, 0], [0, 0], [0, -4j], [0, 0]]])
    x = cir_features(c, cfg)
    # scaled by max |h| = 4; token 0 = samples 0, 1 as [re a0, re a1, im a0, im a1] each
    np.testing.assert_allclose(x[0, 0], [0.25, 0, 0.5, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(x[0, 1], [0, 0, 0, -1, 0, 0, 0, 0])
    cfg_r = LearnModelConfig(n_samples=4, n_antennas=2, input_mode="real", patch=1, d_model=8, n_heads=2)
    assert cir_features(c, cfg_r).shape == (1, 4, 2)


def test_bad_cirs_raise():
    cfg = _cfg()
    with pytest.raises(ValueError, match=r"CIRs must be \(N, 32, 4\).*got \(2, 31, 4\)"):
        cir_features(np.zeros((2, 31, 4), complex), cfg)
    with pytest.raises(ValueError, match="complex"):
        cir_features(np.zeros((2, Z, 4)), cfg)
    with pytest.raises(ValueError, match="finite"):
        cir_features(np.full((1, Z, 4), np.nan + 0j), cfg)


def test_loss_matches_naive_formula():
    rng = np.random.default_rng(1)
    pred = rng.uniform(0, 50, (5, 2, M))
    target = rng.uniform(0, 50, (5, 2, M))
    mask = rng.random((5, 2, M)) < 0.4
    lam, rmax = 0.5, 50.0
    total, parts = range_loss(torch.tensor(pred), torch.tensor(target), torch.tensor(mask), rmax, lam)
    ref = 0.0
    for c in range(2):  # eq. 16-18, ranges in units of rmax
        v, e = mask[:, c], ~mask[:, c]
        ref += np.mean(((pred[:, c] - target[:, c]) / rmax)[v] ** 2) + lam * np.mean((pred[:, c] / rmax)[e] ** 2)
    assert float(total) == pytest.approx(ref, rel=1e-12)
    assert parts["bs"] == pytest.approx(np.mean(((pred[:, 0] - target[:, 0]) / rmax)[mask[:, 0]] ** 2))


def test_masked_directions_do_not_contribute():
    rng = np.random.default_rng(2)
    pred = torch.tensor(rng.uniform(0, 50, (4, 2, M)), requires_grad=True)
    mask = torch.tensor(rng.random((4, 2, M)) < 0.5)
    t1 = torch.tensor(rng.uniform(0, 50, (4, 2, M)))
    t2 = torch.where(mask, t1, torch.full_like(t1, float("nan")))  # garbage where masked out
    l1, _ = range_loss(pred, t1, mask, 50.0, empty_weight=0.0)
    l2, _ = range_loss(pred, t2, mask, 50.0, empty_weight=0.0)
    assert float(l1.detach()) == float(l2.detach())
    l1.backward()
    g = pred.grad
    assert torch.all(g[~mask] == 0)          # regression term: no gradient through empty directions
    assert torch.all(g[mask] != 0)
    pred.grad = None
    l3, _ = range_loss(pred, t1, mask, 50.0, empty_weight=0.5)
    l3.backward()
    assert torch.all(pred.grad[~mask] > 0)   # the empty penalty pushes them towards 0


def test_tiny_model_overfits_tiny_set():
    data = _toy_data(8)
    mcfg = _cfg()
    tcfg = LearnTrainConfig.preset("tiny", epochs=200, lr=5e-3, threads=1)
    res = train(data, mcfg, tcfg, progress=False)
    first, last = res.history[0]["train_loss"], res.history[-1]["train_loss"]
    assert last < first / 10
    r = RangeEstimator.from_result(res)(data["cir"])
    np.testing.assert_array_equal(r.bs_valid, data["bs_mask"])   # the BS direction is learnt
    np.testing.assert_allclose(r.bs_range_m[data["bs_mask"]], data["bs_range_m"][data["bs_mask"]], atol=3.0)


def test_checkpoint_round_trip_resume_and_mismatch(tmp_path):
    data = _toy_data(12)
    mcfg = _cfg()
    ck = tmp_path / "m.pt"
    full = train(data, mcfg, LearnTrainConfig.preset("tiny", epochs=4, val_fraction=0.25, threads=1),
                 tmp_path / "full.pt", progress=False)
    part = train(data, mcfg, LearnTrainConfig.preset("tiny", epochs=2, val_fraction=0.25, threads=1), ck,
                 progress=False)
    assert len(part.history) == 2
    resumed = train(data, mcfg, LearnTrainConfig.preset("tiny", epochs=4, val_fraction=0.25, threads=1), ck,
                    resume=True, progress=False)
    assert [h["epoch"] for h in resumed.history] == [1, 2, 3, 4]
    for a, b in zip(full.model.state_dict().values(), resumed.model.state_dict().values()):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
    est = RangeEstimator.from_checkpoint(ck, mcfg)
    np.testing.assert_allclose(est.predict_raw(data["cir"]), RangeEstimator.from_result(resumed).predict_raw(data["cir"]),
                               rtol=1e-6)
    assert est.threshold_m == pytest.approx(resumed.valid_threshold_m)
    with pytest.raises(CheckpointError, match="another model configuration: d_model: checkpoint 16, requested 32"):
        load_checkpoint(ck, _cfg(d_model=32))
    with pytest.raises(CheckpointError, match="another model configuration"):
        train(data, _cfg(d_model=32), LearnTrainConfig.preset("tiny", epochs=1), ck, resume=True, progress=False)


def test_bad_checkpoint_files(tmp_path):
    with pytest.raises(CheckpointError, match="not found"):
        load_checkpoint(tmp_path / "none.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="junk.pt: not a readable npz"):
        load_checkpoint(tmp_path / "junk.pt")
    torch.save({"format": "something else"}, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="old pickled checkpoint.*radiomap learn convert"):
        load_checkpoint(tmp_path / "other.pt")
    with open(tmp_path / "npz.pt", "wb") as fh:
        np.savez(fh, __format__=np.array("radiomap.paths"))
    with pytest.raises(CheckpointError, match="expected a radiomap 'radiomap.learned' file"):
        load_checkpoint(tmp_path / "npz.pt")


def test_empty_and_inconsistent_datasets():
    data = _toy_data(4)
    empty = {k: v[:0] for k, v in data.items()}
    with pytest.raises(ValueError, match="dataset is empty"):
        train(empty, _cfg(), LearnTrainConfig.preset("tiny", epochs=1), progress=False)
    bad = dict(data, rp_mask=data["rp_mask"][:3])
    with pytest.raises(ValueError, match="disagree in length"):
        train(bad, _cfg(), LearnTrainConfig.preset("tiny", epochs=1), progress=False)
    far = dict(data, bs_range_m=data["bs_range_m"] * 10)
    with pytest.raises(ValueError, match="max_range_m"):
        train(far, _cfg(), LearnTrainConfig.preset("tiny", epochs=1), progress=False)
    with pytest.raises(ValueError, match="missing arrays"):
        train({"cir": data["cir"]}, _cfg(), LearnTrainConfig.preset("tiny", epochs=1), progress=False)


def test_config_validation():
    with pytest.raises(ValueError, match="patch must divide"):
        LearnModelConfig(n_samples=400, patch=3)
    with pytest.raises(ValueError, match="input_mode"):
        LearnModelConfig(input_mode="phase")
    with pytest.raises(ValueError, match="unknown model preset"):
        LearnModelConfig.preset("huge")
    p = LearnModelConfig.preset("paper")
    assert (p.d_model, p.n_heads, p.n_encoder_layers, p.n_decoder_layers, p.ff_dim) == (256, 8, 4, 4, 2048)
    t = LearnTrainConfig.preset("paper")
    assert (t.lr, t.batch_size, t.epochs, t.empty_weight) == (5e-4, 128, 200, 0.5)


def test_detection_rule_and_estimates_file(tmp_path):
    bs = np.array([[1.0, 30.0, 2.0]])
    rp = np.array([[0.5, 12.0, 40.0]])
    est = RangeEstimates.from_ranges(bs, rp, threshold_m=5.0)
    np.testing.assert_array_equal(est.bs_valid, [[False, True, False]])  # the single largest BS range
    np.testing.assert_array_equal(est.rp_valid, [[False, True, True]])
    est.save(tmp_path / "e.npz")
    back = RangeEstimates.load(tmp_path / "e.npz")
    np.testing.assert_array_equal(back.rp_valid, est.rp_valid)
    assert back.threshold_m == 5.0
