"""Where a run's files are: a fold's checkpoint, the run's header (config, data hash), and the
recognition checkpoint a prediction run of the same fold pairs with."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from surgact.data.features import GESTURE_PART
from surgact.errors import ConfigError


def fold_checkpoint(run_dir: str | Path, fold: str) -> Path:
    return Path(run_dir) / "folds" / f"fold_{fold}" / "checkpoints" / "best.ckpt"


def run_header(run_dir: str | Path, fold: str) -> dict[str, Any]:
    """Resolved config and data hash of a run (the fold JSON's header, else ``results.json``)."""
    for path in (Path(run_dir) / "folds" / f"fold_{fold}.json", Path(run_dir) / "results.json"):
        if path.is_file():
            header = json.loads(path.read_text())
            if header.get("config"):
                return header
    raise ConfigError(f"{run_dir}: no results.json or folds/fold_{fold}.json with a config")


def recognition_checkpoint_of(run_dir: Path, fold: str, meta: Mapping[str, Any]) -> Path:
    """Where a prediction run's recognition checkpoint of ``fold`` lives."""
    candidates = []
    if meta.get("recognition_checkpoint"):
        candidates.append(Path(meta["recognition_checkpoint"]))
    try:
        task = run_header(run_dir, fold)["config"].get("task", {})
        if (task.get("recognition") or {}).get("dir"):
            candidates.append(Path(task["recognition"]["dir"]) / f"fold_{fold}" / "checkpoints"
                              / "best.ckpt")  # fmt: skip
    except ConfigError:
        pass
    name = "_".join(p for p in meta["features"] if p != GESTURE_PART)
    candidates.append(fold_checkpoint(run_dir / "recognition" / name, fold))
    for path in candidates:
        if path.is_file():
            return path
    raise ConfigError(
        f"prediction run {run_dir}: no recognition checkpoint for fold {fold} (looked at "
        f"{[str(c) for c in candidates]}); pass recognition_run= the recognition run's folder"
    )
