"""``surgact bench train``: seconds per epoch and training items per second of one fold (``--row``:
the wall time of every fold of the row), trained by the real fold runner (``loop.run``) into a
temporary folder, every epoch timed by Lightning's :class:`~lightning.pytorch.callbacks.Timer`."""

from __future__ import annotations

import tempfile
import time
from typing import Any, ClassVar

import numpy as np
from lightning.pytorch.callbacks import Timer
from omegaconf import DictConfig, open_dict

from surgact.config import compose_checked
from surgact.experiment import fold_data, loop
from surgact.utils.provenance import machine

# What a benchmark run leaves out: loggers, figures, the latency measurement, the progress bar.
QUIET = ["~logger", "figures=false", "latency_windows=0", "trainer.enable_progress_bar=false"]


class EpochTimes(Timer):
    """Lightning's Timer that keeps every training epoch's wall time, with and without its
    validation, and the size of the training set, in ``EpochTimes.seen`` (the fold runner
    builds its callbacks from the config, so the instance is not at hand)."""

    seen: ClassVar[list[dict[str, Any]]] = []

    def on_train_start(self, trainer, pl_module) -> None:
        super().on_train_start(trainer, pl_module)
        train_set = getattr(trainer.datamodule, "train_set", None)
        self.record = {"epochs": [], "train": [], "items": len(train_set or ())}
        EpochTimes.seen.append(self.record)

    def on_train_epoch_start(self, trainer, pl_module) -> None:
        self._epoch_start = self.time_elapsed("train")
        self._validated = self.time_elapsed("validate")

    def on_train_epoch_end(self, trainer, pl_module) -> None:
        epoch = self.time_elapsed("train") - self._epoch_start
        validation = self.time_elapsed("validate") - self._validated
        self.record["epochs"].append(epoch)
        self.record["train"].append(epoch - max(validation, 0.0))


def bench_train(overrides: list[str], row: bool = False) -> dict[str, Any]:
    """Train the first fold of ``fold`` (or, with ``row``, every fold) with Hydra ``overrides``
    through the fold runner, into a temporary folder removed afterwards; time it."""
    cfg = compose_checked(overrides, "bench train", fixed=[*QUIET, "output_dir=BENCH_OUT"])
    with tempfile.TemporaryDirectory(prefix="surgact-bench-") as out:
        cfg.output_dir = out
        return _timed_row(cfg, overrides) if row else _timed_fold(cfg, overrides)


def _timed_row(cfg: DictConfig, overrides: list[str]) -> dict[str, Any]:
    started = time.perf_counter()
    result = loop.run(cfg)
    return {
        "kind": "train_row",
        "machine": machine(),
        "overrides": overrides,
        "wall_time_s": time.perf_counter() - started,
        "folds": result["folds"],
        "data_hash": result["data_hash"],
        "summary": result["summary"],
    }


def _timed_fold(cfg: DictConfig, overrides: list[str]) -> dict[str, Any]:
    from surgact.data.folds import resolve_fold_users

    _, _, trials, _ = fold_data.load_data(cfg)
    user = resolve_fold_users(trials, cfg.fold)[0]
    cfg.fold, cfg.fold_workers = user, 1  # one fold, in this process (where the timer is read)
    with open_dict(cfg.callbacks):
        cfg.callbacks.epoch_times = {"_target_": f"{EpochTimes.__module__}.EpochTimes"}
    EpochTimes.seen.clear()
    started = time.perf_counter()
    result = loop.run(cfg)
    record = EpochTimes.seen[-1]
    epochs, train = np.asarray(record["epochs"]), np.asarray(record["train"])
    return {
        "kind": "train",
        "machine": machine(),
        "overrides": overrides,
        "fold": user,
        "data_hash": result["data_hash"],
        "train_windows": record["items"],
        "epochs": len(epochs),
        "wall_time_s": time.perf_counter() - started,
        "s_per_epoch": float(np.median(epochs)),
        "s_per_epoch_train_only": float(np.median(train)),
        "windows_per_s": float(record["items"] / np.median(train)),
        "per_epoch_s": epochs.tolist(),
    }
