"""Training of the range network: the validation split, one optimiser step, the epoch loop, resuming.

:func:`train` turns a dataset (:class:`~radiomap.learning.data.LearnDataset`, a mapping of arrays or an
npz path) into a trained network (:class:`TrainResult`): features and targets, a seeded validation split
(:func:`validation_split`), the network seeded with ``LearnTrainConfig.seed``, AdamW with a warm-up then
cosine (or constant) schedule, per-epoch shuffling from its own seeded generator, mini-batch steps
(:func:`train_step`: the eqs. 16-18 loss, gradient clip, step), validation losses and the RP detection
threshold (largest F1 score on the validation split; on the training data when there is none), and a
checkpoint after every epoch (:mod:`radiomap.learning.checkpoint`) from which a run resumes with the same
optimiser, schedule and RNG state. With a fixed epoch count the same seed and thread count give the
same model.

torch is imported only when training runs.
"""
from __future__ import annotations

import logging
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..config import config_to_dict
from .checkpoint import CHECKPOINT_FORMAT, CHECKPOINT_VERSION, load_checkpoint, save_checkpoint
from .config import LearnModelConfig, LearnTrainConfig
from .data import LearnDataset
from .features import cir_features
from .device import DevicePlan
from .model import RangeNet, decode, head_loss, output_scales, rp_labels, sample_length_m, torch_threads

__all__ = ["TrainResult", "train", "train_step", "validation_split"]

log = logging.getLogger(__name__)


@dataclass
class TrainResult:
    """Outcome of :func:`train`.

    Attributes
    ----------
    model : torch.nn.Module
        Trained network (eval mode).
    model_config, train_config : LearnModelConfig, LearnTrainConfig
        The configurations it was trained with.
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


# --------------------------------------------------------------------------- data
def _dataset_arrays(data: Any) -> dict[str, np.ndarray]:
    """Accept a dataset object (``.arrays()``), a mapping or an npz path; return the needed arrays."""
    if isinstance(data, (str, os.PathLike)):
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
    """(N, 2, M) float32 targets [m] (BS, RP; 0 where masked; the RP channel per ``rp_target``: range, excess, path)
    and (N, 2, M) bool masks, checked against the output scales."""
    m = cfg.n_directions
    for k in ("bs_range_m", "rp_range_m", "bs_mask", "rp_mask"):
        if np.shape(data[k])[1:] != (m,):
            raise ValueError(f"dataset {k} must be (N, {m}) for {m} directions; got {np.shape(data[k])}")
    target = np.stack([data["bs_range_m"], data["rp_range_m"]], axis=1).astype(np.float32)
    mask = np.stack([data["bs_mask"], data["rp_mask"]], axis=1).astype(bool)
    target = np.where(mask, np.nan_to_num(target, nan=0.0), 0.0).astype(np.float32)
    if cfg.rp_target != "range":
        target[:, 1] = np.where(mask[:, 1], rp_labels(data, cfg.rp_target), 0.0)
    if cfg.head == "peaks":   # the pointer reads delays inside the samples the network sees
        reach = cfg.used_samples * sample_length_m(cfg)
        if np.any(target[mask] >= reach):
            raise ValueError(f"dataset path lengths reach {float(target[mask].max()):.1f} m, beyond the {reach:.1f} m the "
                             f"peaks head can read ({cfg.used_samples} samples of {sample_length_m(cfg):.3f} m): raise "
                             f"learn_model.input_samples")
    for ch, sc in enumerate(output_scales(cfg)):
        if np.any(target[:, ch][mask[:, ch]] >= sc):
            raise ValueError(f"dataset ranges reach {float(target[:, ch][mask[:, ch]].max()):.1f} m, not below the "
                             f"output scale {sc} m (max_range_m {cfg.max_range_m} m): raise learn_model.max_range_m")
    return target, mask


def validation_split(n: int, tcfg: LearnTrainConfig) -> tuple[np.ndarray, np.ndarray]:
    """The examples :func:`train` holds out for validation and those it trains on.

    Parameters
    ----------
    n : int
        Number of examples.
    tcfg : LearnTrainConfig
        ``seed`` and ``val_fraction`` (``round(val_fraction n)`` examples held out; none when ``n = 1``).

    Returns
    -------
    val_idx, train_idx : (n_val,) and (n - n_val,) int64
        Disjoint indices, in the order of one seeded permutation (not sorted).
    """
    rng = np.random.default_rng(tcfg.seed)
    perm = rng.permutation(n)
    n_val = int(round(tcfg.val_fraction * n)) if n > 1 else 0
    return perm[:n_val], perm[n_val:]


# --------------------------------------------------------------------------- schedule and threshold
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


# --------------------------------------------------------------------------- one step, one epoch
def train_step(model, opt, x, target, mask, mcfg: LearnModelConfig, tcfg: LearnTrainConfig,
               plan: DevicePlan | None = None):
    """One optimiser step on a batch: the head's loss (eqs. 16-18, or :func:`~radiomap.learning.model.bins_loss`),
    backward, gradient-norm clip, ``opt.step()``; under autocast (and a gradient scaler for float16) on a GPU.

    Parameters
    ----------
    model : torch.nn.Module
        From :func:`~radiomap.learning.model.RangeNet`.
    opt : torch.optim.Optimizer
    x : (B, Z / patch, patch * F) torch.Tensor
        Features (:func:`~radiomap.learning.features.cir_features`).
    target, mask : (B, 2, M) torch.Tensor
        Ranges [m] and validity (see :func:`~radiomap.learning.model.range_loss`); on ``plan``'s device.
    mcfg, tcfg : LearnModelConfig, LearnTrainConfig
    plan : DevicePlan, optional
        Device and precision (default: the CPU, float32); the tensors must already be on its device.

    Returns
    -------
    torch scalar
        The batch loss before the step.
    """
    import torch

    plan = plan or DevicePlan.make("cpu")
    with plan.autocast():
        out = model(x)
    loss, _ = head_loss(out.float(), target, mask, mcfg, tcfg.empty_weight, tcfg.offset_weight)
    opt.zero_grad(set_to_none=True)
    if plan.scaler is not None:
        plan.scaler.scale(loss).backward()
        plan.scaler.unscale_(opt)
    else:
        loss.backward()
    if tcfg.grad_clip > 0:
        torch.nn.utils.clip_grad_norm_(model.parameters(), tcfg.grad_clip)
    if plan.scaler is not None:
        plan.scaler.step(opt)
        plan.scaler.update()
    else:
        opt.step()
    return loss


class _TrainClock:
    """Wall time spent training [s], summed over resumed runs; its share of ``max_seconds`` for
    ``anneal_by_time`` (0 otherwise)."""

    def __init__(self, tcfg: LearnTrainConfig) -> None:
        self.tcfg = tcfg
        self.t0 = time.perf_counter()
        self.spent = 0.0

    def restart(self, spent: float) -> None:
        """Start this run's clock now, after ``spent`` seconds of earlier runs."""
        self.t0 = time.perf_counter()
        self.spent = spent

    def seconds(self) -> float:
        return self.spent + (time.perf_counter() - self.t0)

    def time_fraction(self) -> float:
        if not (self.tcfg.anneal_by_time and self.tcfg.max_seconds):
            return 0.0
        return (self.spent + time.perf_counter() - self.t0) / self.tcfg.max_seconds


