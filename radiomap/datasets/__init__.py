"""Datasets and measurement file formats.

``measurements``: the documented user input format for bistatic SLAM (npz / CSV per-step paths and BS
pose) with a validating loader; ``kampusareena``: the real 60 GHz Kampusareena measurements shipped with
radiomap.
"""
from .measurements import MeasurementFormatError, SlamMeasurements, load_measurements, save_measurements
from .kampusareena import kampusareena_floorplan_path, load_kampusareena, load_kampusareena_floorplan

__all__ = ["SlamMeasurements", "MeasurementFormatError", "load_measurements", "save_measurements",
           "load_kampusareena", "kampusareena_floorplan_path", "load_kampusareena_floorplan"]
