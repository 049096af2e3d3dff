"""Post-steps on the network's ranges using the CIR itself (beyond the paper), and how to score them.

The network detects directions and gives coarse ranges; these steps keep its detections and
directions and take the precision from the CIR:

* :func:`refine_ranges` (``[learn_refine]``): the LoS delay by a matched filter around the network's
  BS range, then each detected RP bin takes the length of a CLEAN path
  (:meth:`radiomap.learning.clean.CleanEstimator.extract`) of the LoS-free residual that matches the
  network's RP in length and azimuth; the range follows from the UE-BS ellipse.
* :func:`snap_rp_ranges` (``[learn_snap]``): a joint parametric fit of the LoS and every detected RP
  path to the CIR, each RP range searched around the network's, and a matched-filter SNR per bin
  that an SNR cut (``min_snr_db``) uses to drop false alarms.
* :func:`per_example_chamfer` and :func:`choose_snr_cut`: the per-example UE-frame Chamfer distance of
  RP ranges against labels, and the SNR cut that minimises its mean on validation examples.

Both configurations share :class:`CirSearchConfig` (CIR sampling and the search windows); their TOML
sections keep their own keys, defaults and order.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import register_config
from ..constants import SPEED_OF_LIGHT
from .clean import CleanConfig, CleanEstimator
from .estimates import RangeEstimates

__all__ = ["CirSearchConfig", "RefineConfig", "refine_ranges", "SnapConfig", "SnapResult", "snap_rp_ranges",
           "per_example_chamfer", "choose_snr_cut"]


@dataclass
class CirSearchConfig:
    """CIR sampling and the search windows around the network's ranges, shared by :class:`RefineConfig`
    and :class:`SnapConfig` (the fields they start with, in this order).

    Attributes
    ----------
    sampling_rate_hz, bandwidth_hz : float
        As the CIR synthesis [Hz].
    bs_window_m : float
        The LoS delay is searched within +- this of the network's BS range [m].
    rp_window_m : float
        Each RP is searched within +- this of the network's RP [m] (in path length for the
        refinement, in range for the snap; each subclass sets its default).
    """

    sampling_rate_hz: float = 245.76e6
    bandwidth_hz: float = 100e6
    bs_window_m: float = 6.0
    rp_window_m: float = 4.0


# --------------------------------------------------------------------------- refinement
@register_config("learn_refine")
@dataclass
class RefineConfig(CirSearchConfig):
    """Model-based refinement of the network's ranges on the CIR (beyond the paper).

    Attributes
    ----------
    sampling_rate_hz, bandwidth_hz, bs_window_m : float
        See :class:`CirSearchConfig`.
    rp_window_m : float
        A CLEAN path is matched to a network RP if its length is within +- this of the length
        implied by the network's RP range [m] ...
    rp_angle_window_deg : float
        ... and its azimuth within +- this of the RP's direction bin [deg].
    delay_step : float
        Fine delay grid step [samples].
    """

    rp_window_m: float = 4.0
    rp_angle_window_deg: float = 20.0
    delay_step: float = 0.02


def refine_ranges(est: RangeEstimates, cirs: np.ndarray, array, cfg: RefineConfig | None = None) -> RangeEstimates:
    """Refine network ranges on the CIR: the network detects and associates, the CIR gives the precision.

    Per example: the LoS delay is the matched-filter peak (sinc pulse, energy over the antennas) within
    ``bs_window_m`` of the network's BS range; the fitted LoS is subtracted and CLEAN
    (:meth:`~radiomap.learning.clean.CleanEstimator.extract`) lists the paths of the residual; every
    detected RP bin ``i`` takes, among the paths longer than the LoS whose length is within
    ``rp_window_m`` of ``L = r + |b - r u_i|`` (``r`` the network's RP range, ``b`` the UE-frame BS)
    and whose azimuth is within ``rp_angle_window_deg`` of ``theta_i`` (UE frame), the one nearest in
    length; the range follows from the ellipse ``r = (L^2 - |b|^2) / (2 (L - b . u_i))`` (bins without
    such a path keep the network's range). Detections and directions are the network's.

    Parameters
    ----------
    est : RangeEstimates
        Network output for the N CIRs.
    cirs : (N, Z, A) complex
        The CIRs.
    array : Array or dict
        The UE array.
    cfg : RefineConfig

    Returns
    -------
    RangeEstimates
        Same detections, refined ``bs_range_m`` and ``rp_range_m``.
    """
    from ..channel.arrays import array_from_dict

    cfg = cfg or RefineConfig()
    arr = array_from_dict(array)
    c = np.asarray(cirs, dtype=np.complex128)
    if c.ndim != 3 or len(c) != len(est) or c.shape[2] != arr.n_elements:
        raise ValueError(f"cirs must be ({len(est)}, Z, {arr.n_elements}) complex; got {c.shape}")
    n, z, a = c.shape
    fs, bw = cfg.sampling_rate_hz, cfg.bandwidth_hz
    t = np.arange(z) / fs
    th = est.directions_rad
    bs_r = est.bs_range_m.copy()
    rp_r = est.rp_range_m.copy()
    c_light = SPEED_OF_LIGHT
    clean = CleanEstimator(arr, CleanConfig(sampling_rate_hz=fs, bandwidth_hz=bw, n_directions=len(th)))

    def pulses(l_lo: float, l_hi: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        k0 = np.floor(max(l_lo, 0.0) / c_light * fs)
        k1 = np.ceil(max(l_hi, 0.0) / c_light * fs)
        tau = np.arange(k0, k1 + 1e-9, cfg.delay_step) / fs
        s = np.sinc(bw * (t[None, :] - tau[:, None]))
        return tau, s, np.sum(s * s, axis=1)

    for k in range(n):  # per example: windows depend on that example's network output
        i_bs = int(np.argmax(np.where(est.bs_valid[k], est.bs_range_m[k], -np.inf))) if est.bs_valid[k].any() else -1
        if i_bs < 0:
            continue
        r0 = est.bs_range_m[k, i_bs]
        tau, s, nrm = pulses(r0 - cfg.bs_window_m, r0 + cfg.bs_window_m)
        g = (s @ c[k]) / nrm[:, None]                      # (F, A) LS amplitudes
        j = int(np.argmax(np.sum(np.abs(g) ** 2, axis=1) * nrm))
        bs_r[k, i_bs] = tau[j] * c_light
        res = c[k] - np.outer(s[j], g[j])                  # LoS removed
        b = bs_r[k, i_bs] * np.array([np.cos(th[i_bs]), np.sin(th[i_bs])])
        rp_bins = np.flatnonzero(est.rp_valid[k])
        if len(rp_bins) == 0:
            continue
        paths = clean.extract(res)                           # (P, 3): delay, azimuth, |alpha| of the residual
        if len(paths) == 0:
            continue
        u = np.stack([np.cos(th[rp_bins]), np.sin(th[rp_bins])], axis=1)    # (K, 2)
        r = est.rp_range_m[k, rp_bins]
        l_hat = r + np.linalg.norm(b[None] - r[:, None] * u, axis=1)       # implied path lengths (K,)
        lp = paths[:, 0] * c_light
        dl = np.abs(lp[None, :] - l_hat[:, None])                           # (K, P)
        dang = np.abs(np.angle(np.exp(1j * (paths[None, :, 1] - th[rp_bins][:, None]))))
        ok = (dl <= cfg.rp_window_m) & (dang <= np.radians(cfg.rp_angle_window_deg)) & (lp[None, :] > bs_r[k, i_bs])
        best = np.argmin(np.where(ok, dl, np.inf), axis=1)
        has = ok[np.arange(len(rp_bins)), best]
        ln = lp[best[has]]
        den = 2 * (ln - u[has] @ b)
        good = den > 0
        rp_r[k, rp_bins[has][good]] = np.maximum((ln[good] ** 2 - b @ b) / den[good], 0.0)
    out = RangeEstimates(bs_r, rp_r, est.bs_valid.copy(), est.rp_valid.copy(), est.directions_rad, est.threshold_m)
    return out


# --------------------------------------------------------------------------- snap
@register_config("learn_snap")
@dataclass
class SnapConfig(CirSearchConfig):
    """Joint CIR fit of the network's RP ranges ("snap" post-step, beyond the paper).

    Attributes
    ----------
    sampling_rate_hz, bandwidth_hz, bs_window_m : float
        See :class:`CirSearchConfig`.
    rp_window_m : float
        Each RP range is searched within +- this of the network's range [m] (3 m: the best of 2, 3 and
        5 m by the mean per-example Chamfer on 120 validation examples of the ``cpu`` model).
    range_step_m : float
        Range grid step of the search [m].
    n_iter : int
        Alternations of (per-path delay search on its own residual, joint least squares of all amplitudes).
    min_snr_db : float
        Detected RP bins whose fitted path has a matched-filter SNR below this are dropped (false-alarm
        cut; ``-inf`` keeps all). Choose it on validation data (:func:`choose_snr_cut`); the default 4 dB
        is what that chose on 120 validation examples of the ``cpu`` model.
    ridge : float
        Relative Tikhonov regularisation of the joint least squares (columns of nearly equal steering
        and delay are otherwise ill-conditioned).
    """

    rp_window_m: float = 3.0
    range_step_m: float = 0.05
    n_iter: int = 4
    min_snr_db: float = 4.0
    ridge: float = 1e-3


@dataclass
class SnapResult:
    """Output of :func:`snap_rp_ranges`.

    Attributes
    ----------
    estimates : RangeEstimates
        Refined BS and RP ranges; RP bins below ``min_snr_db`` removed from ``rp_valid``.
    rp_snr_db : (N, M) float64
        Matched-filter SNR of each detected bin's fitted path [dB] (``-inf`` where not detected):
        ``|alpha|^2 |a|^2 |s|^2 / sigma^2`` with ``sigma^2`` the noise variance per CIR entry.
    """

    estimates: RangeEstimates
    rp_snr_db: np.ndarray


def _ellipse_length(r: np.ndarray, u: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Path length ``r + |b - r u|`` [m] for ranges r (..., C) along unit vectors u (..., 2), UE-frame BS b (2,)."""
    return r + np.hypot(b[0] - r * u[..., 0:1], b[1] - r * u[..., 1:2])


@dataclass
class _SnapGrids:
    """What the fit of every CIR shares: sample times, bin directions and steering, search offsets."""

    t: np.ndarray          # (Z,) sample times [s]
    th: np.ndarray         # (M,) bin centres [rad], UE frame
    steer: np.ndarray      # (M, A) steering vectors of the bin centres
    uu: np.ndarray         # (M, 2) unit vectors of the bin centres
    off_rp: np.ndarray     # (C,) RP range offsets [m] within +- rp_window_m
    off_bs: np.ndarray     # LoS length offsets [m] within +- bs_window_m
    bs_off: np.ndarray     # (41,) LoS azimuth offsets [rad] within its bin
    bw: float

    @classmethod
    def make(cls, th: np.ndarray, n_samples: int, arr, cfg: SnapConfig) -> "_SnapGrids":
        t = np.arange(n_samples) / cfg.sampling_rate_hz
        steer = arr.steering(th, np.zeros_like(th))                      # (M, A)
        uu = np.stack([np.cos(th), np.sin(th)], axis=1)                  # (M, 2)
        off_rp = np.arange(-cfg.rp_window_m, cfg.rp_window_m + 1e-9, cfg.range_step_m)
        off_bs = np.arange(-cfg.bs_window_m, cfg.bs_window_m + 1e-9, cfg.range_step_m)
        half = np.pi / len(th)
        bs_off = np.linspace(-half, half, 41)                           # LoS azimuth grid within its bin
        return cls(t, th, steer, uu, off_rp, off_bs, bs_off, cfg.bandwidth_hz)

    def pulse(self, length_m: np.ndarray) -> np.ndarray:
        """(..., Z) sinc pulses of paths of lengths ``length_m`` (...) [m]."""
        return np.sinc(self.bw * (self.t - length_m[..., None] / SPEED_OF_LIGHT))


@dataclass
class _JointFit:
    """The joint least-squares fit of one CIR for given path lengths."""

    s_all: np.ndarray      # (1 + K, Z) pulses: LoS, then the K RP paths
    alpha: np.ndarray      # (K,) complex RP amplitudes
    fit_los: np.ndarray    # (Z, A) fitted LoS
    res: np.ndarray        # (Z, A) CIR minus all fitted paths


def _matched_peak(candidates_m: np.ndarray, pulses: np.ndarray, y: np.ndarray) -> float:
    """The candidate length [m] whose pulse (C, Z) carries most energy of ``y`` (Z, A), summed over antennas."""
    e = np.sum(np.abs(pulses @ y) ** 2, axis=1) / np.sum(pulses * pulses, axis=1)
    return candidates_m[int(np.argmax(e))]


def _los_direction(h: np.ndarray, l0: float, i_bs: int, arr, g: _SnapGrids) -> np.ndarray:
    """(2,) UE-frame unit vector of the LoS: beamforming of the LoS antenna vector within the BS bin.

    Only the ellipse uses it; the bin centre itself stays the reported direction (eq. 11).
    """
    bs_steer = arr.steering(g.th[i_bs] + g.bs_off, np.zeros_like(g.bs_off))
    gv = g.pulse(np.array([l0]))[0] @ h
    bf = np.abs(bs_steer.conj() @ gv)                                # (G,)
    return np.array([np.cos(g.th[i_bs] + g.bs_off[np.argmax(bf)]), np.sin(g.th[i_bs] + g.bs_off[np.argmax(bf)])])


def _joint_fit(h: np.ndarray, l0: float, r: np.ndarray, u_bs: np.ndarray, u: np.ndarray, av: np.ndarray,
               g: _SnapGrids, ridge: float) -> _JointFit:
    """Joint least squares of the free LoS antenna vector and every RP amplitude for LoS length ``l0``
    and RP ranges ``r`` (K,) along ``u`` (K, 2) with steering ``av`` (K, A): columns ``s_0 x e_m`` and
    ``s_k x a_k``."""
    z, a = h.shape
    b = l0 * u_bs
    lk = _ellipse_length(r[:, None], u, b)[:, 0]
    s_all = g.pulse(np.concatenate([[l0], lk]))                # (1 + K, Z)
    cols = np.concatenate([(s_all[0][:, None, None] * np.eye(a)[None]).reshape(z * a, a),
                           (s_all[1:, :, None] * av[:, None, :]).reshape(len(av), z * a).T], axis=1)
    gram = cols.conj().T @ cols
    gram += ridge * np.mean(np.real(np.diag(gram))) * np.eye(len(gram))
    coef = np.linalg.solve(gram, cols.conj().T @ h.reshape(-1))
    g0, alpha = coef[:a], coef[a:]
    fit_rp = s_all[1:, :, None] * (alpha[:, None] * av)[:, None, :]       # (K, Z, A)
    fit_los = np.outer(s_all[0], g0)
    res = h - fit_los - fit_rp.sum(0)
    return _JointFit(s_all, alpha, fit_los, res)


def _rp_search(fit: _JointFit, av: np.ndarray, rc: np.ndarray, u: np.ndarray, b: np.ndarray,
               g: _SnapGrids) -> np.ndarray:
    """(K,) best candidate ranges ``rc`` (K, C) [m]: every RP's own residual (the CIR minus all other
    fitted paths), beamformed towards its bin, matched-filtered along its ellipse (UE-frame BS ``b``)."""
    a = av.shape[1]
    yk = np.einsum("za,ka->kz", fit.res, av.conj()) / a + fit.alpha[:, None] * np.sum(np.abs(av) ** 2, 1)[:, None] / a \
        * fit.s_all[1:]                                                     # (K, Z)
    sc = g.pulse(_ellipse_length(rc, u, b))                                 # (K, C, Z)
    e = np.abs(np.einsum("kcz,kz->kc", sc, yk)) ** 2 / np.sum(sc * sc, axis=2)
    return rc[np.arange(len(rc)), np.argmax(e, axis=1)]


def _snap_example(h: np.ndarray, r_bs: float, i_bs: int, r0: np.ndarray, bins: np.ndarray, arr, g: _SnapGrids,
                  cfg: SnapConfig) -> tuple[float, np.ndarray, np.ndarray]:
    """Fit one CIR (Z, A): (LoS length [m], RP ranges (K,) [m], RP SNRs (K,) [dB]) for the detected RP
    bins ``bins`` (K,) with network ranges ``r0``, the BS bin ``i_bs`` with network range ``r_bs``."""
    a = h.shape[1]
    sigma2 = max(float(np.median(np.abs(h) ** 2) / np.log(2.0)), 1e-300)
    # LoS: matched filter with a free antenna vector
    l0c = np.maximum(r_bs + g.off_bs, 0.0)
    s0 = g.pulse(l0c)
    l0 = _matched_peak(l0c, s0, h)
    if len(bins) == 0:
        return l0, r0, np.zeros(0)
    u_bs = _los_direction(h, l0, i_bs, arr, g)
    av = g.steer[bins]                                               # (K, A)
    u = g.uu[bins]
    rc = np.maximum(r0[:, None] + g.off_rp[None], 0.0)               # (K, C) candidate ranges
    r = r0.copy()
    fit = _joint_fit(h, l0, r, u_bs, u, av, g, cfg.ridge)
    for _ in range(cfg.n_iter):  # alternations: each depends on the previous fit
        l0 = _matched_peak(l0c, s0, fit.res + fit.fit_los)           # LoS delay on its own residual
        r = _rp_search(fit, av, rc, u, l0 * u_bs, g)
        fit = _joint_fit(h, l0, r, u_bs, u, av, g, cfg.ridge)
    nrm = np.sum(fit.s_all[1:] ** 2, axis=1)
    snr = 10 * np.log10(np.maximum(np.abs(fit.alpha) ** 2 * a * nrm / sigma2, 1e-300))
    return l0, r, snr


def snap_rp_ranges(est: RangeEstimates, cirs: np.ndarray, array, cfg: SnapConfig | None = None) -> SnapResult:
    """Snap the network's RP ranges to the CIR by a joint parametric fit (beyond the paper).

    Model of one CIR (Z, A): ``h = s(tau_0) g_0^T + sum_k alpha_k s(tau_k) a(theta_k)^T + noise`` with
    the sinc pulse ``s(tau) = sinc(B (t - tau))``, a free LoS antenna vector ``g_0`` and, for every
    detected RP bin k, the steering vector ``a(theta_k)`` of the bin centre (the RP direction, UE
    frame) and the delay ``tau_k = L(r_k) / c`` of the ellipse path ``L(r) = r + |b - r u_k|``
    (``b`` the UE-frame BS from the refined LoS range and the BS bin). Start: the network's ranges;
    the LoS delay is the matched-filter peak within ``bs_window_m``. Then ``n_iter`` times: the joint
    least squares of all amplitudes (LoS vector and every ``alpha_k``) for the current delays; for
    every path at once, its own residual (the CIR minus all other fitted paths), beamformed towards
    ``theta_k``, is matched-filtered over ranges within ``rp_window_m`` of the network's range and the
    best range kept (the LoS likewise within ``bs_window_m``). Detections and directions are the
    network's; bins whose final SNR is under ``min_snr_db`` are dropped.

    Parameters
    ----------
    est : RangeEstimates
        Network output for the N CIRs.
    cirs : (N, Z, A) complex
    array : Array or dict
        The UE array.
    cfg : SnapConfig

    Returns
    -------
    SnapResult
    """
    from ..channel.arrays import array_from_dict

    cfg = cfg or SnapConfig()
    arr = array_from_dict(array)
    c = np.asarray(cirs, dtype=np.complex128)
    if c.ndim != 3 or len(c) != len(est) or c.shape[2] != arr.n_elements:
        raise ValueError(f"cirs must be ({len(est)}, Z, {arr.n_elements}) complex; got {c.shape}")
    if not (cfg.rp_window_m >= 0 and cfg.bs_window_m >= 0 and cfg.range_step_m > 0 and cfg.n_iter >= 0):
        raise ValueError(f"windows must be >= 0, range_step_m > 0 and n_iter >= 0; got {cfg}")
    g = _SnapGrids.make(est.directions_rad, c.shape[1], arr, cfg)
    bs_r = est.bs_range_m.copy()
    rp_r = est.rp_range_m.copy()
    snr = np.full(rp_r.shape, -np.inf)
    for k in range(len(c)):  # per CIR: its own windows and fit
        if not est.bs_valid[k].any():
            continue
        i_bs = int(np.argmax(np.where(est.bs_valid[k], est.bs_range_m[k], -np.inf)))
        bins = np.flatnonzero(est.rp_valid[k])
        l0, r, snr_k = _snap_example(c[k], est.bs_range_m[k, i_bs], i_bs, est.rp_range_m[k, bins], bins, arr, g, cfg)
        bs_r[k, i_bs] = l0
        rp_r[k, bins] = r
        snr[k, bins] = snr_k
    valid = est.rp_valid & (snr >= cfg.min_snr_db)
    out = RangeEstimates(bs_r, rp_r, est.bs_valid.copy(), valid, est.directions_rad, est.threshold_m)
    return SnapResult(out, snr)


def per_example_chamfer(rp_range_m: np.ndarray, rp_valid: np.ndarray, true_range_m: np.ndarray,
                        true_mask: np.ndarray, directions_rad: np.ndarray) -> np.ndarray:
    """Chamfer distance (0.5 x the two mean NN distances) of each example's UE-frame RP points [m].

    Parameters
    ----------
    rp_range_m, true_range_m : (N, M) float
        Estimated and true RP ranges [m] per direction bin.
    rp_valid, true_mask : (N, M) bool
    directions_rad : (M,) float
        Bin centres (UE frame).

    Returns
    -------
    (N,) float64
        NaN where either set is empty.
    """
    th = np.asarray(directions_rad, dtype=np.float64)
    u = np.stack([np.cos(th), np.sin(th)], axis=1)
    p = np.asarray(rp_range_m, dtype=np.float64)[..., None] * u       # (N, M, 2)
    q = np.asarray(true_range_m, dtype=np.float64)[..., None] * u
    ev, tv = np.asarray(rp_valid, bool), np.asarray(true_mask, bool)
    if p.shape[:2] != ev.shape or q.shape[:2] != tv.shape or ev.shape != tv.shape:
        raise ValueError(f"ranges and masks must all be (N, {len(th)}); got {p.shape[:2]}, {ev.shape}, "
                         f"{q.shape[:2]}, {tv.shape}")
    d = np.linalg.norm(p[:, :, None] - q[:, None], axis=3)            # (N, M est, M true)
    d_et = np.where(tv[:, None, :], d, np.inf).min(axis=2)            # est -> nearest true
    d_te = np.where(ev[:, :, None], d, np.inf).min(axis=1)            # true -> nearest est
    ne, nt = ev.sum(1), tv.sum(1)
    with np.errstate(invalid="ignore", divide="ignore"):
        a = np.where(ev, d_et, 0.0).sum(1) / ne
        b = np.where(tv, d_te, 0.0).sum(1) / nt
    out = 0.5 * (a + b)
    out[(ne == 0) | (nt == 0)] = np.nan
    return out


def choose_snr_cut(snap: SnapResult, true_range_m: np.ndarray, true_mask: np.ndarray,
                   cuts_db: np.ndarray | None = None) -> tuple[float, dict]:
    """The SNR cut [dB] minimising the mean per-example Chamfer (:func:`per_example_chamfer`) on
    validation examples whose labels are known.

    Parameters
    ----------
    snap : SnapResult
        Snapped estimates of the validation CIRs (made with ``min_snr_db = -inf``).
    true_range_m, true_mask : (N, M)
        Their labels.
    cuts_db : (C,) float, optional
        Candidates (default ``-inf, 0, 2, ..., 16``).

    Returns
    -------
    cut_db : float
    table : dict
        ``cuts_db`` and ``mean_chamfer_m`` of each candidate.
    """
    cuts = np.concatenate([[-np.inf], np.arange(0.0, 16.1, 2.0)]) if cuts_db is None else np.asarray(cuts_db, float)
    if cuts.ndim != 1 or len(cuts) == 0:
        raise ValueError(f"cuts_db must be a non-empty 1-D array; got shape {cuts.shape}")
    e = snap.estimates
    means = []
    for cut in cuts:  # a handful of candidates
        ch = per_example_chamfer(e.rp_range_m, e.rp_valid & (snap.rp_snr_db >= cut), true_range_m, true_mask,
                                 e.directions_rad)
        # an example the cut leaves without points (but with true RPs) counts as if its points were at the UE
        empty = ~np.isfinite(ch) & true_mask.any(1)
        ch[empty] = (np.where(true_mask, true_range_m, 0.0).sum(1) / np.maximum(true_mask.sum(1), 1))[empty]
        means.append(float(np.nanmean(ch)) if np.isfinite(ch).any() else np.inf)
    i = int(np.argmin(means))
    return float(cuts[i]), {"cuts_db": cuts.tolist(), "mean_chamfer_m": means}