@dataclass
class _Session:
    """What a training run updates: network, optimiser, learning-rate schedule and clock."""

    model: Any
    opt: Any
    sched: Any
    clock: _TrainClock
    mcfg: LearnModelConfig
    tcfg: LearnTrainConfig
    data_info: dict | None
    plan: DevicePlan
    earlier_command: str | None = None

    @classmethod
    def start(cls, mcfg: LearnModelConfig, tcfg: LearnTrainConfig, n_train: int, data_info: dict | None,
              plan: DevicePlan) -> "_Session":
        """A freshly initialised network (seeded, built on the CPU then moved), AdamW and the warm-up / cosine
        schedule."""
        import torch

        torch.manual_seed(tcfg.seed)
        model = RangeNet(mcfg).to(plan.device)
        opt = torch.optim.AdamW(model.parameters(), lr=tcfg.lr, weight_decay=tcfg.weight_decay)
        steps_per_epoch = max(1, math.ceil(n_train / tcfg.batch_size))
        clock = _TrainClock(tcfg)
        sched = torch.optim.lr_scheduler.LambdaLR(
            opt, lambda s: _lr_factor(s, steps_per_epoch, tcfg, clock.time_fraction()))
        return cls(model, opt, sched, clock, mcfg, tcfg, data_info, plan)

    def resume(self, path: Path) -> tuple[int, list, float]:
        """Restore network, optimiser, schedule and torch RNG from a checkpoint.

        Returns the epochs done, the history so far and the training seconds spent."""
        import torch

        ck = load_checkpoint(path, self.mcfg)
        self.model.load_state_dict(ck["model"])  # copies into the parameters on their device
        self.opt.load_state_dict(ck["optimizer"])
        self.sched.load_state_dict(ck["scheduler"])
        start_epoch, history, spent = int(ck["epoch"]), list(ck["history"]), float(ck["train_seconds"])
        self.earlier_command = str(ck["provenance"].get("command") or "an unrecorded command")
        if ck.get("rng") is not None:
            torch.set_rng_state(ck["rng"])
        log.info("resuming from %s at epoch %d", path, start_epoch)
        return start_epoch, history, spent

    def state(self, epoch: int, history: list, threshold: float) -> dict:
        """The checkpoint dict after ``epoch`` epochs (format: :mod:`radiomap.learning.checkpoint`)."""
        import torch

        return {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION,
                "model_config": config_to_dict(self.mcfg), "train_config": config_to_dict(self.tcfg),
                "data_info": dict(self.data_info or {}), "model": self.model.state_dict(),
                "optimizer": self.opt.state_dict(), "scheduler": self.sched.state_dict(), "epoch": epoch,
                "history": history, "valid_threshold_m": threshold, "rng": torch.get_rng_state(),
                "train_seconds": self.clock.seconds(), "provenance": {"command": self.command()}}

    def command(self) -> str:
        """The command training now, after the one(s) that trained the resumed checkpoint (``A; resumed by B``)."""
        from radiomap.results import current_command

        now = current_command() or "python -m radiomap.learning (API)"
        return now if self.earlier_command is None else f"{self.earlier_command}; resumed by {now}"

    def train_epoch(self, epoch: int, tr_idx: np.ndarray, xt, yt, mt) -> dict:
        """One pass over the training examples in this epoch's seeded order; the history entry so far."""
        import torch

        tcfg = self.tcfg
        self.model.train()
        g = torch.Generator().manual_seed(tcfg.seed * 1000003 + epoch)
        order = torch.from_numpy(tr_idx)[torch.randperm(len(tr_idx), generator=g)].to(xt.device)
        tot, cnt = torch.zeros((), dtype=torch.float64, device=self.plan.device), 0
        for i in range(0, len(order), tcfg.batch_size):
            b = order[i:i + tcfg.batch_size]
            xb, yb, mb = self.plan.batch(xt[b], yt[b], mt[b])
            loss = train_step(self.model, self.opt, xb, yb, mb, self.mcfg, tcfg, self.plan)
            self.sched.step()
            tot += loss.detach().double() * len(b)  # summed on the device: no per-step synchronisation
            cnt += len(b)
        return {"epoch": epoch + 1, "train_loss": float(tot) / cnt, "lr": float(self.opt.param_groups[0]["lr"])}

    def validate(self, entry: dict, x_val: np.ndarray, y_val, m_val, mask_val: np.ndarray) -> float:
        """Validation losses into ``entry`` and the RP detection threshold [m] chosen on them."""
        vl, parts, pv = evaluate_loss(self.model, x_val, y_val, m_val, self.tcfg, self.plan)
        entry["val_loss"] = float(vl)
        entry.update({f"val_{k}": v for k, v in parts.items()})
        threshold = _choose_threshold(pv, mask_val, output_scales(self.mcfg)[1])
        entry["valid_threshold_m"] = threshold
        return threshold


