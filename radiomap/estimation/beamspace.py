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
import threading
from dataclasses import dataclass

import numpy as np

from ..blas import blas_threads
from ..config import register_config
from ..jit import jit_enabled, njit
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
    (a search calls it once per path; fresh arrays of this size cost more in page faults than the FFTs).

    The delay transform is an FFT; the two spatial ones, from N_z (N_x) samples to Lz (Lx) bins, are
    products with the (Lz, N_z) and (Lx, N_x) DFT matrices: the zero padding is never stored and the
    products run at BLAS speed (twice as fast as padded FFTs on the 8 x 8 URA at 4x oversampling). Where
    numba is available and N_x is a power of two dividing Lx, :meth:`peak` does the x transform as compiled
    radix-2 FFTs with the power and the maximum fused (:func:`_peak_x_fft_kernel`, about 2x faster than the
    x product, abs and argmax it replaces, which stay as its numpy twin).
    Grids of at most ``_WHOLE_GRID_CELLS`` cells (ESPRIT's residual search: 16 x 16 x 840) are instead
    transformed once per search (:meth:`transform`) and the residual's grid after each detection is that
    minus one product of the detected paths' separable grids (:meth:`residual_peak`).
    """

    def __init__(self, nz: int, nx: int, S: int, Lz: int, Lx: int, Ls: int) -> None:
        self.n = (nz, nx, S)
        self.L = (Lz, Lx, Ls)
        self.a = np.zeros((nz * nx, Ls), dtype=np.complex64)
        self.fz = np.exp(-2j * np.pi * np.outer(np.arange(Lz), np.arange(nz)) / Lz).astype(np.complex64)
        self.fx = np.exp(-2j * np.pi * np.outer(np.arange(Lx), np.arange(nx)) / Lx).astype(np.complex64)[None]
        self.block = max(1, min(Ls, 131072 // max(Lz * Lx, 1)))  # about 1 MB of complex64 per block
        self.b = np.empty((Lz, Lx, self.block), dtype=np.complex64)
        self.p = np.empty((Lz, Lx, self.block), dtype=np.float32)
        self.x_fft = _x_fft_tables(nx, Lx)

    def peak(self, r: np.ndarray) -> tuple[int, float]:
        """Flat index of the largest ``|F|^2`` and its value (``F`` the delay-inverse, space-forward DFT of r)."""
        from scipy import fft as sfft

        nz, nx, S = self.n
        Lz, Lx, Ls = self.L
        self.a[:, :S] = r.reshape(nz * nx, S)
        self.a[:, S:] = 0
        fast = self.x_fft is not None and jit_enabled()
        scale = 1.0
        if fast:
            # a power of two (exact) that brings the largest entry near 1, so |F|^2 stays finite in float32
            top = float(np.max(np.abs(self.a[:, :S])))
            scale = 2.0 ** -min(max(int(np.frexp(top)[1]), -120), 120) if top > 0 else 1.0
            self.a[:, :S] *= np.float32(scale)
        f = sfft.ifft(self.a, axis=1, overwrite_x=True)  # (nz nx, Ls)
        t = (self.fz @ f.reshape(nz, nx * Ls)).reshape(Lz, nx, Ls)
        if fast:  # the x transform by FFTs, compiled (the matrix products below are its numpy twin)
            k, p = _peak_x_fft_kernel(t.view(np.float32), *self.x_fft, Lx)
            return int(k), float(p) / scale ** 2 * float(Ls) ** 2
        best, k_best = -1.0, 0
        for s0 in range(0, Ls, self.block):  # delay blocks that stay in the L2 cache
            w = min(self.block, Ls - s0)
            b, p = self.b[:, :, :w], self.p[:, :, :w]
            np.matmul(self.fx, t[:, :, s0:s0 + w], out=b)
            np.abs(b, out=p)
            k = int(np.argmax(p))
            if p.flat[k] > best:
                iz, ix, isub = np.unravel_index(k, (Lz, Lx, w))
                best, k_best = float(p.flat[k]), int((iz * Lx + ix) * Ls + s0 + isub)
        return k_best, best ** 2 * float(Ls) ** 2

    def transform(self, r: np.ndarray) -> np.ndarray:
        """The whole grid ``F`` of r, (Lz, Lx, Ls) complex64, unnormalised: ``|F|^2`` is :meth:`peak`'s power."""
        from scipy import fft as sfft

        nz, nx, S = self.n
        Lz, Lx, Ls = self.L
        self.a[:, :S] = r.reshape(nz * nx, S)
        self.a[:, S:] = 0
        f = sfft.ifft(self.a, axis=1, norm="forward")  # (nz nx, Ls): sum_s r[s] exp(+j 2 pi s k / Ls)
        t = (self.fz @ f.reshape(nz, nx * Ls)).reshape(Lz, nx, Ls)
        return np.matmul(self.fx, t)

    def path_factors(self, nu_z: np.ndarray, nu_x: np.ndarray, nu_d: np.ndarray):
        """Separable grids of unit paths ``exp(j 2 pi (z nu_z + x nu_x + s nu_d))``: (Lz, P), (Lx, P) and
        (Ls, P) complex64 factors whose outer product per column is the path's :meth:`transform`."""
        from scipy import fft as sfft

        nz, nx, S = self.n
        kz = self.fz @ np.exp(2j * np.pi * np.outer(np.arange(nz), nu_z)).astype(np.complex64)
        kx = self.fx[0] @ np.exp(2j * np.pi * np.outer(np.arange(nx), nu_x)).astype(np.complex64)
        kd = sfft.ifft(np.exp(2j * np.pi * np.outer(np.arange(S), nu_d)), n=self.L[2], axis=0, norm="forward")
        return kz, kx, kd.astype(np.complex64)

    def residual_peak(self, Fy: np.ndarray, factors, gain: np.ndarray) -> tuple[int, float]:
        """:meth:`peak` of ``r = y - sum_p gain_p (unit path p)`` from y's whole grid ``Fy`` (:meth:`transform`)
        and the paths' :meth:`path_factors`: the grid is linear in r, so the residual's is y's minus one
        product of the (Lz Lx, P) spatial and (P, Ls) delay factors (buffers reused)."""
        Lz, Lx, Ls = self.L
        if getattr(self, "_whole", None) is None:
            self._whole = (np.empty((Lz, Lx, Ls), np.complex64), np.empty((Lz, Lx, Ls), np.float32))
        F, p = self._whole
        if len(gain):
            kz, kx, kd = factors
            np.matmul(((kz * gain.astype(np.complex64))[:, None, :] * kx[None, :, :]).reshape(Lz * Lx, -1), kd.T,
                      out=F.reshape(Lz * Lx, Ls))
            np.subtract(Fy, F, out=F)
        else:
            F = Fy
        np.abs(F, out=p)
        k = int(np.argmax(p))
        return k, float(p.flat[k]) ** 2


def _x_fft_tables(nx: int, Lx: int):
    """Tables of :func:`_peak_x_fft_kernel` for an nx-point x transform zero-padded to Lx bins, or None when it
    does not apply (nx not a power of two >= 2, or Lx not a multiple of nx)."""
    if nx < 2 or nx & (nx - 1) or Lx % nx:
        return None
    Q = Lx // nx
    tw = np.exp(-2j * np.pi * np.outer(np.arange(Q), np.arange(nx)) / Lx)
    w = np.exp(-2j * np.pi * np.arange(nx // 2) / nx)
    bits = nx.bit_length() - 1
    rev = np.array([int(format(i, f"0{bits}b")[::-1], 2) for i in range(nx)], dtype=np.int64)
    f32 = np.float32
    return (np.ascontiguousarray(tw.real, f32), np.ascontiguousarray(tw.imag, f32), np.ascontiguousarray(w.real, f32),
            np.ascontiguousarray(w.imag, f32), rev)


@njit
def _peak_x_fft_kernel(tv, twr, twi, wr, wi, rev, Lx):
    """Peak of ``|F[iz, ix, s]|^2`` with ``F[iz, ix, s] = sum_n exp(-2 pi j n ix / Lx) t[iz, n, s]``: the flat
    index ``(iz Lx + ix) Ls + s`` of the largest (the first in that order among equal ones) and its value.

    ``tv`` is t (Lz, nx, Ls) complex64 viewed as float32 (Lz, nx, 2 Ls). The x transform, zero-padded from nx
    (a power of two) to ``Lx = Q nx`` bins, is Q nx-point FFTs of t modulated by ``twr + j twi`` (Q, nx):
    bin ``ix = q + Q m`` is bin m of the q-th (radix-2 decimation in frequency; its output in bit-reversed
    order ``rev``; ``wr + j wi`` the nx-point twiddles). About 5x fewer operations than the (Lx, nx) DFT-matrix
    product of :meth:`_BeamGrid.peak`'s numpy path, in single precision like it: the two agree on the cell
    except where two cells are within rounding (~1e-7) of each other, and on the power to ~1e-6.
    """
    Lz, nx, Ls2 = tv.shape
    Ls = Ls2 // 2
    Q = Lx // nx
    C = 128  # delay bins per chunk: the chunk's nx rows stay in the L1 cache
    ur = np.empty((nx, C), np.float32)
    ui = np.empty((nx, C), np.float32)
    p = np.empty((nx, C), np.float32)
    lanes = np.empty(16, np.float32)
    best = np.float32(-1.0)
    kb = 0
    for iz in range(Lz):
        for q in range(Q):
            for c0 in range(0, Ls, C):
                w = min(C, Ls - c0)
                for n in range(nx):
                    a = twr[q, n]
                    b = twi[q, n]
                    x = tv[iz, n, 2 * c0:2 * (c0 + w)]
                    rr = ur[n]
                    ii = ui[n]
                    for s in range(w):
                        xr = x[2 * s]
                        xi = x[2 * s + 1]
                        rr[s] = a * xr - b * xi
                        ii[s] = a * xi + b * xr
                h = nx // 2
                stride = 1
                while h >= 1:  # radix-2 stages, in place
                    for g0 in range(0, nx, 2 * h):
                        for j in range(h):
                            a = wr[j * stride]
                            b = wi[j * stride]
                            r0 = ur[g0 + j]
                            i0 = ui[g0 + j]
                            r1 = ur[g0 + j + h]
                            i1 = ui[g0 + j + h]
                            for s in range(w):
                                dr = r0[s] - r1[s]
                                di = i0[s] - i1[s]
                                r0[s] = r0[s] + r1[s]
                                i0[s] = i0[s] + i1[s]
                                r1[s] = a * dr - b * di
                                i1[s] = a * di + b * dr
                    h //= 2
                    stride *= 2
                m = np.float32(-1.0)
                for n in range(nx):
                    rr = ur[n]
                    ii = ui[n]
                    pp = p[n]
                    for s in range(w):
                        pp[s] = rr[s] * rr[s] + ii[s] * ii[s]
                    for k in range(16):  # a 16-lane maximum (vectorises; a scalar one is latency-bound)
                        lanes[k] = -1.0
                    for s0 in range(0, w - 15, 16):
                        for k in range(16):
                            v = pp[s0 + k]
                            lanes[k] = v if v > lanes[k] else lanes[k]
                    for s in range(w - w % 16, w):
                        m = max(m, pp[s])
                    for k in range(16):
                        m = max(m, lanes[k])
                if m >= best:
                    for n in range(nx):
                        ix = q + Q * rev[n]
                        for s in range(w):
                            v = p[n, s]
                            if v >= best:
                                k = (iz * Lx + ix) * Ls + c0 + s
                                if v > best or k < kb:
                                    best = v
                                    kb = k
    return kb, best


_GRIDS = threading.local()
_WHOLE_GRID_CELLS = 1 << 18  # grids up to this many cells (2 MB of complex64) are updated, not recomputed


def _beam_grid(*dims: int) -> _BeamGrid:
    """This thread's :class:`_BeamGrid` of these dimensions (the last one is kept: the estimators see one
    tensor shape at a time, and fresh buffers of this size cost page faults on every call)."""
    grid = getattr(_GRIDS, "grid", None)
    if grid is None or grid.n + grid.L != dims:
        grid = _GRIDS.grid = _BeamGrid(*dims)
    return grid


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
        grid = _beam_grid(nz, nx, S, Lz, Lx, Ls)
        whole = Lz * Lx * Ls <= _WHOLE_GRID_CELLS
        if whole:  # a small grid: y's once, the residual's from it and the detected paths' (it is linear)
            Fy = grid.transform(y)
            factors = grid.path_factors(nu_z, nu_x, nu_d)
        for _ in range(rmax):
            # beamspace power on the oversampled grid, in single precision (the test compares it with
            # eta ~ ln(N / pfa)); the peak is then refined in double precision on the residual
            k, peak = grid.residual_peak(Fy, factors, g) if whole else grid.peak(r)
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
            if whole:
                factors = tuple(np.concatenate([a, b], axis=1) for a, b in
                                zip(factors, grid.path_factors(z1, x1, np.array([nd0]))))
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
        r2 = r.reshape(nz * nx, S)
        for _ in range(self.cfg.refine_sweeps):
            az_, ax_, d_ = steering_factors(np.array([nu_z]), np.array([nu_x]), np.array([nu_d]), nz, nx, S)
            rd = (r2 @ d_[:, 0].conj()).reshape(nz, nx)  # r contracted with the delay factor (kept this sweep)
            if nz > 1:
                nu_z = float(tone_refine((rd @ ax_[:, 0].conj())[None], np.array([nu_z]))[0])
                az_ = np.exp(2j * np.pi * np.arange(nz) * nu_z)[:, None]
            if nx > 1:
                nu_x = float(tone_refine((az_[:, 0].conj() @ rd)[None], np.array([nu_x]))[0])
                ax_ = np.exp(2j * np.pi * np.arange(nx) * nu_x)[:, None]
            xd = (az_[:, 0].conj()[:, None] * ax_[:, 0].conj()[None, :]).reshape(-1) @ r2
            nu_d = float(tone_refine(xd[None], np.array([nu_d]))[0])
        return nu_z, nu_x, nu_d
