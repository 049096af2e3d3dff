"""Non-learned baseline for the range network: CLEAN path extraction with 2x2 beamforming.

On the same multi-antenna CIRs (N, Z, A) as the range network (:mod:`radiomap.learning.model`), for each CIR:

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

The output is a :class:`radiomap.learning.estimates.RangeEstimates`, so the same alignment and
mapping code (:mod:`radiomap.positioning.alignment`) runs on it. :meth:`CleanEstimator.extract` (the
path list of one CIR) is also what :func:`radiomap.learning.snap.refine_ranges` matches the network's
ranges against.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import register_config
from ..constants import SPEED_OF_LIGHT
from .estimates import RangeEstimates

__all__ = ["CleanConfig", "CleanEstimator"]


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
    array : radiomap.channel.arrays.Array or dict
        The UE array the CIRs were received with (its steering in the UE frame).
    cfg : CleanConfig
    """

    def __init__(self, array, cfg: CleanConfig | None = None) -> None:
        from ..channel.arrays import array_from_dict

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
        """Range estimates of CIRs (N, Z, A) complex: steps 1-4 of the module docstring per CIR."""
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
