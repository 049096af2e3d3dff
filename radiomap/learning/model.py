"""The range network (radio point cloud paper, section III-A, Table I), its outputs and its loss.

A Transformer encoder reads a multi-antenna CIR (Z delay samples x 4 antennas of the UE's 2x2
array, as tokens from :func:`radiomap.learning.features.cir_features`) and a decoder with ``2 M``
learnable direction queries (M = 36 azimuths, 10 degrees apart, in the UE frame: M for the BS, M for
reflection points) regresses one range per query:

* a linear input embedding (eqs. 4-6), a learnable positional embedding (Z x D), a pre-norm
  Transformer encoder (L layers, H heads, feed-forward F) and a Transformer decoder (eq. 8) whose
  queries are the 2 M direction queries.
* regression heads (eq. 10) with a sigmoid output scaled to ``max_range_m``
  (:func:`output_scales`).
* loss (eqs. 16-18, :func:`range_loss`): masked MSE over the valid BS and RP directions plus
  ``lambda`` times the mean squared prediction over the empty directions (``lambda = 0.5``); ranges
  enter the loss in units of ``max_range_m`` (the same objective up to a constant factor).
* ``rp_target = "excess"``: the RP head regresses the bistatic excess path length instead of the
  range (:func:`excess_labels` makes the labels, :func:`excess_to_range` converts predictions back).
* ``head = "peaks"`` (with ``peak_features``): per query a pointer over the S delay samples (attention
  logits between the query and per-sample keys made from the sample's token encoding and its peak
  features) plus an empty class; the range is the chosen sample's interpolated peak delay (the sample
  index plus :func:`~radiomap.learning.features.cir_peaks`' offset) plus a learned correction bounded
  to one sample, times ``c T_s`` (:func:`peaks_loss`, :func:`decode_peaks`): the read-out has the
  sub-sample precision of the peak interpolation instead of that of a learned regression.

torch is imported only when a function here needs it (importing this module does not).
"""
from __future__ import annotations

import math
from contextlib import contextmanager
from typing import Iterator

import numpy as np

from ..constants import SPEED_OF_LIGHT
from .config import LearnModelConfig
from .features import PEAK_FEATURES

__all__ = ["RangeNet", "output_scales", "range_loss", "bins_loss", "peaks_loss", "head_loss", "decode_bins",
           "decode_peaks", "decode", "predict", "torch_threads", "excess_labels", "excess_to_range", "path_labels", "path_to_range", "rp_labels", "to_rp_range"]


