"""Embedded default dataset: a deterministic generator of JIGSAWS-like trials of one task.

Gestures follow the task's Markov grammar (``synthetic_grammar``; Suturing, the default: G1..G6,
G8..G11 with the loop G2 -> G3 -> G6 -> G4);
kinematics (76 columns, metres, 30 Hz) move towards gesture- and user-specific targets with
minimum-jerk profiles; COMPASS-like context follows the gestures with lag and label noise; the
video stand-ins are fixed random projections of a noisy gesture/context/kinematics latent.
With the ``errors`` modality some gesture segments are performed erroneously (a repeated attempt,
a needle drop, a wrong grasp, a tool leaving the view, not following the needle's curve) and
labelled as the released error labels are (:mod:`surgact.data.error_labels`); without it the
trials are exactly those of the generator without errors (same seeds, same bytes).
Nothing here is real data: it exists so that the whole pipeline runs without a download.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Collection, Sequence
from dataclasses import dataclass
from typing import Annotated

import numpy as np

from surgact.config import MAX_DURATION_S, MAX_SEED, MAX_WINDOW, Bounds
from surgact.data.error_labels import SegmentLabel
from surgact.data.jigsaws_surgical_tasks import surgical_task_spec
from surgact.data.source import MODALITIES, VIDEO_MODALITIES
from surgact.data.synthetic_grammar import GRAMMARS, SUTURING
from surgact.data.trial import FPS, UNLABELED, Trial
from surgact.errors import ConfigError

GENERATOR_VERSION = "synthetic-suturing-v1"
VIDEO_WIDTHS = {"vres": 2048, "vspatial": 128, "vseg": 128}
JIGSAWS_SKILL = {"B": "N", "C": "I", "D": "E", "E": "E", "F": "I", "G": "N", "H": "N", "I": "N"}
# Suturing (the default) keeps the seed streams and settings of v1; other tasks get their own.
SURGICAL_TASK_STREAM = {"Suturing": (), "Needle_Passing": (101,), "Knot_Tying": (102,)}
# Settings the data hash reads under the name they had when it was first computed: the surgical
# task was hashed as "task", so run folders of Needle_Passing / Knot_Tying synthetic data made
# before the rename keep their data hash (and resume).
HASHED_AS = {"surgical_task": "task"}
# The Suturing grammar (the default), for readers of this module
GESTURES = SUTURING.gestures
START_PROBS = SUTURING.start_probs
ALLOWED_TRANSITIONS = SUTURING.allowed_transitions()
CONTEXT_VALUES = SUTURING.context_values
RARE_FACTOR = {"N": 1.6, "I": 1.0, "E": 0.6}
SPEED = {"N": 1.15, "I": 1.0, "E": 0.85}
NOISE_BANK_ROWS = 3000
PSM_CENTER = np.array([[0.02, 0.03, -0.09], [-0.03, 0.04, -0.10]])  # left, right arm (m)
# Video stand-in recipe: weights of gesture / context / kinematics signal and of the noise.
VIDEO_RECIPE = {  # (gesture, context, kinematics, latent noise, iid noise, latent dim)
    "vspatial": (0.6, 0.3, 0.2, 1.0, 0.3, 24),
    "vres": (0.4, 0.25, 0.2, 1.0, 0.5, 32),
    "vseg": (0.28, 0.4, 0.3, 1.0, 0.8, 16),
}
# Executional errors (modality ``errors``): the share of erroneous segments per gesture, close
# to the released Suturing labels' (G10, G11 are not labelled there, nor here), scaled by skill;
# the error modes rated per gesture (as released), the first of each list being the commonest.
ERROR_RATE = {1: 0.28, 2: 0.13, 3: 0.5, 4: 0.6, 5: 0.05, 6: 0.74, 8: 0.58, 9: 0.46}
DEFAULT_ERROR_RATE = 0.35
ERROR_SKILL = {"N": 1.25, "I": 1.0, "E": 0.7}
UNLABELLED_ERROR_GESTURES = (10, 11)
ERROR_MODES = {
    1: ("attempts", "outofview"),
    2: ("attempts", "outofview"),
    3: ("curve", "outofview"),
    4: ("position", "outofview"),
    5: ("needledrop", "outofview"),
    6: ("attempts", "needledrop", "outofview"),
    8: ("position", "attempts", "outofview"),
    9: ("outofview",),
}
DEFAULT_ERROR_MODES = ("attempts", "outofview")


@dataclass(frozen=True)
class _Library:
    """Per-gesture motion primitives, shared by all users: rows follow ``Grammar.rows``."""

    target: np.ndarray  # [G + 1, 2, 6] pos offset (m) + Euler angles (rad) per arm
    osc: np.ndarray  # [G + 1, 2, 6] oscillation amplitude
    cycles: np.ndarray  # [G + 1] oscillation cycles per segment


@dataclass(frozen=True)
class _Style:
    """One user's way of operating."""

    skill: str
    center: np.ndarray  # [2, 3]
    delta: np.ndarray  # [G + 1, 2, 6] user-specific change of every gesture target
    amp: float
    speed: float
    noise: float  # smooth positional noise std (m)
    grip_open: np.ndarray  # [2]
    grip_closed: np.ndarray  # [2]
    master_scale: float


