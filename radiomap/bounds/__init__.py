"""Performance bounds: Fisher information and Cramer-Rao lower bounds.

``bistatic``: the geometric FIM of bistatic 2D radio SLAM (ToA, AoD, AoA with a clock bias) on the UE
state and the landmarks (incidence points).
"""
from .bistatic import bistatic_covariances, bistatic_fim, bistatic_model  # noqa: F401
