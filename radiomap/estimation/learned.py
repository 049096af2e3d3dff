"""Learned UE-centric radio sensing network (radio point cloud paper, section III-A, Table I).

A Transformer encoder reads a multi-antenna CIR (Z delay samples x 4 antennas of the UE's 2x2
array) and a decoder with ``2 M`` learnable direction queries (M = 36 azimuths, 10 degrees apart,
in the UE frame: M for the BS, M for reflection points) regresses one range per query:

* input embedding (eqs. 4-6): one token per delay sample (``patch`` consecutive samples per token
  when ``patch > 1``); a token holds the 4 antennas' values. The paper's Table I gives a real
  400 x 4 input; its text does not say how the complex CIR becomes real. ``input_mode = "reim"``
  (the default) keeps phase: a token holds real and imaginary parts, 8 values, embedded 8 -> D;
  ``"real"`` is the paper's literal 4 -> D on the real part; ``"abs"`` uses magnitudes only (no
  angle information across antennas, for ablations); ``"cov"`` holds the per-sample antenna products
  ``h_m h_n^*`` (4 powers and the real and imaginary parts of the 6 cross terms, 16 values): they
  do not depend on the common carrier phase of a path and carry its direction directly. Every CIR
  is scaled by its largest magnitude first (per example), so the network never sees the absolute
  path loss, then optionally compressed in amplitude, ``h |h|^(gamma - 1)`` (``input_gamma``; phase
  kept), so that RP paths 15-30 dB below the LoS are not lost next to it.
* learnable positional embedding (Z x D), a pre-norm Transformer encoder (L layers, H heads,
  feed-forward F) and a Transformer decoder (eq. 8) whose queries are the 2 M direction queries.
* regression heads (eq. 10) with a sigmoid output scaled to ``max_range_m``.
* loss (eqs. 16-18): masked MSE over the valid BS and RP directions plus ``lambda`` times the mean
  squared prediction over the empty directions (``lambda = 0.5``); ranges enter the loss in units
  of ``max_range_m`` (the same objective up to a constant factor).
* detection (not specified by the paper, which reconstructs "only directions with valid paths"):
  the BS is the single direction with the largest BS range (eq. 11's single-BS case); an RP
  direction is valid where its range exceeds a threshold chosen after training on the validation
  split (largest F1 score of detection against the masks).

Presets: ``paper`` is Table I (D 256, 8 heads, 4 + 4 layers, F 2048, one token per delay sample,
``reim``; AdamW 5e-4, batch 128, 200 epochs): 2.3 examples/s on 2 threads (``tools/bench_learn.py``), so it cannot be
trained on the 2-core machine this was written on. ``cpu`` trains in about 14 minutes on 2 idle
cores (838 s measured, 24000 examples): 8 delay samples per token (50 tokens), the ``cov`` input with
``input_gamma = 0.5``, D 64, 4 heads, 2 + 2 layers, F 128, AdamW 2e-3 with batch 16 for 16 epochs with
a cosine schedule, 2 torch threads. The shape was chosen with a wall-clock cap of 840 s on 6000
examples (38 epochs); that model overfitted (validation loss 0.0109 against 0.0037 on the training
split, validation BS loss rising after epoch 21). Data is cheap (24000 examples in 6 s), so the
preset now sees 4 x the examples for fewer epochs: validation loss 0.0061 after 10 epochs (no gap to
the training loss), and on the evaluation trajectory UE RMSE 1.15 -> 0.72 m and final Chamfer 2.02
-> 1.72 m after 16 epochs. A fixed epoch count (no wall-clock cap) makes the same seed give the same
model on any machine with the same thread count (``max_seconds`` and ``anneal_by_time`` remain
available as options).
``rp_target = "excess"`` (regress the RP's bistatic excess path length, the RP delay minus the LoS
delay, and convert it on the UE-BS ellipse) was tried for ``cpu`` and is not used by any preset:
after the same 840 s its validation RP range MAE was 6.6 m against 4.2 m for the plain range.
With the raw ``reim`` layout and batch 64 the RP ranges did not start to converge within that
budget (the validation RP loss stayed at the predict-the-mean level for 5 epochs); ``cov`` and
small batches did.

Usage::

    from radiomap.estimation.learned import (LearnModelConfig, LearnTrainConfig, train, RangeEstimator,
                                             load_checkpoint)
    result = train(dataset, LearnModelConfig.preset("cpu"), LearnTrainConfig.preset("cpu"), "model.pt")
    est = RangeEstimator.from_checkpoint("model.pt")
    ranges = est(cirs)                       # RangeEstimates: bs_range_m (N, M), rp_range_m (N, M), ...

Checkpoint format (``torch.save`` dict, written atomically): ``format = "radiomap.learned"``,
``version``, ``model_config`` / ``train_config`` / ``data_info`` (plain dicts), ``model`` (state dict),
``optimizer``, ``scheduler``, ``epoch`` (epochs completed), ``history`` (per-epoch losses),
``valid_threshold_m``, ``rng`` (torch RNG state), ``train_seconds``.
"""
from __future__ import annotations

import dataclasses
import logging
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..config import config_from_dict, config_to_dict, register_config
from ..io import atomic_path, load_npz, save_npz

