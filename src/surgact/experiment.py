"""One experiment = one feature group x one task, over the chosen LOUO folds."""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from surgact.data.features import modalities_for
from surgact.data.folds import resolve_fold_users
from surgact.errors import ConfigError
from surgact.results import format_table, provenance, summarize, write_json_atomic

log = logging.getLogger(__name__)

METRIC_ORDER = ("acc", "edit", "f1@10", "f1@25", "f1@50", "ms_per_window")


def fold_runner(task: str):
    if task == "recognition":
        from surgact.tasks.recognition import run_fold
    elif task == "prediction":
        from surgact.tasks.prediction import run_fold
    else:
        raise ConfigError(f"task.name={task!r}: choose recognition or prediction")
    return run_fold


def load_data(cfg: DictConfig) -> tuple[Any, set[str], list, str]:
    """The source, the modalities the feature group needs, every trial, and the data hash."""
    modalities = modalities_for(list(cfg.features.parts))
    source = instantiate(cfg.data.source)
    trials = source.load(modalities)
    return source, modalities, trials, source.fingerprint(modalities)


def run(cfg: DictConfig) -> dict[str, Any]:
    """Run every requested fold, write per-fold and aggregate results, print the table."""
    started = time.time()
    out = Path(cfg.output_dir)
    run_fold = fold_runner(cfg.task.name)
    source, modalities, trials, data_hash = load_data(cfg)
    per_fold_data = getattr(source, "needs_fold", lambda _: False)(modalities)
    users = resolve_fold_users(trials, cfg.fold)
    log.info(
        "%d trials of users %s; folds: %s", len(trials), sorted({t.user for t in trials}), users
    )

    header = {
        "config": OmegaConf.to_container(cfg, resolve=True),
        "data_hash": data_hash,
        "provenance": provenance(),
    }
    per_fold: dict[str, dict[str, float]] = {}
    for user in users:
        log.info("fold %s: testing on user %s", users.index(user) + 1, user)
        fold_dir = out / "folds" / f"fold_{user}"
        if per_fold_data:  # e.g. V_Seg PCA fit without this fold's test user
            trials = source.load(modalities, fold=user)
        result = run_fold(cfg, trials, user, fold_dir, data_hash)
        write_json_atomic(out / "folds" / f"fold_{user}.json", {**header, **result})
        per_fold[user] = result["metrics"]

    summary = summarize(per_fold)
    columns = [c for c in METRIC_ORDER if c in summary] + [
        c for c in summary if c not in METRIC_ORDER
    ]
    table = format_table(per_fold, summary, columns[:12])
    results = {
        **header,
        "task": cfg.task.name,
        "features": cfg.features.name,
        "folds": users,
        "per_fold": per_fold,
        "summary": summary,
        "wall_time_s": time.time() - started,
    }
    write_json_atomic(out / "results.json", results)
    print(f"\n{cfg.task.name} | {cfg.data.name} | {cfg.features.name} | {len(users)} fold(s)")
    print(table)
    print(f"results: {out / 'results.json'}  tensorboard: tensorboard --logdir {out}")
    return results
