"""Trials of several JIGSAWS tasks as one source: the data side of leave-one-task-out (LOTO).

``MultiSurgicalTaskSource`` builds one source per task from a single-task source class
(``per_surgical_task``: ``SyntheticSource`` or ``JigsawsSource``, given the same settings for
every task) and concatenates their trials; trial names carry the task (``Knot_Tying_B001``), so
``fold_protocol=loto`` (``surgact.data.folds``)
holds out one task and trains on the others.

The label space shared across tasks is COMPASS context (motion primitives are not in this data):
``shared_context`` names the context variables that mean the same in every included task (the four
hold/contact variables always; the fifth is the needle state in Suturing and Needle_Passing but the
knot state in Knot_Tying). A context recognizer (``task=context``) would train on those; the gesture
vocabularies differ between tasks (Knot_Tying's G12-G15 occur nowhere else).
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Collection, Mapping, Sequence
from typing import Any

from surgact.config import register_checks
from surgact.data.jigsaws_surgical_tasks import surgical_task_spec
from surgact.data.trial import Trial
from surgact.errors import ConfigError


class MultiSurgicalTaskSource:
    """One source per task, loaded together.

    Args:
        surgical_tasks: JIGSAWS task names (at least two for LOTO; duplicates refused).
        per_surgical_task: called as ``per_surgical_task(surgical_task=<name>, **settings)``
            to build each task's source (a single-task source class; the config names it,
            ``data.per_surgical_task``).
        settings: the per-task source's other settings, the same for every task.
    """

    def __init__(
        self, surgical_tasks: Sequence[str], per_surgical_task: Callable[..., Any], **settings: Any
    ) -> None:
        surgical_tasks = [surgical_task_spec(t).name for t in surgical_tasks]
        if len(set(surgical_tasks)) != len(surgical_tasks) or not surgical_tasks:
            raise ConfigError(f"data.surgical_tasks={surgical_tasks}: give distinct JIGSAWS tasks")
        self.surgical_tasks = surgical_tasks
        self.sources = {t: per_surgical_task(surgical_task=t, **settings) for t in surgical_tasks}

    def shared_context(self) -> tuple[str, ...]:
        """Context variables with one meaning in every task (the shared LOTO label space)."""
        names = [surgical_task_spec(t).context_names for t in self.surgical_tasks]
        return tuple(n for i, n in enumerate(names[0]) if all(m[i] == n for m in names))

    def fold_modalities(self, modalities: Collection[str]) -> list[str]:
        found: set[str] = set()
        for source in self.sources.values():
            found |= set(getattr(source, "fold_modalities", lambda _: [])(modalities))
        return sorted(found)

    def needs_fold(self, modalities: Collection[str]) -> bool:
        return bool(self.fold_modalities(modalities))

    def load(self, modalities: Collection[str], fold: str | None = None) -> list[Trial]:
        trials: list[Trial] = []
        for source in self.sources.values():
            trials += source.load(modalities) if fold is None else source.load(modalities, fold)
        return trials

    def fingerprint(self, modalities: Collection[str]) -> str:
        """sha256 over the tasks and each task source's fingerprint."""
        digest = hashlib.sha256()
        for surgical_task, source in self.sources.items():
            digest.update(f"{surgical_task}\0{source.fingerprint(modalities)}\0".encode())
        return digest.hexdigest()


def _per_surgical_task_problems(node: Mapping[str, Any], prefix: str) -> list[str]:
    """The per-task settings of a multi-task data config, checked against the ``per_surgical_task``
    class's constructor (as a single-task source's are against its own)."""
    from surgact.config import DATA_KEYS, check_target
    from surgact.utils.registry import MULTI_SURGICAL_TASK_SOURCE, SOURCES

    if "per_task" in node:  # its name before the rename (as the preflight words it)
        return [
            f"{prefix}per_task: renamed {prefix}per_surgical_task (the surgical task; task= is "
            "the learning task)"
        ]
    inner = node.get("per_surgical_task")
    if inner not in SOURCES or inner == MULTI_SURGICAL_TASK_SOURCE:
        singles = [s for s in SOURCES if s != MULTI_SURGICAL_TASK_SOURCE]
        return [
            f"{prefix}per_surgical_task={inner!r}: not a single-task surgact data source "
            f"({singles})"
        ]
    found = []
    if "surgical_task" in node:
        found.append(
            f"{prefix}surgical_task: a multi-task source takes {prefix}surgical_tasks=[...]"
        )
    own = ("surgical_tasks", "per_surgical_task", "surgical_task", *DATA_KEYS)  # each its own task
    return found + check_target(node, prefix, skip=own, target=str(inner))


register_checks(MultiSurgicalTaskSource, _per_surgical_task_problems)
