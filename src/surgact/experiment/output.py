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
A SIGTERM or Ctrl-C before the claim (while the data loads) is :class:`Interrupted`: nothing is
written yet, so the entry point removes the folder Hydra made for the run (still empty; in a
multirun, the job's folder, the sweep's ``multirun.yaml`` kept) and exits; from the claim on, an
interrupt keeps what the run wrote, for the same command to resume. Once a signal is being
handled, further ones are ignored (:func:`hold_interrupts`): a second SIGTERM or Ctrl-C cannot
cut the clean-up short.
"""

from __future__ import annotations

import fcntl
import logging
import os
import shutil
import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf

from surgact.errors import ConfigError, DataError, report
from surgact.experiment.run_folder import OWN_ENTRIES, RunFolder, attempt_in
from surgact.utils.files import probe_writable, write_atomic


def check_writable(path: Path, setting: str = "output_dir") -> None:
    """ConfigError unless ``path`` is (or can be created as) a folder this process may write:
    a file is really created and removed there (see :func:`surgact.utils.files.probe_writable`)."""
    probe_writable(path, setting)


@contextmanager
def locked(path: Path) -> Iterator[None]:
    """Hold an exclusive lock on the folder ``path`` (created if missing; removed again if this
    created it and it is still empty when the block fails). A second holder is refused."""
    check_writable(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:  # one atomic mkdir says whether this run created the folder (not a check, then a make)
        path.mkdir()
        created = True
    except FileExistsError:
        created = False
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


def is_locked(path: Path) -> bool:
    """Whether another process holds the lock of the folder ``path`` (:func:`locked`)."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    finally:
        os.close(fd)  # closing releases a lock taken here
    return False


def _interrupted(folder: RunFolder, key: str) -> bool:
    """Whether ``folder`` holds an unfinished run of the config ``key``: a fold attempt of that
    key without its fold record, or fold records of it without ``results.json``."""
    folds = folder.folds
    if not folds.is_dir() or folds.is_symlink():
        return False
    records = {folder.fold_of(p) for p in folder.recorded_folds()}
    for entry in folds.iterdir():
        if entry.is_dir() and not entry.is_symlink() and entry.name.startswith("fold_"):
            attempt = folder.read_attempt(entry.name.removeprefix("fold_"))
            if attempt and attempt["config_key"] == key and entry.name[5:] not in records:
                return True
    if records and not os.path.lexists(folder.results):
        try:
            return any(folder.read_fold(u).get("config_key") == key for u in sorted(records))
        except (ConfigError, DataError):
            return False
    return False


def interrupted_run(root: Path, key: str, new: Path) -> Path | None:
    """The newest run folder directly under ``root`` (other than ``new``) that holds an
    interrupted run of the config ``key`` and that no other run is writing (None: none)."""
    if not root.is_dir():
        return None
    found = None
    for entry in sorted(root.iterdir()):
        if entry == new or entry.is_symlink() or not entry.is_dir() or is_locked(entry):
            continue
        try:
            if _interrupted(RunFolder(entry), key):
                found = entry
        except (ConfigError, DataError, OSError):  # a damaged folder is no run to continue
            continue
    return found


def resume_folder(cfg: DictConfig, out: Path, key: str) -> Path | None:
    """Where the same command continues an interrupted run: for a single run whose folder is
    Hydra's new timestamped run dir (``hydra.run.dir`` with a ``${now:...}`` part, created by
    this process, ``output_dir`` not set) and ``resume=true``, the newest interrupted run of the
    same config key beside it (:func:`interrupted_run`); None otherwise."""
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    if not cfg.get("resume") or not HydraConfig.initialized() or not _CREATED_BELOW:
        return None
    hydra_cfg = HydraConfig.get()
    raw = OmegaConf.to_container(hydra_cfg.run, resolve=False)
    pattern = str(raw.get("dir", "")) if isinstance(raw, dict) else ""
    if hydra_cfg.mode != RunMode.RUN or "${now:" not in pattern:
        return None
    if Path(hydra_cfg.runtime.output_dir).absolute() != out.absolute():
        return None
    if out.is_dir() and any(out.iterdir()):  # not new after all
        return None
    return interrupted_run(out.absolute().parent, key, out.absolute())


