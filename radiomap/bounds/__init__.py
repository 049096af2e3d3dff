"""Performance bounds: Fisher information and Cramer-Rao lower bounds.

``bistatic``: the geometric FIM of bistatic 2D radio SLAM (ToA, AoD, AoA with a clock bias) on the UE
state and the landmarks (incidence points).

``signal``: the signal-level FIM / CRLB of delay, azimuth, elevation and gains for the OFDM pilot model.
"""
from .bistatic import bistatic_covariances, bistatic_fim, bistatic_model  # noqa: F401
from .signal import SignalCRLB, ofdm_crlb, ofdm_fim, ofdm_jacobian  # noqa: F401