def _build_module_classes():
    import torch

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
            if cfg.head == "peaks":
                kd = cfg.pointer_dim
                self.q_bs = nn.Linear(d, 2 * kd)                 # pointer query and correction query
                self.q_rp = nn.Linear(d, 2 * kd)
                self.key = nn.Linear(d, cfg.patch * 2 * kd)      # per-sample keys from the token's encoding
                self.slot = nn.Linear(PEAK_FEATURES, 2 * kd)     # plus the sample's own peak features
                self.empty_bs = nn.Linear(d, 1)
                self.empty_rp = nn.Linear(d, 1)
            else:
                self.head_bs = nn.Linear(d, cfg.head_outputs)
                self.head_rp = nn.Linear(d, cfg.head_outputs)

        def forward(self, x):
            """Ranges (B, 2, M) [m] (``regress``) or raw head outputs (B, 2, M, 2 K + 1) (``bins``)."""
            if x.ndim != 3 or x.shape[1:] != (self.cfg.n_tokens, self.embed.in_features):
                raise ValueError(f"input must be (B, {self.cfg.n_tokens}, {self.embed.in_features}); "
                                 f"got {tuple(x.shape)}")
            e = self.encoder(self.embed(x) + self.pos)
            q = self.queries.unsqueeze(0).expand(x.shape[0], -1, -1)
            h = self.decoder(q, e)  # (B, 2M, D)
            m = self.cfg.n_directions
            if self.cfg.head == "peaks":
                return self._pointer(x, e, h)
            if self.cfg.head == "bins":
                return torch.stack([self.head_bs(h[:, :m]), self.head_rp(h[:, m:])], dim=1)
            r_bs = self.head_bs(h[:, :m]).squeeze(-1)
            r_rp = self.head_rp(h[:, m:]).squeeze(-1)
            scale = torch.tensor(output_scales(self.cfg), dtype=r_bs.dtype)[None, :, None]
            return torch.sigmoid(torch.stack([r_bs, r_rp], dim=1)) * scale

        def _pointer(self, x, e, h):
            """``peaks`` head: (B, 2, M, 3 S + 1) = empty logit, S sample logits, S candidate ranges [m], S
            peak-interpolated delays [samples] (the candidates without the correction)."""
            cfg = self.cfg
            b, t, _ = x.shape
            m, kd, s = cfg.n_directions, cfg.pointer_dim, cfg.used_samples
            pf = x.reshape(b, t, cfg.patch, cfg.features_per_sample)[..., -PEAK_FEATURES:].reshape(b, s, PEAK_FEATURES)
            k = self.key(e).reshape(b, s, 2 * kd) + self.slot(pf)                       # (B, S, 2 kd)
            q = torch.stack([self.q_bs(h[:, :m]), self.q_rp(h[:, m:])], dim=1)          # (B, 2, M, 2 kd)
            scale = 1.0 / math.sqrt(kd)
            logits = torch.einsum("bcmk,bsk->bcms", q[..., :kd], k[..., :kd]) * scale
            corr = torch.tanh(torch.einsum("bcmk,bsk->bcms", q[..., kd:], k[..., kd:]) * scale)
            empty = torch.stack([self.empty_bs(h[:, :m]), self.empty_rp(h[:, m:])], dim=1)    # (B, 2, M, 1)
            with torch.autocast(device_type=x.device.type, enabled=False):   # metres need float32
                base = (torch.arange(s, device=x.device, dtype=torch.float32) + pf[..., 2].float())[:, None, None]
                base = base.expand(b, 2, m, s)
                cand = (base + corr.float()) * sample_length_m(cfg)
                return torch.cat([empty.float(), logits.float(), cand, base], dim=-1)

    return _RangeNet


def sample_length_m(cfg: LearnModelConfig) -> float:
    """Path length of one delay sample [m]: ``c T_s`` (1.22 m at 245.76 MHz)."""
    return SPEED_OF_LIGHT / float(cfg.sampling_rate_hz)


_CLASSES: dict[str, type] = {}
"""The torch module class, built on first use (so that importing this module does not import torch)."""


def output_scales(cfg: LearnModelConfig) -> tuple[float, float]:
    """Output scales [m] of the (BS, RP) heads: ``max_range_m``, and for the RP head ``cfg.rp_scale_m`` (twice
    that with ``rp_target = "excess"`` or ``"path"``)."""
    return (float(cfg.max_range_m), cfg.rp_scale_m)


def RangeNet(cfg: LearnModelConfig):  # noqa: N802 (factory keeps torch import lazy)
    """Build the range network (a ``torch.nn.Module``) for ``cfg``.

    ``module(x)`` takes features (B, Z / patch, patch * F) from
    :func:`radiomap.learning.features.cir_features` and returns (B, 2, M) ranges [m]: ``[:, 0]`` towards
    the BS, ``[:, 1]`` towards a reflection point, for the M directions of
    :func:`radiomap.learning.features.direction_grid` (UE frame).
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
    import torch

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


def _class_terms(logits, cls, mask):
    """Per channel (BS, RP) mean cross entropy of ``logits`` (B, 2, M, C) against classes ``cls`` (B, 2, M) over the
    directions with a path and over the empty ones, and the (2,) counts of directions with a path."""
    import torch
    import torch.nn.functional as F

    ce = F.cross_entropy(logits.reshape(-1, logits.shape[-1]), cls.reshape(-1), reduction="none").reshape(mask.shape)
    n_valid = mask.sum(dim=(0, 2)).clamp(min=1)
    n_empty = (~mask).sum(dim=(0, 2)).clamp(min=1)
    ce_valid = torch.where(mask, ce, torch.zeros_like(ce)).sum(dim=(0, 2)) / n_valid
    ce_empty = torch.where(mask, torch.zeros_like(ce), ce).sum(dim=(0, 2)) / n_empty
    return ce_valid, ce_empty, n_valid


def _class_loss_total(ce_valid, ce_empty, off_loss, empty_weight: float, offset_weight: float):
    """The total of a classification head's terms and its ``parts`` dict (:func:`bins_loss`, :func:`peaks_loss`)."""
    total = ce_valid.sum() + empty_weight * ce_empty.sum() + offset_weight * off_loss.sum()
    a, e, o = ce_valid.detach(), ce_empty.detach(), off_loss.detach()
    parts = {"bs": float(a[0]), "rp": float(a[1]), "empty_bs": float(e[0]), "empty_rp": float(e[1]),
             "offset_bs": float(o[0]), "offset_rp": float(o[1])}
    return total, parts


