"""A run folder: every path in it, and the only code that reads or writes its records.

    <root>/
      .hydra/{config,hydra,overrides}.yaml  Hydra's record of the run (written by the claim)
      train.log                              the run's log
      results.json                           every finished fold, summarized (Results)
      folds/fold_<U>.json                    one finished fold's record, written once (FoldRecord)
      folds/fold_<U>/attempt.json            the config of the fold's current attempt (Attempt)
      folds/fold_<U>/checkpoints/{best,last}.ckpt
      <logger>/fold_<U>/...                  the loggers' folders (tensorboard, csv, mlflow...)
      recognition/<parts>/, context/<parts>/ nested run folders of the models a run trains first

Every path is built here from a checked fold name (:func:`fold_name`: one plain path part) and
checked to stay inside the folder once links are resolved (:meth:`RunFolder.check`); every record
is read through :mod:`surgact.utils.files` (regular file, size and depth caps, strict UTF-8) and
typed by its schema below (a field of the wrong type is one line naming file and field); every
record is written atomically, and a finished fold's record exactly once.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, StringConstraints

from surgact.config import NAME
from surgact.errors import ConfigError, DataError
from surgact.utils.files import (
    check_schema,
    check_tree,
    clean_temporaries,
    find,
    read_json,
    within,
    write_atomic,
    write_once,
)

RESULTS = "results.json"
FOLDS = "folds"
HYDRA = ".hydra"
LOG = "train.log"
ATTEMPT = "attempt.json"
CHECKPOINTS = "checkpoints"
BEST = "best.ckpt"
LAST = "last.ckpt"
# Entries only a surgact run writes at the top of its folder (a folder holding none of them and
# something else is not a run folder).
OWN_ENTRIES = (RESULTS, FOLDS, HYDRA, LOG)

# The fold key's name before it was held_out; a record or checkpoint meta that still holds it is
# refused (no older run folder is read).
OLD_FOLD_KEY = "test_user"  # old-key

FoldName = Annotated[str, StringConstraints(pattern=NAME.pattern)]
Metric = float | None  # NaN is written as null


class _Record(BaseModel):
    """Fields surgact reads back, typed; other fields pass (records carry more)."""

    model_config = ConfigDict(extra="allow", strict=True)


class _Features(_Record):
    name: str | None = None
    parts: list[str] | None = None


class _Data(_Record):
    name: str | None = None
    surgical_task: str | None = None
    surgical_tasks: list[str] | None = None
    classes: list[int] | None = None
    root: str | None = None


class _Task(_Record):
    name: str | None = None


class RunConfig(_Record):
    """The resolved config a record carries (the parts read back)."""

    features: _Features | None = None
    data: _Data | None = None
    task: _Task | None = None
    model: dict[str, Any] | None = None
    seed: int | None = None
    fold_protocol: str | None = None


class Attempt(_Record):
    config_key: str
    data_hash: str


class FoldRecord(_Record):
    """``folds/fold_<U>.json`` (a nested recognition run's record may carry no header)."""

    held_out: FoldName
    metrics: dict[str, Metric]
    config_key: str | None = None
    data_hash: str | None = None
    config: RunConfig | None = None
    classes: list[int] | None = None
    predictions: dict[str, dict[str, Any]] | None = None
    fold: dict[str, list[str]] | None = None
    model: str | None = None
    causality: str | None = None


class Summary(_Record):
    mean: Metric = None
    std: Metric = None
    n: int | None = None


class Results(_Record):
    """``results.json``."""

    config: RunConfig
    config_key: str
    data_hash: str
    folds: list[FoldName] | None = None
    per_fold: dict[FoldName, dict[str, Metric]]
    summary: dict[str, Summary] | None = None
    folds_this_run: list[FoldName] | None = None
    wall_time_s: float | None = None
    model: str | None = None
    causality: str | None = None
    task: str | None = None
    features: str | None = None


# The surgical task's keys of a record's config.data before they were surgical_task(s).
OLD_DATA_KEYS = ("task", "tasks")  # old-key


def refuse_old_keys(record: Any, path: Path, what: str) -> None:
    """DataError (one line naming the new key) for a record of an older surgact: the fold key
    or the surgical task under their old names."""
    if not isinstance(record, dict):
        return
    if OLD_FOLD_KEY in record:
        raise DataError(path, old_fold_key(what))
    config = record.get("config")
    data = config.get("data") if isinstance(config, dict) else None
    for key in OLD_DATA_KEYS if isinstance(data, dict) else ():
        if key in data:
            raise DataError(
                path,
                f"{what} of an older surgact: its config names the surgical task data.{key}, "
                f"now data.surgical_{key}; rerun it (old run folders are not read)",
            )


def old_fold_key(what: str) -> str:
    """The refusal of a record that names the fold key by its old name."""
    return (
        f"{what} of an older surgact: its fold key is {OLD_FOLD_KEY!r}, now 'held_out'; "  # old-key
        "rerun the fold (old run folders are not read)"
    )


def fold_name(fold: Any, where: str = "--fold") -> str:
    """``fold`` when it is a plain fold key (a user letter, trial number, surgical task): it
    becomes part of file names (``folds/fold_<fold>.json``), so ``/``, ``..`` or a leading dot
    are refused."""
    if not isinstance(fold, (str, int)) or isinstance(fold, bool) or not NAME.match(str(fold)):
        raise ConfigError(
            f"{where} {fold!r}: not a fold key (a user letter, trial number, surgical task)"
        )
    return str(fold)


def checkpoints_in(fold_dir: str | Path) -> Path:
    """The checkpoints folder of a fold's folder (``<fold_dir>/checkpoints``), also of a folder a
    fold trains inside its own (``inner_<users>``), for the code given only that folder."""
    return Path(fold_dir) / CHECKPOINTS


def best_checkpoint_in(fold_dir: str | Path) -> Path:
    """The fold's chosen checkpoint (``<fold_dir>/checkpoints/best.ckpt``)."""
    return checkpoints_in(fold_dir) / BEST


def last_checkpoint_in(checkpoint_dir: str | Path) -> Path:
    """An interrupted fit's training state in a checkpoints folder (``last.ckpt``)."""
    return Path(checkpoint_dir) / LAST


def attempt_in(fold_dir: str | Path) -> Path:
    """The config of the fold's current attempt (``<fold_dir>/attempt.json``)."""
    return Path(fold_dir) / ATTEMPT


def interrupted_fits(fold_dir: str | Path) -> list[Path]:
    """Every interrupted fit's ``last.ckpt`` below a fold's folder (its nested fits' too),
    sorted; none when the folder is missing."""
    return find(fold_dir, LAST) if Path(fold_dir).is_dir() else []


class RunFolder:
    """The folder of one run (``output_dir``), its paths and its records."""

    def __init__(self, root: str | Path, folds: str | Path | None = None) -> None:
        self.root = Path(root)
        self._folds = Path(folds) if folds is not None else self.root / FOLDS

    @classmethod
    def of_folds(cls, folds: str | Path) -> RunFolder:
        """The run folder around a ``folds/`` folder given by a setting (``task.recognition.dir``,
        ``task.model_dir``), which may carry another name."""
        return cls(Path(folds).parent, folds)

    def __repr__(self) -> str:
        return f"RunFolder({str(self.root)!r})"

    # ----- the run folders of a tree (a results folder read as a report) -------------------
    @classmethod
    def fold_records_under(cls, tree: str | Path) -> list[tuple[RunFolder, Path]]:
        """Every fold record (``folds/fold_<U>.json``) of every run folder below ``tree``, with
        its run folder, sorted by path; links not followed, a too deep tree refused
        (``DataError``)."""
        return [
            (cls(path.parent.parent), path)
            for path in find(tree, "fold_*.json")
            if path.parent.name == FOLDS
        ]

    @classmethod
    def results_under(cls, tree: str | Path) -> list[RunFolder]:
        """Every run folder below ``tree`` that holds a ``results.json``, sorted by its path."""
        return [cls(path.parent) for path in find(tree, RESULTS)]

    # ----- paths ---------------------------------------------------------------------------
    @property
    def results(self) -> Path:
        return self.root / RESULTS

    @property
    def folds(self) -> Path:
        return self._folds

    @property
    def hydra(self) -> Path:
        return self.root / HYDRA

    @property
    def log(self) -> Path:
        return self.root / LOG

    def fold_dir(self, fold: Any) -> Path:
        return self.folds / f"fold_{fold_name(fold)}"

    def fold_record(self, fold: Any) -> Path:
        return self.folds / f"fold_{fold_name(fold)}.json"

    def attempt(self, fold: Any) -> Path:
        return attempt_in(self.fold_dir(fold))

    def checkpoints(self, fold: Any) -> Path:
        return checkpoints_in(self.fold_dir(fold))

    def best_checkpoint(self, fold: Any) -> Path:
        return best_checkpoint_in(self.fold_dir(fold))

    def nested(self, kind: str, name: str) -> RunFolder:
        """The run folder of a model this run trains first (``recognition/<name>``, ...)."""
        if "/" in name or name.startswith("."):
            raise ConfigError(f"{kind} run {name!r}: not a plain folder name")
        return RunFolder(self.root / kind / name)

    def recorded_folds(self) -> list[Path]:
        """Every ``folds/fold_*.json`` (any protocol), sorted."""
        if not self.folds.is_dir():
            return []
        return [p for p in find(self.folds, "fold_*.json", max_depth=0) if p.parent == self.folds]

    def finished_folds(self) -> list[str]:
        """The folds with a record (``folds/fold_<U>.json``), sorted by record name."""
        return [self.fold_of(p) for p in self.recorded_folds()]

    def fold_of(self, record: Path) -> str:
        """The fold a ``folds/fold_<U>.json`` is filed as."""
        return fold_name(record.stem.removeprefix("fold_"), f"{record}: fold")

    # ----- checks --------------------------------------------------------------------------
    def inside(self, path: str | Path, what: str = "file") -> Path:
        """``path`` (relative to the folder or absolute) when it stays inside it."""
        return within(self.root, path, what)

    def check(self) -> None:
        """Before the folder is written: no link in it leads outside (``folds/fold_B`` linked to
        another folder would take the checkpoints there), its own entries are what they should
        be."""
        if not self.root.exists():
            return
        if self.root.is_symlink() and not self.root.is_dir():
            raise ConfigError(f"output_dir={self.root}: a link to something that is no folder")
        check_tree(self.root)
        for path, folder in (
            (self.folds, True),
            (self.hydra, True),
            (self.results, False),
            (self.log, False),
        ):
            if os.path.lexists(path):
                if path.is_symlink():
                    within(self.root, path, "run folder entry")
                if folder != path.is_dir() or (not folder and not path.is_file()):
                    kind = "a folder" if folder else "a regular file"
                    raise DataError(path, f"should be {kind} of the run folder; move it away")

    def clean(self) -> list[Path]:
        """Remove the temporaries of a killed write (once the folder is locked: no other writer)."""
        return clean_temporaries(self.root)

    # ----- records -------------------------------------------------------------------------
    def read_results(self) -> dict[str, Any]:
        results = read_json(self.results, "results", root=self.root)
        refuse_old_keys(results, self.results, "results")
        check_schema(results, Results, self.results, "results")
        return results

    def read_fold(self, fold: Any) -> dict[str, Any]:
        return self.read_fold_file(self.fold_record(fold))

    def read_fold_file(self, path: Path) -> dict[str, Any]:
        record = read_json(path, "fold result", root=self.root)
        refuse_old_keys(record, path, "fold result")
        check_schema(record, FoldRecord, path, "fold result")
        filed_as = self.fold_of(path)
        if str(record["held_out"]) != filed_as:
            raise DataError(
                path,
                f"filed as fold {filed_as} but holds the result of fold "
                f"{record['held_out']!r}; move it away",
            )
        return record

    def read_attempt(self, fold: Any) -> dict[str, Any] | None:
        """The fold's current attempt (None: none, or unreadable: the attempt starts afresh)."""
        path = self.attempt(fold)
        if not os.path.lexists(path):
            return None
        try:
            return read_json(path, "attempt", Attempt, root=self.root)
        except DataError:
            return None

    def write_fold(self, fold: Any, record: dict[str, Any], replace: bool = False) -> Path:
        """A finished fold's record, written once: an existing record is never replaced (but
        with ``replace``, for a command's ``--overwrite``: then atomically)."""
        write = write_atomic if replace else write_once
        return write(self.fold_record(fold), _json(record), root=self.root)

    def write_results(self, results: dict[str, Any]) -> Path:
        return write_atomic(self.results, _json(results), root=self.root)

    def write_attempt(self, fold: Any, key: str, data_hash: str) -> Path:
        record = {"config_key": key, "data_hash": data_hash}
        return write_atomic(self.attempt(fold), _json(record), root=self.root)


def _json(value: Any) -> str:
    import json

    from surgact.utils.provenance import json_safe

    return json.dumps(json_safe(value), indent=2, sort_keys=False)
