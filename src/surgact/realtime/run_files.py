"""Where a run's files are: a fold's checkpoint, the run's header (config, data hash), and the
recognition checkpoint a prediction run of the same fold pairs with."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from surgact.config import NAME
from surgact.data.features import GESTURE_PART
from surgact.errors import ConfigError


def check_fold_name(fold: str) -> str:
    """``fold`` when it is a plain fold key (a user letter, trial number, task): it becomes part
    of file names (``folds/fold_<fold>.json``), so ``/`` or ``..`` are refused."""
    if not NAME.match(str(fold)):
        raise ConfigError(f"--fold {fold!r}: not a fold key (a user letter, trial number, task)")
    return str(fold)


def fold_checkpoint(run_dir: str | Path, fold: str) -> Path:
    return Path(run_dir) / "folds" / f"fold_{check_fold_name(fold)}" / "checkpoints" / "best.ckpt"


def run_header(run_dir: str | Path, fold: str) -> dict[str, Any]:
    """Resolved config and data hash of a run (the fold JSON's header, else ``results.json``),
    with ``_path``: the file it came from. A fold JSON must be the fold it is filed as."""
    folds = Path(run_dir) / "folds"
    for path in (folds / f"fold_{check_fold_name(fold)}.json", Path(run_dir) / "results.json"):
        if path.is_file():
            try:
                header = json.loads(path.read_text())
            except (OSError, ValueError) as error:
                raise ConfigError(f"{path}: unreadable run file ({error})") from None
            if not isinstance(header, dict):
                raise ConfigError(f"{path}: not a run file (expected a JSON object)")
            if path.parent == folds and str(header.get("test_user")) != str(fold):
                raise ConfigError(
                    f"{path}: filed as fold {fold} but holds fold {header.get('test_user')!r}"
                )
            if isinstance(header.get("config"), dict):
                return {**header, "_path": str(path)}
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