def _detected(p_empty, rng):
    """Ranges ``rng`` (B, 2, M) where a path is detected, else 0: RP where the empty probability is below 0.5, BS in
    the one direction where it is least likely."""
    import torch

    det_rp = p_empty[:, 1] < 0.5
    det_bs = torch.zeros_like(det_rp)
    det_bs.scatter_(1, torch.argmin(p_empty[:, 0], dim=1, keepdim=True), True)
    return torch.where(torch.stack([det_bs, det_rp], dim=1), rng, torch.zeros_like(rng))


def bins_loss(out, target, mask, cfg: LearnModelConfig, empty_weight: float = 0.5, offset_weight: float = 1.0):
    """Loss of the ``bins`` head: cross entropy over the ``K + 1`` classes plus a smooth-L1 offset term.

    Per channel (BS, RP): the mean cross entropy over the directions with a path plus ``empty_weight``
    (``lambda`` of eq. 16) times the mean over the empty ones (target class 0); plus ``offset_weight``
    times the smooth-L1 error of the offsets (in bins, from the bin centre) of the true bin and its two
    neighbours, over the directions with a path (so a neighbour chosen by the classifier still gives
    a range close to the truth).

    Parameters
    ----------
    out : (B, 2, M, 2 K + 1) torch.Tensor
        Raw head outputs (``RangeNet`` with ``head = "bins"``): logits ``[..., :K + 1]``, offsets ``[..., K + 1:]``.
    target, mask : (B, 2, M) torch.Tensor
        Ranges [m] and validity (as for :func:`range_loss`).
    cfg : LearnModelConfig
    empty_weight, offset_weight : float

    Returns
    -------
    total : torch scalar
    parts : dict of floats ``bs``, ``rp`` (valid-direction cross entropy), ``empty_bs``, ``empty_rp``,
        ``offset_bs``, ``offset_rp``.
    """
    import torch
    import torch.nn.functional as F

    k = cfg.n_range_bins
    _check_head_out(out, target, mask, cfg)
    mask = mask.bool()
    w = float(cfg.range_bin_m)
    logits, offsets = out[..., :k + 1].float(), out[..., k + 1:].float()
    r = torch.where(mask, target, torch.zeros_like(target)).float()
    b0 = torch.clamp((r / w).long(), 0, k - 1)                       # 0-based bin of the true range
    cls = torch.where(mask, b0 + 1, torch.zeros_like(b0))
    ce_valid, ce_empty, n_valid = _class_terms(logits, cls, mask)
    nb = torch.clamp(b0[..., None] + torch.arange(-1, 2, device=out.device), 0, k - 1)    # (B, 2, M, 3)
    off = torch.gather(offsets, -1, nb)
    t_off = (r[..., None] - (nb.float() + 0.5) * w) / w
    sl1 = F.smooth_l1_loss(off, t_off, reduction="none", beta=0.1).mean(-1)
    off_loss = torch.where(mask, sl1, torch.zeros_like(sl1)).sum(dim=(0, 2)) / n_valid
    return _class_loss_total(ce_valid, ce_empty, off_loss, empty_weight, offset_weight)