def claim(out: Path, cfg: DictConfig, resumed: bool = False) -> logging.Handler | None:
    """Write Hydra's record of this run into ``out`` (atomically) and start its ``train.log``
    (a no-op outside a Hydra app, e.g. ``experiment.run`` called directly, or when
    ``output_dir`` is neither Hydra's job folder nor the interrupted run it continues:
    ``resumed``). Returns the log handler it added (for :func:`unclaim`)."""
    from hydra.core.hydra_config import HydraConfig

    if not HydraConfig.initialized():
        return None
    hydra_cfg = HydraConfig.get()
    if Path(hydra_cfg.runtime.output_dir).resolve() != out.resolve() and not resumed:
        return None
    record = RunFolder(out).hydra
    files = {
        "config.yaml": cfg,
        "hydra.yaml": HydraConfig.instance().cfg,  # {hydra: ...}, as Hydra writes it
        "overrides.yaml": hydra_cfg.overrides.task,
    }
    for name, node in files.items():
        write_atomic(record / name, OmegaConf.to_yaml(node), root=out)
    handler = hydra_cfg.job_logging.get("handlers", {}).get("file")
    if handler is not None and handler.get("filename"):
        fmt = hydra_cfg.job_logging.formatters.get(handler.get("formatter", "simple"), {})
        file = logging.FileHandler(str(RunFolder(out).log), encoding="utf-8")
        file.setFormatter(logging.Formatter(fmt.get("format")))
        logging.getLogger().addHandler(file)
        return file
    return None


@dataclass
class FolderState:
    """What ``out``, ``out/folds`` and each ``out/folds/fold_<U>/`` hold before :func:`claim`,
    and the bytes of the files a claim or a fold's start rewrites (``.hydra/*.yaml``, each
    ``attempt.json``); for :func:`unclaim`."""

    entries: set[Path]
    record: dict[Path, bytes]


def _folders(out: Path) -> list[Path]:
    folds = RunFolder(out).folds
    inner = (
        sorted(p for p in folds.iterdir() if p.is_dir() and not p.is_symlink())
        if (folds.is_dir() and not folds.is_symlink())
        else []
    )
    return [out, folds, *inner]


def _entries(out: Path) -> set[Path]:
    entries: set[Path] = set()
    for folder in _folders(out):
        if folder.is_dir() and not folder.is_symlink():
            entries.update(folder.iterdir())
    return entries


def folder_state(out: Path) -> FolderState:
    record = RunFolder(out).hydra
    files = sorted(record.glob("*.yaml")) if record.is_dir() else []
    files += [attempt_in(f) for f in _folders(out)[2:]]
    return FolderState(
        _entries(out),
        {p: p.read_bytes() for p in files if p.is_file() and not p.is_symlink()},
    )


def unclaim(out: Path, before: FolderState, handler: logging.Handler | None) -> None:
    """Undo a claim of a run refused (or crashed) after it, with no result written: stop its
    ``train.log``, remove what it added to ``out``, ``out/folds`` and the fold folders (its
    ``.hydra/``, ``train.log``, fold, checkpoint and logger folders) and put back the files it
    rewrote (an earlier run's record, an interrupted fold's ``attempt.json``)."""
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
        write_atomic(path, data, root=out)


def _repository() -> Path | None:
    """The source checkout surgact runs from (a folder with ``pyproject.toml``), if any."""
    root = Path(__file__).resolve().parents[3]
    return root if (root / "pyproject.toml").is_file() else None