def _minjerk(n: int) -> tuple[np.ndarray, np.ndarray]:
    tau = (np.arange(n) + 1.0) / n
    return tau, tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)


def _smooth_noise(rng: np.random.Generator, n: int, d: int, sigma: float) -> np.ndarray:
    """Gaussian-filtered white noise with unit std per column."""
    half = int(3 * sigma) + 1
    k = np.exp(-0.5 * (np.arange(-half, half + 1) / sigma) ** 2)
    k /= np.sqrt((k**2).sum())
    white = rng.standard_normal((n + 2 * half, d))
    return np.stack([np.convolve(white[:, j], k, mode="valid") for j in range(d)], axis=1)


def _euler_to_matrix(a: np.ndarray) -> np.ndarray:
    """``[T, 3]`` roll/pitch/yaw -> ``[T, 3, 3]`` rotation ``Rz @ Ry @ Rx``."""
    cr, sr = np.cos(a[:, 0]), np.sin(a[:, 0])
    cp, sp = np.cos(a[:, 1]), np.sin(a[:, 1])
    cy, sy = np.cos(a[:, 2]), np.sin(a[:, 2])
    r = np.empty((a.shape[0], 3, 3))
    r[:, 0] = np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], axis=1)
    r[:, 1] = np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], axis=1)
    r[:, 2] = np.stack([-sp, cp * sr, cp * cr], axis=1)
    return r


def _attempts_profile(tau: np.ndarray, *draws: float) -> np.ndarray:
    """Progress of a segment done twice: most of the way, back, then all of it again."""
    reach, back = 0.7 + 0.3 * draws[0], 0.2 + 0.3 * draws[1]
    first, second = 0.35 + 0.1 * draws[2], 0.6 + 0.1 * draws[3]
    out = np.empty_like(tau)
    for lo, hi, a, b in (
        (0.0, first, 0.0, reach),
        (first, second, reach, back),
        (second, 1.0, back, 1.0),
    ):
        part = (tau > lo) & (tau <= hi) if lo > 0 else tau <= hi
        u = np.clip((tau[part] - lo) / (hi - lo), 0.0, 1.0)
        out[part] = a + (b - a) * u**3 * (10.0 - 15.0 * u + 6.0 * u**2)
    return out


def _window(start: int, length: int, at: float, share: float) -> tuple[int, int]:
    """Frames ``[a, b)`` of a sub-window of a segment: ``share`` of it, starting at ``at``."""
    size = max(int(round(length * share)), 4)
    a = start + int(round((length - size) * at))
    return a, min(a + size, start + length)