def decode_bins(out, cfg: LearnModelConfig):
    """Ranges [m] from the ``bins`` head's raw outputs, 0 where no path is detected.

    A direction has a path where the empty class has probability below 0.5 (RP), and for the BS in the
    single direction where it is least likely (eq. 11's single-BS case); its range is
    ``(k* + 0.5 + offset[k*]) w`` for the most likely bin ``k*`` (0-based) with ``bins_decode = "argmax"``,
    or ``w sum_k p(k | not empty) (k + 0.5 + offset[k])`` with ``"mean"``; at least 1 mm.

    Parameters
    ----------
    out : (B, 2, M, 2 K + 1) torch.Tensor
    cfg : LearnModelConfig

    Returns
    -------
    (B, 2, M) torch.Tensor
        Ranges [m]; 0 in directions without a detected path (so that the range-threshold detection rule
        of :class:`~radiomap.learning.estimates.RangeEstimates` applies unchanged).
    """
    import torch

    k = cfg.n_range_bins
    logits, offsets = out[..., :k + 1].float(), out[..., k + 1:].float()
    p_empty = torch.softmax(logits, dim=-1)[..., 0]
    if cfg.bins_decode == "mean":   # posterior mean over the non-empty bins
        pb = torch.softmax(logits[..., 1:], dim=-1)
        centres = torch.arange(k, dtype=pb.dtype, device=pb.device) + 0.5 + offsets
        rng = ((pb * centres).sum(-1) * cfg.range_bin_m).clamp(min=1e-3)
    else:
        kb = torch.argmax(logits[..., 1:], dim=-1, keepdim=True)
        rng = ((kb.float() + 0.5 + torch.gather(offsets, -1, kb)) * cfg.range_bin_m).squeeze(-1).clamp(min=1e-3)
    return _detected(p_empty, rng)


def _check_head_out(out, target, mask, cfg: LearnModelConfig) -> None:
    """ValueError unless a head's raw outputs are (B, 2, M, ``cfg.head_outputs``) and ``target``, ``mask`` (when given)
    (B, 2, M)."""
    h = cfg.head_outputs
    if out.ndim != 4 or out.shape[1] != 2 or out.shape[-1] != h or (
            target is not None and (out.shape[:3] != target.shape or target.shape != mask.shape)):
        raise ValueError(f"out must be (B, 2, M, {h}) and target, mask (B, 2, M); got {tuple(out.shape)}, "
                         f"{None if target is None else tuple(target.shape)}, "
                         f"{None if mask is None else tuple(mask.shape)}")


def peak_slots(base, target_m, cfg: LearnModelConfig, snap_samples: float = 0.5):
    """Target sample of the ``peaks`` head: the sample whose interpolated peak delay ``base`` lies nearest the
    true delay when within ``snap_samples``, else the sample nearest the true delay (the path has no peak of
    its own there: it overlaps another one), clamped to [0, S - 1].

    Parameters
    ----------
    base : (B, 2, M, S) torch.Tensor
        Interpolated delays [samples] (the head's last S outputs: the sample index plus the peak offset).
    target_m : (B, 2, M) torch.Tensor
        True path lengths [m].

    Returns
    -------
    (B, 2, M) torch.LongTensor
    """
    import torch

    t = target_m.float() / sample_length_m(cfg)
    is_peak = base != torch.arange(base.shape[-1], device=base.device, dtype=base.dtype)
    dist = torch.where(is_peak, (base - t[..., None]).abs(), torch.full_like(base, float("inf")))
    dmin, near = dist.min(dim=-1)
    fallback = torch.clamp(torch.round(t), 0, base.shape[-1] - 1).long()
    return torch.where(dmin <= snap_samples, near, fallback)


def peaks_loss(out, target, mask, cfg: LearnModelConfig, empty_weight: float = 0.5, offset_weight: float = 1.0):
    """Loss of the ``peaks`` head: cross entropy over the ``S + 1`` classes (empty, then the S delay samples)
    plus a smooth-L1 term on the target sample's candidate range.

    Per channel (BS, RP): the mean cross entropy over the directions with a path, whose class is the
    sample of :func:`peak_slots`, plus ``empty_weight`` times the mean over the empty ones (class 0); plus
    ``offset_weight`` times the smooth-L1 error (in samples, ``beta`` 0.05) of the target sample's
    candidate (its peak delay plus the correction) against the true delay, over the directions with a path.

    Parameters
    ----------
    out : (B, 2, M, 3 S + 1) torch.Tensor
        Raw head outputs (``RangeNet`` with ``head = "peaks"``).
    target, mask : (B, 2, M) torch.Tensor
        Path lengths [m] (the BS range for channel 0, the RP target for channel 1) and validity.
    cfg : LearnModelConfig
    empty_weight, offset_weight : float

    Returns
    -------
    total : torch scalar
    parts : dict of floats ``bs``, ``rp``, ``empty_bs``, ``empty_rp``, ``offset_bs``, ``offset_rp``.
    """
    import torch
    import torch.nn.functional as F

    _check_head_out(out, target, mask, cfg)
    s = cfg.used_samples
    mask = mask.bool()
    logits, cand, base = out[..., :s + 1].float(), out[..., s + 1:2 * s + 1].float(), out[..., 2 * s + 1:].float()
    r = torch.where(mask, target, torch.zeros_like(target)).float()
    slot = peak_slots(base, r, cfg)
    cls = torch.where(mask, slot + 1, torch.zeros_like(slot))
    ce_valid, ce_empty, n_valid = _class_terms(logits, cls, mask)
    w = sample_length_m(cfg)
    picked = torch.gather(cand, -1, slot[..., None]).squeeze(-1)
    sl1 = F.smooth_l1_loss(picked / w, r / w, reduction="none", beta=0.05)
    off_loss = torch.where(mask, sl1, torch.zeros_like(sl1)).sum(dim=(0, 2)) / n_valid
    return _class_loss_total(ce_valid, ce_empty, off_loss, empty_weight, offset_weight)


