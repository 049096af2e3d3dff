"""Evaluation against ground truth: positioning errors, map distances, set errors.

Submodules: ``position`` (RMSE, MAE, sub-metre rate, heading and clock errors), ``maps`` (Chamfer,
distances to facades, coverage, precision/recall), ``gospa`` (GOSPA for landmark sets).
"""
from .position import heading_error, mae, position_errors, rmse, submeter_rate
from .maps import chamfer_distance, nearest_distances

__all__ = ["position_errors", "rmse", "mae", "submeter_rate", "heading_error", "chamfer_distance",
           "nearest_distances"]
