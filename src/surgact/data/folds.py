"""The one fold builder: the cross-validation protocols and the validation split.

``fold_protocol`` picks what a fold holds out (its *fold key*):

- ``louo`` leave-one-user-out: every trial of one user (key: the user letter, ``B``);
- ``loso`` leave-one-supertrial-out: trial number k of every user (key: ``1``..``5``; a user
  without trial k simply has no test trial in that fold);
- ``loto`` leave-one-task-out: every trial of one task, training on the others (key: the task,
  ``Needle_Passing``; needs a multi-task source, ``surgact.data.multi_surgical_task``).

Validation data (early stopping, checkpoint choice) always comes from the training trials; the
held-out trials of a fold are never seen before testing.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from surgact.data.trial import Trial
from surgact.errors import ConfigError

VAL_STRATEGIES = ("trial", "user", "none")
PROTOCOLS: dict[str, Callable[[Trial], str]] = {
    "louo": lambda t: t.user,
    "loso": lambda t: t.supertrial,
    "loto": lambda t: t.surgical_task,
}
_WHAT = {"louo": "user", "loso": "trial number", "loto": "surgical task"}


@dataclass(frozen=True)
class Fold:
    """Trial names of one fold. ``held_out`` is the fold key: the held-out user (LOUO), trial
    number (LOSO) or task (LOTO)."""

    held_out: str
    train: tuple[str, ...]
    val: tuple[str, ...]
    test: tuple[str, ...]
    protocol: str = "louo"


def check_protocol(protocol: str) -> str:
    if protocol not in PROTOCOLS:
        raise ConfigError(f"fold_protocol={protocol!r}: choose one of {list(PROTOCOLS)}")
    return protocol


def fold_keys(trials: Sequence[Trial], protocol: str = "louo") -> list[str]:
    """The folds of a protocol: every user, trial number or task of the trials, sorted."""
    key = PROTOCOLS[check_protocol(protocol)]
    return sorted({key(t) for t in trials}, key=lambda k: (int(k), k) if k.isdigit() else (0, k))


def users_of(trials: Sequence[Trial]) -> list[str]:
    return fold_keys(trials, "louo")


def resolve_fold_users(
    trials: Sequence[Trial], fold: str | int | Sequence[str | int] | None, protocol: str = "louo"
) -> list[str]:
    """``fold`` is ``all``/None (every fold), one fold key, or a list of them."""
    keys = fold_keys(trials, protocol)
    if fold is None or fold == "all":
        if protocol == "loto" and len(keys) < 2:
            raise ConfigError(
                f"fold_protocol=loto needs trials of two surgical tasks or more, got {keys}"
            )
        return keys
    wanted = [str(f) for f in ([fold] if isinstance(fold, str | int) else list(fold))]
    unknown = [k for k in wanted if k not in keys]
    if unknown:
        what = _WHAT[protocol]
        raise ConfigError(f"fold={unknown}: no such {what} in the data ({protocol}); have {keys}")
    return wanted


def make_fold(
    trials: Sequence[Trial], held_out: str, val: str = "trial", protocol: str = "louo"
) -> Fold:
    """Split trials into train / validation (training trials only) / test (the held-out key).

    ``val``: ``trial`` holds out the last trial (by name) of every training user (of every task)
    with at least two training trials; ``user`` holds out the training fold key that follows the
    held-out one (cyclically): the next user, trial number or task; ``none`` uses no validation
    (the last epoch is kept).
    """
    if val not in VAL_STRATEGIES:
        raise ConfigError(f"datamodule.val={val!r}: choose one of {VAL_STRATEGIES}")
    key_of = PROTOCOLS[check_protocol(protocol)]
    keys = fold_keys(trials, protocol)
    held_out = str(held_out)
    if held_out not in keys:
        raise ConfigError(
            f"fold={held_out!r}: no such {_WHAT[protocol]} in the data ({protocol}); have {keys}"
        )
    test = tuple(sorted(t.name for t in trials if key_of(t) == held_out))
    rest = [t for t in trials if key_of(t) != held_out]
    if not rest:
        raise ConfigError(f"{protocol.upper()} needs at least two {_WHAT[protocol]}s in the data")
    val_names: list[str] = []
    if val == "trial":
        groups: dict[tuple[str, str], list[str]] = {}
        for t in rest:
            groups.setdefault((t.surgical_task, t.user), []).append(t.name)
        val_names = [sorted(n)[-1] for n in groups.values() if len(n) >= 2]
        if not val_names and len(keys) >= 3:
            warnings.warn(
                f"fold {held_out}: every training user has a single trial, so val=trial leaves "
                "no validation trial; validating on a whole training fold key instead (val=user)",
                stacklevel=2,
            )
            return make_fold(trials, held_out, "user", protocol)
    elif val == "user":
        after = [k for k in keys[keys.index(held_out) + 1 :] + keys if k != held_out]
        val_names = [t.name for t in rest if key_of(t) == after[0]]
    train = tuple(sorted(t.name for t in rest if t.name not in set(val_names)))
    if val != "none" and not (train and val_names):
        left = "training" if not train else "validation"
        counts: dict[str, int] = {}
        for t in rest:
            counts[key_of(t)] = counts.get(key_of(t), 0) + 1
        raise ConfigError(
            f"fold {held_out}: task.datamodule.val={val} leaves no {left} trial (training "
            f"{_WHAT[protocol]}s {counts} trials); use task.datamodule.val=none "
            "(keeps the last epoch) or add trials"
        )
    return Fold(held_out, train, tuple(sorted(val_names)), test, protocol)