def decode_peaks(out, cfg: LearnModelConfig):
    """Ranges [m] from the ``peaks`` head's raw outputs, 0 where no path is detected.

    Detection as :func:`decode_bins` (RP: empty probability below 0.5; BS: the direction where it is least
    likely); the range is the candidate of the most likely delay sample (at least 1 mm).

    Parameters
    ----------
    out : (B, 2, M, 3 S + 1) torch.Tensor
    cfg : LearnModelConfig

    Returns
    -------
    (B, 2, M) torch.Tensor
    """
    import torch

    _check_head_out(out, None, None, cfg)
    s = cfg.used_samples
    logits, cand = out[..., :s + 1].float(), out[..., s + 1:2 * s + 1].float()
    p_empty = torch.softmax(logits, dim=-1)[..., 0]
    kb = torch.argmax(logits[..., 1:], dim=-1, keepdim=True)
    rng = torch.gather(cand, -1, kb).squeeze(-1).clamp(min=1e-3)
    return _detected(p_empty, rng)


def head_loss(out, target, mask, cfg: LearnModelConfig, empty_weight: float = 0.5, offset_weight: float = 1.0):
    """The training loss of the configured head: :func:`range_loss` (``regress``), :func:`bins_loss` or
    :func:`peaks_loss`."""
    if cfg.head == "peaks":
        return peaks_loss(out, target, mask, cfg, empty_weight, offset_weight)
    if cfg.head == "bins":
        return bins_loss(out, target, mask, cfg, empty_weight, offset_weight)
    return range_loss(out, target, mask, output_scales(cfg), empty_weight)


def decode(out, cfg: LearnModelConfig):
    """(B, 2, M) ranges [m] from the network's raw output (identity for ``regress``)."""
    if cfg.head == "peaks":
        return decode_peaks(out, cfg)
    return decode_bins(out, cfg) if cfg.head == "bins" else out


def predict(model, x: np.ndarray, batch_size: int = 256) -> np.ndarray:
    """Run the network in eval mode without gradients, ``batch_size`` examples at a time.

    Parameters
    ----------
    model : torch.nn.Module
        From :func:`RangeNet` (left in eval mode).
    x : (N, Z / patch, patch * F) float32
        Features (:func:`radiomap.learning.features.cir_features`).

    Returns
    -------
    (N, 2, M) float32
        Ranges [m] (BS, RP) per direction bin.
    """
    import torch

    from .device import inference_autocast

    model.eval()
    out = []
    dev = next(model.parameters()).device
    with torch.no_grad():
        for i in range(0, len(x), batch_size):
            xb = torch.from_numpy(x[i:i + batch_size]).to(dev, non_blocking=True)
            with inference_autocast(dev):
                o = model(xb)
            out.append(decode(o.float(), model.cfg).cpu().numpy())
    return np.concatenate(out) if out else np.zeros((0, 2, model.cfg.n_directions), np.float32)


@contextmanager
def torch_threads(threads: int) -> Iterator[None]:
    """``torch.set_num_threads(threads)`` for the ``with`` block (0 = leave as is), restored afterwards."""
    import torch

    old = torch.get_num_threads()
    if threads:
        torch.set_num_threads(int(threads))
    try:
        yield
    finally:
        torch.set_num_threads(old)


