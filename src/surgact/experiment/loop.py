"""One experiment = one feature group x one task, over the chosen folds (``fold_protocol``)."""

from __future__ import annotations

import hashlib
import json
import logging
import shutil
import time
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf

from surgact.config import validate
from surgact.data.folds import check_protocol, fold_keys, make_fold, resolve_fold_users
from surgact.errors import ConfigError, SurgactError
from surgact.experiment.fold_data import fold_trials, load_data
from surgact.experiment.fold_pool import FoldJob, run_parallel
from surgact.experiment.output import claim, locked
from surgact.experiment.results import format_table, summarize
from surgact.experiment.tasks import TASKS, fold_runner
from surgact.models.causality import CAUSALITY_LABELS
from surgact.utils.provenance import provenance, write_json_atomic

log = logging.getLogger(__name__)

METRIC_ORDER = ("acc", "f1", "edit", "f1@10", "f1@25", "f1@50", "ms_per_window")
# Settings that do not change a fold's result: a finished fold is reused across them.
NOT_IN_CONFIG_KEY = (
    "output_dir",
    "fold",
    "fold_workers",
    "objective",
    "figures",
    "threads",
    "data.cache_dir",
    "data.source.cache_dir",
    "task.datamodule.eval_batch_size",
    "task.datamodule.num_workers",
)


class ResumeError(SurgactError):
    """An output folder holds results of another configuration or data."""


def config_key(cfg: DictConfig, where: str | None = "<output_dir>") -> str:
    """Hash of the resolved config minus the (dotted) settings in ``NOT_IN_CONFIG_KEY``.

    ``output_dir`` is replaced by the placeholder ``where`` before resolving, so paths derived
    from it (the loggers' save dirs) do not tie the key to where the folder lives: a moved or
    copied run folder resumes. ``where=None`` gives the key of results written before this rule
    (resolved with the real ``output_dir``), still accepted on resume in the same place.
    """
    node = cfg
    if where is not None:
        node = OmegaConf.create(OmegaConf.to_container(cfg, resolve=False))
        node.output_dir = where
    resolved = OmegaConf.to_container(node, resolve=True)
    assert isinstance(resolved, dict)
    for dotted in NOT_IN_CONFIG_KEY:
        *parents, leaf = dotted.split(".")
        branch: Any = resolved
        for part in parents:
            branch = branch.get(part) if isinstance(branch, dict) else None
        if isinstance(branch, dict):
            branch.pop(leaf, None)
    return hashlib.sha256(json.dumps(resolved, sort_keys=True, default=str).encode()).hexdigest()


def finished_fold(
    path: Path, key: str | tuple[str, ...], data_hash: str
) -> dict[str, Any] | None:
    """The result of a finished fold at ``path`` if it matches this config and data.

    A missing file means "not done" (an interrupted fold never writes one: results are
    written atomically at the end of the fold). A file of another config or data is refused
    rather than overwritten.
    """
    if not path.is_file():
        return None
    try:
        result = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise ResumeError(f"{path}: unreadable fold result ({error}); move it away") from None
    if not isinstance(result, dict):
        raise ResumeError(f"{path}: not a fold result (expected a JSON object); move it away")
    keys = (key,) if isinstance(key, str) else key
    if result.get("config_key") not in keys or result.get("data_hash") != data_hash:
        raise ResumeError(
            f"{path}: this output folder holds results of another config or data "
            "(config_key/data_hash differ); choose a new output_dir"
        )
    return result


def row_causality(per_fold: dict[str, str]) -> dict[str, str]:
    """``{"causality": offline | lookahead | causal}`` of a row whose folds agree (none said:
    ``{}``); folds that disagree (never of one config) are refused."""
    kinds = sorted(set(per_fold.values()))
    if len(kinds) > 1:
        raise ResumeError(f"the folds of this run disagree on causality: {per_fold}")
    if not kinds:
        return {}
    return {"causality": kinds[0], "causality_label": CAUSALITY_LABELS[kinds[0]]}


def run(cfg: DictConfig) -> dict[str, Any]:
    """Run every requested fold, write per-fold and aggregate results, print the table."""
    started = time.time()
    validate(cfg)  # every problem of the config at once, before any data is read
    if cfg.get("threads"):
        torch.set_num_threads(int(cfg.threads))
    out = Path(cfg.output_dir)
    if cfg.task.name not in TASKS:
        raise ConfigError(f"task.name={cfg.task.name!r}: choose one of {TASKS}")
    workers = cfg.get("fold_workers") or 1
    with locked(out):
        return _run_locked(cfg, out, workers, started)


