"""Datasets and measurement file formats.

``measurements``: the documented user input format for bistatic SLAM (npz / CSV per-step paths and BS
pose) with a validating loader; ``kampusareena``: the real 60 GHz Kampusareena measurements shipped with
radiomap; ``simulated``: SLAM measurements simulated from traced paths, with known landmarks.
"""
from .measurements import MeasurementFormatError, SlamMeasurements, load_measurements, save_measurements
from .kampusareena import kampusareena_floorplan_path, load_kampusareena, load_kampusareena_floorplan
from .simulated import simulate_measurements

__all__ = ["SlamMeasurements", "MeasurementFormatError", "load_measurements", "save_measurements",
           "load_kampusareena", "kampusareena_floorplan_path", "load_kampusareena_floorplan",
           "simulate_measurements"]
