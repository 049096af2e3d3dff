"""Checkpoint files of the range network: a pickle-free npz with a JSON header, checked on reading.

Format (version 2; an uncompressed npz written atomically by :func:`radiomap.io.save_npz`, tag
``__format__ = "radiomap.learned"``; ``numpy.load(f, allow_pickle=False)`` reads it without radiomap):

* ``header``: a JSON text with ``model_config`` / ``train_config`` / ``data_info`` (plain tables),
  ``epoch`` (epochs completed), ``history`` (per-epoch losses), ``valid_threshold_m``,
  ``train_seconds``, the optimiser's ``param_groups`` and scalar state, the scheduler's state and
  ``provenance`` (radiomap version, torch version);
* ``model:<name>``: one array per network tensor (the state dict);
* ``optim:<param index>:<key>``: the optimiser's per-parameter tensors (AdamW moments, steps);
* ``rng``: the torch RNG state (uint8).

Nothing in the file is ever unpickled: old checkpoints (``torch.save`` pickles, version 1) are
refused with a message saying how to convert one you trust (:func:`convert_trusted_checkpoint`,
``radiomap learn convert OLD.pt NEW.pt --trust-pickle``). On reading, the model configuration is
checked field by field and bounded (:data:`MAX_PARAMETERS`), every network tensor must be present
with the shape the configuration implies and finite, and the header's numbers must be finite.

torch is imported only when a file is read or written.
"""
from __future__ import annotations

import json
import math
import os
import zipfile
from pathlib import Path

import numpy as np

from ..config import config_from_dict, config_to_dict
from ..io import jsonable, load_npz, save_npz
from .config import MAX_PARAMETERS, LearnModelConfig, LearnTrainConfig

__all__ = ["CHECKPOINT_FORMAT", "CHECKPOINT_VERSION", "CheckpointError", "load_checkpoint", "save_checkpoint",
           "model_config_from_checkpoint", "convert_trusted_checkpoint", "MAX_PARAMETERS", "estimated_parameters"]

CHECKPOINT_FORMAT = "radiomap.learned"
"""The format tag of a checkpoint file."""
CHECKPOINT_VERSION = 2
_CONVERT = ("if you trust the file (it can run code when unpickled), convert it once with "
            "`radiomap learn convert OLD.pt NEW.pt --trust-pickle`")


class CheckpointError(ValueError):
    """A checkpoint file is missing, unreadable, malformed, or was made with another configuration."""


def estimated_parameters(cfg: LearnModelConfig) -> int:
    """Number of network parameters :class:`~radiomap.learning.model.RangeNet` has for ``cfg`` (within 1 %)."""
    return cfg.n_parameters


def check_model_size(cfg: LearnModelConfig, where: str) -> None:
    """Raise :class:`CheckpointError` when ``cfg`` describes a network over :data:`MAX_PARAMETERS`."""
    n = estimated_parameters(cfg)
    if n > MAX_PARAMETERS:
        raise CheckpointError(f"{where}: the model configuration describes about {n:.3g} parameters; the limit is "
                              f"{MAX_PARAMETERS:.3g}")


def _cfg_diff(a: dict, b: dict) -> list[str]:
    """``field: checkpoint value, requested value`` for every field where two config dicts differ."""
    keys = sorted(set(a) | set(b))
    return [f"{k}: checkpoint {a.get(k)!r}, requested {b.get(k)!r}" for k in keys if a.get(k) != b.get(k)]


def _is_pickle_checkpoint(p: Path) -> bool:
    try:
        with open(p, "rb") as fh:
            head = fh.read(2)
        if head[:1] == b"\x80":  # a raw pickle (torch.save's legacy format)
            return True
        with zipfile.ZipFile(p) as zf:
            return any(n.endswith("data.pkl") for n in zf.namelist())
    except (OSError, zipfile.BadZipFile, ValueError):
        return False


def _number(h: dict, key: str, where: str, kind: type = float, low: float = 0.0, high: float = 1e12):
    v = h.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or (kind is int and not isinstance(v, int)):
        raise CheckpointError(f"{where}: header field {key!r} must be {'an integer' if kind is int else 'a number'}; "
                              f"got {type(v).__name__} {v!r:.40}")
    if not (math.isfinite(v) and low <= v <= high):
        raise CheckpointError(f"{where}: header field {key!r} must be finite in [{low:g}, {high:g}]; got {v!r}")
    return kind(v)