def _misplace(
    path: np.ndarray,
    plan: dict[int, tuple[str, tuple[float, ...]]],
    lens: np.ndarray,
    bounds: np.ndarray,
) -> None:
    """Errors of where a tool is: a wrong grasp (``position``: the right wrist turned), the
    needle's curve not followed (``curve``: a roll wobble), a tool out of view (an excursion)."""
    length = dict(zip(bounds[:-1].tolist(), lens.tolist(), strict=True))
    for start, (mode, draws) in plan.items():
        ln = length[start]
        tau = (np.arange(ln) + 1.0) / ln
        if mode == "position":
            onset = np.clip(np.minimum(tau / 0.3, (1.0 - tau) / 0.15), 0.0, 1.0)  # no jump
            sign = 1.0 if draws[0] < 0.5 else -1.0
            path[start : start + ln, 1, 3:] += (
                sign * (0.45 + 0.25 * draws[1]) * onset[:, None] * np.array([1.0, 0.4, -0.3])
            )
        elif mode == "curve":
            wobble = np.sin(2 * np.pi * (1.5 + draws[0]) * tau) * np.sin(np.pi * tau)
            path[start : start + ln, 1, 3] += (0.3 + 0.2 * draws[1]) * wobble
        elif mode == "outofview":
            a, b = _window(start, ln, draws[0], 0.4)
            u = (np.arange(b - a) + 0.5) / (b - a)
            direction = np.array([draws[1] - 0.5, draws[2] - 0.5, 0.6])
            direction /= np.linalg.norm(direction)
            arm = int(draws[3] < 0.5)
            path[a:b, arm, :3] += 0.03 * np.sin(np.pi * u)[:, None] ** 2 * direction


def _drop(
    grip: np.ndarray,
    path: np.ndarray,
    plan: dict[int, tuple[str, tuple[float, ...]]],
    bounds: np.ndarray,
    style: _Style,
) -> None:
    """A needle drop: the right gripper opens mid-segment, the tool reaches down to pick the
    needle up again and closes."""
    ends = dict(zip(bounds[:-1].tolist(), bounds[1:].tolist(), strict=True))
    for start, (mode, draws) in plan.items():
        if mode != "needledrop":
            continue
        a, b = _window(start, ends[start] - start, 0.3 + 0.4 * draws[0], 0.35)
        u = (np.arange(b - a) + 0.5) / (b - a)
        shape = np.sin(np.pi * u) ** 2
        grip[a:b, 1] += (style.grip_open[1] - grip[a:b, 1]) * shape
        path[a:b, 1, 2] -= 0.012 * shape


def _arm_block(pos: np.ndarray, rot: np.ndarray, grip: np.ndarray) -> np.ndarray:
    """19 JIGSAWS columns of one arm; velocities are the frame differences of pos / rot."""
    vel = np.diff(pos, axis=0, prepend=pos[:1]) * FPS
    vel[0] = vel[1]
    w = np.einsum("tij,tkj->tik", np.diff(rot, axis=0, prepend=rot[:1]), rot)
    omega = (
        0.5
        * np.stack(
            [w[:, 2, 1] - w[:, 1, 2], w[:, 0, 2] - w[:, 2, 0], w[:, 1, 0] - w[:, 0, 1]], axis=1
        )
        * FPS
    )
    omega[0] = omega[1]
    return np.concatenate([pos, rot.reshape(-1, 9), vel, omega, grip[:, None]], axis=1)


