"""The metric names a run of a learning task records (the keys of its fold metrics and of
``results.json``'s summary): the names the metric code reports (:mod:`surgact.metrics`: the
torchmetrics collections, the metric modules, the error and alarm scores), under the prefixes the
fold runners put before them (``val_``: the validation trials; ``decoded_``: the online decoder's
labels; ``baseline_last_`` ...: the baselines'). The one list ``objective`` is checked against.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
from omegaconf import DictConfig

from surgact.experiment.config_key import TIMINGS

# A window length and a forecast horizon for the names only (they do not change the names but
# acc_step_<k>, which takes the run's own horizon).
_NAMES_WINDOW, _DEFAULT_PRED = 30, 10


def _prefixed(prefix: str, names: Iterable[str]) -> set[str]:
    return {f"{prefix}{n}" for n in names}


def _context_names(data: DictConfig) -> list[str]:
    from surgact.data.jigsaws_surgical_tasks import surgical_task_spec

    surgical_tasks = data.get("surgical_tasks") or [data.get("surgical_task") or "Suturing"]
    names = (n for t in surgical_tasks for n in surgical_task_spec(str(t)).context_names)
    return list(dict.fromkeys(names))


def recorded_metric_names(cfg: DictConfig) -> frozenset[str]:
    """Every metric name a run of ``cfg``'s learning task may record (a model option records a
    subset: e.g. ``decoded_*`` only with an online decoder, ``val_*`` only with validation
    trials, ``gt_*`` only end to end)."""
    from surgact.metrics import (
        ContextMetrics,
        TrajectoryErrors,
        TransitionScores,
        segmentation_metrics,
        window_metrics,
    )
    from surgact.metrics.errors import alarm_scores, error_scores
    from surgact.metrics.names import output_names

    task = str(cfg.task.name)
    segments = set(output_names(segmentation_metrics()))
    names = set(TIMINGS) | {"context_acc"}  # context_acc: the inferred context (feature ci)
    if task == "recognition":
        scores = segments | set(output_names(window_metrics(_NAMES_WINDOW)))
        names |= scores | _prefixed("val_", scores) | _prefixed("decoded_", scores)
        names.add("decoder_lag_ms")
    elif task == "context":
        variables = _context_names(cfg.data)
        metric = ContextMetrics(variables, [2] * len(variables))
        scores = set(output_names(metric))
        names |= scores | _prefixed("val_", (n for n in scores if "/" not in n))
    elif task == "prediction":
        pred = int((cfg.task.get("datamodule") or {}).get("pred") or _DEFAULT_PRED)
        trajectory = set(output_names(TrajectoryErrors()))
        changes = set(output_names(TransitionScores(pred)))
        model = segments | trajectory | changes
        names |= model | _prefixed("baseline_last_", segments | changes)
        for baseline in ("baseline_still_", "baseline_cv_"):
            names |= _prefixed(baseline, trajectory - {"mape_excluded"})
        names |= _prefixed("gated_", segments | changes) | {"change_gate"}
        # end to end: the recognizer's accuracy, and views scored with the true gestures
        from surgact.experiment.tasks.prediction import GATED_VIEW_KEYS, GT_VIEW_KEYS

        names |= {"recognition_acc", "recognition_observed_acc"}
        names |= _prefixed("gt_", GT_VIEW_KEYS) | _prefixed("gt_gated_", GATED_VIEW_KEYS)
    elif task == "errors":
        empty = np.zeros(0)
        pooled = error_scores(empty, empty.astype(int), 0.5, empty.astype(int))
        alarms = alarm_scores([], [], 0.5)
        names |= set(pooled) | {"threshold"} | _prefixed("alarm/", alarms)
        names |= _prefixed("val_alarm/", alarms)
    return frozenset(names)
