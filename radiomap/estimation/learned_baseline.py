"""Non-learned baseline for the range network: CLEAN path extraction with 2x2 beamforming.

On the same multi-antenna CIRs (N, Z, A) as :mod:`radiomap.estimation.learned`, for each CIR:

1. noise variance ``sigma^2`` per entry from the median of ``|h|^2`` (most samples hold noise only:
   ``median = sigma^2 ln 2`` for circular Gaussian noise);
2. CLEAN (matching pursuit with the known sinc pulse): the strongest residual sample gives a coarse
   delay, refined on a ``delay_step`` (fraction of a sample) grid by maximising the pulse-matched
   energy summed over the antennas; the antenna vector ``g`` at that delay is beamformed over a
   1-degree azimuth grid (``|a(theta)^H g|``, UE frame, the array of the data); the path
   ``alpha a(theta) sinc(B (t - tau))`` is subtracted; stop after ``max_paths`` paths or when the
   strongest residual sample is below ``detect_db`` over the noise (per sample, all antennas);
3. the strongest path is the LoS: BS range ``c tau_0`` in its direction (UE frame) ``theta_0``;
4. every other path of length ``L = c tau`` arriving from ``u`` lies on the ellipse with foci UE
   and BS: its reflection point is at range ``r = (L^2 - |b|^2) / (2 (L - b . u))`` from the UE
   (``b`` the UE-frame BS position); it is put in the 10-degree bin of its azimuth (the strongest
   path per bin is kept).

The output is a :class:`radiomap.estimation.learned.RangeEstimates`, so the same alignment and
mapping code (:mod:`radiomap.positioning.alignment`) runs on it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import register_config
from ..paths import SPEED_OF_LIGHT
from .learned import RangeEstimates

__all__ = ["CleanConfig", "CleanEstimator", "RefineConfig", "refine_ranges", "SnapConfig", "SnapResult", "snap_rp_ranges",
           "per_example_chamfer", "choose_snr_cut"]


@register_config("learn_baseline")
@dataclass
class CleanConfig:
    """CLEAN + beamforming baseline settings.

    Attributes
    ----------
    sampling_rate_hz, bandwidth_hz : float
        As the CIR synthesis [Hz].
    n_directions : int
        Output bins M (UE frame).
    max_paths : int
        Paths extracted per CIR.
    detect_db : float
        Stop when the strongest residual sample is less than this over the noise [dB].
    delay_step : float
        Fine delay grid step [samples].
    azimuth_step_deg : float
        Beamforming grid step [deg].
    min_excess_m : float
        RP paths must be at least this much longer than the LoS [m].
    """

    sampling_rate_hz: float = 245.76e6
    bandwidth_hz: float = 100e6
    n_directions: int = 36
    max_paths: int = 40
    detect_db: float = 12.0
    delay_step: float = 0.02
    azimuth_step_deg: float = 1.0
    min_excess_m: float = 1.0


class CleanEstimator:
    """Configured callable: CIRs (N, Z, A) complex -> RangeEstimates (see the module docstring).

    Parameters
    ----------
    array : radiomap.arrays.Array or dict
        The UE array the CIRs were received with (its steering in the UE frame).
    cfg : CleanConfig
    """

    def __init__(self, array, cfg: CleanConfig | None = None) -> None:
        from ..arrays import array_from_dict

        self.cfg = cfg or CleanConfig()
        self.array = array_from_dict(array)
        self.az = np.radians(np.arange(0.0, 360.0, self.cfg.azimuth_step_deg))
        self.steer = self.array.steering(self.az, np.zeros_like(self.az))  # (G, A)

    def extract(self, cir: np.ndarray) -> np.ndarray:
        """Paths of one CIR (Z, A): (K, 3) rows (delay [s], azimuth [rad] UE frame, |alpha|), strongest first."""
        cfg = self.cfg
        h = np.asarray(cir, dtype=np.complex128)
        z, a = h.shape
        fs, bw = cfg.sampling_rate_hz, cfg.bandwidth_hz
        t = np.arange(z) / fs
        sigma2 = float(np.median(np.abs(h) ** 2) / np.log(2.0))
        thr = a * max(sigma2, 1e-300) * 10 ** (cfg.detect_db / 10)
        frac = np.arange(-1.0, 1.0 + 1e-9, cfg.delay_step)
        res = h.copy()
        out = []
        for _ in range(cfg.max_paths):  # greedy extraction: each path depends on the previous subtraction
            p = np.sum(np.abs(res) ** 2, axis=1)
            k = int(np.argmax(p))
            if p[k] < thr:
                break
            tau = (k + frac) / fs
            s = np.sinc(bw * (t[None, :] - tau[:, None]))  # (F, Z)
            nrm = np.sum(s * s, axis=1)
            g = (s @ res) / nrm[:, None]                    # (F, A) LS amplitude per antenna
            j = int(np.argmax(np.sum(np.abs(g) ** 2, axis=1) * nrm))
            gj = g[j]
            bf = np.abs(self.steer.conj() @ gj)
            i = int(np.argmax(bf))
            az = self.az[i]
            n_g = len(self.az)
            y0, y1, y2 = bf[(i - 1) % n_g], bf[i], bf[(i + 1) % n_g]
            den = y0 - 2 * y1 + y2
            if den < 0:
                az = az + 0.5 * (y0 - y2) / den * np.radians(cfg.azimuth_step_deg)
            av = self.array.steering(np.array([az]), np.zeros(1))[0]
            alpha = np.vdot(av, gj) / a
            res = res - alpha * np.outer(s[j], av)
            out.append((tau[j], az, abs(alpha)))
        return np.array(out, dtype=np.float64).reshape(-1, 3)

    def __call__(self, cirs: np.ndarray) -> RangeEstimates:
        cfg = self.cfg
        c = np.asarray(cirs)
        if c.ndim != 3 or c.shape[2] != self.array.n_elements or not np.iscomplexobj(c):
            raise ValueError(f"CIRs must be (N, Z, {self.array.n_elements}) complex; got {c.shape} {c.dtype}")
        m = cfg.n_directions
        width = 2 * np.pi / m
        bs_r = np.zeros((len(c), m))
        rp_r = np.zeros((len(c), m))
        rp_p = np.zeros((len(c), m))
        for n in range(len(c)):
            paths = self.extract(c[n])
            if len(paths) == 0:
                continue
            los = int(np.argmax(paths[:, 2]))
            r0 = paths[los, 0] * SPEED_OF_LIGHT
            th0 = paths[los, 1]
            bs_r[n, int(np.round(th0 / width)) % m] = r0
            b = r0 * np.array([np.cos(th0), np.sin(th0)])
            others = np.delete(paths, los, axis=0)
            if len(others) == 0:
                continue
            ln = others[:, 0] * SPEED_OF_LIGHT
            u = np.stack([np.cos(others[:, 1]), np.sin(others[:, 1])], axis=1)
            with np.errstate(divide="ignore", invalid="ignore"):
                r = (ln ** 2 - r0 ** 2) / (2 * (ln - u @ b))
            ok = np.isfinite(r) & (r > 0) & (ln > r0 + cfg.min_excess_m)
            bins = np.round(others[:, 1] / width).astype(np.int64) % m
            cand = np.flatnonzero(ok)[np.argsort(-others[ok, 2], kind="stable")]  # strongest first
            _, first = np.unique(bins[cand], return_index=True)  # the strongest path of each bin
            win = cand[first]
            rp_r[n, bins[win]] = r[win]
            rp_p[n, bins[win]] = others[win, 2]
        est = RangeEstimates.from_ranges(bs_r, rp_r, 0.0)
        est.bs_valid = bs_r > 0
        return est


@register_config("learn_refine")
@dataclass
class RefineConfig:
    """Model-based refinement of the network's ranges on the CIR (beyond the paper).

    Attributes
    ----------
    sampling_rate_hz, bandwidth_hz : float
        As the CIR synthesis [Hz].
    bs_window_m : float
        The LoS delay is searched within +- this of the network's BS range [m].
    rp_window_m : float
        A CLEAN path is matched to a network RP if its length is within +- this of the length
        implied by the network's RP range [m] ...
    rp_angle_window_deg : float
        ... and its azimuth within +- this of the RP's direction bin [deg].
    delay_step : float
        Fine delay grid step [samples].
    """

    sampling_rate_hz: float = 245.76e6
    bandwidth_hz: float = 100e6
    bs_window_m: float = 6.0
    rp_window_m: float = 4.0
    rp_angle_window_deg: float = 20.0
    delay_step: float = 0.02


def refine_ranges(est: RangeEstimates, cirs: np.ndarray, array, cfg: RefineConfig | None = None) -> RangeEstimates:
    """Refine network ranges on the CIR: the network detects and associates, the CIR gives the precision.

    Per example: the LoS delay is the matched-filter peak (sinc pulse, energy over the antennas) within
    ``bs_window_m`` of the network's BS range; the fitted LoS is subtracted; then for every detected
    RP bin ``i`` the CIR is beamformed towards ``theta_i`` (UE frame) and the path length is the
    matched-filter peak within ``rp_window_m`` of ``L = r + |b - r u_i|`` (``r`` the network's RP
    range, ``b`` the UE-frame BS); the range follows from the ellipse
    ``r = (L^2 - |b|^2) / (2 (L - b . u_i))``. Detections and directions are the network's.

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
    from ..arrays import array_from_dict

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


