"""One experiment = one feature group x one task, over the chosen folds (``fold_protocol``)."""

from __future__ import annotations

import logging
import os
import shutil
import time
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf

from surgact.data.folds import check_protocol, fold_keys, make_fold, resolve_fold_users
from surgact.errors import DataError, SurgactError
from surgact.experiment.config_key import config_key, differing_settings
from surgact.experiment.fold_data import fold_trials, load_data
from surgact.experiment.fold_pool import FoldJob, run_parallel
from surgact.experiment.fold_resume import prepare_attempt
from surgact.experiment.identity import identity, model_label
from surgact.experiment.output import (
    check_output_dir,
    claim,
    claim_interrupts_as_before,
    folder_state,
    locked,
    resume_folder,
    run_entries,
    unclaim,
)
from surgact.experiment.preflight import preflight
from surgact.experiment.results import format_table, metrics_from_json, summarize
from surgact.experiment.run_folder import RunFolder
from surgact.experiment.tasks import fold_runner
from surgact.utils.provenance import provenance

log = logging.getLogger(__name__)

METRIC_ORDER = ("acc", "f1", "edit", "f1@10", "f1@25", "f1@50", "ms_per_window")


class ResumeError(SurgactError):
    """An output folder holds results of another configuration or data."""


def _refuse_other(
    path: Path, record: dict[str, Any], key: str, data_hash: str, config: dict[str, Any] | None
) -> None:
    if record.get("data_hash") != data_hash:
        raise ResumeError(
            f"{path}: this output folder holds results of other data (data_hash "
            f"{str(record.get('data_hash'))[:12]}, this run's {data_hash[:12]}); choose a new "
            "output_dir"
        )
    if record.get("config_key") != key:
        differ = differing_settings(record.get("config") or {}, config) if config else []
        named = "; ".join(differ) if differ else "config_key differs"
        raise ResumeError(
            f"{path}: this output folder holds results of another config ({named}); choose a "
            "new output_dir or run with those settings"
        )


def finished_fold(
    path: Path,
    key: str,
    data_hash: str,
    user: str | None = None,
    config: dict[str, Any] | None = None,
) -> dict[str, Any] | None:
    """The result of a finished fold at ``path`` (``<run>/folds/fold_<user>.json``) if it matches
    this config and data and is the fold ``user`` it is filed as (default: taken from the file
    name).

    A missing file means "not done" (an interrupted fold never writes one: results are
    written once, atomically, at the end of the fold). A file of another config, data or fold,
    or one that is no fold record (a FIFO, bad bytes, a mistyped field), is refused rather than
    overwritten or reused, naming the settings that differ from ``config`` (this run's
    resolved config). Metrics come back as written (NaN included).
    """
    if not os.path.lexists(path):
        return None
    folder = RunFolder(path.parent.parent)
    try:
        result = folder.read_fold_file(path)
    except DataError as error:
        raise ResumeError(str(error)) from None
    _refuse_other(path, result, key, data_hash, config)
    result["metrics"] = metrics_from_json(result["metrics"])
    return result