def _bistatic_lengths(data: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(N, M) path lengths ``|p - u| + |b - p|`` (NaN where no RP) and (N, 1) ``|b - u|`` [m] of ``data``'s RPs."""
    missing = [k for k in ("rp_points", "ue_positions", "bs_position") if k not in data]
    if missing:
        raise ValueError(f"rp_target 'excess' / 'path' needs the dataset geometry {missing}; got arrays {sorted(data)}")
    p = np.asarray(data["rp_points"], dtype=np.float64)
    u = np.asarray(data["ue_positions"], dtype=np.float64)
    b = np.asarray(data["bs_position"], dtype=np.float64).reshape(3)
    if p.ndim != 3 or p.shape[2] != 3 or u.shape != (len(p), 3):
        raise ValueError(f"rp_points must be (N, M, 3) and ue_positions (N, 3); got {p.shape} and {u.shape}")
    return (np.linalg.norm(p - u[:, None], axis=2) + np.linalg.norm(b - p, axis=2),
            np.linalg.norm(b - u, axis=1)[:, None])


def excess_labels(data: dict[str, np.ndarray]) -> np.ndarray:
    """(N, M) float32 bistatic excess path lengths ``|p - u| + |b - p| - |b - u|`` [m] of the labelled RPs.

    ``data`` needs ``rp_points`` (N, M, 3) (NaN where no RP), ``ue_positions`` (N, 3) and ``bs_position``
    (3,), world frame [m]; 0 where there is no RP.
    """
    length, d = _bistatic_lengths(data)
    ex = length - d
    return np.where(np.isfinite(ex), np.maximum(ex, 0.0), 0.0).astype(np.float32)


def path_labels(data: dict[str, np.ndarray]) -> np.ndarray:
    """(N, M) float32 bistatic path lengths ``|p - u| + |b - p|`` [m] of the labelled RPs (``rp_target = "path"``;
    ``data`` as for :func:`excess_labels`); 0 where there is no RP."""
    length, _ = _bistatic_lengths(data)
    return np.where(np.isfinite(length), length, 0.0).astype(np.float32)


def rp_labels(data: dict[str, np.ndarray], rp_target: str) -> np.ndarray:
    """(N, M) float32 RP targets [m] for ``rp_target`` (``range``: ``data["rp_range_m"]``; ``excess``, ``path``)."""
    if rp_target == "excess":
        return excess_labels(data)
    if rp_target == "path":
        return path_labels(data)
    return np.asarray(data["rp_range_m"], dtype=np.float32)


def path_to_range(bs_range_m: np.ndarray, bs_valid: np.ndarray, path_m: np.ndarray,
                  directions_rad: np.ndarray) -> np.ndarray:
    """RP ranges [m] from bistatic path lengths ``L`` (N, M): :func:`excess_to_range` of ``L - r_BS`` with the
    range ``r_BS`` of the valid BS bin of each row (arguments as there)."""
    bs = np.asarray(bs_range_m, dtype=np.float64)
    if bs.ndim != 2 or np.shape(path_m) != bs.shape or np.shape(bs_valid) != bs.shape:
        raise ValueError(f"bs_range_m, bs_valid, path_m must be the same (N, M); got {bs.shape}, "
                         f"{np.shape(bs_valid)}, {np.shape(path_m)}")
    d = np.sum(np.where(bs_valid, bs, 0.0), axis=1, keepdims=True)
    return excess_to_range(bs, bs_valid, np.asarray(path_m, dtype=np.float64) - d, directions_rad)


def to_rp_range(bs_range_m: np.ndarray, bs_valid: np.ndarray, rp_m: np.ndarray, directions_rad: np.ndarray,
                rp_target: str) -> np.ndarray:
    """RP ranges [m] from the RP head's (N, M) estimates of ``rp_target`` (unchanged for ``range``); 0 stays 0."""
    if rp_target == "range":
        return np.asarray(rp_m, dtype=np.float64)
    conv = excess_to_range if rp_target == "excess" else path_to_range
    r = conv(bs_range_m, bs_valid, rp_m, directions_rad)
    return np.where(np.asarray(rp_m) > 0, r, 0.0)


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