def run_entries(cfg: DictConfig) -> set[str]:
    """Names a run of ``cfg`` writes at the top of its folder: the run folder's own entries, its
    loggers' folders and stores, the nested runs of models trained first."""
    names = {*OWN_ENTRIES, "recognition", "context", "mlflow.db", "mlartifacts", "wandb"}
    for logger in (cfg.get("logger") or {}).values():
        if logger and logger.get("name") is not None:
            names.add(str(logger.get("name")).split("/")[0])
    return names


def check_output_dir(out: Path, known: set[str] | None = None) -> None:
    """ConfigError unless ``output_dir`` may become a run folder: not a filesystem root, not a
    folder that holds the repository (or the working directory), not a link to what is no
    folder, and, when it exists and is not empty, a run folder already (it holds one of
    ``known``: :func:`run_entries`; default the run folder's own ``results.json``, ``folds/``,
    ``.hydra/``, ``train.log``): a run never writes into, nor later removes from, a folder of
    something else."""
    real = out.resolve()
    if real == Path(real.anchor) or os.path.ismount(real):
        raise ConfigError(f"output_dir={out}: a filesystem root; choose a folder of its own")
    for name, folder in (("the repository", _repository()), ("the working directory", Path.cwd())):
        if folder is not None and (real == folder.resolve() or real in folder.resolve().parents):
            raise ConfigError(
                f"output_dir={out}: holds {name} ({folder}); choose a folder of its own"
            )
    if os.path.lexists(out) and not out.is_dir():
        raise ConfigError(f"output_dir={out}: not a folder")
    if out.is_dir():
        entries = {p.name for p in out.iterdir()}
        if entries and not entries & (known or set(OWN_ENTRIES)):
            shown = ", ".join(sorted(entries)[:3]) + (", ..." if len(entries) > 3 else "")
            raise ConfigError(
                f"output_dir={out}: not a run folder (it holds {shown}); choose an empty or new "
                "folder"
            )


# URI schemes of a tracking server (nothing written locally); any other location is a path.
REMOTE = ("http://", "https://")


def _local(value: Any) -> Path | None:
    """The local path a logger or profiler location names (None: a tracking server)."""
    text = str(value)
    if text.startswith(REMOTE):
        return None
    for prefix in ("sqlite:///", "file://", "file:"):
        if text.startswith(prefix):
            return Path(text.removeprefix(prefix))
    if "://" in text or text.startswith(("sqlite:", "postgresql:", "mysql:", "mssql:")):
        raise ConfigError("an unknown location scheme (a path, file:, sqlite:/// or http(s)://)")
    return Path(text)


def _inside(root: Path, setting: str, value: Any, out: Path, leads_to: Any = None) -> None:
    """ConfigError unless ``leads_to`` (default ``value``, the setting's own) is inside."""
    target = value if leads_to is None else leads_to
    try:
        path = _local(target)
    except ConfigError as error:
        raise ConfigError(f"{setting}={value}: {error}") from None
    if path is None:
        return
    real = path.resolve()
    if real != root and root not in real.parents:
        where = f" (leads to {real})" if leads_to is not None else ""
        raise ConfigError(
            f"{setting}={value}{where}: outside output_dir {out}; it would write there"
        )