@register_config("learn_snap")
@dataclass
class SnapConfig:
    """Joint CIR fit of the network's RP ranges ("snap" post-step, beyond the paper).

    Attributes
    ----------
    sampling_rate_hz, bandwidth_hz : float
        As the CIR synthesis [Hz].
    bs_window_m : float
        The LoS delay is searched within +- this of the network's BS range [m].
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

    sampling_rate_hz: float = 245.76e6
    bandwidth_hz: float = 100e6
    bs_window_m: float = 6.0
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
    from ..arrays import array_from_dict

    cfg = cfg or SnapConfig()
    arr = array_from_dict(array)
    c = np.asarray(cirs, dtype=np.complex128)
    if c.ndim != 3 or len(c) != len(est) or c.shape[2] != arr.n_elements:
        raise ValueError(f"cirs must be ({len(est)}, Z, {arr.n_elements}) complex; got {c.shape}")
    if not (cfg.rp_window_m >= 0 and cfg.bs_window_m >= 0 and cfg.range_step_m > 0 and cfg.n_iter >= 0):
        raise ValueError(f"windows must be >= 0, range_step_m > 0 and n_iter >= 0; got {cfg}")
    n, z, a = c.shape
    fs, bw, cl = cfg.sampling_rate_hz, cfg.bandwidth_hz, SPEED_OF_LIGHT
    t = np.arange(z) / fs
    th = est.directions_rad
    steer = arr.steering(th, np.zeros_like(th))                      # (M, A)
    uu = np.stack([np.cos(th), np.sin(th)], axis=1)                  # (M, 2)
    bs_r = est.bs_range_m.copy()
    rp_r = est.rp_range_m.copy()
    snr = np.full(rp_r.shape, -np.inf)
    off_rp = np.arange(-cfg.rp_window_m, cfg.rp_window_m + 1e-9, cfg.range_step_m)
    off_bs = np.arange(-cfg.bs_window_m, cfg.bs_window_m + 1e-9, cfg.range_step_m)
    half = np.pi / len(th)
    bs_off = np.linspace(-half, half, 41)                           # LoS azimuth grid within its bin

    def pulse(length_m: np.ndarray) -> np.ndarray:
        return np.sinc(bw * (t - length_m[..., None] / cl))          # (..., Z)

    for k in range(n):  # per CIR: its own windows and fit
        if est.bs_valid[k].any():
            i_bs0 = int(np.argmax(np.where(est.bs_valid[k], est.bs_range_m[k], -np.inf)))
            bs_steer = arr.steering(th[i_bs0] + bs_off, np.zeros_like(bs_off))
        if not est.bs_valid[k].any():
            continue
        i_bs = int(np.argmax(np.where(est.bs_valid[k], est.bs_range_m[k], -np.inf)))
        h = c[k]
        sigma2 = max(float(np.median(np.abs(h) ** 2) / np.log(2.0)), 1e-300)
        # LoS: matched filter with a free antenna vector
        l0c = np.maximum(est.bs_range_m[k, i_bs] + off_bs, 0.0)
        s0 = pulse(l0c)
        e0 = np.sum(np.abs(s0 @ h) ** 2, axis=1) / np.sum(s0 * s0, axis=1)
        l0 = l0c[int(np.argmax(e0))]
        bins = np.flatnonzero(est.rp_valid[k])
        if len(bins) == 0:
            bs_r[k, i_bs] = l0
            continue
        # LoS direction for the ellipse: beamforming of the LoS antenna vector within the BS bin
        # (the bin centre itself stays the reported direction, eq. 11)
        g = pulse(np.array([l0]))[0] @ h
        bf = np.abs(bs_steer.conj() @ g)                             # (G,)
        u_bs = np.array([np.cos(th[i_bs] + bs_off[np.argmax(bf)]), np.sin(th[i_bs] + bs_off[np.argmax(bf)])])
        av = steer[bins]                                             # (K, A)
        u = uu[bins]
        r0 = est.rp_range_m[k, bins]
        rc = np.maximum(r0[:, None] + off_rp[None], 0.0)             # (K, C) candidate ranges
        r = r0.copy()
        for _ in range(cfg.n_iter + 1):  # alternations: each depends on the previous fit
            b = l0 * u_bs
            lk = _ellipse_length(r[:, None], u, b)[:, 0]
            s_all = pulse(np.concatenate([[l0], lk]))                # (1 + K, Z)
            # joint LS: columns s0 x e_m (A of them), s_k x a_k
            cols = np.concatenate([(s_all[0][:, None, None] * np.eye(a)[None]).reshape(z * a, a),
                                   (s_all[1:, :, None] * av[:, None, :]).reshape(len(bins), z * a).T], axis=1)
            gram = cols.conj().T @ cols
            gram += cfg.ridge * np.mean(np.real(np.diag(gram))) * np.eye(len(gram))
            coef = np.linalg.solve(gram, cols.conj().T @ h.reshape(-1))
            g0, alpha = coef[:a], coef[a:]
            fit_rp = s_all[1:, :, None] * (alpha[:, None] * av)[:, None, :]       # (K, Z, A)
            fit_los = np.outer(s_all[0], g0)
            res = h - fit_los - fit_rp.sum(0)
            nrm = np.sum(s_all[1:] ** 2, axis=1)
            snr[k, bins] = 10 * np.log10(np.maximum(np.abs(alpha) ** 2 * a * nrm / sigma2, 1e-300))
            if _ == cfg.n_iter:
                break
            # LoS delay on its own residual
            y0 = res + fit_los
            e0 = np.sum(np.abs(s0 @ y0) ** 2, axis=1) / np.sum(s0 * s0, axis=1)
            l0 = l0c[int(np.argmax(e0))]
            b = l0 * u_bs
            # every RP on its own residual, beamformed towards its bin
            yk = np.einsum("za,ka->kz", res, av.conj()) / a + alpha[:, None] * np.sum(np.abs(av) ** 2, 1)[:, None] / a \
                * s_all[1:]                                                         # (K, Z)
            sc = pulse(_ellipse_length(rc, u, b))                                   # (K, C, Z)
            e = np.abs(np.einsum("kcz,kz->kc", sc, yk)) ** 2 / np.sum(sc * sc, axis=2)
            r = rc[np.arange(len(bins)), np.argmax(e, axis=1)]
        bs_r[k, i_bs] = l0
        rp_r[k, bins] = r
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
