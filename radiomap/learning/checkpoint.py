"""Checkpoint files of the range network: a pickle-free npz with a JSON header, checked on reading.

Format (version 3; an uncompressed npz written atomically by :func:`radiomap.io.save_npz`, tag
``__format__ = "radiomap.learned"``; ``numpy.load(f, allow_pickle=False)`` reads it without radiomap):

* ``header``: a JSON text with ``architecture`` (:data:`ARCHITECTURE`), ``model_config`` /
  ``train_config`` / ``data_info`` (plain tables), ``epoch`` (epochs completed), ``history`` (per-epoch
  losses), ``valid_threshold_m``, ``train_seconds``, the optimiser's ``param_groups`` and scalar state,
  the scheduler's state, ``provenance`` (:data:`PROVENANCE_FIELDS`: the command that trained it (``A; resumed
  by B`` after a resume), its
  training seed, the radiomap and torch versions, ``weights_sha256`` = :func:`weights_sha256` of the
  network tensors) and ``evaluation`` (figures measured on the model, e.g. by the radio point cloud
  reproduction; :func:`record_evaluation` adds them without touching the weights);
* ``model:<name>``: one array per network tensor (the state dict);
* ``optim:<param index>:<key>``: the optimiser's per-parameter tensors (AdamW moments, steps);
* ``rng``: the torch RNG state (uint8).

On reading, the weights' SHA-256 is recomputed and must equal the recorded one (a file whose tensors
were changed after it was written is refused as tampered), and a file without the provenance fields or
with another ``architecture`` is refused as foreign. Version 2 files (no provenance) are still read,
with a warning that their weights cannot be verified. Nothing in the file is ever unpickled: old checkpoints (``torch.save`` pickles, version 1) are
refused with a message saying how to convert one you trust (:func:`convert_trusted_checkpoint`,
``radiomap learn convert OLD.pt NEW.pt --trust-pickle``). On reading, the model configuration is
checked field by field and bounded (:data:`MAX_PARAMETERS`), every network tensor must be present
with the shape the configuration implies and finite, and the header's numbers must be finite.

torch is imported only when a file is read or written.
"""
from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import zipfile
from pathlib import Path

import numpy as np

from ..config import config_from_dict, config_to_dict
from ..io import jsonable, load_npz, save_npz
from .config import MAX_PARAMETERS, LearnModelConfig, LearnTrainConfig

__all__ = ["CHECKPOINT_FORMAT", "CHECKPOINT_VERSION", "ARCHITECTURE", "PROVENANCE_FIELDS", "CheckpointError",
           "PRETRAINED_CHECKPOINT", "export_checkpoint", "load_checkpoint", "save_checkpoint", "weights_sha256", "record_evaluation", "model_config_from_checkpoint",
           "convert_trusted_checkpoint", "MAX_PARAMETERS", "estimated_parameters"]

log = logging.getLogger(__name__)

CHECKPOINT_FORMAT = "radiomap.learned"
"""The format tag of a checkpoint file."""
CHECKPOINT_VERSION = 3
ARCHITECTURE = "radiomap.learning.RangeNet/1"
"""The network family a checkpoint's tensors belong to (:func:`radiomap.learning.model.RangeNet`)."""
PRETRAINED_CHECKPOINT = Path(__file__).resolve().parent / "pretrained" / "two_buildings.npz"
"""The shipped pretrained network (trained on ``two_buildings``; its provenance and evaluation figures are in
its header; ``radiomap learn eval DATA`` and ``radiomap reproduce radio-point-cloud --pretrained`` use it)."""
PROVENANCE_FIELDS = {"command": str, "seed": int, "radiomap": str, "torch": str, "weights_sha256": str}
"""Fields every version-3 checkpoint's ``provenance`` holds, with their JSON types."""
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