def evaluate_loss(model, x: np.ndarray, target, mask, tcfg: LearnTrainConfig, plan: DevicePlan | None = None,
                  batch_size: int = 256):
    """The training loss of ``model`` on examples (eval mode, no gradients), batch by batch, and its decoded
    ranges.

    Parameters
    ----------
    model : torch.nn.Module
    x : (N, T, F) float32 ndarray
        Features.
    target, mask : (N, 2, M) torch.Tensor
        Ranges [m] and validity (on the CPU).
    tcfg : LearnTrainConfig
        ``empty_weight``, ``offset_weight``.
    plan : DevicePlan, optional

    Returns
    -------
    loss : float
        The head's loss over all N examples (the batches' outputs joined before the loss).
    parts : dict
        Its terms (:func:`~radiomap.learning.model.head_loss`).
    ranges : (N, 2, M) float32 ndarray
        Decoded ranges [m].
    """
    import torch

    plan = plan or DevicePlan.make("cpu")
    model.eval()
    outs = []
    with torch.no_grad():
        for i in range(0, len(x), batch_size):
            (xb,) = plan.batch(torch.from_numpy(x[i:i + batch_size]))
            with plan.autocast():
                outs.append(model(xb).float().cpu())
    out = torch.cat(outs)
    loss, parts = head_loss(out, target, mask, model.cfg, tcfg.empty_weight, tcfg.offset_weight)
    return float(loss), parts, decode(out, model.cfg).numpy()