def check_inside_output(cfg: DictConfig, out: Path) -> None:
    """ConfigError unless every place the loggers, the profiler and the Trainer write to lies
    inside ``out``: each logger's ``save_dir`` / ``dir`` / ``artifact_location`` /
    ``tracking_uri`` (``file:``, ``sqlite:///`` and plain paths; an ``http(s)://`` tracking
    server writes nothing here) and the folder it makes of them with ``name``, ``version`` and
    ``sub_dir``; ``trainer.default_root_dir``; ``trainer.profiler.dirpath`` and ``filename``.
    Checked before anything is claimed."""
    root = out.resolve()
    for name, logger in (cfg.get("logger") or {}).items():
        logger = logger or {}
        for key in ("save_dir", "dir", "artifact_location", "tracking_uri", "log_dir", "root_dir"):
            if logger.get(key) is not None:
                _inside(root, f"logger.{name}.{key}", logger.get(key), out)
        base = logger.get("save_dir") or logger.get("root_dir")
        if base is None:
            continue
        folder = Path(str(base))
        for key in ("name", "version", "sub_dir", "prefix"):
            part = logger.get(key)
            if part is None or key == "prefix" and "/" not in str(part):
                continue
            folder = folder / str(part)
            _inside(root, f"logger.{name}.{key}", part, out, leads_to=folder)
    trainer = cfg.get("trainer") or {}
    if trainer.get("default_root_dir") is not None:
        _inside(root, "trainer.default_root_dir", trainer.get("default_root_dir"), out)
    profiler = trainer.get("profiler")
    if isinstance(profiler, DictConfig):
        dirpath = profiler.get("dirpath")
        if dirpath is not None:
            _inside(root, "trainer.profiler.dirpath", dirpath, out)
        filename = profiler.get("filename")
        if filename is not None and (
            Path(str(filename)).name != str(filename) or str(filename).startswith(".")
        ):
            raise ConfigError(
                f"trainer.profiler.filename={filename}: a plain file name (it is written into "
                "the fold's folder)"
            )
        if dirpath is not None:
            inner = Path(str(dirpath)) / str(filename or "profile")
            _inside(root, "trainer.profiler.filename", filename, out, leads_to=inner)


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

    from hydra.conf import HydraConf
    from hydra.core.hydra_config import HydraConfig

    kind = OmegaConf.get_type(config, "hydra")
    if kind is None or not issubclass(kind, HydraConf):  # not Hydra's own config: nothing to set
        return OmegaConf.select(config, key)
    instance = HydraConfig.instance()
    before = instance.cfg
    try:
        instance.set_config(copy.deepcopy(config))
        return OmegaConf.select(config, key)
    finally:
        instance.cfg = before


# Where the run folder Hydra is about to create for this process (or this multirun job) begins:
# the nearest folder above it that existed before (empty: the run folder existed already).
_CREATED_BELOW: list[Path] = []


class NewFolderRecord(Callback):
    """Hydra callback: note whether the run folder exists before Hydra creates it (with its
    parents), so that a run that wrote nothing into it (refused, interrupted before its claim, or
    ``output_dir`` set elsewhere) removes them again (:func:`forget_new_folder`): such a run
    leaves no empty folder. A multirun's job folder is made by Hydra before any callback of the
    job runs: the folders below the sweep folder at the sweep's start are noted instead (on this
    object, which a launcher hands to the processes that run its jobs), and a job removes only
    what its start added there, never the sweep folder (its ``multirun.yaml`` stays)."""

    def __init__(self) -> None:
        self.sweep: str | None = None  # the sweep folder (absolute) of a multirun
        self.existing: frozenset[str] = frozenset()  # the folders below it at its start

    def on_run_start(self, config: DictConfig, **kwargs: Any) -> None:
        from hydra.core.hydra_config import HydraConfig

        interrupt_before_claim()  # before the folder exists: an interrupt from now removes it

        _CREATED_BELOW.clear()
        if not HydraConfig.initialized():  # the run dir's ${hydra:...} parts resolve from it
            HydraConfig.instance().set_config(config)
        folder = OmegaConf.select(config, "hydra.run.dir")
        if folder is None or os.path.lexists(str(folder)):
            return
        existing = Path(str(folder)).absolute()
        while not os.path.lexists(existing) and existing != existing.parent:
            existing = existing.parent
        _CREATED_BELOW.append(existing)

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        folder = _hydra_select(config, "hydra.sweep.dir")
        if folder is None:
            return
        self.sweep = str(Path(str(folder)).absolute())
        self.existing = frozenset(_folders_below(Path(self.sweep)))

    def on_job_start(self, config: DictConfig, **kwargs: Any) -> None:
        if self.sweep is None:  # a single run: on_run_start noted its folder
            return
        interrupt_before_claim()  # the job's folder exists: an interrupt from now removes it
        _CREATED_BELOW.clear()
        sweep = Path(self.sweep)
        folder = Path(str(config.hydra.runtime.output_dir)).absolute()
        if sweep not in folder.parents or str(folder) in self.existing:
            return  # outside the sweep folder, or there before the sweep: never removed
        base = folder.parent
        while base != sweep and str(base) not in self.existing:
            base = base.parent
        _CREATED_BELOW.append(base)


