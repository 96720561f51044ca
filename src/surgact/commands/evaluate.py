"""``surgact evaluate``: score a finished recognition run's fold models on another data root.

    surgact evaluate --run RUN [--out DIR] data=jigsaws data.root=... [data.surgical_task=...]

Nothing trains. Each fold model scores the trials of its own fold key in the new data (LOUO: the
held-out user's trials), exactly as the run's offline evaluation scored its test trials (the
fold's scaler, windows stitched back, labeled frames only; ``ci`` inferred by the fold's context
model). The overrides compose the data config (``conf/``, as for ``train.py``); the run's
features, classes and fold protocol are kept. The results folder (default
``outputs/evaluate/<task>/<data>/<surgical task>/<model>/<features>/<time>``, never inside the
run) holds ``folds/fold_<U>.json`` and ``results.json`` like a training run's (test metrics acc,
edit, F1@k, window_acc, window_edit, and decoded_* with the decoder each fold chose, as the run
printed them; no val_* or timing columns), so ``surgact report``
reads it; the report's Table I is printed.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from omegaconf import DictConfig, OmegaConf

from surgact.data.features import CONTEXT_PART, modalities_for
from surgact.data.folds import PROTOCOLS, check_protocol
from surgact.errors import ConfigError
from surgact.experiment.identity import model_label
from surgact.experiment.results import format_table, summarize
from surgact.experiment.run_folder import RunFolder
from surgact.utils.provenance import provenance, refuse_existing

if TYPE_CHECKING:  # imported where used: ``surgact evaluate --help`` loads no torch
    from surgact.runtime.trained_run import Recording, Run


def data_config(run: Run, overrides: list[str]) -> DictConfig:
    """``conf/train.yaml`` with the data overrides; refused when its classes are not the run's.
    Its ``output_dir`` is a placeholder until :func:`main` chose the results folder."""
    from surgact.config import compose_checked

    bad = [o for o in overrides if not o.lstrip("+~").startswith("data")]
    if bad:
        raise ConfigError(f"evaluate takes data overrides only (data=..., data.<key>=...): {bad}")
    cfg = compose_checked(overrides, "evaluate", fixed=["output_dir=EVALUATE_OUT"])
    classes = [int(c) for c in cfg.data.classes]
    if classes != run.classes:
        raise ConfigError(
            f"data.classes {classes} differ from the run's {run.classes}: its models label "
            "the run's classes only"
        )
    return cfg


def recording_of(trial: Any) -> Recording:
    """A trial's labeled frames (what the offline evaluation scores) as a recording."""
    from surgact.runtime.trained_run import Recording

    keep = trial.labeled_mask()
    context = trial.context[keep] if trial.context is not None else None
    video = {k: v[keep] for k, v in trial.video.items()}
    source = str(trial.sources.get("kinematics", trial.name))
    return Recording(trial.name, trial.kinematics[keep], source, context, video)


def default_out(run: Run, cfg: DictConfig) -> Path:
    """``outputs/evaluate/recognition/<data>/<surgical task>/<model>/<features>/<time>``, of the
    data evaluated on."""
    surgical = str(cfg.data.get("surgical_task") or "tasks")
    return (
        Path("outputs")
        / "evaluate"
        / "recognition"
        / str(cfg.data.name)
        / surgical
        / run.model
        / str(run.config["features"]["name"])
        / time.strftime("%Y-%m-%d_%H-%M-%S")
    )


