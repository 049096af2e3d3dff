"""Channel synthesis from :class:`radiomap.Paths`: multi-antenna CIRs and OFDM pilot tensors, with noise.

* :mod:`.arrays` — antenna arrays (URA, ULA, the 2x2 UE array) and their steering vectors.
* :mod:`.cir` — CIRs (:func:`synthesise_cir`, :class:`CIRConfig`).
* :mod:`.ofdm` — OFDM pilot tensors (:func:`synthesise_ofdm`, :class:`OFDMConfig`).
* :mod:`.link_budget` — noise modes and the link budget shared by both configs.
* :mod:`.links` — per-link path tables (links, steering, padded path arrays) shared by both.

Both synthesise every link (BS x UE-sample pair) of a Paths set at once, vectorised over paths and
chunked over links (a tqdm bar counts the links).

CIR (radio point cloud paper, eq. (2)-(3))
    ``h_m(z) = sum_n alpha_n a_m(theta_n) sinc(B (z T_s - tau_n - delta)) + w_m(z)``, ``z = 0..Z-1``,
    with ``alpha_n = Paths.gain``, ``a_m`` the array phase of element m, ``sinc(x) = sin(pi x)/(pi x)``,
    ``T_s = 1 / sampling_rate_hz``, ``B = bandwidth_hz`` and an optional clock offset ``delta``.
    Output per link: (n_elements, Z) complex. By default the UE array receives (downlink, as in that
    paper: angles ``Paths.aoa`` in the UE frame); ``side="bs"`` uses the BS array and ``Paths.aod``.

OFDM (pilot-based paper, eq. (1)-(2))
    After pilot removal (conjugate multiplication by the constant-modulus pilots, normalised to the
    pilot amplitude) and averaging over the ``G`` OFDM symbols, the uplink tensor is
    ``Y[n_z, n_x, s] = sum_t rho_t [a_z]_{n_z} [a_x]_{n_x} exp(-j 2 pi kappa_s df (tau_t + delta)) + N``
    laid out (N_z, N_x, S), ``kappa_s`` the used subcarrier indices (``0, k, 2k, ...`` for a stride
    ``k``), ``rho_t = Paths.gain``. The BS array receives; by reciprocity the BS-side angle of a path
    is ``Paths.aod`` (BS frame).

Subcarrier subsets (``OFDMConfig.subcarrier_stride = k``): every k-th of the ``S = floor(B / df)``
subcarriers (``ceil(S / k)`` kept). Uniform decimation keeps the aperture (delay resolution ~ 1/B)
and the shift invariance the estimators use (effective spacing ``k df``), but shrinks the
unambiguous delay range from ``1 / df`` to ``1 / (k df)`` (8.33 us -> 1.04 us, 312 m, at k = 8 and
120 kHz) and lowers the coherent integration gain by k (the delay / angle CRLB grows by about k in
variance). Delays beyond the range alias (a warning is logged).

Noise (complex circular white Gaussian, variance ``noise_var`` per entry)
    ``noise = "snr"``: ``noise_var = sum_n |alpha_n|^2 / 10^(snr_db/10)``: the SNR is the total received
    path power at one element over the noise power of one CIR sample (one subcarrier), per link.
    ``noise = "link_budget"``: CIR ``noise_var = N0 F B / P_t``; OFDM ``noise_var = N0 F S df / (P_t G)``
    (the pilot power ``P_t / S`` per subcarrier, noise ``N0 F df`` per subcarrier, averaged over G
    symbols), with ``N0`` the noise spectral density, ``F`` the noise figure and ``P_t`` the transmit
    power; path gains are amplitudes relative to the transmitted one. CIR noise samples are white
    (the correlation of band-limited noise sampled above the Nyquist rate is neglected).
    ``noise = "none"``: noise-free (``noise_var = 0``).
"""
from __future__ import annotations

from .arrays import Array, array_from_dict
from .cir import CIRConfig, CIRObservations, cir_link, cir_response, synthesise_cir
from .link_budget import NOISE_MODES, LinkBudgetConfig, dbm_to_w, link_budget_noise_var
from .links import links_of, paths_from_parameters
from .ofdm import OFDMConfig, OFDMObservations, ofdm_link, ofdm_tensor, synthesise_ofdm

__all__ = ["CIRConfig", "OFDMConfig", "CIRObservations", "OFDMObservations", "synthesise_cir", "synthesise_ofdm",
           "ofdm_link", "cir_link", "ofdm_tensor", "cir_response", "link_budget_noise_var", "dbm_to_w", "links_of",
           "paths_from_parameters", "LinkBudgetConfig", "NOISE_MODES", "Array", "array_from_dict"]