def weights_sha256(model: dict) -> str:
    """SHA-256 (hex) of a network's tensors: for each name in sorted order, the name, dtype, shape and the
    little-endian C-order bytes.

    Parameters
    ----------
    model : dict of str -> ndarray or torch.Tensor
        The state dict.
    """
    h = hashlib.sha256()
    for k in sorted(model):
        a = np.ascontiguousarray(_array(model[k]))
        a = a.astype(a.dtype.newbyteorder("<"), copy=False)
        h.update(f"{k}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _check_provenance(h: dict, model: dict[str, np.ndarray], version: int, where: str) -> dict:
    """The header's provenance, checked: fields and types, the architecture, and the weights' digest."""
    prov = h.get("provenance")
    if version < 3:
        log.warning("%s: a version-%d checkpoint without provenance (no weights digest): its weights cannot be "
                    "verified; retrain or re-save it to add one", where, version)
        return dict(prov) if isinstance(prov, dict) else {}
    if h.get("architecture") != ARCHITECTURE:
        raise CheckpointError(f"{where}: a foreign checkpoint: header field 'architecture' must be {ARCHITECTURE!r}; "
                              f"got {h.get('architecture')!r:.60}")
    if not isinstance(prov, dict):
        raise CheckpointError(f"{where}: a foreign checkpoint: header field 'provenance' must be an object with "
                              f"{sorted(PROVENANCE_FIELDS)}; got {prov!r:.60}")
    for k, kind in PROVENANCE_FIELDS.items():
        v = prov.get(k)
        if not isinstance(v, kind) or isinstance(v, bool):
            raise CheckpointError(f"{where}: a foreign checkpoint: provenance field {k!r} must be "
                                  f"{'an integer' if kind is int else 'a text'}; got {v!r:.60}")
    digest = weights_sha256(model)
    if digest != prov["weights_sha256"].lower():
        raise CheckpointError(f"{where}: the network tensors do not match the checkpoint's recorded SHA-256 (recorded "
                              f"{prov['weights_sha256'][:16]}..., computed {digest[:16]}...): the file was changed "
                              f"after it was written (tampered or corrupted); refusing it")
    if not isinstance(h.get("evaluation", {}), dict):
        raise CheckpointError(f"{where}: header field 'evaluation' must be an object; got {h['evaluation']!r:.40}")
    return dict(prov)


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
        ``provenance`` (:data:`PROVENANCE_FIELDS`), ``evaluation`` (figures recorded on the model, may be empty).

    Raises
    ------
    CheckpointError
        Missing or unreadable file, an old pickled checkpoint (never unpickled), wrong format tag, a
        malformed header or config (named field, expected and got), missing, misshapen or non-finite
        tensors, a different model configuration (the message lists the differing fields), a foreign
        checkpoint (another architecture, provenance fields missing) or tensors whose SHA-256 differs from
        the recorded one (tampered).
    """
    p = Path(path)
    if not p.is_file():
        raise CheckpointError(f"{p}: checkpoint file not found")
    if _is_pickle_checkpoint(p):
        raise CheckpointError(f"{p}: an old pickled checkpoint (torch.save); radiomap does not unpickle files. "
                              + _CONVERT)
    try:
        version = _file_version(p)
        data = load_npz(p, CHECKPOINT_FORMAT, required=("header",))
    except ValueError as e:
        raise CheckpointError(f"{e}" if str(p) in str(e) else f"{p}: {e}") from None
    if version not in (2, CHECKPOINT_VERSION):
        raise CheckpointError(f"{p}: checkpoint version must be 2 or {CHECKPOINT_VERSION}; got {version}")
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
    prov = _check_provenance(h, model, version, str(p))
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
            "rng": None if rng is None else torch.from_numpy(np.array(rng)), "provenance": prov,
            "evaluation": dict(h.get("evaluation") or {})}


def _array(t) -> np.ndarray:
    return t.detach().cpu().numpy() if hasattr(t, "detach") else np.asarray(t)


def _file_version(p: Path) -> int:
    """The ``__version__`` entry of an npz (1 when absent)."""
    try:
        with np.load(p, allow_pickle=False) as z:
            return int(z["__version__"]) if "__version__" in z.files else 1
    except Exception:  # an unreadable file: load_npz says why
        return CHECKPOINT_VERSION


def save_checkpoint(path: str | os.PathLike, state: dict) -> None:
    """Write a checkpoint dict (the keys :func:`load_checkpoint` returns) atomically, without pickle.

    ``state["provenance"]`` may give ``command`` (default: the running ``radiomap`` command line, else
    ``python -m radiomap.learning``); ``seed`` is the training configuration's, ``weights_sha256`` is computed
    here; ``state["evaluation"]`` (figures measured on this model) is stored as given.
    """
    import torch

    from radiomap import __version__
    from radiomap.results import current_command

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
              "architecture": ARCHITECTURE, "evaluation": jsonable(dict(state.get("evaluation") or {})),
              "provenance": {"command": str((state.get("provenance") or {}).get("command")
                                            or current_command() or "python -m radiomap.learning (API)"),
                             "seed": int(state["train_config"].get("seed", 0)), "radiomap": __version__,
                             "torch": torch.__version__, "weights_sha256": weights_sha256(state["model"])}}
    arrays["header"] = np.array(json.dumps(header, sort_keys=True, allow_nan=False, default=_json_default))
    save_npz(path, CHECKPOINT_FORMAT, arrays, version=CHECKPOINT_VERSION)


def _json_default(v):
    if isinstance(v, tuple):
        return list(v)
    if hasattr(v, "item"):
        return v.item()
    raise TypeError(f"cannot store {type(v).__name__} in a checkpoint header")


def record_evaluation(path: str | os.PathLike, evaluation: dict) -> Path:
    """Store evaluation figures in a checkpoint's header (replacing earlier ones), keeping its weights, digest
    and command; the file is checked first and rewritten atomically.

    Parameters
    ----------
    path : path
        A checkpoint (:func:`load_checkpoint` must accept it).
    evaluation : dict
        JSON-ready figures, e.g. ``{"ue_rmse_m": ..., "chamfer_final_m": ..., "command": ...}``.
    """
    ck = load_checkpoint(path)
    ck["evaluation"] = dict(evaluation)
    save_checkpoint(path, ck)
    return Path(path)


def export_checkpoint(src: str | os.PathLike, dst: str | os.PathLike, evaluation: dict | None = None) -> Path:
    """A copy of a checkpoint for inference only: the optimiser and RNG state dropped (a third of the size;
    it cannot be resumed), provenance kept (same weights, same digest), ``evaluation`` replaced when given."""
    ck = load_checkpoint(src)
    ck["optimizer"], ck["rng"] = {"state": {}, "param_groups": []}, None
    if evaluation is not None:
        ck["evaluation"] = dict(evaluation)
    save_checkpoint(dst, ck)
    load_checkpoint(dst)
    return Path(dst)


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
