"""Online segment decoding: causal post-processors of per-frame gesture outputs.

Both decoders read a trial's frames in order and fix frame ``t``'s label once frame
``t + lag`` has been seen (``lag`` frames of added latency, ``lag_ms`` at 30 Hz), so they run
unchanged on a stream:

* ``hysteresis``: the label changes only once a new class has been the raw argmax for ``k``
  consecutive frames. With ``lag = k - 1`` the frames of the confirmed run are relabelled (a
  fixed-lag minimum-duration filter: runs shorter than ``k`` disappear, boundaries stay put);
  with ``lag = 0`` the change shows ``k - 1`` frames late.
* ``hmm``: forward filtering over the gesture grammar (an HMM whose states are the classes):
  transitions between gestures as counted in the training transcripts, geometric durations
  with each class's mean training segment length scaled by ``duration``, and the model's
  posteriors divided by the training class prior (``^ sharpness``) as emission scores. Zero lag.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from surgact.errors import ConfigError

DECODERS = ("none", "hysteresis", "hmm", "auto")
FRAME_MS = 1000 / 30


def hysteresis(raw: np.ndarray, k: int, lag: int) -> np.ndarray:
    """Labels ``[T]`` from raw labels ``[T]``: a change needs ``k`` frames; ``lag`` relabels."""
    out = np.empty_like(raw)
    if len(raw) == 0:
        return out
    committed = run_label = raw[0]
    run_start = 0
    for t, label in enumerate(raw):
        if label != run_label:
            run_label, run_start = label, t
        if run_label != committed and t - run_start + 1 >= k:
            committed = run_label
            out[max(run_start, t - lag) : t] = committed  # frames not yet emitted
        out[t] = committed
    return out


@dataclass
class GestureGrammar:
    """Transition counts between consecutive segments and mean segment lengths, per class."""

    transitions: np.ndarray  # [C, C] probabilities of the next segment's class (rows sum to 1)
    mean_length: np.ndarray  # [C] frames
    prior: np.ndarray  # [C] frame frequencies

    @classmethod
    def fit(cls, label_sequences: Sequence[np.ndarray], n_classes: int) -> GestureGrammar:
        counts = np.full((n_classes, n_classes), 0.1)  # every change stays possible
        np.fill_diagonal(counts, 0.0)
        lengths = [[] for _ in range(n_classes)]
        frames = np.ones(n_classes)
        for labels in label_sequences:
            labels = np.asarray(labels)
            frames += np.bincount(labels, minlength=n_classes)
            change = np.flatnonzero(np.diff(labels)) + 1
            starts = np.r_[0, change]
            ends = np.r_[change, len(labels)]
            for s, e in zip(starts, ends, strict=True):
                lengths[labels[s]].append(e - s)
            for a, b in zip(labels[starts[:-1]], labels[starts[1:]], strict=True):
                counts[a, b] += 1
        overall = np.mean([x for xs in lengths for x in xs]) if any(lengths) else 30.0
        mean_length = np.array([np.mean(xs) if xs else overall for xs in lengths])
        return cls(counts / counts.sum(1, keepdims=True), mean_length, frames / frames.sum())


GRAMMAR_FIELDS = ("transitions", "mean_length", "prior")
PARAMETERS = {"none": set(), "hysteresis": {"k", "lag"}, "hmm": {"duration", "sharpness"}}


@dataclass
class Decoder:
    """A causal decoder and its parameters; ``decode(probs [T, C]) -> labels [T]``."""

    kind: str = "none"
    params: dict = field(default_factory=dict)
    grammar: GestureGrammar | None = None

    def __post_init__(self) -> None:
        if self.kind not in DECODERS or self.kind == "auto":
            raise ConfigError(f"model.decoder={self.kind!r}: choose one of {DECODERS}")
        if self.kind == "hmm" and self.grammar is None:
            raise ConfigError("the hmm decoder needs the gesture grammar of the training trials")
        wanted = PARAMETERS[self.kind]
        if set(self.params) != wanted:
            raise ConfigError(
                f"model.decoder_params={dict(self.params)}: decoder {self.kind} takes "
                f"{sorted(wanted) or 'no parameters'}"
            )

    @property
    def lag_frames(self) -> int:
        return int(self.params.get("lag", 0)) if self.kind == "hysteresis" else 0

    @property
    def lag_ms(self) -> float:
        return self.lag_frames * FRAME_MS

    def decode(self, probs: np.ndarray) -> np.ndarray:
        raw = probs.argmax(1)
        if self.kind == "hysteresis":
            return hysteresis(raw, int(self.params["k"]), self.lag_frames)
        if self.kind == "hmm":
            return self._filter(probs)
        return raw

    def _filter(self, probs: np.ndarray) -> np.ndarray:
        assert self.grammar is not None
        g = self.grammar
        switch = np.clip(1.0 / (g.mean_length * float(self.params["duration"])), 1e-6, 1.0)
        step = g.transitions * switch[:, None]
        step[np.diag_indices_from(step)] = 1.0 - switch
        scores = (probs / g.prior) ** float(self.params["sharpness"])
        belief = g.prior.copy()
        out = np.empty(len(probs), dtype=np.int64)
        for t, score in enumerate(scores):
            belief = (belief @ step) * score
            belief /= belief.sum()
            out[t] = belief.argmax()
        return out

    def describe(self) -> dict:
        """The decoder as a fold result records it (:meth:`from_record` rebuilds it): the hmm
        decoder with its gesture grammar (fitted on the fold's training transcripts)."""
        record = {"kind": self.kind, "params": dict(self.params), "lag_ms": self.lag_ms}
        if self.kind == "hmm" and self.grammar is not None:
            g = self.grammar
            record["grammar"] = {
                "transitions": g.transitions.tolist(),
                "mean_length": g.mean_length.tolist(),
                "prior": g.prior.tolist(),
            }
        return record

    @classmethod
    def from_record(cls, record: dict, where: str) -> Decoder:
        """The decoder a fold result recorded (``decoder.chosen``); ConfigError naming ``where``
        when it cannot be rebuilt (an hmm decoder recorded without its grammar)."""
        kind, params = record.get("kind"), record.get("params") or {}
        if not isinstance(kind, str) or not isinstance(params, dict):
            raise ConfigError(f"{where}: decoder.chosen is no decoder record ({record!r})")
        grammar = None
        if kind == "hmm":
            saved = record.get("grammar")
            if not isinstance(saved, dict):
                raise ConfigError(
                    f"{where}: the hmm decoder was recorded without its gesture grammar (a run "
                    "from before it was); use --raw for the undecoded labels"
                )
            try:
                grammar = GestureGrammar(
                    *(np.asarray(saved[k], dtype=np.float64) for k in GRAMMAR_FIELDS)
                )
            except (KeyError, TypeError, ValueError):
                raise ConfigError(f"{where}: the hmm decoder's grammar is malformed") from None
        return cls(kind, dict(params), grammar)


def candidate_decoders(kind: str, grammar: GestureGrammar) -> list[Decoder]:
    """The parameter grid searched on validation trials for ``model.decoder=kind``."""
    if kind == "none":
        return [Decoder()]
    if kind == "auto":
        return candidate_decoders("hysteresis", grammar) + candidate_decoders("hmm", grammar)
    if kind == "hysteresis":
        grid = [{"k": k, "lag": lag} for k in (5, 10, 15, 20, 30) for lag in (0, k - 1)]
        return [Decoder("hysteresis", p) for p in grid]
    if kind == "hmm":
        grid = [{"duration": d, "sharpness": s} for d in (0.5, 1.0, 2.0, 4.0) for s in (0.5, 1.0)]
        return [Decoder("hmm", p, grammar) for p in grid]
    raise ConfigError(f"model.decoder={kind!r}: choose one of {DECODERS}")
