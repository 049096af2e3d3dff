"""The CIR's peak structure as network input (sinc-interpolated peak delays) and the pointer head over the
delay samples (``head = "peaks"``): analytic peak offsets, degenerate CIRs, the head's target sample,
decoding and loss, and that a tiny network reads sub-sample ranges off the peaks."""
from __future__ import annotations

import numpy as np
import pytest

from radiomap.constants import SPEED_OF_LIGHT
from radiomap.channel.cir import cir_response
from radiomap.learning import LearnModelConfig
from radiomap.learning.features import PEAK_FLOOR_DB, cir_features, cir_peaks, sinc_peak_offset

BETA = 100e6 / 245.76e6
C_TS = SPEED_OF_LIGHT / 245.76e6      # 1.22 m per delay sample


def _cir(delays, gains, z=64, n_ant=4, seed=0):
    """(Z, A) CIR of band-limited paths at fractional ``delays`` [samples] with random antenna phases."""
    rng = np.random.default_rng(seed)
    ph = np.exp(1j * rng.uniform(0, 2 * np.pi, (len(delays), n_ant)))
    fs = 245.76e6
    return cir_response(np.asarray(delays, float) / fs, np.asarray(gains, float), ph, fs, BETA * fs, z).T


@pytest.mark.parametrize("d", [-0.5, -0.37, -0.1, 0.0, 0.23, 0.49])
def test_sinc_offset_is_exact_for_one_path(d):
    n = 20
    p = np.sinc(BETA * (np.array([n - 1, n + 1]) - (n + d))) ** 2 * 3.7      # any common scale
    assert abs(float(sinc_peak_offset(p[0], p[1], BETA)) - d) < 1e-3
    # the parabola through the three powers is biased (the reason for the sinc inversion)
    p0 = np.sinc(BETA * (-d)) ** 2 * 3.7
    par = 0.5 * (p[0] - p[1]) / (p[0] - 2 * p0 + p[1])
    if 0.2 < abs(d) < 0.45:
        assert abs(par - d) > 0.01
    with pytest.raises(ValueError, match="beta"):
        sinc_peak_offset(p[0], p[1], 0.8)


def test_cir_peaks_finds_two_paths_at_their_fractional_delays():
    cir = _cir([10.3, 31.72], [1.0, 0.5])
    out = cir_peaks(cir[None], BETA)[0]
    assert out.shape == (64, 3) and out.dtype == np.float32
    peaks = np.flatnonzero(out[:, 1] > 0)
    main = peaks[np.argsort(out[peaks, 0])[::-1][:2]]          # the two strongest peaks
    got = np.sort(main + out[main, 2])
    np.testing.assert_allclose(got, [10.3, 31.72], atol=0.05)   # sidelobes of the other path bias it
    assert out[10, 0] == pytest.approx(0.0, abs=1e-6)          # the strongest sample: 0 dB
    np.testing.assert_allclose(out[32, 0] * 40, 10 * np.log10(0.25), atol=0.5)
    assert np.all(out[:, 0] >= PEAK_FLOOR_DB / 40) and np.all(np.abs(out[:, 2]) <= 0.5)
    assert np.all(out[out[:, 1] == 0, 2] == 0)                 # no offsets off peaks
    # an isolated path alone: exact
    one = cir_peaks(_cir([20.41], [1.0])[None], BETA)[0]
    assert one[20, 1] == 1 and one[20, 2] == pytest.approx(0.41, abs=2e-3)


def test_cir_peaks_degenerate_inputs():
    assert np.all(cir_peaks(np.zeros((2, 16, 4), complex), BETA) == 0)           # all-zero CIRs
    assert cir_peaks(np.zeros((0, 16, 4), complex), BETA).shape == (0, 16, 3)   # no examples
    short = cir_peaks(np.ones((1, 2, 4), complex), BETA)                         # too short for any peak
    assert short.shape == (1, 2, 3) and np.all(short[..., 1] == 0)
    edge = cir_peaks(_cir([0.0], [1.0], z=8)[None], BETA)[0]                     # a maximum at sample 0 is no peak
    assert edge[0, 1] == 0


