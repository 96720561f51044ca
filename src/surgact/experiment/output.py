"""The output folder of a run: checked and locked before anything is written, claimed after.

A run first makes sure it may write (``check_writable``: by creating a file there, not by
asking ``os.access``) and takes an exclusive lock on the
folder (:func:`locked`: ``flock`` on the folder itself, so no lock file is written; the kernel
releases it when the process ends, even on SIGKILL). Only once every check has passed (config,
data, the folder's earlier results) does it :func:`claim` the folder: Hydra's record of the run
(``.hydra/config.yaml``, ``hydra.yaml``, ``overrides.yaml``) and the ``train.log`` file handler.
``conf/train.yaml`` therefore tells Hydra not to write them itself (``hydra.output_subdir: null``,
a delayed file handler kept off the root logger), so a refused run changes nothing in the folder.
A run refused after its claim (by a fold's own check, before any fold result was written) undoes
it (:func:`unclaim`): what it added to the folder is removed, an earlier run's record restored.
"""

from __future__ import annotations

import fcntl
import logging
import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf

from surgact.errors import ConfigError, report
from surgact.utils.files import probe_writable, write_atomic

HYDRA_SUBDIR = ".hydra"


def check_writable(path: Path, setting: str = "output_dir") -> None:
    """ConfigError unless ``path`` is (or can be created as) a folder this process may write:
    a file is really created and removed there (see :func:`surgact.utils.files.probe_writable`)."""
    probe_writable(path, setting)


@contextmanager
def locked(path: Path) -> Iterator[None]:
    """Hold an exclusive lock on the folder ``path`` (created if missing; removed again if this
    created it and it is still empty when the block fails). A second holder is refused."""
    check_writable(path)
    created = not path.exists()
    path.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise ConfigError(
                f"output_dir={path}: another run is writing into this folder (it is locked); "
                "wait for it to finish or choose another output_dir"
            ) from None
        try:
            yield
        except BaseException:
            if created and not any(path.iterdir()):
                path.rmdir()
            raise
    finally:
        os.close(fd)


def claim(out: Path, cfg: DictConfig) -> logging.Handler | None:
    """Write Hydra's record of this run into ``out`` (atomically) and start its ``train.log``
    (a no-op outside a Hydra app, e.g. ``experiment.run`` called directly, or when
    ``output_dir`` is not Hydra's job folder). Returns the log handler it added (for
    :func:`unclaim`)."""
    from hydra.core.hydra_config import HydraConfig

    if not HydraConfig.initialized():
        return None
    hydra_cfg = HydraConfig.get()
    if Path(hydra_cfg.runtime.output_dir).resolve() != out.resolve():
        return None
    record = out / HYDRA_SUBDIR
    files = {
        "config.yaml": cfg,
        "hydra.yaml": HydraConfig.instance().cfg,  # {hydra: ...}, as Hydra writes it
        "overrides.yaml": hydra_cfg.overrides.task,
    }
    for name, node in files.items():
        write_atomic(record / name, OmegaConf.to_yaml(node))
    handler = hydra_cfg.job_logging.get("handlers", {}).get("file")
    if handler is not None and handler.get("filename"):
        fmt = hydra_cfg.job_logging.formatters.get(handler.get("formatter", "simple"), {})
        file = logging.FileHandler(str(handler.filename), encoding="utf-8")
        file.setFormatter(logging.Formatter(fmt.get("format")))
        logging.getLogger().addHandler(file)
        return file
    return None


@dataclass
class FolderState:
    """What ``out`` and ``out/folds`` hold before :func:`claim`, and the bytes of an earlier run's
    record (``.hydra/*.yaml``), which a claim rewrites; for :func:`unclaim`."""

    entries: set[Path]
    record: dict[Path, bytes]


def _entries(out: Path) -> set[Path]:
    entries: set[Path] = set()
    for folder in (out, out / "folds"):
        if folder.is_dir():
            entries.update(folder.iterdir())
    return entries


