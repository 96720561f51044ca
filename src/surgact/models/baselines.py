"""The HistGradientBoosting baselines' config schemas (``model=recognition_hgb``, per frame;
``model=errors_hgb``, per gesture segment) and the per-frame one's choice of the number of
boosting iterations on validation frames.

scikit-learn is imported inside the functions (the preflight imports this module, to
register the schema before any data is read).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from hydra.utils import instantiate
from omegaconf import DictConfig, ListConfig

from surgact.config import MAX_COUNT, MAX_KERNEL, MAX_WINDOW, register_model_schema, setting

HGB_MODEL = "recognition_hgb"
ERRORS_HGB_MODEL = "errors_hgb"
# errors_hgb's decision threshold (segment mode): ``val``, the highest F1 on the validation trials
# of the training users (the classifier fit on the other training trials); ``users``, the highest
# F1 on the out-of-fold predictions of one inner fold per training user (the classifier then fit
# on all the training users' trials)
ERRORS_HGB_THRESHOLDS = ("val", "users")


@register_model_schema(HGB_MODEL)
@dataclasses.dataclass
class HGBSchema:
    """The settings of ``model=recognition_hgb`` (the classifier's own are sklearn's to check)."""

    max_iter: int = setting(ge=1, le=MAX_COUNT)
    eval_every: int = setting(ge=1, le=MAX_COUNT)
    patience: int = setting(ge=0, le=MAX_COUNT)
    frame_stride: int = setting(ge=1, le=MAX_KERNEL)


# errors_hgb's ``model.linear_stats``: the statistics its segment-mode regression can read
# beside the summary (surgact.data.error_segments.extra_summary computes them)
ERRORS_HGB_EXTRA_STATS = ("quantiles", "thirds")


def _known_stats(node: Any, prefix: str) -> list[str]:
    stats = node.get("linear_stats")
    if not isinstance(stats, (list, tuple, ListConfig)):
        return []
    return [
        f"{prefix}linear_stats: {s!r}; choose from {list(ERRORS_HGB_EXTRA_STATS)}"
        for s in stats
        if s not in ERRORS_HGB_EXTRA_STATS
    ]


@register_model_schema(ERRORS_HGB_MODEL, cross=_known_stats)
@dataclasses.dataclass
class ErrorsHGBSchema:
    """The settings of ``model=errors_hgb`` surgact reads (the classifier's own are sklearn's):
    where the segment mode's decision threshold is chosen (``threshold_on``, one of
    :data:`ERRORS_HGB_THRESHOLDS`); online, the window pushes every ``online_window`` frames,
    the alarm's false-alarm share, the training segments' boundary jitter (frames) and its
    copies, and the trailing window the classifier reads (frames); the segment mode's average
    with a logistic regression (its weight, 0: off, and the extra statistics it reads,
    :data:`ERRORS_HGB_EXTRA_STATS`)."""

    threshold_on: str = setting(choices=ERRORS_HGB_THRESHOLDS)
    online_window: int | None = setting(ge=1, le=MAX_WINDOW)
    max_false_alarms: float = setting(ge=0.0, le=1.0)
    boundary_jitter: int | None = setting(ge=0, le=MAX_WINDOW)
    jitter_copies: int = setting(ge=1, le=MAX_COUNT)
    trailing_window: int | None = setting(ge=1, le=MAX_WINDOW)
    linear_weight: float = setting(ge=0.0, le=1.0)
    linear_stats: list[str] = setting(unique=True)


def accuracy_per_stage(clf: Any, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Frame accuracy (percent) of a fitted ensemble after each of its boosting stages."""
    return np.array([float((pred == y).mean() * 100) for pred in clf.staged_predict(x)])


def choose_iterations(
    model: DictConfig, x: np.ndarray, y: np.ndarray, x_val: np.ndarray, y_val: np.ndarray
) -> tuple[int, list[float]]:
    """Grow the ensemble ``eval_every`` stages at a time (warm start) on ``x, y``; stop at
    ``max_iter`` or once the best stage on the validation frames is ``patience`` stages old.
    Returns the best stage (the earliest of ties) and the validation accuracy of every stage."""
    max_iter, step, patience = int(model.max_iter), int(model.eval_every), int(model.patience)
    clf = instantiate(model.classifier, max_iter=min(step, max_iter), warm_start=True)
    while True:
        clf.fit(x, y)
        curve = accuracy_per_stage(clf, x_val, y_val)
        best = int(np.argmax(curve)) + 1
        if clf.n_iter_ >= max_iter or clf.n_iter_ - best >= patience:
            return best, curve.tolist()
        clf.set_params(max_iter=min(clf.max_iter + step, max_iter))
