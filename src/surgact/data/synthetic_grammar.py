"""The gesture grammar of each task for the embedded synthetic dataset (``surgact.data.synthetic``).

A grammar is a Markov chain between gesture segments (start, transitions, the terminal gesture and
the gestures it may follow), mean segment durations, and the COMPASS-like context phases each
gesture drives. Classes and context state values match the per-task table
(``surgact.data.jigsaws_surgical_tasks``); the typical orders follow the task descriptions of
JIGSAWS:
Suturing and Needle_Passing loop position -> push -> pull -> transfer (G2 -> G3 -> G6 -> G4),
Knot_Tying loops C-loop -> reach -> pull (G12 -> G13 -> G14 -> G15) once per throw. Nothing here is
real data.
"""

from __future__ import annotations

from dataclasses import dataclass

Phases = dict[int, list[tuple[float, tuple[int, ...]]]]


@dataclass(frozen=True)
class Grammar:
    gestures: tuple[int, ...]
    start_probs: dict[int, float]
    transitions: dict[int, dict[int, float]]
    end: int  # the terminal gesture
    ends_from: tuple[int, ...]  # gestures after which the trial may end (once long enough)
    rare: tuple[int, ...]  # gestures novices do more often
    mean_duration_s: dict[int, float]
    # (fraction of the segment, (L_hold, L_contact, R_hold, R_contact, fifth)) per gesture
    context_phases: Phases
    context_values: tuple[tuple[int, ...], ...]  # values of the label noise per variable
    driving: int  # the gesture with the large wrist roll of the right arm
    advance: int  # the gesture that moves the work site forward (next throw / ring)

    @property
    def rows(self) -> dict[int, int]:
        """Row of each gesture id (0 = unlabeled/rest) in the per-gesture tables."""
        return {g: i for i, g in enumerate((0, *self.gestures))}

    def allowed_transitions(self) -> dict[int, set[int]]:
        return {
            g: set(n) | ({self.end} if g in self.ends_from else set())
            for g, n in self.transitions.items()
        }


# 0 nothing, 2 needle, 3 thread, 4 tissue; needle 0 out, 1 touching, 2 in tissue.
_SUTURING_PHASES: Phases = {
    0: [(0.0, (0, 0, 0, 0, 0))],
    1: [(0.0, (0, 0, 0, 0, 0)), (0.75, (0, 0, 2, 2, 0))],
    5: [(0.0, (0, 0, 2, 2, 0))],
    8: [(0.0, (0, 0, 2, 2, 0)), (0.3, (2, 2, 2, 2, 0)), (0.8, (0, 0, 2, 2, 0))],
    2: [(0.0, (0, 0, 2, 2, 0)), (0.7, (0, 0, 2, 2, 1))],
    3: [(0.0, (0, 4, 2, 2, 1)), (0.15, (0, 4, 2, 2, 2))],
    6: [
        (0.0, (0, 0, 2, 2, 2)),
        (0.15, (2, 2, 2, 2, 2)),
        (0.3, (2, 2, 0, 0, 2)),
        (0.6, (2, 2, 0, 0, 0)),
    ],
    4: [(0.0, (2, 2, 0, 0, 0)), (0.5, (2, 2, 2, 2, 0)), (0.8, (0, 0, 2, 2, 0))],
    9: [(0.0, (2, 2, 0, 0, 0)), (0.3, (2, 2, 3, 3, 0)), (0.85, (2, 2, 0, 0, 0))],
    10: [(0.0, (2, 2, 0, 0, 0)), (0.2, (3, 3, 0, 0, 0)), (0.8, (2, 2, 0, 0, 0))],
    11: [(0.0, (2, 2, 0, 0, 0)), (0.3, (0, 0, 0, 0, 0))],
}

