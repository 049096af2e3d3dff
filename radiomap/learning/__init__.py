"""The learned UE-centric range network of the radio point cloud paper (section III-A, Table I), its
datasets, training and inference, the non-learned CLEAN baseline and the CIR post-steps.

A Transformer encoder reads a multi-antenna CIR (Z delay samples x 4 antennas of the UE's 2x2 array)
and a decoder with ``2 M`` learnable direction queries (M = 36 azimuths, UE frame) regresses one range
per query towards the BS and towards a reflection point (RP).

========================  ===================================================================
module                    owns
========================  ===================================================================
:mod:`.config`            :class:`LearnModelConfig`, :class:`LearnTrainConfig` and their presets
:mod:`.features`          the direction bins (:func:`direction_grid`), CIR -> network input (:func:`cir_features`), the CIR's peak structure (``cir_peaks``)
:mod:`.model`             :func:`RangeNet`, its output scales, :func:`range_loss`, the range-bin head (:func:`bins_loss`), the pointer head (``peaks_loss``)
:mod:`.device`            :func:`resolve_device` (``auto`` / ``cpu`` / ``cuda``, CPU fallback), :class:`DevicePlan` (mixed precision)
:mod:`.checkpoint`        the checkpoint file format and its provenance (:func:`load_checkpoint`, :func:`weights_sha256`)
:mod:`.training`          :func:`train`, :func:`train_step`, :func:`validation_split`, :class:`TrainResult`
:mod:`.estimates`         :class:`RangeEstimates`, the output of every range estimator
:mod:`.estimator`         :class:`RangeEstimator`: a trained network as a callable on CIRs
:mod:`.data`              :class:`LearnDataConfig`, :class:`LearnDataset`, :func:`generate_dataset`
:mod:`.clean`             the CLEAN + beamforming baseline (:class:`CleanEstimator`)
:mod:`.snap`              :func:`refine_ranges`, :func:`snap_rp_ranges`, :func:`choose_snr_cut`
:mod:`.evaluate`          :func:`range_accuracy`, :func:`evaluate_sequence` (positioning and mapping scores)
========================  ===================================================================

Usage::

    from radiomap.learning import (LearnDataConfig, LearnModelConfig, LearnTrainConfig, RangeEstimator,
                                   generate_dataset, train)
    data = generate_dataset("scenes/two_buildings", LearnDataConfig(n_examples=24000))
    result = train(data, LearnModelConfig.preset("cpu"), LearnTrainConfig.preset("cpu"), "model.pt")
    est = RangeEstimator.from_checkpoint("model.pt")
    ranges = est(cirs)                       # RangeEstimates: bs_range_m (N, M), rp_range_m (N, M), ...

Importing this package does not import torch (only building, training or running a network does).
"""
from __future__ import annotations

from .checkpoint import (CHECKPOINT_FORMAT, PRETRAINED_CHECKPOINT, CheckpointError, export_checkpoint, load_checkpoint,
                         model_config_from_checkpoint, record_evaluation, weights_sha256)
from .clean import CleanConfig, CleanEstimator
from .config import LearnModelConfig, LearnTrainConfig
from .data import (DATASET_FORMAT, LearnDataConfig, LearnDataset, concatenate_datasets, generate_dataset, labels_from_paths,
                   sample_ue_poses)
from .estimates import RangeEstimates
from .estimator import RangeEstimator
from .evaluate import evaluate_sequence, range_accuracy, statistical_outlier_filter
from .features import INPUT_MODES, cir_features, direction_grid
from .device import DEVICES, DevicePlan, resolve_device
from .model import RangeNet, bins_loss, decode_bins, excess_labels, excess_to_range, output_scales, range_loss
from .snap import (CirSearchConfig, RefineConfig, SnapConfig, SnapResult, choose_snr_cut, per_example_chamfer,
                   refine_ranges, snap_rp_ranges)
from .training import TrainResult, train, train_step, validation_split

__all__ = [
    # configurations
    "LearnModelConfig", "LearnTrainConfig", "LearnDataConfig", "CleanConfig", "CirSearchConfig", "RefineConfig",
    "SnapConfig",
    # inputs and the network
    "INPUT_MODES", "direction_grid", "cir_features", "RangeNet", "output_scales", "range_loss", "bins_loss", "decode_bins",
    "excess_labels", "excess_to_range", "DEVICES", "DevicePlan", "resolve_device",
    # training and checkpoints
    "train", "train_step", "validation_split", "TrainResult", "CHECKPOINT_FORMAT", "CheckpointError",
    "load_checkpoint", "model_config_from_checkpoint", "weights_sha256", "record_evaluation", "export_checkpoint",
    "PRETRAINED_CHECKPOINT",
    # estimates
    "RangeEstimates", "RangeEstimator", "CleanEstimator", "refine_ranges", "snap_rp_ranges", "SnapResult",
    "per_example_chamfer", "choose_snr_cut",
    # data
    "LearnDataset", "generate_dataset", "concatenate_datasets", "sample_ue_poses", "labels_from_paths", "DATASET_FORMAT",
    # scores
    "range_accuracy", "evaluate_sequence", "statistical_outlier_filter",
]
