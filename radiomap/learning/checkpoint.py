"""Checkpoint files of the range network: format, atomic writing, reading with a configuration check.

Format (``torch.save`` dict, written atomically): ``format = "radiomap.learned"``, ``version``,
``model_config`` / ``train_config`` / ``data_info`` (plain dicts), ``model`` (state dict),
``optimizer``, ``scheduler``, ``epoch`` (epochs completed), ``history`` (per-epoch losses),
``valid_threshold_m``, ``rng`` (torch RNG state), ``train_seconds``.

torch is imported only when a file is read or written.
"""
from __future__ import annotations

import os
from pathlib import Path

from ..config import config_from_dict, config_to_dict
from ..io import atomic_path
from .config import LearnModelConfig

__all__ = ["CHECKPOINT_FORMAT", "CHECKPOINT_VERSION", "CheckpointError", "load_checkpoint", "save_checkpoint",
           "model_config_from_checkpoint"]

CHECKPOINT_FORMAT = "radiomap.learned"
"""The ``format`` tag of a checkpoint dict."""
CHECKPOINT_VERSION = 1


class CheckpointError(ValueError):
    """A checkpoint file is missing, unreadable, or was made with another configuration."""


def _cfg_diff(a: dict, b: dict) -> list[str]:
    """``field: checkpoint value, requested value`` for every field where two config dicts differ."""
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
    import torch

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


def save_checkpoint(path: Path, state: dict) -> None:
    """Write a checkpoint dict (see the module docstring) atomically with ``torch.save``."""
    import torch

    with atomic_path(path) as tmp:
        torch.save(state, tmp)


def model_config_from_checkpoint(path: str | os.PathLike) -> LearnModelConfig:
    """The :class:`LearnModelConfig` a checkpoint was trained with."""
    ck = load_checkpoint(path)
    return config_from_dict(LearnModelConfig, ck["model_config"], f"{path} model_config")