__all__ = ["excess_labels", "excess_to_range", "LearnModelConfig", "LearnTrainConfig", "RangeNet", "range_loss", "cir_features", "train",
           "TrainResult", "RangeEstimator", "RangeEstimates", "load_checkpoint", "CheckpointError",
           "direction_grid", "CHECKPOINT_FORMAT", "train_step"]

log = logging.getLogger(__name__)

CHECKPOINT_FORMAT = "radiomap.learned"
CHECKPOINT_VERSION = 1
INPUT_MODES = ("reim", "real", "abs", "cov")
RP_TARGETS = ("range", "excess")


class CheckpointError(ValueError):
    """A checkpoint file is missing, unreadable, or was made with another configuration."""


def direction_grid(n_directions: int = 36) -> np.ndarray:
    """Direction bin centres ``theta_i = 2 pi i / M`` [rad] in the UE frame (azimuth from the heading, CCW).

    Returns
    -------
    (M,) float64
    """
    if n_directions < 1:
        raise ValueError(f"n_directions must be >= 1; got {n_directions}")
    return 2.0 * np.pi * np.arange(n_directions) / n_directions


@register_config("learn_model")
@dataclass
class LearnModelConfig:
    """Network shape (Table I defaults: D 256, 8 heads, 4 + 4 layers, F 2048, sigmoid output).

    Attributes
    ----------
    n_samples : int
        CIR length Z (delay samples).
    n_antennas : int
        UE antenna elements (2 x 2 = 4).
    n_directions : int
        Azimuth bins M (36 = 10 degree spacing), UE frame.
    input_mode : str
        ``reim`` (real and imaginary parts, 8 features per token), ``real`` (the paper's 4), ``abs``.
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
        predicted BS, :func:`excess_to_range`).
    """

    n_samples: int = 400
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

    def __post_init__(self) -> None:
        if self.rp_target not in RP_TARGETS:
            raise ValueError(f"rp_target must be one of {RP_TARGETS}; got {self.rp_target!r}")
        if self.input_mode not in INPUT_MODES:
            raise ValueError(f"input_mode must be one of {INPUT_MODES}; got {self.input_mode!r}")
        for k in ("n_samples", "n_antennas", "n_directions", "patch", "d_model", "n_heads", "n_encoder_layers",
                  "n_decoder_layers", "ff_dim"):
            if int(getattr(self, k)) < 1:
                raise ValueError(f"{k} must be >= 1; got {getattr(self, k)}")
        if self.n_samples % self.patch:
            raise ValueError(f"patch must divide n_samples; got patch {self.patch} and n_samples {self.n_samples}")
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

    @property
    def features_per_sample(self) -> int:
        a = self.n_antennas
        return {"reim": 2 * a, "real": a, "abs": a, "cov": a * a}[self.input_mode]

    @property
    def n_tokens(self) -> int:
        return self.n_samples // self.patch

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> "LearnModelConfig":
        """``paper`` (Table I) or ``cpu`` (small: trains in minutes on 2 cores), with overrides."""
        presets = {
            "paper": dict(),
            # 50 tokens of 8 samples, D 64, 2 + 2 layers: a few hundredths of the paper's compute.
            "cpu": dict(patch=8, input_mode="cov", input_gamma=0.5, d_model=64, n_heads=4, n_encoder_layers=2,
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
        ``lambda`` of eq. 16.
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

    epochs: int = 200
    batch_size: int = 128
    lr: float = 5e-4
    weight_decay: float = 0.01
    warmup_epochs: float = 2.0
    schedule: str = "cosine"
    min_lr_ratio: float = 0.02
    empty_weight: float = 0.5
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
        if self.empty_weight < 0:
            raise ValueError(f"empty_weight must be >= 0; got {self.empty_weight}")

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> "LearnTrainConfig":
        presets = {
            "paper": dict(),
            # small batches: on 2 cores the number of optimiser steps, not samples, limits convergence
            # a fixed epoch count (no wall-clock cap) so that the same seed gives the same model on any
            # machine; 16 epochs of 24000 examples (21600 trained on) take 838 s on 2 idle cores
            "cpu": dict(epochs=16, batch_size=16, lr=2e-3, warmup_epochs=1.0, threads=2),
            "tiny": dict(epochs=200, batch_size=8, lr=3e-3, warmup_epochs=0.0, schedule="constant",
                         val_fraction=0.0, grad_clip=0.0, weight_decay=0.0),
        }
        if name not in presets:
            raise ValueError(f"unknown training preset {name!r}; expected one of {sorted(presets)}")
        return cls(**{**presets[name], **overrides})


# --------------------------------------------------------------------------- features
def _check_cirs(cirs: np.ndarray, n_samples: int, n_antennas: int) -> np.ndarray:
    c = np.asarray(cirs)
    if c.ndim == 2:
        c = c[None]
    if c.ndim != 3 or c.shape[1:] != (n_samples, n_antennas):
        raise ValueError(f"CIRs must be (N, {n_samples}, {n_antennas}) complex (N examples, Z delay samples, "
                         f"antennas); got {np.shape(cirs)}")
    if not np.iscomplexobj(c):
        raise ValueError(f"CIRs must be complex; got dtype {c.dtype}")
    if not np.all(np.isfinite(c)):
        raise ValueError("CIRs must be finite; got NaN or inf")
    return c


def cir_features(cirs: np.ndarray, cfg: LearnModelConfig) -> np.ndarray:
    """Network input tokens from complex CIRs.

    Parameters
    ----------
    cirs : (N, Z, A) complex
        Discrete-time CIRs (eq. 3) of the A UE antennas, columns as in eq. 4.
    cfg : LearnModelConfig

    Returns
    -------
    (N, Z / patch, patch * F) float32
        Per-example normalised (largest magnitude 1) features: F = 2A (re, im) for ``reim``,
        A for ``real`` and ``abs``, A^2 for ``cov`` (powers, then re and im of the cross products).
    """
    c = _check_cirs(cirs, cfg.n_samples, cfg.n_antennas)
    scale = np.abs(c).reshape(len(c), -1).max(axis=1)
    scale[scale == 0] = 1.0
    c = c / scale[:, None, None]
    if cfg.input_gamma != 1.0:
        mag = np.abs(c)
        c = c * np.where(mag > 0, mag, 1.0) ** (cfg.input_gamma - 1.0)
    if cfg.input_mode == "cov":
        a = c.shape[-1]
        iu, ju = np.triu_indices(a, 1)
        cross = c[..., iu] * np.conj(c[..., ju])
        x = np.concatenate([np.abs(c) ** 2, cross.real, cross.imag], axis=-1)
    elif cfg.input_mode == "reim":
        x = np.concatenate([c.real, c.imag], axis=-1)
    elif cfg.input_mode == "real":
        x = c.real
    else:
        x = np.abs(c)
    x = x.astype(np.float32)
    return x.reshape(len(c), cfg.n_tokens, cfg.patch * x.shape[-1])


# --------------------------------------------------------------------------- model
def _torch():
    import torch

    return torch


def _build_module_classes():
    torch = _torch()
    nn = torch.nn

    class _RangeNet(nn.Module):
        """Encoder-decoder range network; ``forward(x (B, T, F)) -> (B, 2, M)`` ranges [m] (BS, RP)."""

        def __init__(self, cfg: LearnModelConfig) -> None:
            super().__init__()
            self.cfg = cfg
            d = cfg.d_model
            self.embed = nn.Linear(cfg.patch * cfg.features_per_sample, d)
            if cfg.pos_init == "sin":
                pos = torch.arange(cfg.n_tokens, dtype=torch.float32)[:, None]
                freq = torch.exp(-math.log(1e4) * torch.arange(0, d, 2, dtype=torch.float32) / d)
                pe = torch.zeros(cfg.n_tokens, d)
                pe[:, 0::2] = torch.sin(pos * freq)
                pe[:, 1::2] = torch.cos(pos * freq)[:, : d // 2]
                self.pos = nn.Parameter(pe[None])
            else:
                self.pos = nn.Parameter(torch.randn(1, cfg.n_tokens, d) * 0.02)
            enc = nn.TransformerEncoderLayer(d, cfg.n_heads, cfg.ff_dim, cfg.dropout, batch_first=True,
                                             norm_first=True)
            self.encoder = nn.TransformerEncoder(enc, cfg.n_encoder_layers, norm=nn.LayerNorm(d),
                                                 enable_nested_tensor=False)
            dec = nn.TransformerDecoderLayer(d, cfg.n_heads, cfg.ff_dim, cfg.dropout, batch_first=True,
                                             norm_first=True)
            self.decoder = nn.TransformerDecoder(dec, cfg.n_decoder_layers, norm=nn.LayerNorm(d))
            self.queries = nn.Parameter(torch.randn(2 * cfg.n_directions, d) * 0.02)
            self.head_bs = nn.Linear(d, 1)
            self.head_rp = nn.Linear(d, 1)

        def forward(self, x):
            if x.ndim != 3 or x.shape[1:] != (self.cfg.n_tokens, self.embed.in_features):
                raise ValueError(f"input must be (B, {self.cfg.n_tokens}, {self.embed.in_features}); "
                                 f"got {tuple(x.shape)}")
            e = self.encoder(self.embed(x) + self.pos)
            q = self.queries.unsqueeze(0).expand(x.shape[0], -1, -1)
            h = self.decoder(q, e)  # (B, 2M, D)
            m = self.cfg.n_directions
            r_bs = self.head_bs(h[:, :m]).squeeze(-1)
            r_rp = self.head_rp(h[:, m:]).squeeze(-1)
            scale = torch.tensor(output_scales(self.cfg), dtype=r_bs.dtype)[None, :, None]
            return torch.sigmoid(torch.stack([r_bs, r_rp], dim=1)) * scale

    return _RangeNet


_CLASSES: dict[str, type] = {}


def output_scales(cfg: LearnModelConfig) -> tuple[float, float]:
    """Sigmoid output scales [m] of the (BS, RP) heads: ``max_range_m``, and for the RP head with
    ``rp_target = "excess"`` twice that (the excess ``|p - u| + |b - p| - |b - u|`` is at most ``2 |p - u|``)."""
    m = float(cfg.max_range_m)
    return (m, 2.0 * m if cfg.rp_target == "excess" else m)


def RangeNet(cfg: LearnModelConfig):  # noqa: N802 (factory keeps torch import lazy)
    """Build the range network (a ``torch.nn.Module``) for ``cfg``.

    ``module(x)`` takes features (B, Z / patch, patch * F) from :func:`cir_features` and returns
    (B, 2, M) ranges [m]: ``[:, 0]`` towards the BS, ``[:, 1]`` towards a reflection point, for the
    M directions of :func:`direction_grid` (UE frame).
    """
    if "net" not in _CLASSES:
        _CLASSES["net"] = _build_module_classes()
    return _CLASSES["net"](cfg)


def range_loss(pred, target, mask, max_range_m: float, empty_weight: float = 0.5):
    """Eqs. 16-18: masked MSE plus ``lambda`` x empty-direction penalty.

    Parameters
    ----------
    pred, target : (B, 2, M) torch.Tensor
        Predicted and true ranges [m]; channel 0 = BS, 1 = RP. Targets at masked-out directions
        are ignored (they may be anything finite or NaN).
    mask : (B, 2, M) torch.BoolTensor
        True where a BS / RP path exists in that direction.
    max_range_m : float or (2,) float
        Ranges are divided by this (per channel BS, RP) before squaring.
    empty_weight : float
        ``lambda``.

    Returns
    -------
    total : torch scalar
    parts : dict of floats ``bs``, ``rp``, ``empty_bs``, ``empty_rp`` (each a masked mean; 0 when empty).
    """
    torch = _torch()
    if pred.shape != target.shape or pred.shape != mask.shape or pred.ndim != 3 or pred.shape[1] != 2:
        raise ValueError(f"pred, target and mask must all be (B, 2, M); got {tuple(pred.shape)}, "
                         f"{tuple(target.shape)}, {tuple(mask.shape)}")
    mask = mask.bool()
    sc = torch.as_tensor(np.broadcast_to(np.asarray(max_range_m, dtype=np.float64), (2,)).copy(),
                         dtype=pred.dtype)[None, :, None]
    p = pred / sc
    t = torch.where(mask, target, torch.zeros_like(target)) / sc
    sq_valid = torch.where(mask, (p - t) ** 2, torch.zeros_like(p))
    sq_empty = torch.where(mask, torch.zeros_like(p), p ** 2)
    n_valid = mask.sum(dim=(0, 2)).clamp(min=1)
    n_empty = (~mask).sum(dim=(0, 2)).clamp(min=1)
    reg = sq_valid.sum(dim=(0, 2)) / n_valid      # (2,) BS, RP
    emp = sq_empty.sum(dim=(0, 2)) / n_empty
    total = reg.sum() + empty_weight * emp.sum()
    r, e = reg.detach(), emp.detach()
    parts = {"bs": float(r[0]), "rp": float(r[1]), "empty_bs": float(e[0]), "empty_rp": float(e[1])}
    return total, parts


# --------------------------------------------------------------------------- datasets
def _dataset_arrays(data: Any) -> dict[str, np.ndarray]:
    """Accept a dataset object (``.arrays()``), a mapping or an npz path; return the needed arrays."""
    if isinstance(data, (str, os.PathLike)):
        from .learned_data import LearnDataset

        data = LearnDataset.load(data)
    if hasattr(data, "arrays"):
        geo = {"bs_position": data.bs_position} if hasattr(data, "bs_position") else {}
        data = data.arrays() | geo
    need = ("cir", "bs_range_m", "bs_mask", "rp_range_m", "rp_mask")
    missing = [k for k in need if k not in data]
    if missing:
        raise ValueError(f"dataset is missing arrays {missing}; got {sorted(data)}")
    n = len(data["cir"])
    if n == 0:
        raise ValueError("dataset is empty: 0 examples; got cir of shape "
                         f"{np.shape(data['cir'])}")
    for k in need[1:]:
        if np.shape(data[k])[0] != n:
            raise ValueError(f"dataset arrays disagree in length: cir has {n}, {k} has {np.shape(data[k])[0]}")
    return data


def _targets(data: dict[str, np.ndarray], cfg: LearnModelConfig) -> tuple[np.ndarray, np.ndarray]:
    m = cfg.n_directions
    for k in ("bs_range_m", "rp_range_m", "bs_mask", "rp_mask"):
        if np.shape(data[k])[1:] != (m,):
            raise ValueError(f"dataset {k} must be (N, {m}) for {m} directions; got {np.shape(data[k])}")
    target = np.stack([data["bs_range_m"], data["rp_range_m"]], axis=1).astype(np.float32)
    mask = np.stack([data["bs_mask"], data["rp_mask"]], axis=1).astype(bool)
    target = np.where(mask, np.nan_to_num(target, nan=0.0), 0.0).astype(np.float32)
    if cfg.rp_target == "excess":
        target[:, 1] = np.where(mask[:, 1], excess_labels(data), 0.0)
    for ch, sc in enumerate(output_scales(cfg)):
        if np.any(target[:, ch][mask[:, ch]] >= sc):
            raise ValueError(f"dataset ranges reach {float(target[:, ch][mask[:, ch]].max()):.1f} m, not below the "
                             f"output scale {sc} m (max_range_m {cfg.max_range_m} m): raise learn_model.max_range_m")
    return target, mask


def excess_labels(data: dict[str, np.ndarray]) -> np.ndarray:
    """(N, M) float32 bistatic excess path lengths ``|p - u| + |b - p| - |b - u|`` [m] of the labelled RPs.

    ``data`` needs ``rp_points`` (N, M, 3) (NaN where no RP), ``ue_positions`` (N, 3) and ``bs_position``
    (3,), world frame [m]; 0 where there is no RP.
    """
    missing = [k for k in ("rp_points", "ue_positions", "bs_position") if k not in data]
    if missing:
        raise ValueError(f"rp_target 'excess' needs the dataset geometry {missing}; got arrays {sorted(data)}")
    p = np.asarray(data["rp_points"], dtype=np.float64)
    u = np.asarray(data["ue_positions"], dtype=np.float64)
    b = np.asarray(data["bs_position"], dtype=np.float64).reshape(3)
    if p.ndim != 3 or p.shape[2] != 3 or u.shape != (len(p), 3):
        raise ValueError(f"rp_points must be (N, M, 3) and ue_positions (N, 3); got {p.shape} and {u.shape}")
    ex = (np.linalg.norm(p - u[:, None], axis=2) + np.linalg.norm(b - p, axis=2)
          - np.linalg.norm(b - u, axis=1)[:, None])
    return np.where(np.isfinite(ex), np.maximum(ex, 0.0), 0.0).astype(np.float32)


def excess_to_range(bs_range_m: np.ndarray, bs_valid: np.ndarray, excess_m: np.ndarray,
                    directions_rad: np.ndarray) -> np.ndarray:
    """RP ranges [m] from bistatic excess lengths (the ellipse with foci UE and BS).

    With the UE-frame BS ``b = r_BS (cos theta*, sin theta*)`` (the valid BS bin, eq. 11), path length
    ``L = |b| + excess`` and direction ``u_i``: ``r = (L^2 - |b|^2) / (2 (L - b . u_i))``.

    Parameters
    ----------
    bs_range_m, excess_m : (N, M) float
    bs_valid : (N, M) bool
        One True per row (rows without one give range = excess / 2, the BS at the UE).
    directions_rad : (M,) float

    Returns
    -------
    (N, M) float64, >= 0
    """
    bs = np.asarray(bs_range_m, dtype=np.float64)
    ex = np.maximum(np.asarray(excess_m, dtype=np.float64), 0.0)
    th = np.asarray(directions_rad, dtype=np.float64)
    if bs.ndim != 2 or ex.shape != bs.shape or np.shape(bs_valid) != bs.shape or th.shape != (bs.shape[1],):
        raise ValueError(f"bs_range_m, bs_valid, excess_m must be (N, M) and directions (M,); got {bs.shape}, "
                         f"{np.shape(bs_valid)}, {ex.shape}, {th.shape}")
    d = np.sum(np.where(bs_valid, bs, 0.0), axis=1)                     # (N,)
    c = np.sum(np.where(bs_valid, np.cos(th), 0.0), axis=1)
    s_ = np.sum(np.where(bs_valid, np.sin(th), 0.0), axis=1)
    bu = d[:, None] * (c[:, None] * np.cos(th)[None] + s_[:, None] * np.sin(th)[None])   # b . u_i
    L = d[:, None] + ex
    den = 2.0 * (L - bu)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(den > 1e-9, (L ** 2 - d[:, None] ** 2) / den, 0.0)
    return np.maximum(r, 0.0)


# --------------------------------------------------------------------------- checkpoints
def _cfg_diff(a: dict, b: dict) -> list[str]:
    keys = sorted(set(a) | set(b))
    return [f"{k}: checkpoint {a.get(k)!r}, requested {b.get(k)!r}" for k in keys if a.get(k) != b.get(k)]


def load_checkpoint(path: str | os.PathLike, model_config: LearnModelConfig | None = None) -> dict:
    """Read a checkpoint dict; with ``model_config`` check it was made with that configuration.

    Raises
    ------
    CheckpointError
        Missing or unreadable file, wrong format tag, or a different model configuration (the
        message lists the differing fields).
    """
    torch = _torch()
    p = Path(path)
    if not p.is_file():
        raise CheckpointError(f"{p}: checkpoint file not found")
    try:
        ck = torch.load(p, map_location="cpu", weights_only=False)
    except Exception as e:  # torch raises many kinds for corrupt files
        raise CheckpointError(f"{p}: not a readable checkpoint: {e}") from None
    if not isinstance(ck, dict) or ck.get("format") != CHECKPOINT_FORMAT:
        got = ck.get("format") if isinstance(ck, dict) else type(ck).__name__
        raise CheckpointError(f"{p}: expected a {CHECKPOINT_FORMAT!r} checkpoint; got {got!r}")
    if model_config is not None:
        saved = config_to_dict(config_from_dict(LearnModelConfig, ck["model_config"], f"{p} model_config"))
        diff = _cfg_diff(saved, config_to_dict(model_config))
        if diff:
            raise CheckpointError(f"{p}: checkpoint was trained with another model configuration: " + "; ".join(diff))
    return ck


def _save_checkpoint(path: Path, state: dict) -> None:
    torch = _torch()
    with atomic_path(path) as tmp:
        torch.save(state, tmp)


# --------------------------------------------------------------------------- training
@dataclass
class TrainResult:
    """Outcome of :func:`train`.

    Attributes
    ----------
    model : torch.nn.Module
        Trained network (eval mode).
    history : list of dict
        Per epoch: ``epoch``, ``train_loss``, ``val_loss``, ``lr``, ``seconds``.
    train_seconds : float
        Wall time spent training, summed over resumed runs [s].
    valid_threshold_m : float
        Range above which a direction counts as detected (chosen on the validation split).
    checkpoint : Path or None
    """

    model: Any
    model_config: LearnModelConfig
    train_config: LearnTrainConfig
    history: list = field(default_factory=list)
    train_seconds: float = 0.0
    valid_threshold_m: float = 0.0
    checkpoint: Path | None = None


def _lr_factor(step: int, steps_per_epoch: int, tcfg: LearnTrainConfig, time_fraction: float = 0.0) -> float:
    """Warm-up then cosine factor; with ``time_fraction`` (share of ``max_seconds`` spent) the cosine
    progress is the larger of the step and the time shares (``anneal_by_time``)."""
    warm = tcfg.warmup_epochs * steps_per_epoch
    if warm > 0 and step < warm:
        return (step + 1) / warm
    if tcfg.schedule == "constant":
        return 1.0
    total = max(1, tcfg.epochs * steps_per_epoch - warm)
    prog = min(1.0, max((step - warm) / total, time_fraction))
    return tcfg.min_lr_ratio + (1 - tcfg.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * prog))


def _choose_threshold(pred: np.ndarray, mask: np.ndarray, max_range_m: float) -> float:
    """Threshold [m] maximising the F1 score of ``pred > thr`` against ``mask`` (RP channel)."""
    p = pred[:, 1].ravel()
    m = mask[:, 1].ravel()
    if m.all() or not m.any():
        return 0.05 * max_range_m
    cands = np.linspace(0.01, 0.5, 50) * max_range_m
    det = p[None, :] > cands[:, None]
    tp = (det & m).sum(1)
    fp = (det & ~m).sum(1)
    fn = (~det & m).sum(1)
    f1 = 2 * tp / np.maximum(2 * tp + fp + fn, 1)
    return float(cands[int(np.argmax(f1))])


def _predict(model, x: np.ndarray, batch_size: int = 256) -> np.ndarray:
    torch = _torch()
    model.eval()
    out = []
    with torch.no_grad():
        for i in range(0, len(x), batch_size):
            out.append(model(torch.from_numpy(x[i:i + batch_size])).numpy())
    return np.concatenate(out) if out else np.zeros((0, 2, model.cfg.n_directions), np.float32)



def train_step(model, opt, x, target, mask, mcfg: LearnModelConfig, tcfg: LearnTrainConfig):
    """One optimiser step on a batch: eqs. 16-18 loss, backward, gradient-norm clip, ``opt.step()``.

    Parameters
    ----------
    model : torch.nn.Module
        From :func:`RangeNet`.
    opt : torch.optim.Optimizer
    x : (B, Z / patch, patch * F) torch.Tensor
        Features (:func:`cir_features`).
    target, mask : (B, 2, M) torch.Tensor
        Ranges [m] and validity (see :func:`range_loss`).
    mcfg, tcfg : LearnModelConfig, LearnTrainConfig

    Returns
    -------
    torch scalar
        The batch loss before the step.
    """
    torch = _torch()
    loss, _ = range_loss(model(x), target, mask, output_scales(mcfg), tcfg.empty_weight)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    if tcfg.grad_clip > 0:
        torch.nn.utils.clip_grad_norm_(model.parameters(), tcfg.grad_clip)
    opt.step()
    return loss


def train(data: Any, model_config: LearnModelConfig | None = None, train_config: LearnTrainConfig | None = None,
          checkpoint: str | os.PathLike | None = None, resume: bool = False,
          progress: bool = True, on_epoch: Callable[[dict], None] | None = None,
          data_info: dict | None = None) -> TrainResult:
    """Train the range network on a dataset.

    Parameters
    ----------
    data : LearnDataset, mapping or path
        Arrays ``cir`` (N, Z, A) complex, ``bs_range_m``/``rp_range_m`` (N, M) [m] and
        ``bs_mask``/``rp_mask`` (N, M) bool (see :mod:`radiomap.estimation.learned_data`).
    model_config, train_config : configs (defaults: Table I)
    checkpoint : path, optional
        Written atomically after every epoch (and at the end).
    resume : bool
        Continue from ``checkpoint`` if it exists (its model config must equal ``model_config``;
        optimiser, schedule, RNG state and history are restored).
    progress : bool
        tqdm bar over epochs.
    on_epoch : callable, optional
        Called with each epoch's history entry.
    data_info : dict, optional
        Stored in the checkpoint (e.g. the data configuration used).

    Returns
    -------
    TrainResult
    """
    torch = _torch()
    mcfg = model_config or LearnModelConfig()
    tcfg = train_config or LearnTrainConfig()
    arrays = _dataset_arrays(data)
    x_all = cir_features(arrays["cir"], mcfg)
    y_all, m_all = _targets(arrays, mcfg)
    n = len(x_all)
    rng = np.random.default_rng(tcfg.seed)
    perm = rng.permutation(n)
    n_val = int(round(tcfg.val_fraction * n)) if n > 1 else 0
    val_idx, tr_idx = perm[:n_val], perm[n_val:]
    if len(tr_idx) == 0:
        raise ValueError(f"no training examples left after the validation split; got {n} examples and "
                         f"val_fraction {tcfg.val_fraction}")

    old_threads = torch.get_num_threads()
    if tcfg.threads:
        torch.set_num_threads(int(tcfg.threads))
    try:
        torch.manual_seed(tcfg.seed)
        model = RangeNet(mcfg)
        opt = torch.optim.AdamW(model.parameters(), lr=tcfg.lr, weight_decay=tcfg.weight_decay)
        steps_per_epoch = max(1, math.ceil(len(tr_idx) / tcfg.batch_size))
        clock = {"t0": time.perf_counter(), "spent": 0.0}

        def time_fraction() -> float:
            if not (tcfg.anneal_by_time and tcfg.max_seconds):
                return 0.0
            return (clock["spent"] + time.perf_counter() - clock["t0"]) / tcfg.max_seconds

        sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: _lr_factor(s, steps_per_epoch, tcfg, time_fraction()))
        start_epoch, history, spent = 0, [], 0.0
        ck_path = Path(checkpoint) if checkpoint is not None else None
        if resume and ck_path is not None and ck_path.exists():
            ck = load_checkpoint(ck_path, mcfg)
            model.load_state_dict(ck["model"])
            opt.load_state_dict(ck["optimizer"])
            sched.load_state_dict(ck["scheduler"])
            start_epoch, history, spent = int(ck["epoch"]), list(ck["history"]), float(ck["train_seconds"])
            if ck.get("rng") is not None:
                torch.set_rng_state(ck["rng"])
            log.info("resuming from %s at epoch %d", ck_path, start_epoch)
        xt = torch.from_numpy(x_all)
        yt = torch.from_numpy(y_all)
        mt = torch.from_numpy(m_all)
        t0 = time.perf_counter()
        clock.update(t0=t0, spent=spent)
        bar = None
        if progress:
            from tqdm.auto import tqdm

            bar = tqdm(total=tcfg.epochs, initial=start_epoch, desc="train", unit="epoch", leave=False)
        threshold = 0.05 * output_scales(mcfg)[1]

        def state(epoch: int) -> dict:
            return {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION,
                    "model_config": config_to_dict(mcfg), "train_config": config_to_dict(tcfg),
                    "data_info": dict(data_info or {}), "model": model.state_dict(), "optimizer": opt.state_dict(),
                    "scheduler": sched.state_dict(), "epoch": epoch, "history": history,
                    "valid_threshold_m": threshold, "rng": torch.get_rng_state(),
                    "train_seconds": spent + (time.perf_counter() - t0)}

        epoch = start_epoch
        for epoch in range(start_epoch, tcfg.epochs):
            te = time.perf_counter()
            model.train()
            g = torch.Generator().manual_seed(tcfg.seed * 1000003 + epoch)
            order = torch.from_numpy(tr_idx)[torch.randperm(len(tr_idx), generator=g)]
            tot, cnt = 0.0, 0
            for i in range(0, len(order), tcfg.batch_size):
                b = order[i:i + tcfg.batch_size]
                loss = train_step(model, opt, xt[b], yt[b], mt[b], mcfg, tcfg)
                sched.step()
                tot += float(loss.detach()) * len(b)
                cnt += len(b)
            entry = {"epoch": epoch + 1, "train_loss": tot / cnt, "lr": float(opt.param_groups[0]["lr"])}
            if len(val_idx):
                pv = _predict(model, x_all[val_idx])
                vl, parts = range_loss(torch.from_numpy(pv), yt[val_idx], mt[val_idx], output_scales(mcfg),
                                       tcfg.empty_weight)
                entry["val_loss"] = float(vl)
                entry.update({f"val_{k}": v for k, v in parts.items()})
                threshold = _choose_threshold(pv, m_all[val_idx], output_scales(mcfg)[1])
                entry["valid_threshold_m"] = threshold
            entry["seconds"] = time.perf_counter() - te
            history.append(entry)
            if on_epoch is not None:
                on_epoch(entry)
            log.info("epoch %d: %s", epoch + 1, {k: round(v, 6) if isinstance(v, float) else v
                                                  for k, v in entry.items()})
            if bar is not None:
                bar.update(1)
                bar.set_postfix(loss=f"{entry['train_loss']:.4g}", val=f"{entry.get('val_loss', float('nan')):.4g}")
            if ck_path is not None:
                _save_checkpoint(ck_path, state(epoch + 1))
            if tcfg.max_seconds and spent + (time.perf_counter() - t0) > tcfg.max_seconds:
                log.warning("stopping after epoch %d: max_seconds %.0f reached", epoch + 1, tcfg.max_seconds)
                break
        if bar is not None:
            bar.close()
        if not len(val_idx) and history:
            threshold = _choose_threshold(_predict(model, x_all), m_all, output_scales(mcfg)[1])
        final = state(len(history))
        if ck_path is not None:
            _save_checkpoint(ck_path, final)
        model.eval()
        return TrainResult(model, mcfg, tcfg, history, float(final["train_seconds"]), threshold, ck_path)
    finally:
        torch.set_num_threads(old_threads)


# --------------------------------------------------------------------------- inference
@dataclass
class RangeEstimates:
    """Direction-wise range estimates (eq. 10) for N CIRs.

    Attributes
    ----------
    bs_range_m, rp_range_m : (N, M) float64
        Predicted ranges [m] towards the BS and a reflection point for each direction bin.
    bs_valid, rp_valid : (N, M) bool
        Detected directions: for the BS the single direction with the largest range (the paper's
        single-BS case, eq. 11); for RPs every direction whose range exceeds ``threshold_m``.
    directions_rad : (M,) float64
        Bin centres in the UE frame (azimuth from the heading, counter-clockwise).
    threshold_m : float
    """

    bs_range_m: np.ndarray
    rp_range_m: np.ndarray
    bs_valid: np.ndarray
    rp_valid: np.ndarray
    directions_rad: np.ndarray
    threshold_m: float

    def __len__(self) -> int:
        return int(len(self.bs_range_m))

    def save(self, path: str | os.PathLike) -> Path:
        return save_npz(path, "radiomap.range_estimates",
                        {k: getattr(self, k) for k in ("bs_range_m", "rp_range_m", "bs_valid", "rp_valid",
                                                       "directions_rad")} | {"threshold_m": self.threshold_m})

    @classmethod
    def load(cls, path: str | os.PathLike) -> "RangeEstimates":
        d = load_npz(path, "radiomap.range_estimates",
                     ("bs_range_m", "rp_range_m", "bs_valid", "rp_valid", "directions_rad", "threshold_m"))
        return cls(d["bs_range_m"], d["rp_range_m"], d["bs_valid"].astype(bool), d["rp_valid"].astype(bool),
                   d["directions_rad"], float(d["threshold_m"]))

    @classmethod
    def from_ranges(cls, bs_range_m: np.ndarray, rp_range_m: np.ndarray, threshold_m: float) -> "RangeEstimates":
        """Apply the detection rule to raw (N, M) range predictions."""
        bs = np.asarray(bs_range_m, dtype=np.float64)
        rp = np.asarray(rp_range_m, dtype=np.float64)
        if bs.ndim != 2 or bs.shape != rp.shape:
            raise ValueError(f"bs_range_m and rp_range_m must be the same (N, M); got {bs.shape} and {rp.shape}")
        bs_valid = np.zeros(bs.shape, dtype=bool)
        if bs.size:
            bs_valid[np.arange(len(bs)), np.argmax(bs, axis=1)] = True
        return cls(bs, rp, bs_valid, rp > threshold_m, direction_grid(bs.shape[1]), float(threshold_m))


class RangeEstimator:
    """Configured callable: complex CIRs (N, Z, A) -> :class:`RangeEstimates`.

    Build it from a checkpoint (:meth:`from_checkpoint`) or from a trained :class:`TrainResult`.
    """

    def __init__(self, model: Any, model_config: LearnModelConfig, threshold_m: float, threads: int = 2) -> None:
        self.model = model.eval()
        self.cfg = model_config
        self.threshold_m = float(threshold_m)
        self.threads = int(threads)

    @classmethod
    def from_checkpoint(cls, path: str | os.PathLike, model_config: LearnModelConfig | None = None,
                        threshold_m: float | None = None, threads: int = 2) -> "RangeEstimator":
        ck = load_checkpoint(path, model_config)
        cfg = config_from_dict(LearnModelConfig, ck["model_config"], f"{path} model_config")
        model = RangeNet(cfg)
        model.load_state_dict(ck["model"])
        return cls(model, cfg, ck["valid_threshold_m"] if threshold_m is None else threshold_m, threads)

    @classmethod
    def from_result(cls, res: TrainResult, threads: int = 2) -> "RangeEstimator":
        return cls(res.model, res.model_config, res.valid_threshold_m, threads)

    def predict_raw(self, cirs: np.ndarray) -> np.ndarray:
        """(N, 2, M) float64 raw range predictions [m] (BS, RP)."""
        torch = _torch()
        x = cir_features(cirs, self.cfg)
        old = torch.get_num_threads()
        if self.threads:
            torch.set_num_threads(self.threads)
        try:
            return _predict(self.model, x).astype(np.float64)
        finally:
            torch.set_num_threads(old)

    def __call__(self, cirs: np.ndarray) -> RangeEstimates:
        raw = self.predict_raw(cirs)
        est = RangeEstimates.from_ranges(raw[:, 0], raw[:, 1], self.threshold_m)
        if self.cfg.rp_target == "excess":  # detection on the excess length, then the ellipse range
            est.rp_range_m = excess_to_range(est.bs_range_m, est.bs_valid, raw[:, 1], est.directions_rad)
        return est


def model_config_from_checkpoint(path: str | os.PathLike) -> LearnModelConfig:
    ck = load_checkpoint(path)
    return config_from_dict(LearnModelConfig, ck["model_config"], f"{path} model_config")


def replace(cfg: Any, **kw: Any) -> Any:
    """``dataclasses.replace`` re-export for configs."""
    return dataclasses.replace(cfg, **kw)