def folder_state(out: Path) -> FolderState:
    record = out / HYDRA_SUBDIR
    files = sorted(record.glob("*.yaml")) if record.is_dir() else []
    return FolderState(_entries(out), {p: p.read_bytes() for p in files if p.is_file()})


def unclaim(out: Path, before: FolderState, handler: logging.Handler | None) -> None:
    """Undo a claim of a run refused after it (no result written): stop its ``train.log``,
    remove what it added to ``out`` and ``out/folds`` (its ``.hydra/``, ``train.log``, fold and
    logger folders) and put back an earlier run's record; the rest is left as it was."""
    if handler is not None:
        logging.getLogger().removeHandler(handler)
        handler.close()
    added = sorted(_entries(out) - before.entries, key=lambda p: len(p.parts), reverse=True)
    for path in added:
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)
    for path, data in before.record.items():
        write_atomic(path, data)


def check_inside_output(cfg: DictConfig, out: Path) -> None:
    """ConfigError unless every folder the loggers and the Trainer write to lies inside ``out``
    (``logger.<name>.save_dir``, ``artifact_location``, ``trainer.default_root_dir``)."""
    root = out.resolve()
    settings = [
        (f"logger.{name}.{key}", (logger or {}).get(key))
        for name, logger in (cfg.get("logger") or {}).items()
        for key in ("save_dir", "artifact_location")
    ]
    trainer = cfg.get("trainer") or {}
    settings.append(("trainer.default_root_dir", trainer.get("default_root_dir")))
    for setting, value in settings:
        if value is None or "://" in str(value):
            continue  # not set, or a URI (a tracking server): no local path
        path = Path(str(value).removeprefix("file:")).resolve()
        if path != root and root not in path.parents:
            raise ConfigError(f"{setting}={value}: outside output_dir {out}; it would write there")


def clear_fold_logs(log_dirs: list[str | Path], out: Path) -> None:
    """Remove a fold's earlier logger folders (under ``out`` only) before the fold restarts, so a
    killed attempt's event files do not sit beside the new ones."""
    root = out.resolve()
    for log_dir in log_dirs:
        path = Path(log_dir).resolve()
        if path.is_dir() and path != root and root in path.parents:
            shutil.rmtree(path)


def _refuse_unwritable(path: object, setting: str) -> None:
    try:
        check_writable(Path(str(path)), setting)
    except ConfigError as error:
        report(error)
        raise SystemExit(2) from None


def _hydra_select(config: DictConfig, key: str) -> Any:
    """``key`` of ``config`` resolved as Hydra will resolve it: a run dir interpolates
    ``${hydra:runtime.choices.model}``, which needs the Hydra config set, and Hydra sets it only
    after its ``on_run_start`` callbacks. A copy is set for the lookup, then the previous state is
    put back."""
    import copy

    from hydra.core.hydra_config import HydraConfig

    instance = HydraConfig.instance()
    before = instance.cfg
    try:
        instance.set_config(copy.deepcopy(config))
        return OmegaConf.select(config, key)
    finally:
        instance.cfg = before


class OutputFolderCheck(Callback):
    """Hydra callback: refuse a bad config (e.g. ``features.name=../x``, which would move the run
    dir) and an unwritable run / sweep folder, one line each, before Hydra creates the folder."""

    def on_run_start(self, config: DictConfig, **kwargs: Any) -> None:
        from surgact.config import ConfigProblems, problems

        task_cfg = OmegaConf.masked_copy(config, [k for k in config if k != "hydra"])
        found = problems(task_cfg)  # names that become parts of the run dir among them
        if found:
            report(ConfigProblems(found))
            raise SystemExit(2)
        _refuse_unwritable(_hydra_select(config, "hydra.run.dir"), "hydra.run.dir")

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        _refuse_unwritable(_hydra_select(config, "hydra.sweep.dir"), "hydra.sweep.dir")
