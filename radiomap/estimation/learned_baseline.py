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
from .learned import RangeEstimates, direction_grid

__all__ = ["CleanConfig", "CleanEstimator", "RefineConfig", "refine_ranges"]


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
            for k in np.flatnonzero(ok)[np.argsort(others[ok, 2])]:  # weakest first: the strongest per bin wins
                rp_r[n, bins[k]] = r[k]
                rp_p[n, bins[k]] = others[k, 2]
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
    steer = arr.steering(th, np.zeros_like(th))  # (M, A)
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
