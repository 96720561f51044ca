"""Which model a run trained, and how much of the future its labels see: one place for both.

The model is the ``model=<option>`` the run composed (``recognition``: the paper's window model,
``recognition_offline``, ``recognition_hgb``, ``prediction``, ``context``, ``context_offline``,
...). A run records it in its result files (``model``, ``causality``); results written before
that are read by their config: ``model.name`` where the option sets one, else the
LightningModule class (``model._target_``), else the task's default model.

Causality says when a frame's label is known:

* ``offline``: after the whole recording (the label may use every later frame; reports say
  "offline (not real time)"),
* ``lookahead``: a fixed time after the frame (the window models: a label once its 1 s window
  is complete; the offline network with a finite ``model.net.future`` > 0),
* ``causal``: on the frame's arrival (per-frame baselines, prediction from the observed past;
  the offline network with ``model.net.future=0``: at the end of its frame block).

``recognition_offline`` and ``context_offline`` are offline unless ``model.net.future`` bounds
their future (then ``lookahead``, or ``causal`` at 0).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

CAUSALITY = ("offline", "lookahead", "causal")

# LightningModule class -> the model option that builds it
MODEL_CLASSES = {
    "surgact.models.recognition.RecognitionModule": "recognition",
    "surgact.models.prediction.PredictionModule": "prediction",
    "surgact.models.context.ContextModule": "context",  # results written before the merge below
    "surgact.models.recognition_offline.OfflineRecognitionModule": "recognition_offline",
    "surgact.models.context_offline.OfflineContextModule": "context_offline",
    "surgact.models.error_detection.SegmentErrorModule": "errors",
    "surgact.models.error_detection.OnlineErrorModule": "errors_online",
}
# the offline network's options: offline unless model.net.future bounds the future (then
# lookahead, or causal at 0)
BOUNDED_MODELS = ("recognition_offline", "context_offline")
DEFAULT_CAUSALITY = {
    "recognition": "lookahead",
    "recognition_hgb": "causal",
    "prediction": "causal",
    "context": "lookahead",
    "recognition_offline": "offline",  # whole trials, both directions
    "context_offline": "offline",
    # error detection: segment models judge a gesture once it has ended (its whole segment);
    # the online model at every frame, from the frames so far
    "errors": "lookahead",
    "errors_prior": "lookahead",
    "errors_hgb": "lookahead",
    "errors_online": "causal",
}
# how reports and the run's table name each kind
CAUSALITY_LABELS = {
    "offline": "offline (not real time)",
    "lookahead": "lookahead",
    "causal": "causal",
}
# the paper's model of each task (its Tables I-III): other models are not compared with it
PAPER_MODELS = {"recognition": "recognition", "prediction": "prediction"}
PAPER_DATA = ("jigsaws", "Suturing", "louo")  # data.name, data.surgical_task, fold_protocol


def model_name(config: Mapping[str, Any], recorded: Any = None) -> str:
    """The model option of a run's (resolved) config; ``recorded``: what its result file says."""
    if recorded:
        return str(recorded)
    model = config.get("model") or {}
    if model.get("name"):
        return str(model["name"])
    target = str(model.get("_target_", ""))
    task = str((config.get("task") or {}).get("name", ""))
    if target in MODEL_CLASSES:
        name = MODEL_CLASSES[target]
        # the window model serves task=context too (one head per state variable): option context
        return "context" if name == "recognition" and task == "context" else name
    if target:
        return target.rsplit(".", 1)[-1]
    return str((config.get("task") or {}).get("name", "?"))


def causality(
    config: Mapping[str, Any], recorded: Any = None, model: str | None = None
) -> str | None:
    """``offline`` | ``lookahead`` | ``causal`` of a run (None when unknown): ``recorded`` (the
    result file's), else ``model.causality``, else by ``model`` (default: :func:`model_name`)
    and its lookahead."""
    for given in (recorded, (config.get("model") or {}).get("causality")):
        if given in CAUSALITY:
            return str(given)
    name = model or model_name(config)
    if name in BOUNDED_MODELS:
        future = ((config.get("model") or {}).get("net") or {}).get("future")
        if future is not None:
            return "causal" if future == 0 else "lookahead"
    if name == "errors_hgb" and (config.get("model") or {}).get("online_window"):
        return "causal"  # applied to the gesture so far at the window pushes
    return DEFAULT_CAUSALITY.get(name)


def chosen_model(config: Mapping[str, Any]) -> str:
    """The ``model=`` option of the running Hydra job (else :func:`model_name` of ``config``)."""
    from hydra.core.hydra_config import HydraConfig

    if HydraConfig.initialized():
        choice = HydraConfig.get().runtime.choices.get("model")
        if choice and "/" not in str(choice):
            return str(choice)
    return model_name(config)


def identity(config: Mapping[str, Any]) -> dict[str, Any]:
    """What a result file records about the model: ``model`` and ``causality``."""
    name = chosen_model(config)
    return {"model": name, "causality": causality(config, model=name)}


def module_causality(target: str) -> str | None:
    """The causality a LightningModule class (its full name) always has, when it has one (e.g.
    ``offline`` for the offline network, unless its ``model.net.future`` bounds it)."""
    name = MODEL_CLASSES.get(target)
    return None if name is None else DEFAULT_CAUSALITY.get(name)


def model_label(model: str, how: str | None) -> str:
    """``recognition_offline, lookahead``: the model and its causality, as rows are labelled
    (``recognition_offline, offline (not real time)``)."""
    return f"{model}, {CAUSALITY_LABELS.get(how, how)}" if how else model


def paper_has(task: str, model: str, data: str, surgical_task: str, protocol: str) -> bool:
    """Whether the paper reports this row: its task's model on real Suturing data, LOUO."""
    return PAPER_MODELS.get(task) == model and (data, surgical_task, protocol) == PAPER_DATA