def evaluate(run: Run, cfg: DictConfig, out: Path, folds: list[str] | None = None) -> dict:
    """Score the run's fold models on ``cfg``'s data; write the results folder ``out``."""
    from surgact.experiment.fold_data import config_source
    from surgact.experiment.tasks.common import score_sequences
    from surgact.runtime.decoders import fold_decoder
    from surgact.runtime.trained_run import check_applicable, fold_models
    from surgact.runtime.trained_run import frame_probabilities as probabilities

    started = time.time()
    protocol = check_protocol(str(run.config.get("fold_protocol", "louo")))
    modalities = {"kinematics"} | {m for m in modalities_for(run.parts) if m != "context"}
    if CONTEXT_PART in run.parts:
        modalities.add("context")
    source = config_source(cfg)  # this command's own data config (conf/)
    trials = source.load(modalities)
    data_hash = source.fingerprint(modalities)
    class_index = {g: i for i, g in enumerate(run.classes)}
    models = fold_models(run, folds)
    config = OmegaConf.to_container(cfg, resolve=True)
    assert isinstance(config, dict)
    config.update(
        {k: run.config[k] for k in ("task", "features", "model", "seed") if k in run.config}
    )
    config.update(fold_protocol=protocol, output_dir=str(out))
    header = {
        "config": config,
        "config_key": hashlib.sha256(
            json.dumps({**config, "output_dir": None}, sort_keys=True, default=str).encode()
        ).hexdigest(),
        "data_hash": data_hash,
        "fold_protocol": protocol,
        "model": run.model,
        "causality": run.causality,
        "evaluated_run": str(run.path),
        "provenance": provenance(),
    }
    per_fold: dict[str, dict[str, float]] = {}
    fold_files: dict[str, dict[str, Any]] = {}
    for model in models:
        test = [t for t in trials if PROTOCOLS[protocol](t) == model.fold]
        if not test:
            continue
        stitched, targets, probs = {}, {}, {}
        for trial in test:
            recording = recording_of(trial)
            check_applicable(run, recording)
            probs[trial.name] = probabilities(model, recording, run.surgical_task)
            stitched[trial.name] = probs[trial.name].argmax(1)
            gestures = trial.gestures[trial.labeled_mask()]
            targets[trial.name] = np.array([class_index[int(g)] for g in gestures], np.int64)
        window = int(model.meta.get("window", 30))
        metrics = score_sequences(stitched, targets, window=window)
        decoder = fold_decoder(run, model.fold)
        if decoder is not None:  # the labels the run printed as decoded_*, scored likewise
            decoded = {n: decoder.decode(p) for n, p in probs.items()}
            scores = score_sequences(decoded, targets, window=window)
            metrics.update({f"decoded_{k}": v for k, v in scores.items()})
            metrics["decoder_lag_ms"] = decoder.lag_ms
        per_fold[model.fold] = metrics
        fold_files[model.fold] = {
            **header,
            "held_out": model.fold,
            "metrics": metrics,
            "checkpoint": str(model.path),
            "fold": {"test": sorted(stitched)},
            "predictions": {
                n: {"pred": stitched[n].tolist(), "target": targets[n].tolist()} for n in stitched
            },
            "classes": run.classes,
        }
    if not per_fold:
        raise ConfigError(
            f"no trial of this data belongs to a fold of {run.path} (folds "
            f"{','.join(m.fold for m in models)}, protocol {protocol})"
        )
    for fold, result in fold_files.items():
        RunFolder(out).write_fold(fold, result, replace=True)  # --overwrite checked by main
    summary = summarize(per_fold)
    results = {
        **header,
        "task": "recognition",
        "features": run.config["features"]["name"],
        "folds": list(per_fold),
        "folds_this_run": list(per_fold),
        "per_fold": per_fold,
        "summary": summary,
        "wall_time_s": time.time() - started,
    }
    RunFolder(out).write_results(results)
    return results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="surgact evaluate", description=__doc__.split("\n")[0])
    parser.add_argument("--run", required=True, help="output folder of a finished recognition run")
    parser.add_argument("--out", help="the new results folder (default: outputs/evaluate/...)")
    parser.add_argument("--fold", help="score these folds only, e.g. B or B,C")
    parser.add_argument("--overwrite", action="store_true", help="replace results already there")
    parser.add_argument("overrides", nargs="*", help="data overrides, e.g. data.root=...")
    args = parser.parse_args(argv)
    from surgact.runtime.trained_run import finished_run

    run = finished_run(args.run)
    cfg = data_config(run, list(args.overrides))
    out = Path(args.out) if args.out else default_out(run, cfg)
    if out.resolve() == run.path.resolve() or run.path.resolve() in out.resolve().parents:
        raise ConfigError(f"--out {out}: inside the run folder {run.path}; choose another folder")
    if not args.overwrite:
        refuse_existing([RunFolder(out).results, RunFolder(out).folds])
    cfg.output_dir = str(out)
    folds = args.fold.split(",") if args.fold else None
    results = evaluate(run, cfg, out, folds)
    where = f"{cfg.data.name} {cfg.data.get('surgical_task', '')}".strip()
    print(
        f"\nevaluate {run.path} ({model_label(run.model, run.causality)}) on {where} | "
        f"{run.config['features']['name']} | {len(results['per_fold'])} fold(s)"
    )
    shown = ("acc", "edit", "f1@10", "f1@25", "f1@50", "window_acc")
    shown += ("decoded_acc", "decoded_edit", "decoded_f1@10")
    columns = [c for c in shown if c in results["summary"]]
    print(format_table(results["per_fold"], results["summary"], columns))
    from surgact.reporting.render import to_markdown
    from surgact.reporting.tables import build_report

    for table in build_report(out).tables:
        if table.name.startswith("table1") and not table.name.startswith("table1_window"):
            print("\n" + to_markdown(table))
    print(f"results: {out / 'results.json'} (surgact report {out})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
