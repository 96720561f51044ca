"""Evaluation metrics: frame-wise / segmental label metrics and trajectory errors."""

from surgact.metrics.segmental import (
    EditScore,
    FrameAccuracy,
    SegmentalF1,
    edit_score,
    f1_counts,
    f1_from_counts,
    levenshtein,
    segmentation_metrics,
    to_segments,
)
from surgact.metrics.trajectory import DEFAULT_COORD_NAMES, TrajectoryErrors

__all__ = [
    "DEFAULT_COORD_NAMES",
    "EditScore",
    "FrameAccuracy",
    "SegmentalF1",
    "TrajectoryErrors",
    "edit_score",
    "f1_counts",
    "f1_from_counts",
    "levenshtein",
    "segmentation_metrics",
    "to_segments",
]
