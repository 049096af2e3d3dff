"""Inference with a trained range network: complex CIRs -> :class:`~radiomap.learning.estimates.RangeEstimates`.

:class:`RangeEstimator` is built from a checkpoint file or a :class:`~radiomap.learning.training.TrainResult`;
calling it computes the features, runs the network with its own torch thread count and applies the
detection rule (for ``rp_target = "excess"`` or ``"path"`` the detected excess or path lengths become
ellipse ranges).
torch is imported only when a network is built or run.
"""
from __future__ import annotations

import os
from typing import TYPE_CHECKING, Any

import numpy as np

from ..config import config_from_dict
from .checkpoint import load_checkpoint
from .config import LearnModelConfig
from .estimates import RangeEstimates
from .features import cir_features
from .model import RangeNet, predict, to_rp_range, torch_threads

if TYPE_CHECKING:
    from .training import TrainResult

__all__ = ["RangeEstimator"]


class RangeEstimator:
    """Configured callable: complex CIRs (N, Z, A) -> :class:`RangeEstimates`.

    Build it from a checkpoint (:meth:`from_checkpoint`) or from a trained :class:`TrainResult`.
    """

    def __init__(self, model: Any, model_config: LearnModelConfig, threshold_m: float, threads: int = 2,
                 device: str = "auto", checkpoint: dict | None = None) -> None:
        from .device import resolve_device

        self.device = resolve_device(device)
        self.model = model.to(self.device).eval()
        self.cfg = model_config
        self.threshold_m = float(threshold_m)
        self.threads = int(threads)
        self.checkpoint = checkpoint or {}
        """The checkpoint's header fields (``provenance``, ``evaluation``, ``train_seconds``, ...) when loaded from one."""

    @classmethod
    def from_checkpoint(cls, path: str | os.PathLike, model_config: LearnModelConfig | None = None,
                        threshold_m: float | None = None, threads: int = 2, device: str = "auto") -> "RangeEstimator":
        """Load a checkpoint (checked against ``model_config`` when given); ``threshold_m`` overrides its own;
        ``device`` as in :func:`radiomap.learning.device.resolve_device`."""
        ck = load_checkpoint(path, model_config)
        cfg = config_from_dict(LearnModelConfig, ck["model_config"], f"{path} model_config")
        model = RangeNet(cfg)
        model.load_state_dict(ck["model"])
        info = {k: v for k, v in ck.items() if k not in ("model", "optimizer", "rng", "scheduler")}
        return cls(model, cfg, ck["valid_threshold_m"] if threshold_m is None else threshold_m, threads, device, info)

    @classmethod
    def pretrained(cls, threads: int = 2, device: str = "auto") -> "RangeEstimator":
        """The model shipped with radiomap (:data:`radiomap.learning.checkpoint.PRETRAINED_CHECKPOINT`)."""
        from .checkpoint import PRETRAINED_CHECKPOINT

        return cls.from_checkpoint(PRETRAINED_CHECKPOINT, threads=threads, device=device)

    @classmethod
    def from_result(cls, res: TrainResult, threads: int = 2, device: str = "auto") -> "RangeEstimator":
        """The trained network of :func:`radiomap.learning.training.train` with its chosen threshold."""
        return cls(res.model, res.model_config, res.valid_threshold_m, threads, device)

    def predict_raw(self, cirs: np.ndarray) -> np.ndarray:
        """(N, 2, M) float64 raw range predictions [m] (BS, RP) for CIRs (N, Z, A) complex."""
        x = cir_features(cirs, self.cfg)
        with torch_threads(self.threads):
            return predict(self.model, x).astype(np.float64)

    def __call__(self, cirs: np.ndarray) -> RangeEstimates:
        """Range estimates of CIRs (N, Z, A) complex (see the module docstring)."""
        raw = self.predict_raw(cirs)
        est = RangeEstimates.from_ranges(raw[:, 0], raw[:, 1], self.threshold_m)
        if self.cfg.rp_target != "range":  # detection on the excess / path length, then the ellipse range
            est.rp_range_m = to_rp_range(est.bs_range_m, est.bs_valid, raw[:, 1], est.directions_rad, self.cfg.rp_target)
        return est

