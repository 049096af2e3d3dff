"""Bistatic radio SLAM with one BS in 2D: robust snapshot SLAM per step, the multi-hypothesis detector,
the nearest-neighbour UE filter, the GM-PHD landmark map filter, and the integrated pipeline
(Kaltiokallio et al., IEEE TVT 2024 and SPAWC 2024).

Modules, in data-flow order (each imports only those above it, plus ``bounds.bistatic``, ``config``,
``constants``, ``io`` and ``datasets.measurements``):

- ``blas``: ``blas_threads``, the OpenBLAS thread count around the small per-step products;
- ``candidates``: the vectorised closed form, RANSAC consensus and cost of every (heading, subset);
- ``refinement``: landmarks given the UE state, and the joint ML refinement of both;
- ``snapshot``: ``SnapshotConfig``, ``SnapshotResult``, ``SnapshotSLAM`` (one step);
- ``detector``: ``MultiHypothesisDetector`` (local minima over heading -> ``UEMeasurement``);
- ``nearest_neighbour``: ``NearestNeighbourFilter`` (the UE), ``filter_hypotheses`` over a run, ``rts_smooth``;
- ``gmphd``: ``GMPHDFilter`` (the landmark map);
- ``integrated``: ``SnapshotFilterConfig``, ``SnapshotFilterSLAM`` -> ``SlamRun`` (all steps);
- ``evaluation``: ``beta_sweep``, hypothesis selection against ground truth over detection thresholds.

Errors against ground truth are in :mod:`radiomap.metrics.slam`.
"""
from ..blas import blas_threads
from .candidates import check_snapshot_inputs, path_subsets, snapshot_candidates
from .refinement import estimate_landmarks, refine_joint
from .snapshot import SnapshotConfig, SnapshotResult, SnapshotSLAM, los_pathloss_test
from .detector import DetectorConfig, MultiHypothesisDetector, UEMeasurement, local_minima_circular
from .nearest_neighbour import (NearestNeighbourFilter, NNFilterConfig, NNStep, controls_from_track, filter_hypotheses,
                                rts_smooth)
from .gmphd import GaussianMixture, GMPHDConfig, GMPHDFilter, gmphd_update, reduce_mixture
from .integrated import SlamRun, SnapshotFilterConfig, SnapshotFilterSLAM
from .evaluation import beta_sweep

__all__ = ["blas_threads", "check_snapshot_inputs", "path_subsets", "snapshot_candidates", "estimate_landmarks",
           "refine_joint", "SnapshotConfig", "SnapshotResult", "SnapshotSLAM", "los_pathloss_test",
           "DetectorConfig", "MultiHypothesisDetector", "UEMeasurement", "local_minima_circular",
           "NearestNeighbourFilter", "NNFilterConfig", "NNStep", "rts_smooth", "filter_hypotheses",
           "controls_from_track", "GaussianMixture", "GMPHDConfig", "GMPHDFilter", "gmphd_update", "reduce_mixture",
           "SlamRun", "SnapshotFilterConfig", "SnapshotFilterSLAM", "beta_sweep"]