def _report(entry: dict, on_epoch: Callable[[dict], None] | None, bar) -> None:
    """Hand an epoch's history entry to ``on_epoch``, the log and the progress bar."""
    if on_epoch is not None:
        on_epoch(entry)
    log.info("epoch %d: %s", entry["epoch"], {k: round(v, 6) if isinstance(v, float) else v for k, v in entry.items()})
    if bar is not None:
        bar.update(1)
        bar.set_postfix(loss=f"{entry['train_loss']:.4g}", val=f"{entry.get('val_loss', float('nan')):.4g}")


# --------------------------------------------------------------------------- the loop
def train(data: Any, model_config: LearnModelConfig | None = None, train_config: LearnTrainConfig | None = None,
          checkpoint: str | os.PathLike | None = None, resume: bool = False,
          progress: bool = True, on_epoch: Callable[[dict], None] | None = None,
          data_info: dict | None = None, device: str = "auto") -> TrainResult:
    """Train the range network on a dataset.

    Parameters
    ----------
    data : LearnDataset, mapping or path
        Arrays ``cir`` (N, Z, A) complex, ``bs_range_m``/``rp_range_m`` (N, M) [m] and
        ``bs_mask``/``rp_mask`` (N, M) bool (see :mod:`radiomap.learning.data`).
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
    device : str
        ``auto``, ``cpu`` or ``cuda`` (:func:`radiomap.learning.device.resolve_device`: ``cuda`` without a
        GPU falls back to the CPU with a warning). On a GPU: mixed precision and the dataset on the device
        (:class:`~radiomap.learning.device.DevicePlan`); the thread count applies on the CPU either way.

    Returns
    -------
    TrainResult
        The trained network is left on the device it was trained on.
    """
    import torch

    mcfg = model_config or LearnModelConfig()
    tcfg = train_config or LearnTrainConfig()
    arrays = _dataset_arrays(data)
    x_all = cir_features(arrays["cir"], mcfg)
    y_all, m_all = _targets(arrays, mcfg)
    n = len(x_all)
    val_idx, tr_idx = validation_split(n, tcfg)
    if len(tr_idx) == 0:
        raise ValueError(f"no training examples left after the validation split; got {n} examples and "
                         f"val_fraction {tcfg.val_fraction}")

    plan = DevicePlan.make(device)
    log.info("training on %s with %d torch threads", plan.describe(), tcfg.threads or torch.get_num_threads())
    with torch_threads(tcfg.threads):
        s = _Session.start(mcfg, tcfg, len(tr_idx), data_info, plan)
        start_epoch, history, spent = 0, [], 0.0
        ck_path = Path(checkpoint) if checkpoint is not None else None
        if resume and ck_path is not None and ck_path.exists():
            start_epoch, history, spent = s.resume(ck_path)
        y_cpu, m_cpu = torch.from_numpy(y_all), torch.from_numpy(m_all)
        xt, yt, mt = plan.place_dataset(torch.from_numpy(x_all), y_cpu, m_cpu)
        s.clock.restart(spent)
        bar = None
        if progress:
            from tqdm.auto import tqdm

            bar = tqdm(total=tcfg.epochs, initial=start_epoch, desc="train", unit="epoch", leave=False)
        threshold = 0.05 * output_scales(mcfg)[1]
        for epoch in range(start_epoch, tcfg.epochs):
            te = time.perf_counter()
            entry = s.train_epoch(epoch, tr_idx, xt, yt, mt)
            if len(val_idx):
                threshold = s.validate(entry, x_all[val_idx], y_cpu[val_idx], m_cpu[val_idx], m_all[val_idx])
            entry["seconds"] = time.perf_counter() - te
            history.append(entry)
            _report(entry, on_epoch, bar)
            if ck_path is not None:
                save_checkpoint(ck_path, s.state(epoch + 1, history, threshold))
            if tcfg.max_seconds and s.clock.seconds() > tcfg.max_seconds:
                log.warning("stopping after epoch %d: max_seconds %.0f reached", epoch + 1, tcfg.max_seconds)
                break
        if bar is not None:
            bar.close()
        if not len(val_idx) and history:
            threshold = _choose_threshold(evaluate_loss(s.model, x_all, y_cpu, m_cpu, tcfg, plan)[2], m_all,
                                          output_scales(mcfg)[1])
        final = s.state(len(history), history, threshold)
        if ck_path is not None:
            save_checkpoint(ck_path, final)
        s.model.eval()
        return TrainResult(s.model, mcfg, tcfg, history, float(final["train_seconds"]), threshold, ck_path)
