"""The trials of an experiment and of one fold (for the fold loop and its worker processes)."""

from __future__ import annotations

from typing import Any

from omegaconf import DictConfig, OmegaConf

from surgact.data.features import modalities_for
from surgact.data.jigsaws_surgical_tasks import check_classes
from surgact.data.trial import refuse_duplicate_recordings
from surgact.utils.registry import build_source


def needed_modalities(cfg: DictConfig) -> set[str]:
    """The modalities a run loads: its feature group's, plus the COMPASS context where the states
    are the labels (``task=context``). The one place both the main process and a fold worker
    that loads its own trials (per-fold modalities) ask."""
    modalities = set(modalities_for(list(cfg.features.parts)))
    if cfg.task.name == "context":
        modalities.add("context")
    if cfg.task.name == "errors":  # the labels of task=errors: the segments' error labels
        modalities.add("errors")
    return modalities


def config_source(cfg: DictConfig) -> Any:
    """The run's dataset source, built from the data node by the registry (``data._target_``
    must be a registered surgact source; see :mod:`surgact.utils.registry`)."""
    node = OmegaConf.to_container(cfg.data, resolve=True)
    return build_source(node, "data")  # type: ignore[arg-type]


def load_data(cfg: DictConfig) -> tuple[Any, set[str], list, str]:
    """The source, the modalities the feature group needs, every trial, and the data hash.

    A gesture of the trials missing from ``data.classes`` is refused here, naming every file.

    Modalities the source stores per LOUO fold (``fold_modalities``: e.g. a V_Seg PCA fit
    without the test user) are left out of these trials: each fold loads them with its test
    user (:func:`fold_trials`).
    """
    modalities = needed_modalities(cfg)
    source = config_source(cfg)
    per_fold = set(getattr(source, "fold_modalities", lambda _: [])(modalities))
    trials = source.load(modalities - per_fold)
    check_classes(trials, [int(c) for c in cfg.data.classes])  # names every offending file
    refuse_duplicate_recordings(trials)  # one recording under two names: a leak across folds
    return source, modalities, trials, source.fingerprint(modalities)


def fold_trials(source: Any, modalities: set[str], trials: list, user: str) -> list:
    """The trials a fold trains and tests on: ``trials``, or, when a modality is stored per
    fold, every trial loaded again with ``user`` as the held-out user."""
    if getattr(source, "needs_fold", lambda _: False)(modalities):
        return source.load(modalities, fold=user)
    return trials
