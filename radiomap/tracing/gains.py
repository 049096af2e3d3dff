"""Path gains: free-space spreading, Fresnel reflection with linear polarisation, point scattering.

Gains and polarisation
----------------------
Specular paths: ``gain = lambda / (4 pi L) * a * exp(-j 2 pi f L / c)`` with ``L`` the unfolded path
length and ``a`` the polarisation factor: the BS transmits a linearly polarised field (``vertical``:
the world z axis projected perpendicular to the departure direction; ``horizontal``: z x k), at every
bounce the field is split into its TE (perpendicular to the plane of incidence) and TM components,
multiplied by the Fresnel coefficients of the facet's material (ITU-R P.2040 complex permittivity
at ``scene.frequency_hz``, non-magnetic half-space)

    Gamma_TE = (cos t - sqrt(eta - sin^2 t)) / (cos t + sqrt(eta - sin^2 t))
    Gamma_TM = (eta cos t - sqrt(eta - sin^2 t)) / (eta cos t + sqrt(eta - sin^2 t))

(TM basis ``s x k`` before and after the bounce) and the arriving field is projected on the UE's
antenna polarisation of the same kind. For LoS ``a = 1``; for vertical walls and horizontal paths
with vertical polarisation ``a = Gamma_TE`` per bounce. Scattering: a polarisation-preserving
point scatterer of radar cross section ``scatter_rcs_m2`` (bistatic radar equation):
``gain = lambda sqrt(rcs) / ((4 pi)^(3/2) d1 d2) * exp(-j 2 pi f (d1 + d2) / c)``.
"""
from __future__ import annotations

import numpy as np

from ..geometry.facets import Facets

__all__ = ["fresnel_coefficients", "unit_vectors", "polarisation_vectors", "bounce_fields",
           "specular_polarisation_factor"]


