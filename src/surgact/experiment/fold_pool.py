"""Folds trained side by side, one process each (``fold_workers``).

A fold's result does not depend on the process that trains it: every fold seeds itself when it
starts (``seed_everything``) and runs with the configured torch thread count, so
``fold_workers`` changes the wall time only (a test compares it with the sequential run). Each
fold gets a fresh ``spawn``-ed interpreter (nothing carries over between folds); its log records
are forwarded to the parent's handlers (the run's ``train.log``). The parent writes each fold's
result as it arrives, so an interruption loses only the folds still training; SIGTERM stops the
workers and ends like a sequential run (exit 143, finished folds kept).
"""

from __future__ import annotations

import logging
import logging.handlers
import multiprocessing as mp
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from surgact.utils.console import quiet_console

log = logging.getLogger(__name__)

# (test user, fold folder, trials or None: the worker loads fold-dependent data itself)
FoldJob = tuple[str, Path, list | None]


def _watch_parent(parent: int) -> None:
    """End this worker when the parent dies (a SIGKILL-ed run must not leave folds training)."""
    while os.getppid() == parent:
        time.sleep(1.0)
    os._exit(1)


def _init_worker(queue: Any, threads: int | None, parent: int) -> None:
    root = logging.getLogger()
    root.handlers[:] = [logging.handlers.QueueHandler(queue)]
    root.setLevel(logging.INFO)
    quiet_console()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides; it terminates workers
    if threads:
        import torch

        torch.set_num_threads(int(threads))
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True).start()


def _train_fold(args: tuple[DictConfig, FoldJob, str]) -> tuple[str, dict[str, Any]]:
    from surgact.experiment.fold_data import config_source, fold_trials, needed_modalities
    from surgact.experiment.tasks import fold_runner

    cfg, (user, fold_dir, trials), data_hash = args
    log.info("fold %s: testing on user %s (worker process %d)", user, user, os.getpid())
    if trials is None:
        trials = fold_trials(config_source(cfg), needed_modalities(cfg), [], user)
    run_fold = fold_runner(cfg.task.name, cfg.model.get("name"))
    return user, run_fold(cfg, trials, user, fold_dir, data_hash)


def worker_config(cfg: DictConfig) -> DictConfig:
    """``cfg`` resolved (a worker has no Hydra runtime to resolve ``${hydra:...}``), without
    progress bars (several would overwrite each other on one terminal)."""
    resolved = OmegaConf.create(OmegaConf.to_container(cfg, resolve=True))
    resolved.trainer.enable_progress_bar = False
    return resolved


def run_parallel(
    cfg: DictConfig,
    jobs: list[FoldJob],
    data_hash: str,
    workers: int,
    on_result: Callable[[str, dict[str, Any]], None],
) -> None:
    """Train ``jobs`` in ``workers`` processes; ``on_result(user, result)`` as each finishes."""
    from lightning.pytorch.utilities.exceptions import SIGTERMException

    from surgact.experiment.output import hold_interrupts, interrupts_held

    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    listener = logging.handlers.QueueListener(
        queue, *logging.getLogger().handlers, respect_handler_level=True
    )
    worker_cfg = worker_config(cfg)

    def stop(signum: int, frame: Any) -> None:
        hold_interrupts()  # a second SIGTERM does not cut the workers' stop short
        raise SIGTERMException()

    previous = signal.signal(signal.SIGTERM, stop)
    listener.start()
    pool = ctx.Pool(
        processes=min(workers, len(jobs)),
        initializer=_init_worker,
        initargs=(queue, cfg.get("threads"), os.getpid()),
        maxtasksperchild=1,
    )
    try:
        tasks: Iterator = ((worker_cfg, job, data_hash) for job in jobs)
        for user, result in pool.imap_unordered(_train_fold, tasks):
            on_result(user, result)
        pool.close()
    except BaseException:
        pool.terminate()
        raise
    finally:
        pool.join()
        if not interrupts_held():
            signal.signal(signal.SIGTERM, previous)
        listener.stop()
