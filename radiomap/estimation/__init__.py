"""Channel-parameter estimation from OFDM pilot tensors.

``estimate_paths(Y, subcarrier_spacing_hz, array, max_paths=None, method="esprit" | "beamspace", ...)``
returns :class:`PathEstimates` (delays [s], azimuth / elevation [rad] in the array frame, complex
gains), sorted by decreasing power. ``Y`` is laid out (N_z, N_x, S) as produced by
:func:`radiomap.channel.synthesise_ofdm`.

* ``"esprit"`` (:mod:`.esprit`): the pilot-based paper's SA-CPD estimator.
* ``"beamspace"`` (:mod:`.beamspace`): the reference to beat, 3-D DFT peak picking with local
  refinement and successive cancellation.
"""
from __future__ import annotations

from .common import PathEstimates
from .esprit import EspritConfig, EspritEstimator
from .beamspace import BeamspaceConfig, BeamspaceEstimator

__all__ = ["estimate_paths", "PathEstimates", "EspritConfig", "EspritEstimator", "BeamspaceConfig",
           "BeamspaceEstimator", "METHODS"]

METHODS = ("esprit", "beamspace")


def estimate_paths(Y, subcarrier_spacing_hz: float, array, max_paths: int | None = None, method: str = "esprit",
                   noise_var: float | None = None, config=None, strict: bool | None = None) -> PathEstimates:
    """Estimate the multipath parameters of one link's pilot tensor.

    Parameters
    ----------
    Y : (N_z, N_x, S) complex
        Pilot tensor after pilot removal (see :mod:`radiomap.channel`).
    subcarrier_spacing_hz : float
        Spacing of Y's subcarriers [Hz] (> 0); delays come back in [0, 1/spacing).
    array : radiomap.channel.arrays.Array or dict
        The receiving URA/ULA; angles come back in its frame.
    max_paths : int, optional
        Most paths to return (default the config's, 50). Asking more than the tensor identifies
        raises ValueError (the default is capped silently instead).
    method : {"esprit", "beamspace"}
        Estimator.
    noise_var : float, optional
        Noise variance per entry (e.g. ``OFDMObservations.noise_var``); estimated when None.
    config : EspritConfig or BeamspaceConfig, optional
        Estimator configuration.
    strict : bool, optional
        Whether too large a ``max_paths`` raises (default: True when ``max_paths`` is given).

    Returns
    -------
    PathEstimates
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}; got {method!r}")
    strict = (max_paths is not None) if strict is None else strict
    if method == "esprit":
        if config is not None and not isinstance(config, EspritConfig):
            raise ValueError(f"method 'esprit' takes an EspritConfig; got {type(config).__name__}")
        est = EspritEstimator(config)
    else:
        if config is not None and not isinstance(config, BeamspaceConfig):
            raise ValueError(f"method 'beamspace' takes a BeamspaceConfig; got {type(config).__name__}")
        est = BeamspaceEstimator(config)
    return est(Y, subcarrier_spacing_hz, array, noise_var=noise_var, max_paths=max_paths, strict=strict)
