"""Configurations of the learned range network: its shape (:class:`LearnModelConfig`, TOML ``[learn_model]``)
and its training loop (:class:`LearnTrainConfig`, ``[learn_train]``), each with named presets.

Presets: ``paper`` is Table I (D 256, 8 heads, 4 + 4 layers, F 2048, one token per delay sample,
``reim``; AdamW 5e-4, batch 128, 200 epochs): 2.3 examples/s on 2 threads (``tools/bench_learn.py``), so it cannot be
trained on the 2-core machine this was written on (a GPU run: ``--device cuda``, mixed precision).
``cpu`` (the range-bin head): the ``cov`` input with ``input_gamma = 0.5`` over the first 208 delay
samples (every path of ``two_buildings`` arrives before sample 190), 8 samples per token (26 tokens),
D 64, 4 heads, 2 encoder layers + 1 decoder layer, F 128, ``head = "bins"`` (2 m range bins plus an
offset, cross entropy with the empty class weighted ``lambda = 0.5``), AdamW 2e-3 with batch 16 for 5
epochs (a quarter-epoch warm-up, cosine), trained by the reproduction on 48000 examples.
``tools/bench_learn.py`` measures 1.9x the examples per second of ``cpu-regress`` in the same run, so
its 5 epochs of 43200 take about 4.6 min at ``cpu-regress``'s pace on 2 idle cores (1993 s measured with
1 thread on a shared, loaded machine): UE RMSE 0.07 m, final Chamfer 1.55 m (the model shipped before
``cpu-mix``; README).
``cpu-mix`` is the ``cpu`` shape with ``bins_decode = "mean"`` (the posterior-mean range instead of the
most likely bin's), meant for the reproduction's ``--train-geometry randomised`` (half the examples on
random wall / cylinder variants of the scene): 775 s on the shared machine, UE RMSE 0.07 m, final Chamfer
1.09 m, curved building 2.22 m; with ``--epochs 10`` (1561 s) 0.08 m / 0.80 m / 1.91 m (shipped before ``cpu-path``);
``cpu-mix-1m`` the same with 1 m bins (its BS direction
did not train in 5 epochs). The figures of every variant are in the README's table.
``cpu-regress`` is the previous ``cpu`` preset (sigmoid
regression heads, all 400 samples as 50 tokens, 2 + 2 layers, 16 epochs, 838 s on 2 idle cores): UE
RMSE 0.72 m, final Chamfer 1.72 m. Its shape was chosen with a wall-clock cap of 840 s on 6000
examples (38 epochs); that model overfitted (validation loss 0.0109 against 0.0037 on the training
split); 24000 examples for 16 epochs did not (0.0044 / 0.0055). A fixed epoch count (no wall-clock
cap) makes the same seed give the same model on any machine with the same thread count
(``max_seconds`` and ``anneal_by_time`` remain available as options). ``tiny`` is for tests.
``cpu-path`` is ``cpu-mix`` with ``rp_target = "path"``: the RP head classifies the bistatic path length
``|RP - UE| + |BS - RP|`` (the RP path's delay in the CIR times c; 2 m bins up to 320 m) and the range is
computed on the UE-BS ellipse with the predicted BS (:func:`~radiomap.learning.model.path_to_range`).
5 epochs on the randomised geometry: final Chamfer 0.81 m (``cpu-mix`` 1.09 m), the error at 60-100 m
1.6 m (2.6 m for the 10-epoch ``cpu-mix``); with ``--epochs 10`` (1712 s on the shared machine) UE RMSE 0.07 m,
final Chamfer 0.59 m, curved building 1.27 m (shipped before ``cpu-peaks``). The conversion takes the BS direction at its bin centre, as the
alignment does (exact on the evaluation track, the BS straight behind the UE); on 500 random two_buildings
poses with the true labels the RP points lie 1.54 m (median) from the truth with the path target against
2.05 m with the range target, both from the UE placed with the bin-centre BS (README).
``cpu-peaks`` is the ``cpu`` shape with ``rp_target = "path"``, the CIR's peak structure appended to every
sample (``peak_features``: power in dB, local-maximum flag, sinc-interpolated fractional peak delay) and the
``peaks`` head: per direction query a pointer over the 208 delay samples plus an empty class, the range read
off the chosen sample's interpolated delay plus a learned correction of at most one sample. 5 epochs on the
randomised geometry (553 s): UE RMSE 0.03 m, final Chamfer 0.52 m (``cpu-path``'s 5 epochs: 0.81 m), curved
building 0.95 m; with ``--epochs 20`` (2010 s, one thread, load 2-3) 0.03 m / 0.36 m, curved 0.83 m; with
``--epochs 46 --batch-size 32 --lr 2.5e-3 --threads 2`` (2917 s) 0.03 m / 0.33 m, curved 0.65 m: the shipped
model (README).
``rp_target = "excess"`` (regress the RP's bistatic excess path length, the RP delay minus the LoS
delay, and convert it on the UE-BS ellipse) was tried for ``cpu`` and is not used by any preset:
after the same 840 s its validation RP range MAE was 6.6 m against 4.2 m for the plain range.
With the raw ``reim`` layout and batch 64 the RP ranges did not start to converge within that
budget (the validation RP loss stayed at the predict-the-mean level for 5 epochs); ``cov`` and
small batches did.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from ..config import register_config
from .features import INPUT_MODES, features_per_sample

__all__ = ["LearnModelConfig", "LearnTrainConfig", "RP_TARGETS", "HEADS", "BINS_DECODES", "replace", "MAX_PARAMETERS"]

MAX_PARAMETERS = 100_000_000
"""Largest network (parameters) a model configuration may describe (400 MB of float32; the paper's
Table I network has 11.7 million)."""

RP_TARGETS = ("range", "excess", "path")
"""What the RP head estimates (``LearnModelConfig.rp_target``)."""

HEADS = ("regress", "bins", "peaks")
"""Range heads (``LearnModelConfig.head``): ``regress`` (the paper's sigmoid regression), ``bins``
(classification over range bins plus an empty class, and an offset within the bin) or ``peaks`` (a pointer
over the delay samples plus an empty class: the range is the chosen sample's interpolated peak delay times
c plus a learned correction of at most one sample; needs ``peak_features``)."""

BINS_DECODES = ("argmax", "mean")
"""How the ``bins`` head's range is read (``LearnModelConfig.bins_decode``)."""


@register_config("learn_model")
@dataclass
class LearnModelConfig:
    """Network shape (Table I defaults: D 256, 8 heads, 4 + 4 layers, F 2048, sigmoid output).

    Attributes
    ----------
    n_samples : int
        CIR length Z (delay samples).
    input_samples : int
        Delay samples the network reads, from the first (0 = all ``n_samples``): on ``two_buildings`` every
        path arrives before sample 190 (a 230 m path at 245.76 MHz), so the rest of the CIR is noise.
    n_antennas : int
        UE antenna elements (2 x 2 = 4).
    n_directions : int
        Azimuth bins M (36 = 10 degree spacing), UE frame.
    input_mode : str
        One of :data:`radiomap.learning.features.INPUT_MODES`: ``reim`` (real and imaginary parts, 8
        features per sample), ``real`` (the paper's 4), ``abs`` (magnitudes), ``cov`` (antenna products, 16).
    patch : int
        Consecutive delay samples per token (1 = one token per sample as in the paper).
    input_gamma : float
        Amplitude compression exponent (1 = none).
    pos_init : str
        Initialisation of the learnable positional embedding: ``sin`` (sinusoidal, the delay is
        readable from the start) or ``random`` (N(0, 0.02)).
    d_model, n_heads, n_encoder_layers, n_decoder_layers, ff_dim : int
        Hidden width D, attention heads H, encoder layers L, decoder layers, feed-forward width F.
    dropout : float
        Dropout in the Transformer layers.
    max_range_m : float
        Sigmoid output scale [m]: ranges lie in (0, max_range_m).
    rp_target : str
        What the RP head regresses: ``range`` (the paper's eq. 10: the UE-RP range) or ``excess``
        (the bistatic excess path length ``|RP - UE| + |BS - RP| - |BS - UE|`` [m], read off the CIR as
        the RP delay minus the LoS delay; converted to the range on the UE-BS ellipse with the
        predicted BS, :func:`excess_to_range`) or ``path`` (the bistatic path length ``|RP - UE| + |BS - RP|``
        [m] itself, the RP path's delay in the CIR times c; converted the same way,
        :func:`~radiomap.learning.model.path_to_range`). ``excess`` and ``path`` targets reach twice
        ``max_range_m`` (:attr:`rp_scale_m`).
    head : str
        One of :data:`HEADS`. ``regress``: one sigmoid range per query (eq. 10). ``bins``: per query
        ``K + 1`` class logits (class 0 = no path in this direction, class ``k`` = range in
        ``[(k - 1) w, k w)``, ``K = ceil(max_range_m / w)``) and ``K`` sigmoid offsets within the bins;
        the range is ``(k* - 1 + offset[k*]) w`` for the most likely non-empty bin ``k*``
        (:func:`radiomap.learning.model.decode_bins`).
    range_bin_m : float
        Bin width ``w`` [m] of the ``bins`` head.
    bins_decode : str
        How the ``bins`` head's range is read (:data:`BINS_DECODES`): ``argmax`` (the most likely bin and
        its offset) or ``mean`` (the posterior mean of the range over the non-empty bins, each bin at its
        centre plus its offset: the least-squares estimate under the network's own bin probabilities).
        The ``peaks`` head always reads its most likely sample.
    peak_features : bool
        Append the CIR's peak structure to every sample's values (:func:`radiomap.learning.features.cir_peaks`:
        power in dB, local-maximum flag, fractional peak offset).
    sampling_rate_hz, bandwidth_hz : float
        The CIR's sampling rate and pulse bandwidth [Hz] (those of the training data): the peak offsets
        need ``B T_s`` and the ``peaks`` head turns delay samples into path lengths with ``c T_s``.
    """

    __config_bounds__ = {"n_samples": (1, 100_000), "input_samples": (0, 100_000), "n_antennas": (1, 1024), "n_directions": (1, 3600),
                         "patch": (1, 100_000), "d_model": (1, 8192), "n_heads": (1, 256), "n_encoder_layers": (1, 64),
                         "n_decoder_layers": (1, 64), "ff_dim": (1, 65536), "max_range_m": (1e-3, 1e7),
                         "range_bin_m": (1e-3, 1e7), "sampling_rate_hz": (1.0, 1e12), "bandwidth_hz": (1.0, 1e12)}

    n_samples: int = 400
    input_samples: int = 0
    n_antennas: int = 4
    n_directions: int = 36
    input_mode: str = "reim"
    patch: int = 1
    input_gamma: float = 1.0
    pos_init: str = "sin"
    d_model: int = 256
    n_heads: int = 8
    n_encoder_layers: int = 4
    n_decoder_layers: int = 4
    ff_dim: int = 2048
    dropout: float = 0.1
    max_range_m: float = 160.0
    rp_target: str = "range"
    head: str = "regress"
    range_bin_m: float = 2.0
    bins_decode: str = "argmax"
    peak_features: bool = False
    sampling_rate_hz: float = 245.76e6
    bandwidth_hz: float = 100e6

    def __post_init__(self) -> None:
        if self.head == "peaks" and not self.peak_features:
            raise ValueError("head 'peaks' needs peak_features = true (its ranges are the peaks' interpolated delays)")
        if self.peak_features and not 0 < self.bandwidth_hz / self.sampling_rate_hz < 2.0 / 3.0:
            raise ValueError(f"peak_features needs bandwidth_hz / sampling_rate_hz in (0, 2/3); got "
                             f"{self.bandwidth_hz} / {self.sampling_rate_hz}")
        if self.bins_decode not in BINS_DECODES:
            raise ValueError(f"bins_decode must be one of {BINS_DECODES}; got {self.bins_decode!r}")
        if self.head not in HEADS:
            raise ValueError(f"head must be one of {HEADS}; got {self.head!r}")
        if not (math.isfinite(self.range_bin_m) and 0 < self.range_bin_m <= self.max_range_m):
            raise ValueError(f"range_bin_m must be in (0, max_range_m = {self.max_range_m}]; got {self.range_bin_m}")
        if self.rp_target not in RP_TARGETS:
            raise ValueError(f"rp_target must be one of {RP_TARGETS}; got {self.rp_target!r}")
        if self.input_mode not in INPUT_MODES:
            raise ValueError(f"input_mode must be one of {INPUT_MODES}; got {self.input_mode!r}")
        for k in ("n_samples", "n_antennas", "n_directions", "patch", "d_model", "n_heads", "n_encoder_layers",
                  "n_decoder_layers", "ff_dim"):
            if int(getattr(self, k)) < 1:
                raise ValueError(f"{k} must be >= 1; got {getattr(self, k)}")
        if not 0 <= self.input_samples <= self.n_samples:
            raise ValueError(f"input_samples must be in [0, n_samples = {self.n_samples}]; got {self.input_samples}")
        if self.used_samples % self.patch:
            raise ValueError(f"patch must divide the samples read (input_samples, or n_samples when 0); got patch "
                             f"{self.patch} and {self.used_samples} samples")
        if self.d_model % self.n_heads:
            raise ValueError(f"n_heads must divide d_model; got {self.n_heads} and {self.d_model}")
        if not 0 < self.input_gamma <= 1:
            raise ValueError(f"input_gamma must be in (0, 1]; got {self.input_gamma}")
        if self.pos_init not in ("sin", "random"):
            raise ValueError(f"pos_init must be 'sin' or 'random'; got {self.pos_init!r}")
        if not self.max_range_m > 0:
            raise ValueError(f"max_range_m must be > 0; got {self.max_range_m}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1); got {self.dropout}")
        if self.n_parameters > MAX_PARAMETERS:
            raise ValueError(f"the configuration describes about {self.n_parameters:.3g} network parameters; the "
                             f"limit is {MAX_PARAMETERS:.3g} (MAX_PARAMETERS)")

    @property
    def n_parameters(self) -> int:
        """Parameters of the network this configuration describes (within 1 % of the exact count)."""
        d, f = int(self.d_model), int(self.ff_dim)
        enc = 4 * d * d + 2 * d * f + 9 * d + f
        dec = 8 * d * d + 2 * d * f + 15 * d + f
        if self.head == "peaks":   # query and key projections, slot-feature embedding, empty logit
            kd = self.pointer_dim
            head = 4 * (d + 1) * kd + 2 * (d + 1) * self.patch * kd + 2 * (4 * kd) + 2 * (d + 1)
        else:
            head = 2 * (d + 1) * self.head_outputs
        return int(self.patch * self.features_per_sample * d + self.n_tokens * d + self.n_encoder_layers * enc
                   + self.n_decoder_layers * dec + 2 * self.n_directions * d + 4 * d + head)

    @property
    def rp_scale_m(self) -> float:
        """Largest RP target [m]: ``max_range_m`` for ``rp_target = "range"``, twice that for ``excess`` and
        ``path`` (the excess ``|p - u| + |b - p| - |b - u|`` is at most ``2 |p - u|``, the path length at most
        ``2 |p - u| + |b - u|``; both heads of a ``bins`` network share this bin grid)."""
        return float(self.max_range_m) * (1.0 if self.rp_target == "range" else 2.0)

    @property
    def n_range_bins(self) -> int:
        """Range bins ``K`` of the ``bins`` head (``ceil(rp_scale_m / range_bin_m)``; 0 for ``regress``)."""
        return int(math.ceil(self.rp_scale_m / self.range_bin_m - 1e-9)) if self.head == "bins" else 0

    @property
    def head_outputs(self) -> int:
        """Outputs per query of each head: 1 (``regress``), ``2 K + 1`` (``bins``: logits, offsets) or ``3 S + 1``
        (``peaks``: the empty logit and S sample logits, S candidate ranges [m], S interpolated delays [samples];
        S = ``used_samples``)."""
        if self.head == "peaks":
            return 3 * self.used_samples + 1
        return 2 * self.n_range_bins + 1 if self.head == "bins" else 1

    @property
    def pointer_dim(self) -> int:
        """Width of the ``peaks`` head's query and key vectors (``d_model / 2``, at least 8)."""
        return max(8, int(self.d_model) // 2)

    @property
    def features_per_sample(self) -> int:
        """Input values per delay sample (:func:`radiomap.learning.features.features_per_sample`)."""
        return features_per_sample(self.input_mode, self.n_antennas, self.peak_features)

    @property
    def n_tokens(self) -> int:
        """Tokens per CIR: ``used_samples / patch``."""
        return self.used_samples // self.patch

    @property
    def used_samples(self) -> int:
        """Delay samples the network reads: ``input_samples``, or ``n_samples`` when that is 0."""
        return int(self.input_samples) or int(self.n_samples)

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> "LearnModelConfig":
        """``paper`` (Table I), ``cpu`` (small: trains in minutes on 2 cores), ``cpu-mix`` / ``cpu-mix-1m`` (the cpu
        shape with the posterior-mean read-out, 2 m / 1 m bins), ``cpu-path`` (the RP head over the bistatic path
        length), ``cpu-peaks`` (``cpu-path`` with the peak features and the pointer head), ``cpu-regress`` or
        ``tiny`` (tests), with overrides."""
        # 26 tokens of 8 samples, D 64, 2 + 1 layers, range bins: a few hundredths of the paper's compute.
        cpu = dict(patch=8, input_samples=208, input_mode="cov", input_gamma=0.5, d_model=64, n_heads=4,
                   n_encoder_layers=2, n_decoder_layers=1, ff_dim=128, dropout=0.0, head="bins", range_bin_m=2.0)
        presets = {
            "paper": dict(),
            "cpu": cpu,
            # the cpu shape with the posterior-mean range read-out (trained on the randomised geometry)
            "cpu-mix": {**cpu, "bins_decode": "mean"},
            "cpu-mix-1m": {**cpu, "bins_decode": "mean", "range_bin_m": 1.0},
            # cpu-mix with the RP head over the bistatic path length (the RP path's delay), converted to the range
            "cpu-path": {**cpu, "bins_decode": "mean", "rp_target": "path"},
            # cpu-path with the CIR's peak structure in every token and the pointer head over the delay samples
            "cpu-peaks": {**cpu, "rp_target": "path", "peak_features": True, "head": "peaks"},
            # the cpu preset before the range-bin head (UE RMSE 0.72 m, final Chamfer 1.72 m; 838 s on 2 idle cores)
            "cpu-regress": dict(patch=8, input_mode="cov", input_gamma=0.5, d_model=64, n_heads=4, n_encoder_layers=2,
                                n_decoder_layers=2, ff_dim=128, dropout=0.0),
            "tiny": dict(patch=8, d_model=16, n_heads=2, n_encoder_layers=1, n_decoder_layers=1, ff_dim=32,
                         dropout=0.0),
        }
        if name not in presets:
            raise ValueError(f"unknown model preset {name!r}; expected one of {sorted(presets)}")
        return cls(**{**presets[name], **overrides})


@register_config("learn_train")
@dataclass
class LearnTrainConfig:
    """Training loop (Table I defaults: AdamW, 5e-4, batch 128, 200 epochs; lambda 0.5).

    Attributes
    ----------
    epochs, batch_size : int
    lr, weight_decay : float
        AdamW learning rate and weight decay.
    warmup_epochs : float
        Linear warm-up, then cosine decay to ``lr * min_lr_ratio`` (``schedule = "cosine"``) or constant.
    empty_weight : float
        ``lambda`` of eq. 16 (for the ``bins`` head: the weight of the empty directions' cross entropy).
    offset_weight : float
        Weight of the in-bin offset term of the ``bins`` head's loss (:func:`radiomap.learning.model.bins_loss`).
    grad_clip : float
        Gradient-norm clip (0 = off).
    val_fraction : float
        Share of the dataset held out for validation (and for choosing the validity threshold).
    seed : int
        Seeds the split, the shuffling and the initialisation.
    threads : int
        ``torch.set_num_threads`` during training (0 = leave as is).
    max_seconds : float
        Stop after the epoch during which this wall time is passed (0 = no limit).
    anneal_by_time : bool
        With ``max_seconds``: the cosine schedule advances by the larger of the step share and the
        wall-time share, so the learning rate is annealed when the time limit stops training early
        (on a loaded machine). Makes the result depend on the machine's speed.
    """

    __config_bounds__ = {"epochs": (1, 100_000), "batch_size": (1, 65536), "threads": (0, 1024),
                         "warmup_epochs": (0.0, 100_000.0), "max_seconds": (0.0, 1e9), "grad_clip": (0.0, 1e9),
                         "weight_decay": (0.0, 1e3), "lr": (0.0, 1e3), "min_lr_ratio": (0.0, 1.0)}

    epochs: int = 200
    batch_size: int = 128
    lr: float = 5e-4
    weight_decay: float = 0.01
    warmup_epochs: float = 2.0
    schedule: str = "cosine"
    min_lr_ratio: float = 0.02
    empty_weight: float = 0.5
    offset_weight: float = 1.0
    grad_clip: float = 1.0
    val_fraction: float = 0.1
    seed: int = 0
    threads: int = 2
    max_seconds: float = 0.0
    anneal_by_time: bool = False

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1:
            raise ValueError(f"epochs and batch_size must be >= 1; got {self.epochs} and {self.batch_size}")
        if not self.lr > 0:
            raise ValueError(f"lr must be > 0; got {self.lr}")
        if self.schedule not in ("cosine", "constant"):
            raise ValueError(f"schedule must be 'cosine' or 'constant'; got {self.schedule!r}")
        if not 0.0 <= self.val_fraction < 1.0:
            raise ValueError(f"val_fraction must be in [0, 1); got {self.val_fraction}")
        if not self.offset_weight >= 0:
            raise ValueError(f"offset_weight must be >= 0; got {self.offset_weight}")
        if self.empty_weight < 0:
            raise ValueError(f"empty_weight must be >= 0; got {self.empty_weight}")

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> "LearnTrainConfig":
        """``paper`` (Table I), ``cpu`` (16 epochs of batch 16, 2 threads) or ``tiny`` (tests), with overrides."""
        presets = {
            "paper": dict(),
            # small batches: on 2 cores the number of optimiser steps, not samples, limits convergence
            # a fixed epoch count (no wall-clock cap) so that the same seed gives the same model on any
            # machine; 16 epochs of 24000 examples (21600 trained on) take 838 s on 2 idle cores
            "cpu": (cpu := dict(epochs=5, batch_size=16, lr=2e-3, warmup_epochs=0.25, threads=2)),
            "cpu-mix": cpu,
            "cpu-mix-1m": cpu,
            "cpu-path": cpu,
            "cpu-peaks": cpu,
            "cpu-regress": dict(epochs=16, batch_size=16, lr=2e-3, warmup_epochs=1.0, threads=2),
            "tiny": dict(epochs=200, batch_size=8, lr=3e-3, warmup_epochs=0.0, schedule="constant",
                         val_fraction=0.0, grad_clip=0.0, weight_decay=0.0),
        }
        if name not in presets:
            raise ValueError(f"unknown training preset {name!r}; expected one of {sorted(presets)}")
        return cls(**{**presets[name], **overrides})


def replace(cfg: Any, **kw: Any) -> Any:
    """``dataclasses.replace`` re-export for configs."""
    return dataclasses.replace(cfg, **kw)