def wrapped_table(
    per_fold: dict[str, dict[str, float]], summary: dict[str, Any], columns: list[str]
) -> str:
    """Every metric column, in blocks as wide as the terminal (120 characters when it is not
    one), each block with the fold column; nothing is left out."""
    width = shutil.get_terminal_size((120, 24)).columns
    cell = max(11, *(len(c) + 2 for c in columns)) if columns else 11
    per_block = max(1, (width - 6) // cell)
    blocks = [columns[i : i + per_block] for i in range(0, len(columns), per_block)] or [[]]
    return "\n\n".join(format_table(per_fold, summary, block) for block in blocks)


def check_folder_record(
    out: Path,
    key: str,
    data_hash: str,
    resume: bool = True,
    config: dict[str, Any] | None = None,
) -> None:
    """Refuse, before anything runs, a folder whose recorded results (``results.json`` and every
    ``folds/fold_*.json``, of any fold protocol) are of another config key or data, or that
    holds any result when ``resume`` is false (nothing is ever replaced)."""
    folder = RunFolder(out)
    folds = folder.recorded_folds()
    results = folder.results
    recorded = folds + ([results] if os.path.lexists(results) else [])
    if recorded and not resume:
        raise ResumeError(f"{recorded[0]}: exists and resume=false; choose a new output_dir")
    for path in folds:  # the most specific file first
        finished_fold(path, key, data_hash, config=config)
    if os.path.lexists(results):
        try:
            record = folder.read_results()
        except DataError as error:
            raise ResumeError(f"{error}; move it away") from None
        _refuse_other(results, record, key, data_hash, config)


def run(cfg: DictConfig) -> dict[str, Any]:
    """Run every requested fold, write per-fold and aggregate results, print the table."""
    started = time.time()
    preflight(cfg)  # every problem of the config at once, before any data is read
    if cfg.get("threads"):
        torch.set_num_threads(int(cfg.threads))
    out = Path(cfg.output_dir)
    continued = resume_folder(cfg, out, config_key(cfg))  # the same command continues a run
    if continued is not None:
        print(f"continuing the interrupted run in {continued} (resume=false starts afresh)")
        cfg.output_dir = str(continued)
        out = continued
    check_output_dir(out, run_entries(cfg))  # not /, the repository, a folder of another kind
    RunFolder(out).check()  # no link in it leads outside
    workers = cfg.get("fold_workers") or 1
    with locked(out):
        RunFolder(out).clean()  # a killed write's temporaries
        return _run_locked(cfg, out, workers, started, continued is not None)


def _run_locked(
    cfg: DictConfig, out: Path, workers: int, started: float, continued: bool = False
) -> dict[str, Any]:
    protocol = check_protocol(str(cfg.get("fold_protocol", "louo")))
    source, modalities, trials, data_hash = load_data(cfg)
    run_fold = fold_runner(cfg.task.name, cfg.model.get("name"))
    per_fold_data = getattr(source, "needs_fold", lambda _: False)(modalities)
    users = resolve_fold_users(trials, cfg.fold, protocol)
    val = (cfg.task.get("datamodule") or {}).get("val", "trial")
    for user in users:  # refuse a fold without training or validation trials before any trains
        make_fold(trials, user, val, protocol)

    key = config_key(cfg)
    config = OmegaConf.to_container(cfg, resolve=True)
    assert isinstance(config, dict)
    # the whole folder, any protocol and fold, before anything is written
    check_folder_record(out, key, data_hash, bool(cfg.resume), config)
    header = {
        "config": config,
        **identity(config),  # model (the model= option) and causality
        "config_key": key,
        "data_hash": data_hash,
        "fold_protocol": protocol,
        "provenance": provenance(),
    }
    excluded = dict(getattr(source, "excluded", {}) or {})
    if excluded:  # trials left out by data.exclude, with the reason given
        header["excluded"] = excluded
    # Every check before anything is written: a refused folder stays as it was.
    folder = RunFolder(out)
    per_fold: dict[str, dict[str, float]] = {}
    todo: list[FoldJob] = []
    for user in users:
        fold_dir, fold_file = folder.fold_dir(user), folder.fold_record(user)
        done = finished_fold(fold_file, key, data_hash, user, config) if cfg.resume else None
        if done is not None:
            per_fold[user] = done["metrics"]
            continue
        if os.path.lexists(fold_file):
            raise ResumeError(f"{fold_file}: exists and resume=false; choose a new output_dir")
        todo.append((user, fold_dir, None if per_fold_data else trials))
    # Finished folds of this config not asked for now are kept in the summary (results.json
    # covers every finished fold in the folder); results of another config are refused.
    others: dict[str, dict[str, float]] = {}
    for user in sorted(set(fold_keys(trials, protocol)) - set(users)):
        done = finished_fold(folder.fold_record(user), key, data_hash, user, config)
        if done is not None:
            others[user] = done["metrics"]
    if not todo:  # every fold asked for is finished: the records stay as they are
        recorded = _recorded_results(folder, {**per_fold, **others})
        if recorded is not None:
            print(f"\nnothing to do: every fold is finished in {out}")
            _print_results(cfg, out, recorded)
            return recorded

    claim_interrupts_as_before()  # from the claim on, an interrupt keeps what was written
    before = folder_state(out)
    handler = claim(out, cfg, resumed=continued)
    written: list[str] = []
    try:
        log.info(
            "%d trials of users %s; folds: %s", len(trials), sorted({t.user for t in trials}), users
        )
        for user in per_fold:
            log.info("fold %s: finished result found in %s, reused", user, folder.folds)
        for _, fold_dir, _ in todo:  # an interrupted attempt: continued, or its leftovers removed
            prepare_attempt(fold_dir, key, data_hash, bool(cfg.resume))

        def finished(user: str, result: dict[str, Any]) -> None:
            folder.write_fold(user, {**header, **result})  # written once
            written.append(user)
            per_fold[user] = result["metrics"]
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

        results = {
            **header,
            "task": cfg.task.name,
            "features": cfg.features.name,
            "folds": list(per_fold),
            "folds_this_run": users,
            "per_fold": per_fold,
            "summary": summarize(per_fold),
            "wall_time_s": time.time() - started,
        }
        folder.write_results(results)
        _print_results(cfg, out, results)
        return results
    except Exception:  # surgact's refusal or a library's crash (an interrupt is resumed instead)
        if not written:  # nothing finished: the folder is left as it was
            unclaim(out, before, handler)
        raise


def _recorded_results(folder: RunFolder, finished: dict[str, Any]) -> dict[str, Any] | None:
    """The folder's ``results.json`` when it already covers exactly the ``finished`` folds with
    these metrics (then nothing is rewritten: its commit and times are the training's)."""
    if not os.path.lexists(folder.results):
        return None
    recorded = folder.read_results()
    per_fold = {u: metrics_from_json(m) for u, m in recorded["per_fold"].items()}
    same = sorted(recorded.get("folds") or []) == sorted(finished) and all(
        _same_metrics(per_fold.get(u, {}), m) for u, m in finished.items()
    )
    return {**recorded, "per_fold": per_fold} if same else None


def _same_metrics(a: dict[str, float], b: dict[str, float]) -> bool:
    return a.keys() == b.keys() and all(
        (a[k] != a[k] and b[k] != b[k]) or a[k] == b[k] for k in a
    )  # NaN equals NaN here


def _print_results(cfg: DictConfig, out: Path, results: dict[str, Any]) -> None:
    per_fold = results["per_fold"]
    summary = summarize(per_fold)
    columns = [c for c in METRIC_ORDER if c in summary] + [
        c for c in summary if c not in METRIC_ORDER
    ]
    table = wrapped_table(per_fold, summary, columns)
    protocol = results.get("fold_protocol", "louo")
    where = f"{cfg.data.name} {cfg.data.get('surgical_task', '')}".strip()
    folds = f"{protocol}, {len(per_fold)} fold(s)"
    model = model_label(results["model"], results["causality"])
    print(f"\n{cfg.task.name} | {where} | {model} | {cfg.features.name} | {folds}")
    print(table)
    tensorboard = "tensorboard" in (cfg.get("logger") or {})
    hint = f"  tensorboard: tensorboard --logdir {out}" if tensorboard else ""
    print(f"results: {RunFolder(out).results}{hint}")