SUTURING = Grammar(
    gestures=(1, 2, 3, 4, 5, 6, 8, 9, 10, 11),
    start_probs={1: 0.8, 5: 0.2},
    transitions={
        1: {5: 1.0},
        5: {8: 0.7, 2: 0.3},
        8: {2: 0.9, 3: 0.1},
        2: {3: 0.95, 6: 0.05},
        3: {6: 0.93, 8: 0.07},
        6: {4: 0.85, 9: 0.1, 10: 0.05},
        4: {2: 0.92, 8: 0.05, 10: 0.03},
        9: {4: 0.85, 2: 0.15},
        10: {6: 0.5, 2: 0.5},
        11: {},
    },
    end=11,
    ends_from=(6, 9),
    rare=(8, 9, 10),
    # shorter than JIGSAWS so that a trial has ~3 throws in 50 s
    mean_duration_s={
        1: 1.5,
        2: 2.0,
        3: 4.5,
        4: 2.5,
        5: 2.0,
        6: 2.8,
        8: 3.0,
        9: 2.0,
        10: 3.5,
        11: 3.5,
    },
    context_phases=_SUTURING_PHASES,
    context_values=((0, 2, 3, 4),) * 4 + ((0, 1, 2),),
    driving=3,
    advance=2,
)

# Needle_Passing: the Suturing loop through rings (5) instead of tissue; G9 / G10 are very rare
# (two trials of the release), G7 never occurs.
_RING = {
    g: [(f, tuple(5 if v == 4 else v for v in s[:4]) + s[4:]) for f, s in phases]
    for g, phases in _SUTURING_PHASES.items()
}
NEEDLE_PASSING = Grammar(
    gestures=SUTURING.gestures,
    start_probs={1: 0.9, 5: 0.1},
    transitions={
        1: {5: 1.0},
        5: {2: 0.6, 8: 0.4},
        8: {2: 0.95, 3: 0.05},
        2: {3: 0.97, 6: 0.03},
        3: {6: 0.92, 8: 0.08},
        6: {4: 0.95, 9: 0.02, 10: 0.03},
        4: {2: 0.9, 8: 0.1},
        9: {4: 1.0},
        10: {2: 1.0},
        11: {},
    },
    end=11,
    ends_from=(6,),
    rare=(8, 9, 10),
    mean_duration_s={
        1: 1.8,
        2: 2.5,
        3: 3.5,
        4: 2.2,
        5: 2.2,
        6: 2.5,
        8: 3.2,
        9: 2.0,
        10: 3.0,
        11: 3.0,
    },
    context_phases={
        **_RING,
        9: [(0.0, (2, 2, 0, 0, 0)), (0.3, (2, 2, 3, 3, 0)), (0.85, (2, 2, 0, 0, 0))],
    },
    context_values=((0, 2, 3, 5),) * 4 + ((0, 1, 2),),
    driving=3,
    advance=2,
)

# Knot_Tying: 3 thread, 6 other; fifth variable the knot state (0 n/a, 1 thread wrapped, 2 loose,
# 3 tight).
KNOT_TYING = Grammar(
    gestures=(1, 11, 12, 13, 14, 15),
    start_probs={1: 0.85, 12: 0.15},
    transitions={
        1: {12: 1.0},
        12: {13: 1.0},
        13: {14: 0.9, 12: 0.1},
        14: {15: 1.0},
        15: {12: 0.85, 14: 0.15},
        11: {},
    },
    end=11,
    ends_from=(15,),
    rare=(14,),
    mean_duration_s={1: 2.0, 11: 2.5, 12: 2.5, 13: 3.5, 14: 2.5, 15: 3.0},
    context_phases={
        0: [(0.0, (0, 0, 0, 0, 0))],
        1: [(0.0, (0, 0, 0, 0, 0)), (0.7, (0, 0, 3, 3, 0))],
        12: [(0.0, (0, 0, 3, 0, 0)), (0.6, (3, 3, 3, 0, 0))],
        13: [(0.0, (3, 0, 3, 0, 0)), (0.5, (3, 0, 3, 6, 1))],
        14: [(0.0, (3, 0, 0, 0, 1)), (0.6, (3, 0, 3, 3, 1))],
        15: [(0.0, (3, 0, 3, 0, 2)), (0.65, (3, 0, 3, 0, 3))],
        11: [(0.0, (3, 0, 0, 0, 3)), (0.4, (0, 0, 0, 0, 3))],
    },
    context_values=((0, 3, 6),) * 4 + ((0, 1, 2, 3),),
    driving=13,
    advance=15,
)

GRAMMARS = {"Suturing": SUTURING, "Needle_Passing": NEEDLE_PASSING, "Knot_Tying": KNOT_TYING}