class SyntheticSource:
    """Deterministic JIGSAWS-like trials of one task (the default dataset, no download needed).

    ``surgical_task`` picks the grammar (``synthetic_grammar``: classes, gesture order, context
    states); trials are named ``<surgical_task>_<user><NNN>``.

    ``difficulty`` scales every source of variability (user style, jitter, noise, context label
    noise, video noise): 1.0 gives a learnable but not trivially separable problem.
    """

    def __init__(
        self,
        seed: Annotated[int, Bounds(ge=0, le=MAX_SEED)] = 0,
        surgical_task: str = "Suturing",
        users: str | None = None,
        trials_per_user: tuple[int, int] = (4, 5),
        mean_duration_s: Annotated[float, Bounds(ge=10.0, le=MAX_DURATION_S)] = 50.0,
        difficulty: Annotated[float, Bounds(ge=0.0, le=100.0)] = 1.0,
        pre_post_frames: Annotated[Sequence[int], Bounds(ge=0, le=MAX_WINDOW)] = (10, 60),
    ) -> None:
        lo, hi = (int(v) for v in trials_per_user)
        if surgical_task not in GRAMMARS:
            raise ConfigError(
                f"data.surgical_task={surgical_task!r}: the synthetic dataset has {list(GRAMMARS)}"
            )
        users = (
            surgical_task_spec(surgical_task).users if users is None else users
        )  # default: the task's users
        if not users or len(set(users)) != len(users) or not users.isalpha():
            raise ConfigError(f"synthetic.users must be distinct letters, got {users!r}")
        if not 1 <= lo <= hi <= 999:
            raise ConfigError(
                f"synthetic.trials_per_user must be 1 <= lo <= hi <= 999, got {(lo, hi)}"
            )
        if not 0 <= int(seed) <= MAX_SEED:
            raise ConfigError(f"data.seed={seed}: must be in [0, {MAX_SEED}]")
        if not 10 <= mean_duration_s <= MAX_DURATION_S or not 0 <= difficulty <= 100:
            raise ConfigError(
                f"data.mean_duration_s={mean_duration_s}, difficulty={difficulty}: "
                f"the duration must be in [10, {MAX_DURATION_S:g}] s, the difficulty in [0, 100]"
            )
        if not all(0 <= int(f) <= MAX_WINDOW for f in pre_post_frames):
            raise ConfigError(
                f"data.pre_post_frames={list(pre_post_frames)}: each in [0, {MAX_WINDOW}]"
            )
        self.surgical_task = surgical_task
        self.grammar = GRAMMARS[surgical_task]
        self.seed = int(seed)
        self.users = users
        self.trials_per_user = (lo, hi)
        self.mean_duration_s = float(mean_duration_s)
        self.difficulty = float(difficulty)
        self.pre_post_frames = (int(pre_post_frames[0]), int(pre_post_frames[1]))
        self._fingerprints: dict[tuple[str, ...], str] = {}
        self._video_cache: dict[str, tuple[np.ndarray, ...]] = {}

    # ----- public API ---------------------------------------------------------------------
    def settings(self) -> dict[str, object]:
        """Every setting the generated data depends on."""
        settings = {
            "version": GENERATOR_VERSION,
            "seed": self.seed,
            "users": self.users,
            "trials_per_user": list(self.trials_per_user),
            "mean_duration_s": self.mean_duration_s,
            "difficulty": self.difficulty,
            "pre_post_frames": list(self.pre_post_frames),
        }
        # Suturing's settings (and so its data hash) are those of v1, before tasks existed
        return (
            settings
            if self.surgical_task == "Suturing"
            else {**settings, "surgical_task": self.surgical_task}
        )

    def load(self, modalities: Collection[str] = ("kinematics",)) -> list[Trial]:
        """Generate all trials; context / video are filled only when requested."""
        mods = self._check(modalities)
        lib = self._library()
        trials: list[Trial] = []
        for ui, user in enumerate(self.users):
            style = self._style(ui, user)
            n_trials = int(
                self._rng(23, ui).integers(self.trials_per_user[0], self.trials_per_user[1] + 1)
            )
            for ti in range(n_trials):
                trials.append(self._trial(lib, style, ui, user, ti, mods))
        return trials

    def fingerprint(self, modalities: Collection[str] = ("kinematics",)) -> str:
        """sha256 of the generator settings and of every generated array."""
        mods = self._check(modalities)
        if mods not in self._fingerprints:
            hashed = {HASHED_AS.get(k, k): v for k, v in self.settings().items()}
            h = hashlib.sha256(
                json.dumps({**hashed, "modalities": list(mods)}, sort_keys=True).encode()
            )
            for tr in self.load(mods):
                h.update(tr.name.encode())
                if tr.error_labels is not None:
                    rows = [
                        (s.start, s.end, s.erroneous, sorted(s.modes.items()))
                        for s in tr.error_labels
                    ]
                    h.update(json.dumps(rows).encode())
                arrays = [tr.kinematics, tr.gestures, tr.context]
                arrays += [tr.video[m] for m in sorted(tr.video)]
                for a in arrays:
                    if a is not None:
                        h.update(np.ascontiguousarray(a).tobytes())
            self._fingerprints[mods] = h.hexdigest()
        return self._fingerprints[mods]

    # ----- internals ----------------------------------------------------------------------
    @staticmethod
    def _check(modalities: Collection[str]) -> tuple[str, ...]:
        if isinstance(modalities, str):
            modalities = (modalities,)
        unknown = sorted(set(modalities) - set(MODALITIES))
        if unknown:
            raise ConfigError(f"unknown modalities {unknown}; known: {list(MODALITIES)}")
        return tuple(m for m in MODALITIES if m in modalities or m == "kinematics")

    def _rng(self, *key: int) -> np.random.Generator:
        stream = SURGICAL_TASK_STREAM[self.surgical_task]
        return np.random.default_rng(np.random.SeedSequence([self.seed, *stream, *key]))

    def _library(self) -> _Library:
        rng, rows, n = self._rng(7), self.grammar.rows, len(self.grammar.rows)
        target = np.concatenate(
            [rng.normal(0, 0.012, (n, 2, 3)), rng.normal(0, 0.35, (n, 2, 3))], axis=2
        )
        target[rows[0]] = 0.0
        target[rows[self.grammar.driving], 1, 3] += 1.0  # e.g. needle driving: right wrist roll
        osc = np.concatenate(
            [rng.normal(0, 0.004, (n, 2, 3)), rng.normal(0, 0.1, (n, 2, 3))], axis=2
        )
        osc[rows[0]] = 0.0
        return _Library(target, osc, rng.integers(1, 4, n))

    def _style(self, ui: int, user: str) -> _Style:
        rng, d, n = self._rng(11, ui), self.difficulty, len(self.grammar.rows)
        real_users = self.users == "BCDEFGHI" or self.surgical_task != "Suturing"
        skill = JIGSAWS_SKILL.get(user, "NIE"[ui % 3]) if real_users else "NIE"[ui % 3]
        delta = np.concatenate(
            [rng.normal(0, 0.008 * d, (n, 2, 3)), rng.normal(0, 0.15 * d, (n, 2, 3))], axis=2
        )
        return _Style(
            skill=skill,
            center=PSM_CENTER + rng.normal(0, 0.012 * d, (2, 3)),
            delta=delta,
            amp=float(rng.uniform(1 - 0.25 * min(d, 2), 1 + 0.25 * min(d, 2))),
            speed=SPEED[skill] * float(rng.uniform(0.93, 1.07)),
            noise=0.0015 * d * (1.3 if skill == "N" else 1.0) * float(rng.uniform(0.8, 1.25)),
            grip_open=rng.uniform(0.6, 1.1, 2),
            grip_closed=rng.uniform(-0.35, 0.0, 2),
            master_scale=float(rng.uniform(2.5, 3.5)),
        )

    def _sequence(self, rng: np.random.Generator, style: _Style) -> list[tuple[int, int]]:
        """Gesture segments ``(gesture, n_frames)`` following the grammar."""
        # the loop stops at the first G6/G9 after target_s; the tail adds ~13 s on average
        total_s = self.mean_duration_s * style.speed * float(rng.lognormal(0.0, 0.1))
        target_s = max(total_s - 13.0, 5.0)
        gr = self.grammar
        g = int(rng.choice(list(gr.start_probs), p=list(gr.start_probs.values())))
        seq, elapsed = [], 0.0
        while True:
            dur = gr.mean_duration_s[g] * style.speed * float(rng.gamma(6.0, 1.0 / 6.0))
            seq.append((g, max(int(round(dur * FPS)), 8)))
            elapsed += dur
            if g == gr.end:
                return seq
            if g in gr.ends_from and elapsed >= target_s:
                g = gr.end
                continue
            nxt = gr.transitions[g]
            w = np.array(
                [p * (RARE_FACTOR[style.skill] if n in gr.rare else 1.0) for n, p in nxt.items()]
            )
            g = int(rng.choice(list(nxt), p=w / w.sum()))

    def _trial(
        self, lib: _Library, style: _Style, ui: int, user: str, ti: int, mods: tuple[str, ...]
    ) -> Trial:
        rng, d = self._rng(13, ui, ti), self.difficulty
        lo, hi = self.pre_post_frames
        segs = [(0, int(rng.integers(lo, hi + 1)))] + self._sequence(rng, style)
        segs.append((0, int(rng.integers(lo, hi + 1))))
        lens = np.array([n for _, n in segs])
        bounds = np.concatenate([[0], np.cumsum(lens)])
        n = int(bounds[-1])
        gestures = np.repeat([g for g, _ in segs], lens).astype(np.int64)
        gestures[: bounds[1]] = UNLABELED
        gestures[bounds[-2] :] = UNLABELED

        # context: true change times (drive the grippers) and lagged, noisy labels
        times, states = [], []
        for (g, ln), s in zip(segs, bounds[:-1], strict=True):
            for frac, st in self.grammar.context_phases[g]:
                times.append(s + frac * ln)
                states.append(st)
        times_a, states_a = np.array(times), np.array(states, dtype=np.int64)
        frames = np.arange(n)
        true_ctx = states_a[np.searchsorted(times_a, frames, side="right") - 1]
        lagged = np.maximum.accumulate(np.maximum(times_a + rng.normal(3, 6 * d, len(times_a)), 0))
        lagged[0] = 0.0
        ctx = states_a[np.searchsorted(lagged, frames, side="right") - 1]
        rows = ctx[::10].copy()  # COMPASS: one row per 10 frames, forward-filled
        flips = rng.random(rows.shape) < 0.04 * d
        for j, vals in enumerate(self.grammar.context_values):
            rows[flips[:, j], j] = rng.choice(vals, int(flips[:, j].sum()))
        context = np.repeat(rows, 10, axis=0)[:n]

        # executional errors: drawn from their own stream, so the rest stays as without them
        plan = self._error_plan(ui, ti, segs, bounds, style) if "errors" in mods else {}

        # kinematics: minimum-jerk moves towards per-segment targets plus oscillations
        site = np.zeros(3)
        path = np.empty((n, 2, 6))
        grow = self.grammar.rows
        prev = style.delta[grow[0]].copy()
        for (g, ln), s in zip(segs, bounds[:-1], strict=True):
            if g == self.grammar.advance:
                site = site + np.array([0.006, rng.normal(0, 0.001), 0.0])
            r = grow[g]
            tgt = (lib.target[r] + style.delta[r]) * np.r_[[style.amp] * 3, [1.0] * 3]
            tgt = tgt + np.concatenate(
                [rng.normal(0, 0.005 * d, (2, 3)), rng.normal(0, 0.1 * d, (2, 3))], axis=1
            )
            tgt[:, :3] += site if g != 0 else 0.0
            tau, m = _minjerk(ln)
            if plan.get(int(s), ("",))[0] == "attempts":
                m = _attempts_profile(tau, *plan[int(s)][1])
            bump = np.sin(2 * np.pi * lib.cycles[r] * tau) * np.sin(np.pi * tau) ** 2
            osc = lib.osc[r] * style.amp * rng.uniform(0.6, 1.4)
            path[s : s + ln] = prev + (tgt - prev) * m[:, None, None] + osc * bump[:, None, None]
            prev = tgt
        _misplace(path, plan, lens, bounds)
        noise = _smooth_noise(rng, n, 12, 6.0).reshape(n, 2, 6)
        path[..., :3] += style.center + noise[..., :3] * style.noise
        path[..., 3:] += noise[..., 3:] * 0.05 * d
        held = np.stack([true_ctx[:, 0] != 0, true_ctx[:, 2] != 0], axis=1)
        grip = np.where(held, style.grip_closed, style.grip_open)
        k = np.exp(-0.5 * (np.arange(-12, 13) / 4.0) ** 2)
        k /= k.sum()
        grip = np.stack(
            [np.convolve(np.pad(grip[:, a], 12, mode="edge"), k, "valid") for a in range(2)], axis=1
        )
        grip += _smooth_noise(rng, n, 2, 3.0) * 0.04 * d
        _drop(grip, path, plan, bounds, style)

        blocks = []
        for a in range(2):  # masters: scaled, rotated copies of the patient-side motion
            mrot = _euler_to_matrix(path[:, a, 3:] + np.array([0.2, -0.3, 1.4]))
            mpos = (path[:, a, :3] - style.center[a]) * style.master_scale
            mpos = mpos @ _euler_to_matrix(np.array([[0.0, 0.0, np.pi / 2]]))[0].T
            mpos += np.array([[-0.1, -0.05, -0.02], [0.1, -0.05, -0.02]])[a]
            mpos += _smooth_noise(rng, n, 3, 4.0) * 0.001
            mgrip = 0.9 * grip[:, a] + 0.3 + _smooth_noise(rng, n, 1, 3.0)[:, 0] * 0.03
            blocks.append(_arm_block(mpos, mrot, mgrip))
        for a in range(2):
            prot = _euler_to_matrix(path[:, a, 3:] + np.array([0.0, 0.6, 0.0]))
            blocks.append(_arm_block(path[:, a, :3], prot, grip[:, a]))
        kin = np.round(np.concatenate(blocks, axis=1), 8)

        name = f"{self.surgical_task}_{user}{ti + 1:03d}"
        tag = f"synthetic:{GENERATOR_VERSION}:seed={self.seed}"
        trial = Trial(
            name=name,
            user=user,
            kinematics=kin,
            gestures=gestures,
            skill=style.skill,
            sources={"kinematics": tag, "gestures": tag},
        )
        if "context" in mods:
            trial.context = context
            trial.sources["context"] = tag
        if "errors" in mods:
            trial.error_labels = self._error_labels(name, segs, bounds, plan, tag)
            trial.sources["errors"] = tag
        for mod in VIDEO_MODALITIES:
            if mod in mods:
                trial.video[mod] = self._video(mod, ui, ti, gestures, context, kin)
                trial.sources[mod] = tag
        return trial

    def _error_plan(
        self,
        ui: int,
        ti: int,
        segs: list[tuple[int, int]],
        bounds: np.ndarray,
        style: _Style,
    ) -> dict[int, tuple[str, tuple[float, ...]]]:
        """Start frame -> (error mode, its random parameters) of each erroneous segment."""
        rng = self._rng(37, ui, ti)
        plan: dict[int, tuple[str, tuple[float, ...]]] = {}
        for (g, _), start in zip(segs, bounds[:-1], strict=True):
            if g == 0 or g in UNLABELLED_ERROR_GESTURES:
                continue
            rate = min(ERROR_RATE.get(g, DEFAULT_ERROR_RATE) * ERROR_SKILL[style.skill], 0.9)
            draws = rng.random(8)  # a fixed number per segment: plans do not shift each other
            if draws[0] >= rate:
                continue
            modes = ERROR_MODES.get(g, DEFAULT_ERROR_MODES)
            main = [m for m in modes if m != "outofview"]
            mode = main[int(draws[2] * len(main))] if main and draws[1] < 0.8 else "outofview"
            plan[int(start)] = (mode, tuple(float(v) for v in draws[3:]))
        return plan

    def _error_labels(
        self,
        name: str,
        segs: list[tuple[int, int]],
        bounds: np.ndarray,
        plan: dict[int, tuple[str, tuple[float, ...]]],
        tag: str,
    ) -> list[SegmentLabel]:
        """The labels of the trial's segments, as the released files give them."""
        labels = []
        for (g, ln), start in zip(segs, bounds[:-1], strict=True):
            if g == 0 or g in UNLABELLED_ERROR_GESTURES:
                continue
            mode = plan.get(int(start), ("",))[0]
            modes = {m: int(m == mode) for m in ERROR_MODES.get(g, DEFAULT_ERROR_MODES)}
            first = int(start) + 1  # 1-based inclusive frames, as in the transcript
            labels.append(SegmentLabel(name, g, first, first + ln - 1, int(bool(mode)), modes, tag))
        return labels

    def _video(
        self, mod: str, ui: int, ti: int, gestures: np.ndarray, context: np.ndarray, kin: np.ndarray
    ) -> np.ndarray:
        """A video-feature stand-in: fixed random projection of a noisy low-dim latent."""
        a_g, a_c, a_k, b_lat, b_iid, dim = VIDEO_RECIPE[mod]
        mi, width, d = VIDEO_MODALITIES.index(mod), VIDEO_WIDTHS[mod], self.difficulty
        w_g, w_c, w_k, proj, bias, bank = self._video_params(mod)
        user_off = self._rng(29, mi, ui).standard_normal(dim)
        rng = self._rng(31, mi, ui, ti)
        n = len(gestures)

        grow = self.grammar.rows
        onehot = np.zeros((n, len(grow)))
        onehot[np.arange(n), [grow[int(g)] for g in gestures]] = 1.0
        kern = np.exp(-0.5 * (np.arange(-15, 16) / 5.0) ** 2)
        kern /= kern.sum()
        soft = np.stack(
            [
                np.convolve(np.pad(onehot[:, j], 15, mode="edge"), kern, "valid")
                for j in range(len(grow))
            ],
            axis=1,
        )
        c_hot = np.concatenate(
            [
                context[:, j : j + 1] == np.array(v)
                for j, v in enumerate(self.grammar.context_values)
            ],
            axis=1,
        ).astype(float)
        k14 = kin[:, [38, 39, 40, 50, 51, 52, 56, 57, 58, 59, 69, 70, 71, 75]]
        k14 = (k14 - k14.mean(axis=0)) / (k14.std(axis=0) + 1e-9)
        lat_noise = (
            _smooth_noise(rng, n, dim, 8.0) + 0.6 * rng.standard_normal(dim) + 0.6 * user_off
        )
        z = a_g * soft @ w_g + a_c * c_hot @ w_c + a_k * k14 @ w_k + b_lat * d * lat_noise
        feats = z.astype(np.float32) @ proj
        feats += bias
        if mod == "vres":
            np.maximum(feats, 0.0, out=feats)  # ResNet pooled features are non-negative
        elif mod == "vseg":
            feats *= 1.0 / np.sqrt(1.0 + np.arange(width, dtype=np.float32) / 8.0)
        # iid noise: rows drawn from a fixed bank (much cheaper than fresh normals for 2048 wide)
        feats += bank[rng.integers(0, len(bank), n)]
        return feats

    def _video_params(self, mod: str) -> tuple[np.ndarray, ...]:
        """Fixed per-modality weights, projection, bias and scaled iid-noise bank (cached)."""
        if mod not in self._video_cache:
            _, _, _, _, b_iid, dim = VIDEO_RECIPE[mod]
            width = VIDEO_WIDTHS[mod]
            fixed = self._rng(19, VIDEO_MODALITIES.index(mod))
            w_g = fixed.standard_normal((len(self.grammar.rows), dim))
            n_states = sum(len(v) for v in self.grammar.context_values)  # one-hot width (19)
            w_c = fixed.standard_normal((n_states, dim)) / np.sqrt(5)
            w_k = fixed.standard_normal((14, dim)) / np.sqrt(14)
            proj = (fixed.standard_normal((dim, width)) / np.sqrt(dim)).astype(np.float32)
            bias = fixed.normal(0, 0.3, width).astype(np.float32)
            bank = fixed.standard_normal((NOISE_BANK_ROWS, width), dtype=np.float32)
            bank *= np.float32(b_iid * self.difficulty)
            self._video_cache[mod] = (w_g, w_c, w_k, proj, bias, bank)
        return self._video_cache[mod]