def _folders_below(root: Path) -> Iterator[str]:
    """The folders below ``root`` (absolute), not looking inside a claimed run folder (one with
    Hydra's record ``.hydra/``), which holds no job folder."""
    for folder, names, _ in os.walk(root):
        if folder != str(root):
            yield folder
        if ".hydra" in names:
            names[:] = []


class Interrupted(SystemExit):
    """SIGTERM or SIGINT (Ctrl-C) before the run claimed its folder: nothing was written. Exits
    with 128 + the signal's number where nothing catches it (as the signal would have)."""

    def __init__(self, signum: int) -> None:
        self.signal = signal.Signals(signum).name
        super().__init__(128 + signum)


def _interrupt(signum: int, frame: Any) -> None:
    raise Interrupted(signum)


# The handlers of SIGTERM and SIGINT before :func:`interrupt_before_claim` (empty: not set).
_BEFORE_CLAIM: dict[int, Any] = {}


def interrupt_before_claim() -> None:
    """From now until :func:`claim_interrupts_as_before`, SIGTERM and SIGINT raise
    :class:`Interrupted` (SIGTERM's default would end the process at once, leaving the empty
    folder Hydra made). Only in the main thread (where Python runs signal handlers)."""
    if threading.current_thread() is not threading.main_thread():
        return
    for signum in (signal.SIGTERM, signal.SIGINT):
        if signum not in _BEFORE_CLAIM:
            _BEFORE_CLAIM[signum] = signal.signal(signum, _interrupt)


def claim_interrupts_as_before() -> None:
    """Put back the handlers :func:`interrupt_before_claim` replaced (Lightning stops a fit at
    its next batch on SIGTERM; a resumed run continues an interrupted fold)."""
    while _BEFORE_CLAIM:
        signum, handler = _BEFORE_CLAIM.popitem()
        signal.signal(signum, handler)


# Whether :func:`hold_interrupts` ignores SIGTERM and SIGINT (until the process ends).
_HELD: list[bool] = []


def hold_interrupts() -> None:
    """From now until the process ends, SIGTERM and SIGINT are ignored: the clean-up of a first
    signal (the empty folder removed, loggers flushed, temporary files removed) is not cut short
    by a second one, and the process exits with the first one's code. Only in the main thread
    (where Python runs signal handlers)."""
    if threading.current_thread() is not threading.main_thread():
        return
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, signal.SIG_IGN)
    _BEFORE_CLAIM.clear()  # nothing to put back: the process is ending
    _HELD[:] = [True]


def interrupts_held() -> bool:
    """Whether :func:`hold_interrupts` was called (a handler must then not be put back)."""
    return bool(_HELD)


def forget_new_folder() -> None:
    """Remove this run's folder, and the parents Hydra made for it, when they did not exist at
    the run's start and are still empty."""
    from hydra.core.hydra_config import HydraConfig

    if not HydraConfig.initialized() or not _CREATED_BELOW:
        return
    base = _CREATED_BELOW[-1]
    folder = Path(HydraConfig.get().runtime.output_dir).absolute()
    while base in folder.parents and folder.is_dir() and not folder.is_symlink():
        if any(folder.iterdir()):
            return
        folder.rmdir()
        folder = folder.parent
