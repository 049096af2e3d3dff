"""Antenna arrays and steering vectors.

Array frame
-----------
Every array has a local frame: boresight = local +x, the horizontal array axis = local +y and the
vertical array axis = local +z (right-handed, as the device frames of :mod:`radiomap.geometry`).
A direction with azimuth ``az`` (counter-clockwise from +x in the x-y plane) and elevation ``el``
(up from the x-y plane) is the unit vector ``u = (cos el cos az, cos el sin az, sin el)``; it points
from the array towards the source (arrival) or towards the destination (departure).

Element ``m`` sits at ``p_m`` [wavelengths] in the array frame and its phase is the generic
far-field model ``a_m(u) = exp(j 2 pi p_m . u)``. For a uniform rectangular array (URA) of
``N_x`` (horizontal, along +y) by ``N_z`` (vertical, along +z) elements with spacings ``d_x, d_z``
[wavelengths], ``p = (0, n_x d_x, n_z d_z)`` with ``n_x = 0..N_x-1``, ``n_z = 0..N_z-1`` (the phase
reference is element (0, 0), as in the pilot-based paper), so

* ``[a_x]_n = exp(j 2 pi d_x n cos(el) sin(az))``  (phase ``d_x n (u . y)``),
* ``[a_z]_n = exp(j 2 pi d_z n sin(el))``          (phase ``d_z n (u . z)``),
* ``a = a_x kron a_z``: element index ``m = n_x N_z + n_z``.

A URA in the y-z plane cannot tell ``az`` from ``pi - az`` (front from back): estimators report
azimuths in [-pi/2, pi/2].

The array may be turned inside its device by ``orientation = (yaw, pitch, roll)`` [rad]
(``R_device_array = Rz(yaw) Ry(pitch) Rx(roll)`` as in :mod:`radiomap.geometry`). Angles in the
device frame (``Paths.aod`` at the BS, ``Paths.aoa`` at the UE) are turned into the array frame by
:meth:`Array.device_to_array_angles`; with the default zero orientation the two frames coincide.

Array descriptions (the ``array`` dicts of :class:`radiomap.scene.BaseStation` and
:class:`radiomap.scene.Trajectory`), built by :func:`array_from_dict`:

* ``{"kind": "ura", "nx": 8, "nz": 8, "spacing_wl": 0.5}`` (optionally ``spacing_x_wl``,
  ``spacing_z_wl``, ``orientation``),
* ``{"kind": "ula", "n": 8, "spacing_wl": 0.5}``: a URA with ``N_z = 1`` (horizontal, along +y),
* ``{"kind": "ue2x2", "spacing_wl": 0.5}``: the 2x2 UE array of the radio point cloud paper, here
  taken horizontal (elements at ``(+-d/2, +-d/2, 0)`` in the x-y plane, centred) so that it
  resolves azimuth over the full circle (the paper does not give the geometry),
* ``{"kind": "custom", "positions_wl": [[x, y, z], ...]}``: any element positions [wavelengths].
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..geometry.frames import angles_to_directions, directions_to_angles, rotation_from_ypr

__all__ = ["Array", "ura", "ula", "ue_2x2", "array_from_dict", "steering_x", "steering_z"]


def _check_spacing(d: float, what: str) -> float:
    d = float(d)
    if not (np.isfinite(d) and d > 0):
        raise ValueError(f"{what} must be a finite spacing > 0 [wavelengths]; got {d}")
    return d


def _check_count(n, what: str) -> int:
    if isinstance(n, bool) or not float(n).is_integer() or int(n) < 1:
        raise ValueError(f"{what} must be an integer >= 1; got {n!r}")
    return int(n)


@dataclass(frozen=True)
class Array:
    """An antenna array: element positions in its local frame, optional URA grid structure.

    Parameters
    ----------
    positions_wl : (M, 3) float
        Element positions [wavelengths] in the array frame (see the module docstring).
    kind : str
        ``"ura"``, ``"ula"``, ``"ue2x2"`` or ``"custom"``.
    nx, nz : int
        Grid size (horizontal along +y, vertical along +z) for URA/ULA; 0 for other arrays.
    spacing_x_wl, spacing_z_wl : float
        Grid spacings [wavelengths] (URA/ULA; 0 otherwise).
    orientation : (3,) float
        (yaw, pitch, roll) [rad] of the array frame in the device frame.
    """

    positions_wl: np.ndarray
    kind: str = "custom"
    nx: int = 0
    nz: int = 0
    spacing_x_wl: float = 0.0
    spacing_z_wl: float = 0.0
    orientation: tuple = field(default=(0.0, 0.0, 0.0))

    def __post_init__(self) -> None:
        p = np.asarray(self.positions_wl, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
            raise ValueError(f"array positions_wl must be (M, 3) with M >= 1; got {p.shape}")
        if not np.all(np.isfinite(p)):
            raise ValueError("array positions_wl must be finite; got non-finite values")
        o = tuple(float(x) for x in np.asarray(self.orientation, dtype=np.float64).reshape(-1))
        if len(o) != 3 or not all(np.isfinite(o)):
            raise ValueError(f"array orientation must be 3 finite angles (yaw, pitch, roll) [rad]; got {self.orientation}")
        object.__setattr__(self, "positions_wl", p)
        object.__setattr__(self, "orientation", o)

    # ------------------------------------------------------------------ structure
    @property
    def n_elements(self) -> int:
        return int(len(self.positions_wl))

    @property
    def is_grid(self) -> bool:
        """True for URA/ULA (the (N_z, N_x) tensor layout and the estimators apply)."""
        return self.nx > 0 and self.nz > 0

    @property
    def rotation(self) -> np.ndarray:
        """(3, 3) ``R_device_array``."""
        return rotation_from_ypr(*self.orientation)

    def to_dict(self) -> dict:
        """The scene-file description (inverse of :func:`array_from_dict`)."""
        d: dict
        if self.kind == "ura":
            d = {"kind": "ura", "nx": self.nx, "nz": self.nz, "spacing_x_wl": self.spacing_x_wl,
                 "spacing_z_wl": self.spacing_z_wl}
        elif self.kind == "ula":
            d = {"kind": "ula", "n": self.nx, "spacing_wl": self.spacing_x_wl}
        elif self.kind == "ue2x2":
            d = {"kind": "ue2x2", "spacing_wl": self.spacing_x_wl}
        else:
            d = {"kind": "custom", "positions_wl": self.positions_wl.tolist()}
        if any(self.orientation):
            d["orientation"] = list(self.orientation)
        return d

    # ------------------------------------------------------------------ frames
    def device_to_array_angles(self, azimuth: np.ndarray, elevation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Angles [rad] in the device frame -> angles [rad] in the array frame (identity if not turned)."""
        az = np.asarray(azimuth, dtype=np.float64)
        el = np.asarray(elevation, dtype=np.float64)
        if not any(self.orientation):
            return az, el
        ae = directions_to_angles(angles_to_directions(az, el), self.rotation)
        return ae[..., 0], ae[..., 1]

    def array_to_device_angles(self, azimuth: np.ndarray, elevation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Angles [rad] in the array frame -> angles [rad] in the device frame."""
        az = np.asarray(azimuth, dtype=np.float64)
        el = np.asarray(elevation, dtype=np.float64)
        if not any(self.orientation):
            return az, el
        ae = directions_to_angles(angles_to_directions(az, el) @ self.rotation.T)
        return ae[..., 0], ae[..., 1]

    # ------------------------------------------------------------------ steering
    def steering(self, azimuth: np.ndarray, elevation: np.ndarray) -> np.ndarray:
        """Steering vectors ``exp(j 2 pi p_m . u(az, el))``.

        Parameters
        ----------
        azimuth, elevation : (...,) float
            Angles [rad] in the ARRAY frame (broadcast together).

        Returns
        -------
        (..., M) complex128
            For URA/ULA the element order is ``m = n_x N_z + n_z`` (``a = a_x kron a_z``).
        """
        u = angles_to_directions(azimuth, elevation)
        return np.exp(2j * np.pi * (u @ self.positions_wl.T))

    def steering_derivatives(self, azimuth: np.ndarray, elevation: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Steering vectors and their derivatives with respect to azimuth and elevation.

        Returns
        -------
        a, da_daz, da_del : (..., M) complex128
            Angles [rad] in the array frame.
        """
        az = np.asarray(azimuth, dtype=np.float64)
        el = np.asarray(elevation, dtype=np.float64)
        ca, sa, ce, se = np.cos(az), np.sin(az), np.cos(el), np.sin(el)
        u = np.stack([ce * ca, ce * sa, se], axis=-1)
        du_daz = np.stack([-ce * sa, ce * ca, np.zeros_like(az * el)], axis=-1)
        du_del = np.stack([-se * ca, -se * sa, ce], axis=-1)
        a = np.exp(2j * np.pi * (u @ self.positions_wl.T))
        return a, a * (2j * np.pi * (du_daz @ self.positions_wl.T)), a * (2j * np.pi * (du_del @ self.positions_wl.T))

    def steering_grid(self, azimuth: np.ndarray, elevation: np.ndarray) -> np.ndarray:
        """Steering vectors as (..., N_z, N_x) grids (URA/ULA only), angles [rad] in the array frame."""
        if not self.is_grid:
            raise ValueError(f"steering_grid needs a URA or ULA; got kind {self.kind!r}")
        a = self.steering(azimuth, elevation)
        return np.swapaxes(a.reshape(*a.shape[:-1], self.nx, self.nz), -1, -2)


def steering_x(n: int, spacing_wl: float, azimuth: np.ndarray, elevation: np.ndarray) -> np.ndarray:
    """The paper's horizontal factor ``[a_x]_n = exp(j 2 pi d_x n cos(el) sin(az))``, shape (..., n)."""
    az = np.asarray(azimuth, dtype=np.float64)[..., None]
    el = np.asarray(elevation, dtype=np.float64)[..., None]
    return np.exp(2j * np.pi * spacing_wl * np.arange(n) * np.cos(el) * np.sin(az))


def steering_z(n: int, spacing_wl: float, elevation: np.ndarray) -> np.ndarray:
    """The paper's vertical factor ``[a_z]_n = exp(j 2 pi d_z n sin(el))``, shape (..., n)."""
    el = np.asarray(elevation, dtype=np.float64)[..., None]
    return np.exp(2j * np.pi * spacing_wl * np.arange(n) * np.sin(el))


def ura(nx: int, nz: int, spacing_x_wl: float = 0.5, spacing_z_wl: float | None = None,
        orientation=(0.0, 0.0, 0.0)) -> Array:
    """URA of ``nx`` (along local +y) by ``nz`` (along local +z) elements, spacings in wavelengths."""
    nx = _check_count(nx, "ura nx")
    nz = _check_count(nz, "ura nz")
    dx = _check_spacing(spacing_x_wl, "ura spacing_x_wl")
    dz = _check_spacing(dx if spacing_z_wl is None else spacing_z_wl, "ura spacing_z_wl")
    ix, iz = np.meshgrid(np.arange(nx), np.arange(nz), indexing="ij")  # m = ix * nz + iz
    pos = np.stack([np.zeros(nx * nz), dx * ix.ravel(), dz * iz.ravel()], axis=1)
    return Array(pos, "ura", nx, nz, dx, dz, tuple(orientation))


def ula(n: int, spacing_wl: float = 0.5, orientation=(0.0, 0.0, 0.0)) -> Array:
    """Horizontal ULA of ``n`` elements along local +y (a URA with ``N_z = 1``)."""
    a = ura(n, 1, spacing_wl, spacing_wl, orientation)
    return Array(a.positions_wl, "ula", a.nx, 1, a.spacing_x_wl, a.spacing_z_wl, a.orientation)


def ue_2x2(spacing_wl: float = 0.5, orientation=(0.0, 0.0, 0.0)) -> Array:
    """The 2x2 UE array of the radio point cloud paper: horizontal square, elements at (+-d/2, +-d/2, 0).

    Element order: (-,-), (-,+), (+,-), (+,+) in (x, y).
    """
    d = _check_spacing(spacing_wl, "ue2x2 spacing_wl")
    h = d / 2.0
    pos = np.array([[-h, -h, 0.0], [-h, h, 0.0], [h, -h, 0.0], [h, h, 0.0]])
    return Array(pos, "ue2x2", 0, 0, d, d, tuple(orientation))


def array_from_dict(d: dict | Array | None) -> Array:
    """Build an :class:`Array` from a scene description dict (see the module docstring).

    Raises
    ------
    ValueError
        Unknown kind, missing or bad sizes, spacing <= 0, unknown keys.
    """
    if isinstance(d, Array):
        return d
    if d is None:
        return ura(1, 1)
    if not isinstance(d, dict):
        raise ValueError(f"array description must be a dict; got {type(d).__name__}")
    d = dict(d)
    kind = str(d.pop("kind", "ura")).lower()
    orientation = d.pop("orientation", (0.0, 0.0, 0.0))
    allowed = {
        "ura": {"nx", "nz", "spacing_wl", "spacing_x_wl", "spacing_z_wl"},
        "ula": {"n", "nx", "spacing_wl"},
        "ue2x2": {"spacing_wl"},
        "custom": {"positions_wl"},
    }
    if kind not in allowed:
        raise ValueError(f"array kind must be one of {sorted(allowed)}; got {kind!r}")
    unknown = sorted(set(d) - allowed[kind])
    if unknown:
        raise ValueError(f"array kind {kind!r}: unknown keys {unknown}; expected some of {sorted(allowed[kind])}")
    sp = d.get("spacing_wl", 0.5)
    if kind == "ura":
        return ura(d.get("nx", 1), d.get("nz", 1), d.get("spacing_x_wl", sp), d.get("spacing_z_wl", d.get("spacing_x_wl", sp)),
                   orientation)
    if kind == "ula":
        if "n" not in d and "nx" not in d:
            raise ValueError("array kind 'ula' needs 'n' (number of elements); got none")
        return ula(d.get("n", d.get("nx")), sp, orientation)
    if kind == "ue2x2":
        return ue_2x2(sp, orientation)
    if "positions_wl" not in d:
        raise ValueError("array kind 'custom' needs 'positions_wl' [[x, y, z], ...]; got none")
    return Array(np.asarray(d["positions_wl"], dtype=np.float64), "custom", orientation=tuple(orientation))

