"""Reference estimator: beamspace / DFT 3-D peak picking with local refinement and successive cancellation.

For a tensor ``Y`` (N_z, N_x, S) (model in :mod:`radiomap.estimation.common`):

1. the residual (at first Y) is correlated with every grid steering vector by a zero-padded 3-D DFT
   (``oversample_space`` x N_z, ``oversample_space`` x N_x, ``oversample_delay`` x S points);
2. the strongest cell is detected when its matched-filter statistic ``|b^H r|^2 / (N sigma^2)``
   exceeds ``ln(N / pfa)`` (N = N_z N_x S, the same rule as the ESPRIT estimator's final test);
3. its spatial frequencies and delay are refined off the grid by coordinate-wise 1-D Newton searches on
   the residual (``refine_sweeps`` sweeps);
4. the gains of all detected paths are re-fitted jointly by least squares and the residual updated.

Repeat until no cell passes the test or ``max_paths`` are found. Resolution is the DFT's: paths
closer than about ``1/N_z``, ``1/N_x`` (spatial frequency) and ``1/(S df)`` (delay) in all three
at once merge.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from ..blas import blas_threads
from ..config import register_config
from .common import (PathEstimates, angles_to_nu, detection_threshold, gains_ls, nu_to_angles, nu_to_delay,
                     prepare_link, steering_factors, synthesize, tone_refine)

__all__ = ["BeamspaceConfig", "BeamspaceEstimator"]

log = logging.getLogger(__name__)


@register_config("beamspace")
@dataclass
class BeamspaceConfig:
    """Configuration of the beamspace SIC estimator.

    Attributes
    ----------
    max_paths : int
        Most paths to detect.
    pfa : float
        False-alarm probability of the detection test.
    oversample_space, oversample_delay : int
        Zero-padding factors of the 3-D DFT.
    refine_sweeps : int
        Coordinate sweeps of the off-grid refinement per detected path.
    """

    max_paths: int = 50
    pfa: float = 1e-2
    oversample_space: int = 4
    oversample_delay: int = 2
    refine_sweeps: int = 3

    def __post_init__(self) -> None:
        if isinstance(self.max_paths, bool) or int(self.max_paths) != self.max_paths or self.max_paths < 1:
            raise ValueError(f"beamspace max_paths must be an integer >= 1; got {self.max_paths}")
        if not (0 < self.pfa < 1):
            raise ValueError(f"beamspace pfa must be in (0, 1); got {self.pfa}")
        for k in ("oversample_space", "oversample_delay"):
            if int(getattr(self, k)) < 1:
                raise ValueError(f"beamspace {k} must be >= 1; got {getattr(self, k)}")
        if self.refine_sweeps < 0:
            raise ValueError(f"beamspace refine_sweeps must be >= 0; got {self.refine_sweeps}")


def _next_fast(n: int) -> int:
    from scipy.fft import next_fast_len

    return int(next_fast_len(int(n)))


class _BeamGrid:
    """The zero-padded 3-D DFT power of a residual on the (Lz, Lx, Ls) grid, in reused single-precision buffers
    (a search calls it once per path; fresh arrays of this size cost more in page faults than the FFTs)."""

    def __init__(self, nz: int, nx: int, S: int, Lz: int, Lx: int, Ls: int) -> None:
        self.n = (nz, nx, S)
        self.L = (Lz, Lx, Ls)
        self.a = np.zeros((nz, nx, Ls), dtype=np.complex64)
        self.b = np.zeros((Lz, Lx, Ls), dtype=np.complex64)
        self.p = np.empty((Lz, Lx, Ls), dtype=np.float32)

    def peak(self, r: np.ndarray) -> tuple[int, float]:
        """Flat index of the largest ``|F|^2`` and its value (``F`` the delay-inverse, space-forward DFT of r)."""
        from scipy import fft as sfft

        nz, nx, S = self.n
        Lz, Lx, Ls = self.L
        self.a[:, :, :S] = r
        self.a[:, :, S:] = 0
        f = sfft.ifft(self.a, axis=2, overwrite_x=True)
        self.b[:nz, :nx] = f
        self.b[nz:] = 0
        self.b[:nz, nx:] = 0
        f = sfft.fft(sfft.fft(self.b, axis=0, overwrite_x=True), axis=1, overwrite_x=True)
        np.abs(f, out=self.p)
        k = int(np.argmax(self.p))
        return k, float(self.p.flat[k]) ** 2 * float(Ls) ** 2


class BeamspaceEstimator:
    """``est = BeamspaceEstimator(cfg); res = est(Y, df, array)`` -> :class:`PathEstimates`."""

    def __init__(self, cfg: BeamspaceConfig | None = None) -> None:
        self.cfg = cfg or BeamspaceConfig()

    def __call__(self, Y, subcarrier_spacing_hz: float, array, noise_var: float | None = None,
                 max_paths: int | None = None, strict: bool = True) -> PathEstimates:
        """Estimate the paths of one link (parameters as :meth:`EspritEstimator.__call__`)."""
        with blas_threads(1):  # small products: threads cost more than they give (see radiomap.blas)
            return self._estimate(Y, subcarrier_spacing_hz, array, noise_var, max_paths, strict)

    def _estimate(self, Y, subcarrier_spacing_hz, array, noise_var, max_paths, strict) -> PathEstimates:
        cfg = self.cfg
        y, df, arr, rmax, sigma2 = prepare_link(Y, subcarrier_spacing_hz, array, cfg.max_paths, max_paths,
                                                noise_var, strict)
        nz, nx, S = y.shape
        N = y.size
        eta = detection_threshold(y.shape, cfg.pfa)
        Lz = _next_fast(cfg.oversample_space * nz) if nz > 1 else 1
        Lx = _next_fast(cfg.oversample_space * nx) if nx > 1 else 1
        Ls = _next_fast(cfg.oversample_delay * S)
        floor = max(sigma2, 1e-30 * float(np.vdot(y, y).real) / N)
        nu_z, nu_x, nu_d = (np.zeros(0) for _ in range(3))
        r = y.copy()
        g = np.zeros(0, complex)
        grid = _BeamGrid(nz, nx, S, Lz, Lx, Ls)
        for _ in range(rmax):
            # beamspace power on the oversampled grid, in single precision (the test compares it with
            # eta ~ ln(N / pfa)); the peak is then refined in double precision on the residual
            k, peak = grid.peak(r)
            if peak / (N * floor) < eta:
                break
            iz, ix, isub = np.unravel_index(k, (Lz, Lx, Ls))
            nz0 = iz / Lz - (iz / Lz >= 0.5)
            nx0 = ix / Lx - (ix / Lx >= 0.5)
            nd0 = -(isub / Ls)
            nz0, nx0, nd0 = self._refine(r, nz0, nx0, nd0)
            if nz == 1:
                nz0 = 0.0
            if nx == 1:
                nx0 = 0.0
            a, e = nu_to_angles(np.array([nz0]), np.array([nx0]), arr)
            z1, x1 = angles_to_nu(a, e, arr)
            nu_z, nu_x, nu_d = np.append(nu_z, z1), np.append(nu_x, x1), np.append(nu_d, nd0)
            g, _ = gains_ls(y, nu_z, nu_x, nu_d)
            r = y - synthesize(nu_z, nu_x, nu_d, g, y.shape)
        if not len(g):
            return PathEstimates(noise_var=sigma2)
        az, el = nu_to_angles(nu_z, nu_x, arr)
        est = PathEstimates(nu_to_delay(nu_d, df), az, el, g, noise_var=sigma2)
        return est.select(np.argsort(-np.abs(est.gain), kind="stable"))

    def _refine(self, r: np.ndarray, nu_z: float, nu_x: float, nu_d: float) -> tuple[float, float, float]:
        """Coordinate-wise 1-D Newton refinement of one path's (nu_z, nu_x, nu_d) on the residual."""
        nz, nx, S = r.shape
        for _ in range(self.cfg.refine_sweeps):
            az_, ax_, d_ = steering_factors(np.array([nu_z]), np.array([nu_x]), np.array([nu_d]), nz, nx, S)
            if nz > 1:
                xz = np.einsum("ijk,j,k->i", r, ax_[:, 0].conj(), d_[:, 0].conj())
                nu_z = float(tone_refine(xz[None], np.array([nu_z]))[0])
                az_ = np.exp(2j * np.pi * np.arange(nz) * nu_z)[:, None]
            if nx > 1:
                xx = np.einsum("ijk,i,k->j", r, az_[:, 0].conj(), d_[:, 0].conj())
                nu_x = float(tone_refine(xx[None], np.array([nu_x]))[0])
                ax_ = np.exp(2j * np.pi * np.arange(nx) * nu_x)[:, None]
            xd = np.einsum("ijk,i,j->k", r, az_[:, 0].conj(), ax_[:, 0].conj())
            nu_d = float(tone_refine(xd[None], np.array([nu_d]))[0])
        return nu_z, nu_x, nu_d