def _run_locked(cfg: DictConfig, out: Path, workers: int, started: float) -> dict[str, Any]:
    protocol = check_protocol(str(cfg.get("fold_protocol", "louo")))
    source, modalities, trials, data_hash = load_data(cfg)
    run_fold = fold_runner(cfg.task.name, cfg.model.get("name"))
    per_fold_data = getattr(source, "needs_fold", lambda _: False)(modalities)
    if per_fold_data and protocol != "louo":
        raise ConfigError(
            f"fold_protocol={protocol}: these video features are stored per LOUO fold (one per "
            "held-out user), so they cannot serve other protocols' folds"
        )
    if "ci" in cfg.features.parts and protocol != "louo":
        raise ConfigError(
            f"fold_protocol={protocol}: feature ci (inferred context) is built per LOUO fold "
            "(its recognizers hold out users); use fold_protocol=louo or the annotated c"
        )
    users = resolve_fold_users(trials, cfg.fold, protocol)
    val = (cfg.task.get("datamodule") or {}).get("val", "trial")
    for user in users:  # refuse a fold without training or validation trials before any trains
        make_fold(trials, user, val, protocol)

    key = config_key(cfg)
    accepted = (key, config_key(cfg, where=None))
    header = {
        "config": OmegaConf.to_container(cfg, resolve=True),
        "config_key": key,
        "data_hash": data_hash,
        "fold_protocol": protocol,
        "provenance": provenance(),
    }
    # Every check before anything is written: a refused folder stays as it was.
    per_fold: dict[str, dict[str, float]] = {}
    causality: dict[str, str] = {}  # what each fold's labels may see (models that say so)
    todo: list[FoldJob] = []
    for user in users:
        fold_dir = out / "folds" / f"fold_{user}"
        fold_file = out / "folds" / f"fold_{user}.json"
        done = finished_fold(fold_file, accepted, data_hash) if cfg.resume else None
        if done is not None:
            per_fold[user] = done["metrics"]
            if done.get("causality"):
                causality[user] = done["causality"]
            continue
        if fold_file.exists():
            raise ResumeError(f"{fold_file}: exists and resume=false; choose a new output_dir")
        todo.append((user, fold_dir, None if per_fold_data else trials))
    # Finished folds of this config not asked for now are kept in the summary (results.json
    # covers every finished fold in the folder); results of another config are refused.
    others: dict[str, dict[str, float]] = {}
    for user in sorted(set(fold_keys(trials, protocol)) - set(users)):
        done = finished_fold(out / "folds" / f"fold_{user}.json", accepted, data_hash)
        if done is not None:
            others[user] = done["metrics"]
            if done.get("causality"):
                causality[user] = done["causality"]

    claim(out, cfg)
    log.info(
        "%d trials of users %s; folds: %s", len(trials), sorted({t.user for t in trials}), users
    )
    for user in per_fold:
        log.info("fold %s: finished result found in %s, reused", user, out / "folds")
    for _, fold_dir, _ in todo:
        if fold_dir.exists():  # leftovers of an interrupted attempt: never a result
            shutil.rmtree(fold_dir / "checkpoints", ignore_errors=True)

    def finished(user: str, result: dict[str, Any]) -> None:
        write_json_atomic(out / "folds" / f"fold_{user}.json", {**header, **result})
        per_fold[user] = result["metrics"]
        if result.get("causality"):
            causality[user] = result["causality"]
        log.info("fold %s: done (%d of %d)", user, len(per_fold), len(users))

    if workers > 1 and len(todo) > 1:
        log.info("training %d folds, %d at a time in worker processes", len(todo), workers)
        run_parallel(cfg, todo, data_hash, workers, finished)
    else:
        for user, fold_dir, given in todo:
            log.info("fold %s: testing on user %s", users.index(user) + 1, user)
            # None: per-fold data, e.g. a V_Seg PCA fit without this fold's test user
            data = given if given is not None else fold_trials(source, modalities, trials, user)
            finished(user, run_fold(cfg, data, user, fold_dir, data_hash))
    # fold order (data order for the folds of earlier runs), however they finished
    everyone = {**per_fold, **others}
    per_fold = {u: everyone[u] for u in (sorted(everyone) if others else users)}

    summary = summarize(per_fold)
    columns = [c for c in METRIC_ORDER if c in summary] + [
        c for c in summary if c not in METRIC_ORDER
    ]
    table = format_table(per_fold, summary, columns[:12])
    results = {
        **header,
        "task": cfg.task.name,
        "features": cfg.features.name,
        "folds": list(per_fold),
        "folds_this_run": users,
        "per_fold": per_fold,
        "summary": summary,
        **row_causality(causality),
        "wall_time_s": time.time() - started,
    }
    write_json_atomic(out / "results.json", results)
    where = f"{cfg.data.name} {cfg.data.get('task', '')}".strip()
    folds = f"{protocol}, {len(per_fold)} fold(s)"
    label = f" | {results['causality_label']}" if "causality_label" in results else ""
    print(f"\n{cfg.task.name} | {where} | {cfg.features.name} | {folds}{label}")
    print(table)
    tensorboard = "tensorboard" in (cfg.get("logger") or {})
    hint = f"  tensorboard: tensorboard --logdir {out}" if tensorboard else ""
    print(f"results: {out / 'results.json'}{hint}")
    return results
