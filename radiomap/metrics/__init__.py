"""Evaluation against ground truth: positioning errors, map distances, set errors.

Submodules: ``position`` (RMSE, MAE, sub-metre rate, heading and clock errors), ``maps`` (Chamfer,
distances to facades, coverage, precision/recall), ``gospa`` (GOSPA for landmark sets), ``slam`` (UE
state errors and their RMSE summary, landmark-map metrics of a SLAM run).
"""
from .position import heading_error, mae, position_errors, rmse, submeter_rate
from .maps import chamfer_distance, nearest_distances
from .slam import landmark_map_metrics, ue_state_errors, ue_state_rmse_summary

__all__ = ["position_errors", "rmse", "mae", "submeter_rate", "heading_error", "chamfer_distance",
           "nearest_distances", "ue_state_errors", "ue_state_rmse_summary", "landmark_map_metrics"]
