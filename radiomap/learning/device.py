"""Where the range network runs: the device choice (``auto`` / ``cpu`` / ``cuda``), mixed precision on a GPU
and how batches reach it.

* :func:`resolve_device`: ``auto`` picks CUDA when torch sees a GPU and the CPU otherwise; ``cuda``
  asked for on a machine without one falls back to the CPU with a logged warning (the run goes on,
  with the CPU's numbers); ``cpu`` is always the CPU.
* :class:`DevicePlan`: what a training or inference run does on that device. On CUDA: automatic mixed
  precision (bfloat16 where the GPU supports it, else float16 with a gradient scaler), the dataset
  kept on the GPU when it takes under a quarter of its free memory (else batches copied from pinned
  host memory without blocking), cuDNN autotuning. On the CPU: float32, the torch thread count given.

torch is imported only when a device is resolved.
"""
from __future__ import annotations

import contextlib
import logging
from dataclasses import dataclass
from typing import Any

__all__ = ["DEVICES", "resolve_device", "DevicePlan", "inference_autocast"]

log = logging.getLogger(__name__)

DEVICES = ("auto", "cpu", "cuda")
"""Accepted device names (``--device``)."""


def resolve_device(name: str = "auto"):
    """The ``torch.device`` to run on for ``name`` (see the module docstring).

    Parameters
    ----------
    name : str
        ``auto``, ``cpu``, ``cuda`` or ``cuda:N``.

    Returns
    -------
    torch.device

    Raises
    ------
    ValueError
        For any other name.
    """
    import torch

    n = str(name).strip().lower()
    if n not in DEVICES and not (n.startswith("cuda:") and n[5:].isdigit()):
        raise ValueError(f"device must be one of {DEVICES} (or cuda:N); got {name!r}")
    has_cuda = bool(torch.cuda.is_available())
    if n == "cpu" or (n == "auto" and not has_cuda):
        return torch.device("cpu")
    if n.startswith("cuda") and not has_cuda:
        log.warning("device %r asked for, but torch sees no CUDA GPU (torch %s, CUDA build %s): running on the CPU",
                    name, torch.__version__, torch.version.cuda or "none")
        return torch.device("cpu")
    if n.startswith("cuda:") and int(n[5:]) >= torch.cuda.device_count():
        raise ValueError(f"device {name!r}: torch sees {torch.cuda.device_count()} CUDA GPU(s)")
    return torch.device(n if n != "auto" else "cuda")


def _amp_dtype():
    """bfloat16 where the current GPU supports it, else float16."""
    import torch

    return torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16


def inference_autocast(device):
    """Autocast for running a network on ``device`` (a ``torch.device``): mixed precision on CUDA, a no-op
    elsewhere."""
    import torch

    if device.type != "cuda":
        return contextlib.nullcontext()
    return torch.autocast(device_type="cuda", dtype=_amp_dtype())


@dataclass
class DevicePlan:
    """How a run uses its device (see the module docstring).

    Attributes
    ----------
    device : torch.device
    amp_dtype : torch.dtype or None
        Autocast dtype on CUDA (bfloat16 or float16); None on the CPU (float32).
    scaler : torch.amp.GradScaler or None
        Gradient scaler for float16 autocast; None otherwise.
    """

    device: Any
    amp_dtype: Any = None
    scaler: Any = None

    @classmethod
    def make(cls, name: str = "auto", mixed_precision: bool = True) -> "DevicePlan":
        """The plan for device ``name`` (:func:`resolve_device`); mixed precision only on CUDA."""
        import torch

        dev = resolve_device(name)
        if dev.type != "cuda":
            return cls(dev)
        torch.backends.cudnn.benchmark = True
        if not mixed_precision:
            return cls(dev)
        dtype = _amp_dtype()
        return cls(dev, dtype, torch.amp.GradScaler("cuda") if dtype == torch.float16 else None)

    @property
    def is_cuda(self) -> bool:
        return self.device.type == "cuda"

    def autocast(self):
        """Autocast context for the forward pass and the loss (a no-op on the CPU)."""
        import torch

        if self.amp_dtype is None:
            return contextlib.nullcontext()
        return torch.autocast(device_type=self.device.type, dtype=self.amp_dtype)

    def place_dataset(self, *tensors):
        """The training tensors where batches are drawn from: on the GPU when they fit in a quarter of its
        free memory, else in pinned host memory (copied per batch without blocking); unchanged on the CPU."""
        import torch

        if not self.is_cuda:
            return tensors
        size = sum(t.element_size() * t.nelement() for t in tensors)
        free, _ = torch.cuda.mem_get_info(self.device)
        if size < free / 4:
            log.info("dataset (%.0f MB) kept on %s", size / 1e6, self.device)
            return tuple(t.to(self.device) for t in tensors)
        log.info("dataset (%.0f MB) in pinned host memory, batches copied to %s", size / 1e6, self.device)
        return tuple(t.pin_memory() for t in tensors)

    def batch(self, *tensors):
        """Tensors of one batch on the device (non-blocking copies from pinned memory)."""
        return tuple(t.to(self.device, non_blocking=True) for t in tensors)

    def describe(self) -> str:
        """One line: device and precision."""
        if not self.is_cuda:
            return f"{self.device} (float32)"
        return f"{self.device} ({str(self.amp_dtype).replace('torch.', '') if self.amp_dtype else 'float32'})"
