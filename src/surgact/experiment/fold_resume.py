"""Mid-fold resume: an interrupted fold continues from its last epoch, with the same result.

Every fit keeps the last epoch's full training state in ``<fold_dir>/checkpoints/last.ckpt``
(Lightning's ``ModelCheckpoint(save_last=True)``, written atomically): weights, optimizer, loop
and callback states (early stopping, best checkpoint), the training loader's shuffling generator
(``FoldDataModule.state_dict``) and the process's random states (:class:`RandomState`: dropout,
augmentation). A fit that finishes removes it, so a ``last.ckpt`` on disk always means "stopped
before the end". ``attempt.json`` beside it names the config and data it was trained with: the
next run of the same config continues from it; any other config starts the fold afresh.
Logs: TensorBoard keeps the epochs before and after the resume; Lightning's CSV logger starts
``metrics.csv`` afresh, so it holds the epochs after the resume.
"""

from __future__ import annotations

import json
import logging
import random
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import torch
from lightning.pytorch.callbacks import Callback

from surgact.errors import DataError
from surgact.experiment.run_folder import (
    Attempt,
    attempt_in,
    checkpoints_in,
    interrupted_fits,
    last_checkpoint_in,
)
from surgact.utils.files import read_json, write_atomic

log = logging.getLogger(__name__)


class RandomState(Callback):
    """Saves the torch, numpy and Python random states in every checkpoint and restores them on
    resume, so the epochs after a resume draw what an uninterrupted fit would have drawn."""

    def state_dict(self) -> dict[str, Any]:
        name, keys, pos, has_gauss, cached = np.random.get_state()
        return {
            "torch": torch.get_rng_state(),
            "numpy": [name, keys.tolist(), int(pos), int(has_gauss), float(cached)],
            "python": random.getstate(),
        }

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        torch.set_rng_state(state_dict["torch"])
        name, keys, pos, has_gauss, cached = state_dict["numpy"]
        np.random.set_state((name, np.asarray(keys, dtype=np.uint32), pos, has_gauss, cached))
        version, internal, gauss = state_dict["python"]
        random.setstate((version, tuple(internal), gauss))


def resume_checkpoint(checkpoint_dir: str | Path) -> Path | None:
    """The interrupted fit's ``last.ckpt`` in ``checkpoint_dir``, if there is one."""
    path = last_checkpoint_in(checkpoint_dir)
    return path if path.is_file() and not path.is_symlink() else None


def saved_epoch(path: Path) -> int | None:
    """The epoch an interrupted fit's ``last.ckpt`` holds (None: unreadable)."""
    from surgact.experiment.checkpoints import read_checkpoint

    try:
        return int(read_checkpoint(path)["epoch"])
    except (DataError, KeyError, TypeError, ValueError):  # Lightning names it when it loads it
        return None


def prepare_attempt(fold_dir: Path, key: str, data_hash: str, resume: bool) -> bool:
    """Before an unfinished fold (re)starts: keep its interrupted fits' ``last.ckpt`` when they
    were trained with this config and data (``resume``), else remove every leftover checkpoint;
    then record this attempt's config. True when the fold continues where it stopped."""
    marker = attempt_in(fold_dir)
    try:
        before = read_json(marker, "attempt", Attempt) if marker.exists() else {}
    except DataError:  # unreadable or mistyped: not this config's attempt
        before = {}
    leftovers = interrupted_fits(fold_dir)
    same = before.get("config_key") == key and before.get("data_hash") == data_hash
    if leftovers and resume and same:
        epoch = saved_epoch(leftovers[0])
        after = f"epoch {epoch + 1}" if epoch is not None else "its last saved epoch"
        log.info("fold %s: continuing the interrupted fit after %s", fold_dir.name, after)
        print(f"{fold_dir.name}: continuing the interrupted fit after {after} ({leftovers[0]})")
        return True
    if leftovers:
        why = "resume=false" if not resume else "another config or data"
        log.info("fold %s: interrupted attempt of %s discarded", fold_dir.name, why)
    shutil.rmtree(checkpoints_in(fold_dir), ignore_errors=True)  # never a result
    for path in leftovers:
        path.unlink(missing_ok=True)
    write_atomic(marker, json.dumps({"config_key": key, "data_hash": data_hash}, indent=2))
    return False
