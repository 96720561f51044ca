"""The one table of JIGSAWS's surgical tasks (Suturing, Needle_Passing, Knot_Tying; ``task=`` is
the learning task): gesture classes, users and trials, COMPASS context states.

Every fact that depends on the surgical task lives here; the parsers (``jigsaws_format``,
``compass``), the sources (``jigsaws``, ``synthetic``), ``check-data`` and the data configs
(``data.classes`` defaults to ``${surgact_surgical_task:${data.surgical_task},classes}``) read it.

Sources of the facts:
- Gestures per task: the JIGSAWS release (Gao et al., M2CAI 2014, gesture vocabulary table; the
  transcripts of each task). Suturing uses G1-G6, G8-G11 (checked on the Suturing transcripts in
  ../shared/data: 750 segments, G7 never occurs); Needle_Passing G1-G6, G8, G11 and, in two trials,
  G9 / G10; Knot_Tying G1, G11-G15.
- Users and trial numbers: the COMPASS context-label listing of each task (UVA-DSA/COMPASS,
  ``Context Labels/Labeler 1/dV/<Task>/``), which covers every JIGSAWS trial: Suturing 39,
  Needle_Passing 28 (no user G), Knot_Tying 36.
- Context states: the COMPASS labeling definition (Hutchinson et al., IJCARS 2023; the object list
  of the repository's context labeling app): objects 0 nothing, 1 ball/block/sleeve, 2 needle,
  3 thread, 4 fabric/tissue, 5 ring, 6 other; Suturing and Needle_Passing add the needle state
  (0 out of, 1 touching, 2 in the fabric / ring), Knot_Tying the knot state (0 n/a, 1 thread
  wrapped, 2 loose, 3 tight). Per task the hold/contact variables take the objects of its scene:
  Suturing needle, thread, fabric (found in every Suturing file here: {0, 2, 3, 4}); Needle_Passing
  needle, thread, ring; Knot_Tying thread and other.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from omegaconf import OmegaConf

from surgact.data.trial import Trial
from surgact.errors import ConfigError

OBJECTS = {
    0: "nothing",
    1: "ball/block/sleeve",
    2: "needle",
    3: "thread",
    4: "fabric/tissue",
    5: "ring",
    6: "other",
}
HOLD_CONTACT = ("left_holding", "left_contact", "right_holding", "right_contact")


@dataclass(frozen=True)
class SurgicalTaskSpec:
    """What one JIGSAWS task holds."""

    name: str
    classes: tuple[int, ...]  # gesture ids of the task (``k`` for ``Gk``), rare ones included
    trials: dict[str, tuple[int, ...]]  # user letter -> trial numbers of the release
    objects: frozenset[int]  # states of the four hold / contact variables
    fifth: str  # name of the fifth context variable (needle_state or knot_state)
    fifth_states: frozenset[int]

    @property
    def users(self) -> str:
        return "".join(self.trials)

    @property
    def context_names(self) -> tuple[str, ...]:
        return (*HOLD_CONTACT, self.fifth)

    @property
    def context_states(self) -> tuple[frozenset[int], ...]:
        return (self.objects,) * 4 + (self.fifth_states,)

    def supertrials(self) -> list[int]:
        """Trial numbers of the release (LOSO folds), sorted."""
        return sorted({n for numbers in self.trials.values() for n in numbers})


_ALL5 = (1, 2, 3, 4, 5)
SURGICAL_TASKS: dict[str, SurgicalTaskSpec] = {
    "Suturing": SurgicalTaskSpec(
        "Suturing",
        classes=(1, 2, 3, 4, 5, 6, 8, 9, 10, 11),
        trials={u: _ALL5 for u in "BCDEFG"} | {"H": (1, 3, 4, 5), "I": _ALL5},
        objects=frozenset({0, 2, 3, 4}),
        fifth="needle_state",
        fifth_states=frozenset({0, 1, 2}),
    ),
    "Needle_Passing": SurgicalTaskSpec(
        "Needle_Passing",
        classes=(1, 2, 3, 4, 5, 6, 8, 9, 10, 11),
        trials={
            "B": (1, 2, 3, 4),
            "C": _ALL5,
            "D": _ALL5,
            "E": (1, 3, 4, 5),
            "F": (1, 3, 4),
            "H": (2, 4, 5),
            "I": (2, 3, 4, 5),
        },
        objects=frozenset({0, 2, 3, 5}),
        fifth="needle_state",
        fifth_states=frozenset({0, 1, 2}),
    ),
    "Knot_Tying": SurgicalTaskSpec(
        "Knot_Tying",
        classes=(1, 11, 12, 13, 14, 15),
        trials={"B": (1, 2, 3, 4)}
        | {u: _ALL5 for u in "CDEFG"}
        | {"H": (3, 4, 5), "I": (1, 2, 3, 5)},
        objects=frozenset({0, 3, 6}),
        fifth="knot_state",
        fifth_states=frozenset({0, 1, 2, 3}),
    ),
}


def surgical_task_spec(surgical_task: str) -> SurgicalTaskSpec:
    """The table row of ``surgical_task``; ConfigError naming the known tasks otherwise."""
    try:
        return SURGICAL_TASKS[str(surgical_task)]
    except KeyError:
        problem = (
            f"data.surgical_task={surgical_task!r}: not a JIGSAWS task; choose one of "
            f"{list(SURGICAL_TASKS)}"
        )
        raise ConfigError(problem) from None


def check_classes(trials: Sequence[Trial], classes: Sequence[int]) -> None:
    """Refuse, before any training, gestures of the trials that ``data.classes`` lacks.

    One line names every offending gesture with every file it occurs in.
    """
    known = {int(c) for c in classes}
    where: dict[int, list[str]] = {}
    for trial in trials:
        found = set(np.unique(trial.gestures[trial.labeled_mask()]).tolist()) - known
        for gesture in sorted(found):
            where.setdefault(gesture, []).append(trial.sources.get("gestures", trial.name))
    if where:
        listed = "; ".join(
            f"G{g} in {', '.join(dict.fromkeys(files))}" for g, files in sorted(where.items())
        )
        raise ConfigError(
            f"data.classes {[f'G{c}' for c in classes]} lacks gesture(s) of the data: {listed} "
            "(add them to data.classes, or leave data.classes at its default, the task's classes)"
        )


RESOLVER = "surgact_surgical_task"
# Its name before ``task`` became the config group of the learning task: a config that still
# uses it (a data config of one's own, a run's recorded ``.hydra/config.yaml`` composed again) is
# refused naming the new one.
OLD_RESOLVER = "surgact_task"


def _resolve(surgical_task: str | Sequence[str], what: str) -> object:
    """``${surgact_surgical_task:<surgical task>,<field>}`` in the data configs (``classes`` or
    ``users``); a list of surgical tasks gives the union (sorted classes, users in order)."""
    if what not in ("classes", "users"):
        raise ConfigError(f"${{{RESOLVER}:...,{what}}}: the field is classes or users")
    surgical_tasks = [surgical_task] if isinstance(surgical_task, str) else list(surgical_task)
    if what == "classes":
        return sorted({c for t in surgical_tasks for c in surgical_task_spec(t).classes})
    return "".join(dict.fromkeys(u for t in surgical_tasks for u in surgical_task_spec(t).users))


def _renamed(*_: object) -> object:
    raise ConfigError(
        f"${{{OLD_RESOLVER}:...}}: the resolver is now {RESOLVER} "
        f"(write ${{{RESOLVER}:${{data.surgical_task}},classes}})"
    )


OmegaConf.register_new_resolver(RESOLVER, _resolve, replace=True)
OmegaConf.register_new_resolver(OLD_RESOLVER, _renamed, replace=True)