def test_features_append_the_peaks():
    cfg = LearnModelConfig.preset("tiny", n_samples=64, peak_features=True)
    base = LearnModelConfig.preset("tiny", n_samples=64)
    cir = np.stack([_cir([10.3, 31.72], [1.0, 0.2]), _cir([5.6], [2.0])]).astype(np.complex64)
    x = cir_features(cir, cfg)
    assert cfg.features_per_sample == base.features_per_sample + 3
    assert x.shape == (2, cfg.n_tokens, cfg.patch * cfg.features_per_sample)
    xs = x.reshape(2, 64, cfg.features_per_sample)
    np.testing.assert_array_equal(xs[..., :-3].reshape(2, cfg.n_tokens, -1), cir_features(cir, base))
    np.testing.assert_array_equal(xs[..., -3:], cir_peaks(cir / np.abs(cir).reshape(2, -1).max(1)[:, None, None],
                                                           BETA))


def test_peaks_config_is_checked():
    with pytest.raises(ValueError, match="peak_features"):
        LearnModelConfig.preset("tiny", head="peaks")
    with pytest.raises(ValueError, match="bandwidth_hz / sampling_rate_hz"):
        LearnModelConfig.preset("tiny", peak_features=True, bandwidth_hz=200e6)
    cfg = LearnModelConfig.preset("cpu-peaks")
    assert cfg.head == "peaks" and cfg.rp_target == "path" and cfg.head_outputs == 3 * 208 + 1
    torch = pytest.importorskip("torch")
    from radiomap.learning.model import RangeNet

    n = sum(p.numel() for p in RangeNet(cfg).parameters())
    assert abs(n - cfg.n_parameters) <= 0.01 * n


torch = pytest.importorskip("torch")
torch.set_num_threads(1)

from radiomap.learning import RangeEstimator, LearnTrainConfig, train  # noqa: E402
from radiomap.learning.model import RangeNet, decode_peaks, peak_slots, peaks_loss, sample_length_m  # noqa: E402


def _out(cfg, logits, cand, base):
    return torch.cat([logits, cand, base], dim=-1)


def test_peak_slots_prefer_a_near_peak_else_the_nearest_sample():
    cfg = LearnModelConfig.preset("tiny", n_samples=16, n_directions=1, peak_features=True, head="peaks")
    base = torch.arange(16, dtype=torch.float32).repeat(1, 2, 1, 1)      # (1, 2, 1, 16)
    base[..., 5] = 5.4                                                      # a peak at 5.4 samples
    t = torch.tensor([[[5.2], [7.9]]]) * sample_length_m(cfg)               # BS at 5.2, RP at 7.9 samples
    s = peak_slots(base, t, cfg)
    assert s.tolist() == [[[5], [8]]]       # the peak within half a sample; else the nearest sample
    t2 = torch.tensor([[[6.1], [4.95]]]) * sample_length_m(cfg)
    assert peak_slots(base, t2, cfg).tolist() == [[[6], [5]]]   # 6.1 is 0.7 from the peak: the nearest sample


