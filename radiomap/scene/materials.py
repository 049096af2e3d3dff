"""Radio materials: ITU-R P.2040 permittivity and conductivity versus frequency.

ITU-R P.2040-2 (Table 3) models a material by ``eps_r' = a * f_GHz**b`` and
``sigma = c * f_GHz**d`` [S/m]; its complex relative permittivity is
``eta = eps_r' - 1j * sigma / (eps_0 * omega)``.

Further fields describe a material for other tracers and for diffuse scattering:

* ``thickness_m`` (default :data:`DEFAULT_THICKNESS_M` = 10 m): the slab thickness written into
  Mitsuba / Sionna RT exports. radiomap reflects off a half-space; Sionna RT reflects off a slab of
  the material's thickness (0.1 m when none is given), which changed reflected powers by -5.5 to
  +4.3 dB on t_junction. A 10 m slab of any ITU material is a half-space for these purposes: its
  round-trip loss exceeds 45 dB at 1 GHz for the least lossy one (glass) and grows with frequency.
* ``scattering_coefficient`` (default 0, ITU-R P.2040 gives none): the share S of the reflected field
  amplitude scattered diffusely (Sionna RT's and Wireless InSite's convention: the specular part is
  scaled by sqrt(1 - S^2)). radiomap's tracer uses it (:mod:`radiomap.tracing.diffuse`): with S = 0,
  the default of every ITU material, it traces exactly the specular paths it traced before.
* ``scattering_pattern`` (``"lambertian"``, ``"directive"`` or ``"backscattering"``, Sionna RT's
  names) with its parameters ``scattering_alpha_r``, ``scattering_alpha_i`` (integers >= 1: lobe
  widths around the specular and the incident direction) and ``scattering_lambda`` (in [0, 1]: the
  share of the specular lobe; 1 gives the directive pattern): the effective-roughness patterns of
  Degli-Esposti et al. (2007), see :func:`radiomap.tracing.diffuse.scattering_pattern`.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

__all__ = ["Material", "ITU_MATERIALS", "get_material", "EPS0", "DEFAULT_THICKNESS_M", "SCATTERING_PATTERNS"]

SCATTERING_PATTERNS = ("lambertian", "directive", "backscattering")
"""Diffuse scattering patterns a material may name (Sionna RT's names)."""

DEFAULT_THICKNESS_M = 10.0
"""Slab thickness [m] exported for a material that gives none: a half-space for every ITU material."""

EPS0 = 8.8541878128e-12  # vacuum permittivity [F/m]


@dataclass(frozen=True)
class Material:
    """A radio material after ITU-R P.2040.

    Parameters
    ----------
    name : str
        Name used in scene files.
    a, b : float
        Relative permittivity ``eps_r' = a * f_GHz**b``.
    c, d : float
        Conductivity ``sigma = c * f_GHz**d`` [S/m].
    freq_range_ghz : (float, float)
        Range over which the ITU fit is valid (outside it the fit is extrapolated).
    thickness_m : float
        Slab thickness [m] for exports to slab-model tracers (Sionna RT); > 0. radiomap's tracer uses
        a half-space.
    scattering_coefficient : float
        Diffuse scattering coefficient S in [0, 1] (0: specular only).
    scattering_pattern : str
        One of :data:`SCATTERING_PATTERNS` (default ``"lambertian"``).
    scattering_alpha_r, scattering_alpha_i : int
        Lobe exponents (>= 1, at most 100) of the directive / backscattering patterns around the
        specular and the incident direction.
    scattering_lambda : float
        Share in [0, 1] of the specular lobe in the backscattering pattern.
    """

    name: str
    a: float
    b: float = 0.0
    c: float = 0.0
    d: float = 0.0
    freq_range_ghz: tuple[float, float] = (0.0, float("inf"))
    thickness_m: float = DEFAULT_THICKNESS_M
    scattering_coefficient: float = 0.0
    scattering_pattern: str = "lambertian"
    scattering_alpha_r: int = 1
    scattering_alpha_i: int = 1
    scattering_lambda: float = 1.0

    def __post_init__(self) -> None:
        if not self.name or not isinstance(self.name, str):
            raise ValueError(f"material name must be a non-empty string; got {self.name!r}")
        for field in ("a", "b", "c", "d"):
            v = getattr(self, field)
            if not np.isfinite(v):
                raise ValueError(f"material {self.name!r}: {field} must be finite; got {v}")
        if self.a <= 0:
            raise ValueError(f"material {self.name!r}: a (relative permittivity) must be > 0; got {self.a}")
        if self.c < 0:
            raise ValueError(f"material {self.name!r}: c (conductivity) must be >= 0; got {self.c}")
        if not (np.isfinite(self.thickness_m) and self.thickness_m > 0):
            raise ValueError(f"material {self.name!r}: thickness_m must be a finite number > 0 [m]; got "
                             f"{self.thickness_m}")
        if not 0.0 <= self.scattering_coefficient <= 1.0:
            raise ValueError(f"material {self.name!r}: scattering_coefficient must be in [0, 1]; got "
                             f"{self.scattering_coefficient}")
        if self.scattering_pattern not in SCATTERING_PATTERNS:
            raise ValueError(f"material {self.name!r}: scattering_pattern must be one of {list(SCATTERING_PATTERNS)}; "
                             f"got {self.scattering_pattern!r}")
        for field in ("scattering_alpha_r", "scattering_alpha_i"):
            v = getattr(self, field)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 1 <= v <= 100:
                raise ValueError(f"material {self.name!r}: {field} must be an integer in [1, 100]; got {v!r}")
        if not 0.0 <= self.scattering_lambda <= 1.0:
            raise ValueError(f"material {self.name!r}: scattering_lambda must be in [0, 1]; got "
                             f"{self.scattering_lambda}")

    def relative_permittivity(self, freq_hz: float) -> float:
        """Real relative permittivity at ``freq_hz``."""
        return float(self.a * (freq_hz / 1e9) ** self.b)

    def conductivity(self, freq_hz: float) -> float:
        """Conductivity [S/m] at ``freq_hz``."""
        return float(self.c * (freq_hz / 1e9) ** self.d)

    def complex_permittivity(self, freq_hz: float) -> complex:
        """Complex relative permittivity ``eps_r' - j sigma / (eps_0 omega)`` at ``freq_hz``."""
        if freq_hz <= 0:
            raise ValueError(f"freq_hz must be > 0; got {freq_hz}")
        omega = 2.0 * np.pi * freq_hz
        return complex(self.relative_permittivity(freq_hz), -self.conductivity(freq_hz) / (EPS0 * omega))

    def to_dict(self) -> dict:
        d = asdict(self)
        d["freq_range_ghz"] = [float(x) for x in self.freq_range_ghz]
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "Material":
        d = dict(d)
        if "freq_range_ghz" in d:
            d["freq_range_ghz"] = tuple(float(x) for x in d["freq_range_ghz"])
        return cls(**d)


# ITU-R P.2040-2, Table 3.
ITU_MATERIALS: dict[str, Material] = {
    m.name: m
    for m in [
        Material("vacuum", 1.0, 0.0, 0.0, 0.0, (0.001, 100.0)),
        Material("concrete", 5.24, 0.0, 0.0462, 0.7822, (1.0, 100.0)),
        Material("brick", 3.91, 0.0, 0.0238, 0.16, (1.0, 40.0)),
        Material("plasterboard", 2.73, 0.0, 0.0085, 0.9395, (1.0, 100.0)),
        Material("wood", 1.99, 0.0, 0.0047, 1.0718, (0.001, 100.0)),
        Material("glass", 6.31, 0.0, 0.0036, 1.3394, (0.1, 100.0)),
        Material("ceiling_board", 1.48, 0.0, 0.0011, 1.0750, (1.0, 100.0)),
        Material("chipboard", 2.58, 0.0, 0.0217, 0.7800, (1.0, 100.0)),
        Material("floorboard", 3.66, 0.0, 0.0044, 1.3515, (50.0, 100.0)),
        Material("metal", 1.0, 0.0, 1e7, 0.0, (1.0, 100.0)),
        Material("very_dry_ground", 3.0, 0.0, 0.00015, 2.52, (1.0, 10.0)),
        Material("medium_dry_ground", 15.0, -0.1, 0.035, 1.63, (1.0, 10.0)),
        Material("wet_ground", 30.0, -0.4, 0.15, 1.30, (1.0, 10.0)),
    ]
}


def get_material(name: str, custom: dict[str, Material] | None = None) -> Material:
    """Look a material up by name, first in ``custom`` then in the ITU table.

    Names are matched case-insensitively; Sionna's ``itu_`` prefix is accepted.
    """
    key = name.lower()
    if key.startswith("itu_"):
        key = key[4:]
    if custom:
        for k, m in custom.items():
            if k.lower() == name.lower() or k.lower() == key:
                return m
    if key in ITU_MATERIALS:
        return ITU_MATERIALS[key]
    known = sorted(set(ITU_MATERIALS) | set(custom or {}))
    raise ValueError(f"unknown material {name!r}; expected one of {known}")
