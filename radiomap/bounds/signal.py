"""Signal-level Fisher information and CRLB of the OFDM pilot model (multipath, deterministic gains, AWGN).

Model (:mod:`radiomap.channel`): ``mu[m, s] = sum_t rho_t a_m(az_t, el_t) exp(-j 2 pi kappa_s df tau_t)``
observed in circular complex white Gaussian noise of variance ``sigma^2`` per entry. With the real
parameter vector ``eta = [tau_1, az_1, el_1, Re rho_1, Im rho_1, tau_2, ...]`` (five per path, angles
[rad] in the array frame, delays [s]) and ``D = d mu / d eta^T`` (complex, (M S, 5 R)), the Fisher
information is ``J = 2 / sigma^2 Re(D^H D)`` and the CRLB is ``J^-1``.

Each column of ``D`` is a Kronecker product ``u (x) v`` of a spatial (M,) and a frequency (S,) vector,
so ``D^H D = (U^H U) o (V^H V)`` (Hadamard) is formed without the (M S, 5 R) matrix.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..channel.arrays import array_from_dict
from ..constants import SPEED_OF_LIGHT

__all__ = ["ofdm_fim", "ofdm_crlb", "ofdm_jacobian", "SignalCRLB", "PARAMS_PER_PATH"]

PARAMS_PER_PATH = ("delay_s", "azimuth", "elevation", "gain_re", "gain_im")


def _factors(delay_s, azimuth, elevation, gain, array, subcarrier_spacing_hz, n_subcarriers, subcarrier_indices):
    arr = array_from_dict(array)
    tau = np.asarray(delay_s, dtype=np.float64).reshape(-1)
    az = np.asarray(azimuth, dtype=np.float64).reshape(-1)
    el = np.asarray(elevation, dtype=np.float64).reshape(-1)
    g = np.asarray(gain, dtype=np.complex128).reshape(-1)
    if not (len(tau) == len(az) == len(el) == len(g)):
        raise ValueError(f"delay_s, azimuth, elevation, gain must have the same length; got "
                         f"{len(tau)}, {len(az)}, {len(el)}, {len(g)}")
    for name, v in (("delay_s", tau), ("azimuth", az), ("elevation", el), ("gain", g)):
        if not np.all(np.isfinite(v)):
            raise ValueError(f"{name} must be finite; got non-finite values")
    df = float(subcarrier_spacing_hz)
    if not (np.isfinite(df) and df > 0):
        raise ValueError(f"subcarrier_spacing_hz must be > 0; got {subcarrier_spacing_hz}")
    if subcarrier_indices is None:
        if int(n_subcarriers) < 1:
            raise ValueError(f"n_subcarriers must be >= 1; got {n_subcarriers}")
        kap = np.arange(int(n_subcarriers), dtype=np.float64)
    else:
        kap = np.asarray(subcarrier_indices, dtype=np.float64).reshape(-1)
    a, da_az, da_el = arr.steering_derivatives(az, el)  # (R, M)
    d = np.exp(-2j * np.pi * df * np.outer(tau, kap))  # (R, S)
    dd = d * (-2j * np.pi * df * kap)
    R = len(tau)
    # spatial and frequency parts of the 5 derivative columns of each path (R, 5, M), (R, 5, S)
    U = np.stack([g[:, None] * a, g[:, None] * da_az, g[:, None] * da_el, a, 1j * a], axis=1)
    V = np.stack([dd, d, d, d, d], axis=1)
    return U.reshape(5 * R, arr.n_elements), V.reshape(5 * R, len(kap)), arr


def ofdm_jacobian(delay_s, azimuth, elevation, gain, array, subcarrier_spacing_hz: float, n_subcarriers: int = 1,
                  subcarrier_indices=None) -> np.ndarray:
    """Explicit ``D = d vec(mu) / d eta^T``, (M S, 5 R) complex, rows in (element m, subcarrier s) C order.

    The element order is the array's (``m = n_x N_z + n_z`` for a URA); small problems / tests only.
    """
    U, V, _ = _factors(delay_s, azimuth, elevation, gain, array, subcarrier_spacing_hz, n_subcarriers,
                       subcarrier_indices)
    return (U[:, :, None] * V[:, None, :]).reshape(len(U), -1).T


def ofdm_fim(delay_s, azimuth, elevation, gain, array, subcarrier_spacing_hz: float, noise_var: float,
             n_subcarriers: int = 1, subcarrier_indices=None) -> np.ndarray:
    """Fisher information of the paths' parameters, (5 R, 5 R), order ``PARAMS_PER_PATH`` per path.

    Parameters
    ----------
    delay_s, azimuth, elevation : (R,) float
        Delays [s], angles [rad] in the array frame.
    gain : (R,) complex
        Path amplitudes (as in the tensor).
    array : Array or dict
        Receiving array (any geometry).
    subcarrier_spacing_hz : float
        df [Hz] of the subcarrier indices.
    noise_var : float
        sigma^2 per entry (> 0).
    n_subcarriers : int
        S, indices 0..S-1 (when ``subcarrier_indices`` is None).
    subcarrier_indices : (S,) int, optional
        Explicit indices (e.g. ``OFDMConfig.subcarrier_indices`` with the base spacing).
    """
    if not (np.isfinite(noise_var) and noise_var > 0):
        raise ValueError(f"noise_var must be > 0; got {noise_var}")
    U, V, _ = _factors(delay_s, azimuth, elevation, gain, array, subcarrier_spacing_hz, n_subcarriers,
                       subcarrier_indices)
    dhd = (U.conj() @ U.T) * (V.conj() @ V.T)
    return 2.0 / float(noise_var) * np.real(dhd)


@dataclass
class SignalCRLB:
    """CRLB of the OFDM model.

    Attributes
    ----------
    cov : (5 R, 5 R) float
        Inverse FIM (``PARAMS_PER_PATH`` per path).
    delay_std_s, azimuth_std, elevation_std, gain_std : (R,) float
        Square roots of the diagonal [s], [rad], [rad], and of the summed Re/Im gain variances.
    """

    cov: np.ndarray
    delay_std_s: np.ndarray
    azimuth_std: np.ndarray
    elevation_std: np.ndarray
    gain_std: np.ndarray

    @property
    def range_std_m(self) -> np.ndarray:
        return self.delay_std_s * SPEED_OF_LIGHT


def ofdm_crlb(delay_s, azimuth, elevation, gain, array, subcarrier_spacing_hz: float, noise_var: float,
              n_subcarriers: int = 1, subcarrier_indices=None) -> SignalCRLB:
    """CRLB (inverse FIM) of :func:`ofdm_fim`; a singular FIM (unidentifiable parameter, e.g. the elevation
    of a ULA) gives infinite standard deviations for the parameters it touches (pseudo-inverse elsewhere)."""
    J = ofdm_fim(delay_s, azimuth, elevation, gain, array, subcarrier_spacing_hz, noise_var, n_subcarriers,
                 subcarrier_indices)
    R = len(J) // 5
    if R == 0:
        z = np.zeros(0)
        return SignalCRLB(np.zeros((0, 0)), z, z, z, z)
    # scale to unit diagonal for conditioning
    s = np.sqrt(np.maximum(np.diag(J), 1e-300))
    Jn = J / np.outer(s, s)
    w, v = np.linalg.eigh(Jn)
    tol = w.max() * 1e-12
    good = w > tol
    cov_n = (v[:, good] / w[good]) @ v[:, good].T
    cov = cov_n / np.outer(s, s)
    var = np.diag(cov).copy()
    # parameters with weight in the null space are not identifiable
    null = np.sum(np.abs(v[:, ~good]) ** 2, axis=1) > 1e-6 if np.any(~good) else np.zeros(len(J), bool)
    var[null] = np.inf
    var = var.reshape(R, 5)
    return SignalCRLB(cov, np.sqrt(var[:, 0]), np.sqrt(var[:, 1]), np.sqrt(var[:, 2]), np.sqrt(var[:, 3] + var[:, 4]))