def _read_header(data: dict, where: str) -> dict:
    raw = data.get("header")
    if raw is None or raw.ndim != 0 or raw.dtype.kind != "U":
        raise CheckpointError(f"{where}: missing or malformed 'header' (a JSON text)")
    try:
        h = json.loads(str(raw))
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{where}: header is not valid JSON: {e}") from None
    if not isinstance(h, dict):
        raise CheckpointError(f"{where}: header must be a JSON object; got {type(h).__name__}")
    for key in ("model_config", "train_config", "data_info", "optimizer", "scheduler"):
        if not isinstance(h.get(key), dict):
            raise CheckpointError(f"{where}: header field {key!r} must be an object; got {h.get(key)!r:.40}")
    if not isinstance(h.get("history"), list) or not all(isinstance(e, dict) for e in h["history"]):
        raise CheckpointError(f"{where}: header field 'history' must be a list of objects")
    h["epoch"] = _number(h, "epoch", where, int, 0, 10**6)
    h["valid_threshold_m"] = _number(h, "valid_threshold_m", where, float, 0.0, 1e7)
    h["train_seconds"] = _number(h, "train_seconds", where, float, 0.0, 1e10)
    return h


def _tensors(data: dict, prefix: str) -> dict[str, np.ndarray]:
    return {k[len(prefix):]: v for k, v in data.items() if k.startswith(prefix)}


def _check_model_tensors(model: dict[str, np.ndarray], cfg: LearnModelConfig, where: str) -> None:
    from .model import RangeNet

    expected = {k: tuple(v.shape) for k, v in RangeNet(cfg).state_dict().items()}
    missing = sorted(set(expected) - set(model))
    extra = sorted(set(model) - set(expected))
    if missing or extra:
        raise CheckpointError(f"{where}: network tensors do not match the model configuration: missing "
                              f"{missing[:5]}{' ...' if len(missing) > 5 else ''}, unexpected {extra[:5]}")
    for k, shape in expected.items():
        a = model[k]
        if a.dtype.kind != "f":
            raise CheckpointError(f"{where}: tensor {k!r} must be floating point; got {a.dtype}")
        if tuple(a.shape) != shape:
            raise CheckpointError(f"{where}: tensor {k!r} must have shape {shape}; got {tuple(a.shape)}")
        if not np.all(np.isfinite(a)):
            raise CheckpointError(f"{where}: tensor {k!r} holds {int((~np.isfinite(a)).sum())} non-finite values")


def load_checkpoint(path: str | os.PathLike, model_config: LearnModelConfig | None = None) -> dict:
    """Read and check a checkpoint; with ``model_config`` also check it was made with that configuration.

    Returns
    -------
    dict
        ``format``, ``version``, ``model_config``, ``train_config``, ``data_info`` (dicts), ``model``
        (state dict of torch tensors), ``optimizer`` and ``scheduler`` (state dicts), ``epoch``,
        ``history``, ``valid_threshold_m``, ``train_seconds``, ``rng`` (torch uint8 tensor or None),
        ``provenance``.

    Raises
    ------
    CheckpointError
        Missing or unreadable file, an old pickled checkpoint (never unpickled), wrong format tag, a
        malformed header or config (named field, expected and got), missing, misshapen or non-finite
        tensors, or a different model configuration (the message lists the differing fields).
    """
    p = Path(path)
    if not p.is_file():
        raise CheckpointError(f"{p}: checkpoint file not found")
    if _is_pickle_checkpoint(p):
        raise CheckpointError(f"{p}: an old pickled checkpoint (torch.save); radiomap does not unpickle files. "
                              + _CONVERT)
    try:
        data = load_npz(p, CHECKPOINT_FORMAT, required=("header",))
    except ValueError as e:
        raise CheckpointError(f"{e}" if str(p) in str(e) else f"{p}: {e}") from None
    h = _read_header(data, str(p))
    try:
        cfg = config_from_dict(LearnModelConfig, h["model_config"], f"{p} model_config")
        config_from_dict(LearnTrainConfig, h["train_config"], f"{p} train_config")
    except ValueError as e:
        raise CheckpointError(str(e)) from None
    check_model_size(cfg, str(p))
    if model_config is not None:
        diff = _cfg_diff(config_to_dict(cfg), config_to_dict(model_config))
        if diff:
            raise CheckpointError(f"{p}: checkpoint was trained with another model configuration: " + "; ".join(diff))
    model = _tensors(data, "model:")
    _check_model_tensors(model, cfg, str(p))
    import torch

    optim = h["optimizer"]
    state: dict = {}
    for key, a in _tensors(data, "optim:").items():
        idx, _, name = key.partition(":")
        if not idx.isdigit() or not name or a.dtype.kind not in "fiu" or not np.all(np.isfinite(a)):
            raise CheckpointError(f"{p}: malformed optimiser tensor {key!r} ({a.dtype}, shape {a.shape})")
        state.setdefault(int(idx), {})[name] = torch.from_numpy(np.array(a))
    for idx, scalars in (optim.get("scalars") or {}).items():
        if not str(idx).isdigit() or not isinstance(scalars, dict):
            raise CheckpointError(f"{p}: malformed optimiser state for parameter {idx!r}")
        state.setdefault(int(idx), {}).update(scalars)
    rng = data.get("rng")
    if rng is not None and (rng.dtype != np.uint8 or rng.ndim != 1):
        raise CheckpointError(f"{p}: 'rng' must be a uint8 vector; got {rng.dtype} {rng.shape}")
    return {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "model_config": config_to_dict(cfg),
            "train_config": h["train_config"], "data_info": h["data_info"],
            "model": {k: torch.from_numpy(np.array(v)) for k, v in model.items()},
            "optimizer": {"state": state, "param_groups": optim.get("param_groups", [])},
            "scheduler": h["scheduler"], "epoch": h["epoch"], "history": h["history"],
            "valid_threshold_m": h["valid_threshold_m"], "train_seconds": h["train_seconds"],
            "rng": None if rng is None else torch.from_numpy(np.array(rng)), "provenance": h.get("provenance", {})}


