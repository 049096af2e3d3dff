"""Exact multipath: the image-method tracer and the :class:`Paths` it produces.

* :mod:`.tracer` — :class:`Tracer` / :func:`trace`: LoS, specular reflections, point scattering, blockage.
* :mod:`.config` — :class:`TraceConfig` (``[trace]``).
* :mod:`.gains` — Fresnel coefficients, polarisation, the gain of each kind of path.
* :mod:`.diffuse` — diffuse scattering: tiled surfaces, scattering patterns, paths with a diffuse interaction.
* :mod:`.paths` — :class:`Paths`, the per-path ground truth and its npz file (the entry point for paths
  from other tracers).
"""
from __future__ import annotations

from .config import TraceConfig
from .gains import fresnel_coefficients
from .paths import ORDER_LOS, ORDER_SCATTER, PATH_FIELDS, SPEED_OF_LIGHT, Paths
from .tracer import Tracer, trace

__all__ = ["trace", "Tracer", "TraceConfig", "Paths", "PATH_FIELDS", "ORDER_LOS", "ORDER_SCATTER", "SPEED_OF_LIGHT",
           "fresnel_coefficients"]
