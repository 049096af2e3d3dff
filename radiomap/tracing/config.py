"""Configuration of the exact tracer (``[trace]`` in a TOML config)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import register_config

__all__ = ["TraceConfig"]


@register_config("trace")
@dataclass
class TraceConfig:
    """Configuration of :class:`Tracer`.

    Parameters
    ----------
    max_order : int
        Highest number of specular reflections (0, 1, 2 or 3).
    include_los : bool
        Trace the direct path.
    scatter : bool
        Trace single-bounce paths through the scene's explicit scatterers.
    generate_scatterers : bool
        Generate scatterers per UE sample by casting rays on an angular grid (see :mod:`radiomap.tracing.tracer`).
    scatter_azimuths : int
        Number of azimuth bins of the grid (36 = 10 degrees apart).
    scatter_elevation_rad : float
        Elevation [rad] of the grid rays (0 = horizontal).
    scatter_frame : str
        ``"world"`` (azimuth from the world +x axis) or ``"ue"`` (from the UE heading).
    scatter_max_range_m : float
        Surface hits farther than this from the UE [m] are not used.
    scatter_rcs_m2 : float
        Radar cross section [m^2] of every point scatterer.
    polarization : str
        ``"vertical"`` or ``"horizontal"`` linear polarisation at both ends.
    min_gain_db : float or None
        Drop paths with ``20 log10 |gain|`` below this [dB]; None keeps all. Since
        ``|gain| <= lambda / (4 pi L)`` for specular paths, specular paths longer than
        ``lambda / (4 pi 10^(min_gain_db / 20))`` are not even traced (exact pruning).
    max_length_m : float
        Trace only paths of length <= this [m] (every such path is still found: facets and facet
        pairs that cannot carry a path this short are pruned by distance).
    eps_m : float
        Blockage tests ignore the first and last ``eps_m`` [m] of every segment.
    side_tol_m : float
        A point closer than this to a plane [m] is on neither side (no reflection).
    inside_tol_m : float
        A reflection point up to this far outside its facet [m] still counts as inside.
    shadow_prune : bool
        Skip first reflectors that lie entirely in the shadow of one convex building seen from the BS
        (exact: such a facet cannot be reached; see :meth:`Tracer._shadowed`).
    ue_side_regions : bool
        At the last order, join as last facet ``k`` of a chain only facets whose UE-side region (the cones from the
        UE samples' mirror images through ``k``) holds the chain's image (exact; module docstring of
        :mod:`radiomap.tracing.tracer`, step 9; compiled kernels only). Off: the same paths, more candidates.
    visibility : str
        ``"auto"`` (on for scenes of at least ``visibility_min_facets`` facets), ``"on"`` or ``"off"``:
        drop first reflectors that are provably hidden from the BS and last reflectors provably hidden
        from every UE sample, with conservative depth cube maps (exact, see
        :mod:`radiomap.tracing.visibility`).
    visibility_resolution : int
        Cube-map pixels per face edge around each BS (a power of two; 6 (N + 1)^2 rays). 256 by default:
        on Munich x 100 UEs order <= 2, 512 proves 9280 of 26319 facets hidden from the BS, 256 proves
        7629 (3 % more second-order chains) for a quarter of the rays (5.0 against 7.6 s CPU time).
    visibility_ue_resolution : int
        The same around each UE sample (a power of two; 0, the default, = no UE-side maps: with the
        beam join of UE samples they cost more than they save, 41.5 s against 35.0 s on Munich x 100
        UEs and 102 s against 36 s on a 274k-triangle city x 1000 UEs).
    visibility_min_facets : int
        Facet count from which ``"auto"`` turns the visibility pruning on.
    progress : bool
        Show tqdm progress (UE visibility maps, candidate chains) on a terminal (tqdm stays silent when
        stderr is not a terminal).
    chunk : int
        Number of (UE, candidate) pairs evaluated at once (memory bound).
    nthreads : int
        Threads of Open3D's ray casting and of the compiled candidate joins and tests (0 = all cores).
    diffuse : bool
        Trace diffuse scattering off the objects whose material has ``scattering_coefficient`` S > 0
        (:mod:`radiomap.tracing.diffuse`; every ITU material has S = 0, so nothing changes unless a
        material is given an S). Off, such materials still scale their specular reflections by
        sqrt(1 - S^2), as Sionna RT does.
    diffuse_tile_m : float
        Edge [m] of the square tiles the scattering surfaces are cut into (each tile one diffuse
        interaction point, its centre).
    max_paths_per_link : int
        Keep only the strongest this many paths of every link (0 = all; Wireless InSite keeps 50).
    """

    __config_bounds__ = {"scatter_azimuths": (1, 100_000), "visibility_resolution": (2, 4096),
                         "visibility_ue_resolution": (0, 1024), "visibility_min_facets": (0, 1_000_000_000),
                         "chunk": (1000, 100_000_000), "nthreads": (0, 1024),
                         "max_paths_per_link": (0, 10_000_000)}

    max_order: int = 2
    include_los: bool = True
    scatter: bool = True
    generate_scatterers: bool = False
    scatter_azimuths: int = 36
    scatter_elevation_rad: float = 0.0
    scatter_frame: str = "world"
    scatter_max_range_m: float = float("inf")
    scatter_rcs_m2: float = 1.0
    polarization: str = "vertical"
    min_gain_db: float | None = None
    max_length_m: float = float("inf")
    eps_m: float = 1e-3
    side_tol_m: float = 1e-9
    inside_tol_m: float = 1e-9
    shadow_prune: bool = True
    ue_side_regions: bool = True
    visibility: str = "auto"
    visibility_resolution: int = 256
    visibility_ue_resolution: int = 0
    visibility_min_facets: int = 2000
    progress: bool = True
    chunk: int = 1_000_000
    nthreads: int = 0
    diffuse: bool = True
    diffuse_tile_m: float = 2.0
    max_paths_per_link: int = 0

    def __post_init__(self) -> None:
        if self.max_order not in (0, 1, 2, 3):
            raise ValueError(f"max_order must be 0, 1, 2 or 3; got {self.max_order!r}")
        for name, (lo, hi) in self.__config_bounds__.items():  # also when built in code, not only from TOML
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or not lo <= int(v) <= hi:
                raise ValueError(f"{name} must be an integer in [{lo}, {hi}]; got {v!r}")
        if self.scatter_frame not in ("world", "ue"):
            raise ValueError(f"scatter_frame must be 'world' or 'ue'; got {self.scatter_frame!r}")
        if self.polarization not in ("vertical", "horizontal"):
            raise ValueError(f"polarization must be 'vertical' or 'horizontal'; got {self.polarization!r}")
        for name in ("eps_m", "side_tol_m", "inside_tol_m", "scatter_rcs_m2", "scatter_max_range_m", "max_length_m"):
            v = getattr(self, name)
            if not v >= 0:
                raise ValueError(f"{name} must be >= 0; got {v}")
        if not (np.isfinite(self.diffuse_tile_m) and self.diffuse_tile_m > 0):
            raise ValueError(f"diffuse_tile_m must be a finite number > 0 [m]; got {self.diffuse_tile_m}")
        if self.visibility not in ("auto", "on", "off"):
            raise ValueError(f"visibility must be 'auto', 'on' or 'off'; got {self.visibility!r}")
        for name in ("visibility_resolution", "visibility_ue_resolution"):
            v = int(getattr(self, name))
            if v < 0 or v & (v - 1) or (v < 2 and not (name == "visibility_ue_resolution" and v == 0)):
                raise ValueError(f"{name} must be a power of two >= 2{' or 0' if 'ue' in name else ''}; got {v}")
        if int(self.chunk) < 1000:
            raise ValueError(f"chunk must be >= 1000; got {self.chunk}")