def fresnel_coefficients(cos_theta: np.ndarray, eta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """TE and TM Fresnel reflection coefficients of a non-magnetic half-space.

    Parameters
    ----------
    cos_theta : (N,) float
        Cosine of the angle of incidence (from the normal), in [0, 1].
    eta : (N,) complex
        Complex relative permittivity ``eps_r' - j sigma / (eps_0 omega)``.

    Returns
    -------
    gamma_te, gamma_tm : (N,) complex
        Coefficients for the field perpendicular to / in the plane of incidence (TM basis ``s x k``).
    """
    c = np.asarray(cos_theta, dtype=np.float64)
    eta = np.asarray(eta, dtype=np.complex128)
    root = np.sqrt(eta - (1.0 - c * c))
    return (c - root) / (c + root), (eta * c - root) / (eta * c + root)


def unit_vectors(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors along the last axis of ``v`` and their original norms (zero vectors stay zero)."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 0, n, 1.0), n[..., 0]


def polarisation_vectors(k: np.ndarray, kind: str) -> np.ndarray:
    """(N, 3) unit polarisation vectors perpendicular to the unit directions k (N, 3).

    ``kind`` "vertical": the world z axis projected perpendicular to k; "horizontal": z x k (the
    world x axis projected when k is along z).
    """
    z = np.array([0.0, 0.0, 1.0])
    if kind == "vertical":
        e = z - (k @ z)[:, None] * k
    else:
        e = np.cross(z, k)
    e, n = unit_vectors(e)
    bad = n < 1e-9  # propagation along z: use the world x axis projected
    if bad.any():
        x = np.array([1.0, 0.0, 0.0])
        kb = k[bad]
        e[bad] = unit_vectors(x - (kb @ x)[:, None] * kb)[0]
    return e


def bounce_fields(e: np.ndarray, k0: np.ndarray, chain: np.ndarray, facets: np.ndarray, order: np.ndarray,
                  fc: Facets, eta_obj: np.ndarray) -> np.ndarray:
    """A field vector carried through ``order`` specular bounces (Fresnel, TE / TM split, see the module docstring).

    Parameters
    ----------
    e : (N, 3) complex
        Field vector leaving the chain's start ``chain[:, 0]`` (perpendicular to ``k0``).
    k0 : (N, 3) float
        Unit direction of the first segment.
    chain : (N, M + 2, 3) float
        Start, the ``M`` bounce points and the end [m]; after ``order`` bounces every further entry is the end.
    facets : (N, M) int
        Facet of each bounce (-1 padded).
    order : (N,) int
        Number of bounces (0 ... M).
    fc : Facets
    eta_obj : (n_objects,) complex
        Complex relative permittivity of each object's material.

    Returns
    -------
    (N, 3) complex
        The field vector arriving at the end (no spreading, no phase).
    """
    width = chain.shape[1] - 2
    e = e.copy()
    k_in = k0
    for m in range(width):
        active = order > m
        if not active.any():
            break
        a = np.flatnonzero(active)
        f = facets[a, m]
        nrm = fc.normal[f]
        ki = k_in[a]
        ko = unit_vectors(chain[a, m + 2] - chain[a, m + 1])[0]
        cos_t = np.clip(np.abs(np.einsum("ij,ij->i", ki, nrm)), 0.0, 1.0)
        s, sn = unit_vectors(np.cross(ki, nrm))
        bad = sn < 1e-12  # normal incidence: any direction perpendicular to k
        if bad.any():
            s[bad] = polarisation_vectors(ki[bad], "horizontal")
        p_in = np.cross(s, ki)
        p_out = np.cross(s, ko)
        g_te, g_tm = fresnel_coefficients(cos_t, eta_obj[fc.object[f]])
        ea = e[a]
        es = np.einsum("ij,ij->i", ea, s)
        ep = np.einsum("ij,ij->i", ea, p_in)
        e[a] = (g_te * es)[:, None] * s + (g_tm * ep)[:, None] * p_out
        k_in = k_in.copy()
        k_in[a] = ko
    return e


def specular_polarisation_factor(bs_pos: np.ndarray, ue_pos: np.ndarray, pts: np.ndarray, facets: np.ndarray,
                                 order: np.ndarray, fc: Facets, eta_obj: np.ndarray, polarization: str) -> np.ndarray:
    """Polarisation factor ``a`` of specular paths (1 for LoS), see the module docstring.

    Parameters
    ----------
    bs_pos, ue_pos : (N, 3) float
        Path ends [m], world frame.
    pts : (N, M, 3) float
        Reflection points [m], NaN-padded after ``order`` bounces (``M >= max(order)``).
    facets : (N, M) int
        Facet of each bounce (-1 padded).
    order : (N,) int
        Number of bounces (0 ... M).
    fc : Facets
        The scene's facets (normals, owning objects).
    eta_obj : (n_objects,) complex
        Complex relative permittivity of each object's material.
    polarization : {"vertical", "horizontal"}
        Linear polarisation at both ends.

    Returns
    -------
    (N,) complex
    """
    width = pts.shape[1]
    chain = np.concatenate([bs_pos[:, None], pts, ue_pos[:, None]], axis=1)  # (N, M + 2, 3) with NaN pads
    # replace the NaN padding so that the chain ends at the UE after `order` bounces
    chain = np.where((np.arange(width + 2)[None, :] <= order[:, None])[:, :, None], chain,
                     ue_pos[:, None, :])
    k0 = unit_vectors(chain[:, 1] - chain[:, 0])[0]
    e = polarisation_vectors(k0, polarization).astype(np.complex128)
    e = bounce_fields(e, k0, chain, facets, order, fc, eta_obj)
    last = np.take_along_axis(chain, (order + 1)[:, None, None].repeat(3, axis=2), axis=1)[:, 0]
    prev = np.take_along_axis(chain, order[:, None, None].repeat(3, axis=2), axis=1)[:, 0]
    k_last = unit_vectors(last - prev)[0]
    e_rx = polarisation_vectors(k_last, polarization)
    return np.einsum("ij,ij->i", e, e_rx)