def _array(t) -> np.ndarray:
    return t.detach().cpu().numpy() if hasattr(t, "detach") else np.asarray(t)


def save_checkpoint(path: str | os.PathLike, state: dict) -> None:
    """Write a checkpoint dict (the keys :func:`load_checkpoint` returns) atomically, without pickle."""
    import torch

    from radiomap import __version__

    arrays = {f"model:{k}": _array(v) for k, v in state["model"].items()}
    opt = state.get("optimizer") or {"state": {}, "param_groups": []}
    scalars: dict = {}
    for idx, st in opt.get("state", {}).items():
        for k, v in st.items():
            if torch.is_tensor(v):
                arrays[f"optim:{int(idx)}:{k}"] = _array(v)
            else:
                scalars.setdefault(str(int(idx)), {})[k] = v
    if state.get("rng") is not None:
        arrays["rng"] = _array(state["rng"]).astype(np.uint8)
    header = {"model_config": state["model_config"], "train_config": state["train_config"],
              "data_info": jsonable(dict(state.get("data_info") or {})), "epoch": int(state["epoch"]),
              "history": jsonable(list(state.get("history") or [])),
              "valid_threshold_m": float(state["valid_threshold_m"]), "train_seconds": float(state["train_seconds"]),
              "optimizer": {"param_groups": jsonable(opt.get("param_groups", [])), "scalars": jsonable(scalars)},
              "scheduler": jsonable(dict(state.get("scheduler") or {})),
              "provenance": {"radiomap": __version__, "torch": torch.__version__}}
    arrays["header"] = np.array(json.dumps(header, sort_keys=True, allow_nan=False, default=_json_default))
    save_npz(path, CHECKPOINT_FORMAT, arrays, version=CHECKPOINT_VERSION)


def _json_default(v):
    if isinstance(v, tuple):
        return list(v)
    if hasattr(v, "item"):
        return v.item()
    raise TypeError(f"cannot store {type(v).__name__} in a checkpoint header")


def model_config_from_checkpoint(path: str | os.PathLike) -> LearnModelConfig:
    """The :class:`LearnModelConfig` a checkpoint was trained with."""
    ck = load_checkpoint(path)
    return config_from_dict(LearnModelConfig, ck["model_config"], f"{path} model_config")


def convert_trusted_checkpoint(old: str | os.PathLike, new: str | os.PathLike) -> Path:
    """Convert an old pickled checkpoint (version 1, ``torch.save``) that you trust into the current format.

    This unpickles ``old`` with ``torch.load(weights_only=False)``, which runs any code a crafted file
    holds: only call it on files you made yourself. The result is checked by :func:`load_checkpoint`.
    """
    import torch

    old, new = Path(old), Path(new)
    if not old.is_file():
        raise CheckpointError(f"{old}: checkpoint file not found")
    try:
        ck = torch.load(old, map_location="cpu", weights_only=False)
    except Exception as e:  # torch raises many kinds for corrupt files
        raise CheckpointError(f"{old}: not a readable pickled checkpoint: {e}") from None
    if not isinstance(ck, dict) or ck.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{old}: expected a {CHECKPOINT_FORMAT!r} checkpoint dict")
    save_checkpoint(new, ck)
    load_checkpoint(new)
    return new
