"""The config key: a hash of exactly the settings that change a run's results.

Loggers, figures, latency timing, progress output, worker and thread counts, where the data and
the cache lie (the data's content has its own hash) and where the run folder lies do not change a
fold's metrics, so they are outside the key: a finished fold is reused, and an interrupted one
continued, across them (``logger=csv`` resumes a run started with ``logger=tensorboard``). When
two keys differ, :func:`differing_settings` names the settings that make them differ.
"""

from __future__ import annotations

import hashlib
import json
from typing import Any

from omegaconf import DictConfig, OmegaConf

from surgact.models.baselines import ERRORS_HGB_MODEL
from surgact.utils.registry import RENAMED_SOURCES

# Settings (dotted) that do not change a fold's result.
NOT_IN_CONFIG_KEY = (
    "output_dir",
    "fold",
    "fold_workers",
    "objective",
    "resume",
    "figures",
    "threads",
    "latency_windows",
    "logger",
    "data.root",
    "data.cache_dir",
    "task.datamodule.eval_batch_size",
    "task.datamodule.num_workers",
    "trainer.enable_progress_bar",
    "trainer.enable_model_summary",
    "trainer.log_every_n_steps",
    "trainer.profiler",
    "trainer.default_root_dir",
)
# Settings added after runs were recorded, with the value that means what their absence meant:
# at that value they are left out of the key (the key of the runs from before them).
ABSENT_DEFAULTS: dict[str, Any] = {
    # errors_hgb online's trailing window (conf/model/errors_hgb.yaml)
    "model.trailing_window": None,
    # prediction: the observed gestures of the training trials (conf/task/prediction.yaml)
    "task.training_gestures": "truth",
    "task.crossfit_groups": 3,
}
# Settings that are unused, and leave the key, where another is off: errors_hgb's segment-mode
# average with a logistic regression (conf/model/errors_hgb.yaml) at model.linear_weight 0 or
# absent (the runs from before it); a weight set, they are all in the key.
UNUSED_WHEN_OFF = {
    (ERRORS_HGB_MODEL, "linear_weight"): ("linear_weight", "linear_stats", "linear"),
}
PLACEHOLDER = "<output_dir>"
# Metrics that are measured timings, not results: two runs of one config differ in them.
TIMINGS = ("ms_per_window", "ms_per_segment", "ms_per_frame")


def _drop(resolved: dict[str, Any], dotted: str) -> None:
    *parents, leaf = dotted.split(".")
    branch: Any = resolved
    for part in parents:
        branch = branch.get(part) if isinstance(branch, dict) else None
    if isinstance(branch, dict):
        branch.pop(leaf, None)


def drop_absent_defaults(resolved: dict[str, Any]) -> dict[str, Any]:
    """``resolved`` without the :data:`ABSENT_DEFAULTS` settings that hold their default and the
    :data:`UNUSED_WHEN_OFF` settings of its model where their switch is off."""
    for dotted, default in ABSENT_DEFAULTS.items():
        *parents, leaf = dotted.split(".")
        branch: Any = resolved
        for part in parents:
            branch = branch.get(part) if isinstance(branch, dict) else None
        if isinstance(branch, dict) and leaf in branch and branch[leaf] == default:
            branch.pop(leaf)
    model = resolved.get("model")
    for (name, switch), unused in UNUSED_WHEN_OFF.items():
        if isinstance(model, dict) and model.get("name") == name and not model.get(switch):
            for leaf in unused:
                model.pop(leaf, None)
    return resolved


def _placed(value: Any, out: str) -> Any:
    """``value`` with the text ``out`` (the run folder) replaced by :data:`PLACEHOLDER`."""
    if isinstance(value, dict):
        return {k: _placed(v, out) for k, v in value.items()}
    if isinstance(value, list):
        return [_placed(v, out) for v in value]
    if isinstance(value, str) and out:
        return value.replace(out, PLACEHOLDER)
    return value


def result_settings(config: dict[str, Any]) -> dict[str, Any]:
    """A resolved config (as a run records it) reduced to the settings that change results,
    with paths below its run folder written relative to :data:`PLACEHOLDER`."""
    out = str(config.get("output_dir") or "")
    kept = _placed(json.loads(json.dumps(config, default=str)), out)
    for dotted in NOT_IN_CONFIG_KEY:
        _drop(kept, dotted)
    drop_absent_defaults(kept)
    data = kept.get("data")
    if isinstance(data, dict) and not data.get("exclude", True):
        data.pop("exclude")  # nothing excluded: the key of runs from before data.exclude
    if isinstance(data, dict) and data.get("errors_root", True) is None:
        data.pop("errors_root")  # no error labels: the key of runs from before them
    if isinstance(data, dict) and "per_surgical_task" in data:  # the key of runs from before
        data["per_task"] = data.pop("per_surgical_task")  # the rename of the setting
    old_names = {new: old for old, new in RENAMED_SOURCES.items()}
    target = data.get("_target_") if isinstance(data, dict) else None
    if isinstance(target, str) and target in old_names:  # and of the source's
        data["_target_"] = old_names[data["_target_"]]
    return kept


def config_key(cfg: DictConfig) -> str:
    """Hash of :func:`result_settings` of ``cfg``, resolved with ``output_dir`` replaced by
    :data:`PLACEHOLDER` first: paths derived from it do not tie the key to where the folder
    lives, so a moved or copied run folder resumes."""
    node = OmegaConf.create(OmegaConf.to_container(cfg, resolve=False))
    node.output_dir = PLACEHOLDER
    resolved = OmegaConf.to_container(node, resolve=True)
    assert isinstance(resolved, dict)
    kept = result_settings(resolved)
    return hashlib.sha256(json.dumps(kept, sort_keys=True, default=str).encode()).hexdigest()


def differing_settings(a: dict[str, Any], b: dict[str, Any], limit: int = 6) -> list[str]:
    """The settings that change results and differ between two resolved configs, as
    ``dotted.key: <a> vs <b>`` (at most ``limit``)."""
    found: list[str] = []

    def walk(x: Any, y: Any, prefix: str) -> None:
        if len(found) >= limit:
            return
        if isinstance(x, dict) and isinstance(y, dict):
            for k in sorted(set(x) | set(y), key=str):
                walk(x.get(k), y.get(k), f"{prefix}{k}.")
        elif x != y:
            found.append(f"{prefix[:-1]}: {x!r} vs {y!r}")

    walk(result_settings(a), result_settings(b), "")
    return found