def test_decode_and_loss_of_the_pointer_head():
    cfg = LearnModelConfig.preset("tiny", n_samples=16, n_directions=3, peak_features=True, head="peaks")
    s = 16
    logits = torch.full((1, 2, 3, s + 1), -10.0)
    logits[0, 0, 1, 1 + 4] = 10.0       # BS in direction 1 at sample 4
    logits[0, 0, 0, 0] = logits[0, 0, 2, 0] = 5.0
    logits[0, 1, 0, 0] = 10.0           # RP: direction 0 empty, 1 at sample 9, 2 at sample 12
    logits[0, 1, 1, 1 + 9] = 10.0
    logits[0, 1, 2, 1 + 12] = 10.0
    base = torch.arange(s, dtype=torch.float32).expand(1, 2, 3, s).clone()
    cand = (base + 0.25) * sample_length_m(cfg)
    r = decode_peaks(_out(cfg, logits, cand, base), cfg)
    w = sample_length_m(cfg)
    np.testing.assert_allclose(r[0, 0].numpy(), [0, 4.25 * w, 0], rtol=1e-6)
    np.testing.assert_allclose(r[0, 1].numpy(), [0, 9.25 * w, 12.25 * w], rtol=1e-6)
    target = torch.tensor([[[0.0, 4.25 * w, 0.0], [0.0, 9.25 * w, 12.25 * w]]])
    mask = target > 0
    loss, parts = peaks_loss(_out(cfg, logits, cand, base), target, mask, cfg)
    assert parts["offset_bs"] == pytest.approx(0.0, abs=1e-6) and parts["offset_rp"] == pytest.approx(0.0, abs=1e-6)
    assert parts["bs"] < 1e-3 and parts["rp"] < 1e-3 and float(loss) < 0.01
    loss2, parts2 = peaks_loss(_out(cfg, logits, cand, base), target + 0.5 * w * mask, mask, cfg)
    assert parts2["offset_rp"] > 0.3                     # half a sample off: the offset term sees it
    with pytest.raises(ValueError, match="out must be"):
        peaks_loss(_out(cfg, logits, cand, base)[..., :-1], target, mask, cfg)


def _peak_toy(n=24, z=64, m=8, seed=0):
    """One LoS path at a random fractional delay d in [8, 20] and one RP path at d + [6, 30] samples; labels
    their path lengths d c T_s (BS range) and the RP's (``rp_target = "range"``, the RP range = its path length
    here) in direction bins 0-3 and 4-7."""
    rng = np.random.default_rng(seed)
    d_los = rng.uniform(8, 20, n)
    d_rp = d_los + rng.uniform(6, 30, n)
    cir = np.stack([_cir([a, b], [1.0, 0.3], z=z, seed=seed + i) for i, (a, b) in enumerate(zip(d_los, d_rp))])
    bs_r = np.zeros((n, m), np.float32)
    rp_r = np.zeros((n, m), np.float32)
    bs_r[np.arange(n), np.arange(n) % 4] = d_los * C_TS
    rp_r[np.arange(n), 4 + np.arange(n) % 4] = d_rp * C_TS
    return {"cir": cir.astype(np.complex64), "bs_range_m": bs_r, "bs_mask": bs_r > 0, "rp_range_m": rp_r,
            "rp_mask": rp_r > 0}


def test_pointer_head_reads_sub_sample_ranges(tmp_path):
    cfg = LearnModelConfig.preset("tiny", n_samples=64, n_directions=8, max_range_m=80.0, peak_features=True,
                                  head="peaks")
    data = _peak_toy()
    res = train(data, cfg, LearnTrainConfig.preset("tiny", epochs=60), tmp_path / "p.pt", progress=False)
    assert res.history[-1]["train_loss"] < 0.2 * res.history[0]["train_loss"]
    est = RangeEstimator.from_checkpoint(tmp_path / "p.pt", threads=1)     # through the checkpoint: it loads
    e = est(data["cir"])
    bs = np.sum(e.bs_range_m * e.bs_valid, 1)
    rp = np.sum(e.rp_range_m * data["rp_mask"], 1)
    true_bs, true_rp = data["bs_range_m"].sum(1), data["rp_range_m"].sum(1)
    # a quarter of a sample (0.3 m): far below what a regression or 2 m bins reach on 24 examples
    assert np.median(np.abs(bs - true_bs)) < 0.25 * C_TS and np.median(np.abs(rp - true_rp)) < 0.25 * C_TS


def test_peaks_head_refuses_paths_beyond_its_window(tmp_path):
    cfg = LearnModelConfig.preset("tiny", n_samples=64, n_directions=8, max_range_m=80.0, peak_features=True,
                                  head="peaks", input_samples=32)
    data = _peak_toy(n=4)            # RP paths up to sample 50: beyond the 32 samples read
    with pytest.raises(ValueError, match="raise learn_model.input_samples"):
        train(data, cfg, LearnTrainConfig.preset("tiny", epochs=1), tmp_path / "p.pt", progress=False)
