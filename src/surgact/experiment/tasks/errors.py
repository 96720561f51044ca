"""Executional-error detection on one fold (``task=errors``).

Every model scores the same labelled gesture segments of the fold's test user, with the same
folds, features and training-split scaler (:class:`surgact.data.error_segments.ErrorDataModule`):

* ``model=errors`` (segment mode): the segment network (:class:`SegmentErrorModule`);
* ``model=errors_online`` (online mode): the causal frame-by-frame model; its probability at the
  gesture's last frame is scored as the segment models are, and its alarms frame by frame;
* ``model=errors_prior``: each gesture's error rate on the training trials;
* ``model=errors_hgb``: scikit-learn's HistGradientBoostingClassifier on summary statistics of
  each segment (per-feature mean, std, min, max, first, last; duration; the gesture); with
  ``model.linear_weight`` (segment mode), averaged with a logistic regression's
  (:class:`LinearAverage`).

Decision and alarm thresholds are chosen on the validation trials of the training users (the
training trials when there are none), or, for ``errors_hgb`` with ``model.threshold_on=users``,
on out-of-fold predictions of the training users; the test user only scores.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler
from threadpoolctl import threadpool_limits

from surgact.data.error_segments import (
    ErrorDataModule,
    ErrorTrial,
    Segment,
    extra_summary,
    frames_summary,
    summary_inputs,
    trailing_inputs,
)
from surgact.data.trial import Trial
from surgact.errors import ConfigError
from surgact.experiment.hgb_store import save_hgb
from surgact.experiment.identity import MODEL_CLASSES
from surgact.experiment.tasks.common import (
    build_datamodule,
    build_loggers,
    build_trainer,
    checkpoint_meta,
    fit_and_restore_best,
    fold_split,
    log_final,
)
from surgact.metrics.errors import (
    alarm_scores,
    alarm_threshold,
    best_f1_threshold,
    error_scores,
)
from surgact.models.baselines import ERRORS_HGB_MODEL  # its schema: model.online_window, ...
from surgact.models.error_detection import OnlineErrorModule
from surgact.utils.latency import measure_latency

log = logging.getLogger(__name__)

SEGMENT_MODEL, ONLINE_MODEL = "errors", "errors_online"
PRIOR_MODEL, HGB_ERRORS_MODEL = "errors_prior", ERRORS_HGB_MODEL
ERROR_MODELS = (SEGMENT_MODEL, ONLINE_MODEL, PRIOR_MODEL, HGB_ERRORS_MODEL)
# where a fold's thresholds were chosen, in its result file (else "<split> trials of the ...")
CHOSEN_ON = {"users": "out-of-fold predictions of the training users (one inner fold a user)"}


def build_error_datamodule(
    cfg: DictConfig, trials: list[Trial], user: str, sequences: bool
) -> ErrorDataModule:
    """The fold's :class:`ErrorDataModule` (:func:`build_datamodule`), its test trials holding a
    labelled segment."""
    dm = build_datamodule(cfg, trials, user, "errors", sequences=sequences)
    assert isinstance(dm, ErrorDataModule)  # the data of task=errors
    if not dm.segments["test"]:
        raise ConfigError(f"fold {user}: the test trials have no labelled segment")
    return dm


def _labels(segs: list[Segment]) -> np.ndarray:
    return np.array([s.label.erroneous for s in segs], np.int64)


def _mode_labels(dm: ErrorDataModule, segs: list[Segment]) -> dict[str, np.ndarray]:
    if not segs:
        return {}
    rated = np.stack([s.modes for s in segs])
    return {m: rated[:, j] for j, m in enumerate(dm.modes)}


def choose_split(dm: ErrorDataModule) -> str:
    """Where thresholds are chosen: the validation trials, else the training ones (never the
    test user's)."""
    return "val" if dm.segments["val"] else "train"


def _score(
    dm: ErrorDataModule, prob: np.ndarray, threshold: float
) -> tuple[dict[str, float], list[dict[str, Any]]]:
    segs = dm.segments["test"]
    gestures = np.array([s.label.gesture for s in segs])
    metrics = error_scores(prob, _labels(segs), threshold, gestures, _mode_labels(dm, segs))
    records = [
        {
            "trial": s.trial,
            "gesture": s.label.gesture,
            "start": s.label.start,
            "end": s.label.end,
            "label": s.label.erroneous,
            "modes": dict(s.label.modes),
            "prob": float(p),
            "pred": int(p >= threshold),
        }
        for s, p in zip(segs, prob, strict=True)
    ]
    return metrics, records


# ----- baselines ---------------------------------------------------------------------------------
def prior_probabilities(dm: ErrorDataModule, split: str) -> np.ndarray:
    """Each segment's gesture's error rate over the training segments (overall rate for a
    gesture the training trials lack)."""
    train = dm.segments["train"]
    overall = float(_labels(train).mean())
    rate = {}
    for g in dm.gestures:
        ys = [s.label.erroneous for s in train if s.label.gesture == g]
        rate[g] = float(np.mean(ys)) if ys else overall
    return np.array([rate[s.label.gesture] for s in dm.segments[split]], np.float64)


def _hgb_inputs(dm: ErrorDataModule, split: str) -> np.ndarray:
    x, gestures, _ = dm.summaries(split)
    index = {g: i for i, g in enumerate(dm.gestures)}
    return summary_inputs(x, np.array([index[g] for g in gestures]), len(dm.gestures))


def linear_inputs(dm: ErrorDataModule, split: str, stats: list[str]) -> np.ndarray:
    """The inputs of errors_hgb's logistic regression (``model.linear_weight``): each segment's
    :func:`extra_summary` (the summary, then ``stats``), then its gesture's one-hot."""
    segs = dm.segments[split]
    index = {g: i for i, g in enumerate(dm.gestures)}
    x = np.stack([extra_summary(s.frames, stats) for s in segs])
    return summary_inputs(x, np.array([index[s.label.gesture] for s in segs]), len(dm.gestures))


class LinearAverage:
    """errors_hgb's segment-mode average (``model.linear_weight`` > 0): P(erroneous) is
    ``(1 - weight) * HGB's + weight * a logistic regression's``, the regression (a
    StandardScaler then ``model.linear``, fit on the same segments as HGB) reading
    :func:`linear_inputs`."""

    def __init__(self, cfg: DictConfig) -> None:
        self.weight = float(cfg.model.linear_weight)
        self.stats = [str(v) for v in cfg.model.get("linear_stats") or []]
        self.classifier = cfg.model.linear

    def inputs(self, dm: ErrorDataModule, splits: tuple[str, ...]) -> np.ndarray:
        return np.concatenate([linear_inputs(dm, k, self.stats) for k in splits if dm.segments[k]])

    def fit(self, x: np.ndarray, y: np.ndarray) -> Any:
        return make_pipeline(StandardScaler(), instantiate(self.classifier)).fit(x, y)

    def mix(self, hgb: np.ndarray, linear: np.ndarray) -> np.ndarray:
        return (1.0 - self.weight) * hgb + self.weight * linear


def linear_average(cfg: DictConfig) -> LinearAverage | None:
    """errors_hgb's :class:`LinearAverage`, None where ``model.linear_weight`` is 0 or unset."""
    if str(cfg.model.get("name")) != HGB_ERRORS_MODEL or not cfg.model.get("linear_weight"):
        return None
    return LinearAverage(cfg)


# a jittered training segment keeps at least this many frames
MIN_JITTERED_FRAMES = 5


def jittered_inputs(
    dm: ErrorDataModule, jitter: int, copies: int, seed: int, trailing: int | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """errors_hgb's training inputs with perturbed boundaries (``model.boundary_jitter``):
    ``copies`` copies of every training segment, each with its first and its last frame moved
    by a uniform integer in ``[-jitter, jitter]`` (its frames then reach into the gestures
    beside or stop short, as a recognized gesture's do; kept in the trial, at least
    :data:`MIN_JITTERED_FRAMES` frames), the label its own; inputs ``[N, ...]`` as
    :func:`summary_inputs`, labels ``[N]`` and weights ``[N]`` (1 / copies: each segment weighs
    one). Training trials only; the same ``seed``, the same copies. ``trailing``
    (``model.trailing_window``): each copy's row is :func:`trailing_inputs` at its last frame
    (the ``trailing`` frames up to it, reaching into the gesture before where the copy is
    shorter, and the copy's length as the frames since the gesture began)."""
    rng = np.random.default_rng(seed)
    index = {g: i for i, g in enumerate(dm.gestures)}
    rows, since, heads, labels = [], [], [], []
    for trial in dm.splits["train"]:
        feats = dm.scaled(trial)
        for s in trial.error_labels or []:
            if s.gesture not in index:
                continue
            first, stop = s.start - 1, s.end
            for _ in range(copies):
                a, b = (int(v) for v in rng.integers(-jitter, jitter + 1, 2))
                a = min(max(first + a, 0), max(stop - MIN_JITTERED_FRAMES, 0))
                b = max(min(stop + b, len(feats)), min(a + MIN_JITTERED_FRAMES, len(feats)))
                rows.append(feats[max(b - trailing, 0) : b] if trailing else feats[a:b])
                since.append(b - a)
                heads.append(index[s.gesture])
                labels.append(int(s.erroneous))
    if trailing:
        x = trailing_inputs(rows, since, heads, len(dm.gestures))
    else:
        x = summary_inputs(np.stack([frames_summary(r) for r in rows]), heads, len(dm.gestures))
    return x, np.array(labels, np.int64), np.full(len(labels), 1.0 / copies)


def _fit_hgb(
    cfg: DictConfig,
    classifier: DictConfig,
    dm: ErrorDataModule,
    jitter: int | None = None,
    trailing: int | None = None,
) -> Any:
    """The classifier fit on the training segments (``jitter``: on their copies with perturbed
    boundaries, :func:`jittered_inputs`; ``trailing``: on their trailing-window rows)."""
    with threadpool_limits(limits=cfg.get("threads") or None):
        if jitter or trailing:
            copies = int(cfg.model.get("jitter_copies") or 1) if jitter else 1
            x, y, w = jittered_inputs(dm, int(jitter or 0), copies, int(cfg.seed), trailing)
            return instantiate(classifier).fit(x, y, sample_weight=w)
        return instantiate(classifier).fit(_hgb_inputs(dm, "train"), _labels(dm.segments["train"]))


def _segment_inputs(
    dm: ErrorDataModule, splits: tuple[str, ...], linear: LinearAverage | None
) -> tuple[np.ndarray, np.ndarray]:
    """The splits' segments' inputs, one row a segment: HGB's (:func:`_hgb_inputs`) and the
    regression's (:meth:`LinearAverage.inputs`; no column without ``linear``)."""
    x = np.concatenate([_hgb_inputs(dm, k) for k in splits if dm.segments[k]])
    lx = linear.inputs(dm, splits) if linear is not None else np.empty((len(x), 0))
    return x, lx


class HGBScorer:
    """errors_hgb's segment-mode P(erroneous): the HGB classifier fit on inputs ``x`` and labels
    ``y`` and, with ``linear`` (``model.linear_weight``), averaged with its regression's, fit
    on the same segments' ``lx`` (:func:`_segment_inputs`)."""

    def __init__(
        self,
        classifier: DictConfig,
        linear: LinearAverage | None,
        x: np.ndarray,
        lx: np.ndarray,
        y: np.ndarray,
    ) -> None:
        self.linear = linear
        self.clf = instantiate(classifier).fit(x, y)
        self.lin = linear.fit(lx, y) if linear is not None else None

    def proba(self, x: np.ndarray, lx: np.ndarray) -> np.ndarray:
        p = self.clf.predict_proba(x)[:, 1]
        if self.linear is None or self.lin is None:
            return p
        return self.linear.mix(p, self.lin.predict_proba(lx)[:, 1])

    def probe(self, x: np.ndarray, lx: np.ndarray) -> Any:
        """The latency probe: a call predicting the first segment (each model it averages)."""
        one, lin_one, lin = x[:1], lx[:1], self.lin
        if lin is None:
            return lambda: self.clf.predict_proba(one)
        return lambda: (self.clf.predict_proba(one), lin.predict_proba(lin_one))


def hgb_probabilities(
    cfg: DictConfig,
    classifier: DictConfig,
    dm: ErrorDataModule,
    splits: tuple[str, ...],
    linear: LinearAverage | None = None,
) -> tuple[dict[str, np.ndarray], Any]:
    """The HGB classifier fit on the training segments: P(erroneous) of each split's segments
    (``linear``: averaged with its regression's, fit on the same segments, :class:`HGBScorer`),
    and a call predicting one test segment (the latency probe)."""
    with threadpool_limits(limits=cfg.get("threads") or None):
        train = _segment_inputs(dm, ("train",), linear)
        scorer = HGBScorer(classifier, linear, *train, _labels(dm.segments["train"]))
        probs = {k: scorer.proba(*_segment_inputs(dm, (k,), linear)) for k in splits}
    return probs, scorer.probe(*_segment_inputs(dm, ("test",), linear))


def hgb_user_folds(
    cfg: DictConfig,
    classifier: DictConfig,
    dm: ErrorDataModule,
    linear: LinearAverage | None = None,
) -> tuple[float, np.ndarray, Any]:
    """``model.threshold_on=users``: the decision threshold of highest F1 on the out-of-fold
    P(erroneous) of the training users' segments (validation trials included), one inner fold a
    training user (the classifier fit on the other training users); then the classifier fit on
    all of them scores the test segments. ``linear``: every probability, out of fold and of the
    test segments, averaged with its regression's (fit on the same users' segments,
    :class:`HGBScorer`). Returns the threshold, the test probabilities and the latency probe.
    The test user is read only to be scored."""
    splits = ("train", "val")
    segs = [s for k in splits for s in dm.segments[k]]
    x, lx = _segment_inputs(dm, splits, linear)
    y = _labels(segs)
    users = np.array([s.user for s in segs])
    if len(set(users)) < 2:
        raise ConfigError(
            f"fold {dm.held_out}: model.threshold_on=users needs two training users or more; "
            "use model.threshold_on=val"
        )
    oof = np.zeros(len(y), np.float64)
    with threadpool_limits(limits=cfg.get("threads") or None):
        for user in sorted(set(users)):
            inner = users == user
            fold = HGBScorer(classifier, linear, x[~inner], lx[~inner], y[~inner])
            oof[inner] = fold.proba(x[inner], lx[inner])
        scorer = HGBScorer(classifier, linear, x, lx, y)
        test = _segment_inputs(dm, ("test",), linear)
        prob = scorer.proba(*test)
    return best_f1_threshold(oof, y), prob, scorer.probe(*test)


def push_frames(segment: Segment, window: int) -> list[int]:
    """The prefix lengths of a segment at the window pushes inside it: its frames ending a
    stream window (trial frame f, 0-based, with (f + 1) % window == 0)."""
    first = segment.label.start - 1
    return [f - first + 1 for f in range(first, segment.label.end) if (f + 1) % window == 0]


def hgb_push_traces(
    cfg: DictConfig, clf: Any, dm: ErrorDataModule, split: str, window: int
) -> list[np.ndarray]:
    """Per labelled segment of a split, P(erroneous) at each of its frames from the HGB
    classifier applied causally to the gesture so far: at each window push the summary of the
    segment's frames up to it (:func:`frames_summary`, as the whole segment's at its end),
    the value held until the next push; 0 before the first push of the segment."""
    traces = []
    index = {g: i for i, g in enumerate(dm.gestures)}
    with threadpool_limits(limits=cfg.get("threads") or None):
        for s in dm.segments[split]:
            trace = np.zeros(len(s.frames), np.float64)
            ends = push_frames(s, window)
            if ends:
                x = np.stack([frames_summary(s.frames[:k]) for k in ends])
                heads = np.full(len(ends), index[s.label.gesture])
                prob = clf.predict_proba(summary_inputs(x, heads, len(dm.gestures)))[:, 1]
                for k, p in zip(ends, prob, strict=True):
                    trace[k - 1 :] = p
            traces.append(trace)
    return traces


def hgb_trailing_traces(
    cfg: DictConfig, clf: Any, dm: ErrorDataModule, split: str, window: int, trailing: int
) -> list[np.ndarray]:
    """:func:`hgb_push_traces` with ``model.trailing_window``: at each window push inside a
    labelled segment the classifier reads :func:`trailing_inputs` of the ``trailing`` trial
    frames up to the push (across the segment's start) and the frames since the segment began;
    the value held until the next push, 0 before the first. The split's segments in order."""
    traces = []
    index = {g: i for i, g in enumerate(dm.gestures)}
    with threadpool_limits(limits=cfg.get("threads") or None):
        for trial in dm.splits[split]:
            feats = dm.scaled(trial)
            for s in trial.error_labels or []:
                if s.gesture not in index:
                    continue
                first = s.start - 1
                trace = np.zeros(s.end - first, np.float64)
                ends = [f for f in range(first, s.end) if (f + 1) % window == 0]
                if ends:
                    x = trailing_inputs(
                        [feats[max(f + 1 - trailing, 0) : f + 1] for f in ends],
                        [f - first + 1 for f in ends],
                        [index[s.gesture]] * len(ends),
                        len(dm.gestures),
                    )
                    for f, p in zip(ends, clf.predict_proba(x)[:, 1], strict=True):
                        trace[f - first :] = p
                traces.append(trace)
    return traces


def trailing_of(cfg: DictConfig) -> int | None:
    """errors_hgb online's ``model.trailing_window`` (None: the gesture so far alone)."""
    trailing = cfg.model.get("trailing_window")
    return int(trailing) if trailing else None


def window_of(cfg: DictConfig) -> int | None:
    """errors_hgb's ``model.online_window`` (None: each segment judged whole)."""
    window = cfg.model.get("online_window")
    return int(window) if window else None


def _run_baseline(cfg: DictConfig, dm: ErrorDataModule) -> tuple[dict[str, Any], Any]:
    name = str(cfg.model.name)
    choose = choose_split(dm)
    if name == HGB_ERRORS_MODEL and cfg.model.get("boundary_jitter") and not window_of(cfg):
        raise ConfigError(
            "model.boundary_jitter is errors_hgb's online mode's (model.online_window); "
            "the segment mode judges the transcript's segments"
        )
    if name == HGB_ERRORS_MODEL and cfg.model.get("trailing_window") and not window_of(cfg):
        raise ConfigError(
            "model.trailing_window is errors_hgb's online mode's (model.online_window); "
            "the segment mode judges the transcript's segments whole"
        )
    if name == HGB_ERRORS_MODEL and cfg.model.get("linear_weight") and window_of(cfg):
        raise ConfigError(
            "model.linear_weight is errors_hgb's segment mode's (its statistics need the whole "
            "segment); the online mode (model.online_window) is HGB alone: set "
            "model.linear_weight=0"
        )
    if name == PRIOR_MODEL:
        probs = {k: prior_probabilities(dm, k) for k in (choose, "test")}
        predict = None
    elif window_of(cfg):
        return _run_hgb_online(cfg, dm, window_of(cfg))
    elif cfg.model.get("threshold_on", "val") == "users":
        threshold, prob, predict = hgb_user_folds(
            cfg, cfg.model.classifier, dm, linear_average(cfg)
        )
        return {"threshold": threshold, "chosen_on": "users", "probs": prob}, predict
    else:
        probs, predict = hgb_probabilities(
            cfg, cfg.model.classifier, dm, (choose, "test"), linear_average(cfg)
        )
    threshold = best_f1_threshold(probs[choose], _labels(dm.segments[choose]))
    return {"threshold": threshold, "chosen_on": choose, "probs": probs["test"]}, predict


def _alarms(
    chosen: list[np.ndarray], test: list[np.ndarray], dm: ErrorDataModule, choose: str, share: float
) -> dict[str, Any]:
    """Decision threshold (at the gestures' ends) and alarm threshold (at most ``share`` of the
    normal gestures flagged) chosen on ``choose``'s traces, the test traces scored."""
    chosen_labels = _labels(dm.segments[choose])
    end_threshold = best_f1_threshold(np.array([t[-1] for t in chosen]), chosen_labels)
    alarm = alarm_threshold(chosen, chosen_labels.tolist(), share)
    alarms = alarm_scores(test, _labels(dm.segments["test"]).tolist(), alarm)
    train_alarms = alarm_scores(chosen, chosen_labels.tolist(), alarm)
    return {
        "threshold": end_threshold,
        "alarm_threshold": alarm,
        "chosen_on": choose,
        "probs": np.array([t[-1] for t in test]),
        "alarm_metrics": {
            **{f"alarm/{k}": v for k, v in alarms.items()},
            **{f"val_alarm/{k}": v for k, v in train_alarms.items()},
        },
        "traces": [t.tolist() for t in test],
    }


def _run_hgb_online(
    cfg: DictConfig, dm: ErrorDataModule, window: int
) -> tuple[dict[str, Any], Any]:
    """errors_hgb online (``model.online_window``): the classifier applied causally to the
    gesture so far at the window pushes (:func:`hgb_push_traces`); a segment's probability is
    the one it holds at its last frame; alarms as the online model's. ``model.trailing_window``:
    the classifier reads the trailing window instead (:func:`hgb_trailing_traces`). The latency
    probe: one push (one summary through the classifier)."""
    share = float(cfg.model.max_false_alarms)
    trailing = trailing_of(cfg)
    clf = _fit_hgb(cfg, cfg.model.classifier, dm, cfg.model.get("boundary_jitter"), trailing)
    choose = choose_split(dm)
    if trailing:
        chosen, test = (
            hgb_trailing_traces(cfg, clf, dm, k, window, trailing) for k in (choose, "test")
        )
    else:
        chosen, test = (hgb_push_traces(cfg, clf, dm, k, window) for k in (choose, "test"))
    example = _hgb_inputs(dm, "test")[:1]
    out = {**_alarms(chosen, test, dm, choose, share), "classifier": clf}
    return out, lambda: clf.predict_proba(example)


# ----- the segment network -----------------------------------------------------------------------
def _meta(cfg: DictConfig, dm: ErrorDataModule, data_hash: str) -> dict[str, Any]:
    return {
        **checkpoint_meta(cfg, dm, data_hash, "errors"),
        "gestures": list(dm.gestures),
        "modes": list(dm.modes),
        "length": dm.length,
    }


def _fit(
    cfg: DictConfig, dm: ErrorDataModule, module: L.LightningModule, fold_dir: Path, user: str
) -> tuple[L.LightningModule, dict[str, Any], list[Any]]:
    trainer, loggers = build_trainer(cfg, fold_dir, user, validated=bool(dm.fold.val))
    module, choice = fit_and_restore_best(trainer, module, dm)
    return module, choice, loggers


def _run_segment(
    cfg: DictConfig, dm: ErrorDataModule, fold_dir: Path, user: str, data_hash: str
) -> tuple[dict[str, Any], Any, dict[str, Any], list[Any]]:
    rate = float(_labels(dm.segments["train"]).mean())
    model_cfg = OmegaConf.masked_copy(cfg.model, [k for k in cfg.model if k != "blend"])
    blend = cfg.model.get("blend")
    weight = float(blend.weight) if blend is not None else 0.0
    if not 0.0 <= weight <= 1.0:
        raise ConfigError(f"model.blend.weight={weight}: a weight in [0, 1]")
    module = instantiate(model_cfg)(
        in_dim=dm.n_features,
        **dm.model_inputs(),
        blend=OmegaConf.to_container(blend, resolve=True) if blend is not None else {},
        error_rate=rate,
        meta=_meta(cfg, dm, data_hash),
    )
    module, choice, loggers = _fit(cfg, dm, module, fold_dir, user)
    choose = choose_split(dm)
    probs = {k: module.probabilities(dm.tensors(k))[0].numpy() for k in (choose, "test")}
    example = dm.tensors("test")[:1]
    with torch.inference_mode():
        predict = lambda: module(*example[:3])  # noqa: E731
    if weight > 0:
        hgb, hgb_predict = hgb_probabilities(cfg, blend.classifier, dm, (choose, "test"))
        probs = {k: (1.0 - weight) * p + weight * hgb[k] for k, p in probs.items()}
        net_predict = predict
        predict = lambda: (net_predict(), hgb_predict())  # noqa: E731
    threshold = best_f1_threshold(probs[choose], _labels(dm.segments[choose]))
    out = {"threshold": threshold, "chosen_on": choose, "probs": probs["test"]}
    return out, predict, choice, loggers


# ----- the online model --------------------------------------------------------------------------
def online_traces(module: OnlineErrorModule, trials: list[ErrorTrial]) -> list[np.ndarray]:
    """Per labelled segment (in the trials' order), P(erroneous) at each of its frames."""
    traces = []
    for t in trials:
        prob = module.frame_probabilities(
            torch.from_numpy(t.features), torch.from_numpy(t.gesture), torch.from_numpy(t.elapsed)
        ).numpy()
        traces += [prob[s.start - 1 : s.end] for s in t.segments]
    return traces


def _run_online(
    cfg: DictConfig, dm: ErrorDataModule, fold_dir: Path, user: str, data_hash: str
) -> tuple[dict[str, Any], Any, dict[str, Any], list[Any]]:
    rate = float(_labels(dm.segments["train"]).mean())
    module = instantiate(cfg.model)(
        in_dim=dm.n_features, **dm.model_inputs(), error_rate=rate, meta=_meta(cfg, dm, data_hash)
    )
    module, choice, loggers = _fit(cfg, dm, module, fold_dir, user)
    choose = choose_split(dm)
    chosen = online_traces(module, dm.error_trials(choose))
    test = online_traces(module, dm.error_trials("test"))
    extra = _alarms(chosen, test, dm, choose, float(cfg.model.max_false_alarms))
    t0 = dm.error_trials("test")[0]
    x = torch.from_numpy(t0.features[:1])[None]
    g = torch.from_numpy(t0.gesture[:1]).clamp(min=0)[None]
    e = torch.from_numpy(t0.elapsed[:1])[None]
    _, state = module(x, g, e)

    def step() -> Any:  # one frame, the state carried
        with torch.inference_mode():
            return module(x, g, e, state)

    return extra, step, choice, loggers


def run_fold(
    cfg: DictConfig, trials: list[Trial], user: str, fold_dir: Path, data_hash: str
) -> dict[str, Any]:
    target = str(cfg.model.get("_target_", ""))
    name = str(cfg.model.get("name") or MODEL_CLASSES.get(target, SEGMENT_MODEL))
    if name not in ERROR_MODELS:
        raise ConfigError(f"task=errors: model.name={name!r}; choose one of {ERROR_MODELS}")
    L.seed_everything(cfg.seed, workers=True, verbose=False)
    dm = build_error_datamodule(cfg, trials, user, sequences=name == ONLINE_MODEL)
    choice: dict[str, Any] = {"selected": "fit on the training trials"}
    if name in (PRIOR_MODEL, HGB_ERRORS_MODEL):
        out, predict = _run_baseline(cfg, dm)
        loggers = build_loggers(cfg, user)
    elif name == SEGMENT_MODEL:
        out, predict, choice, loggers = _run_segment(cfg, dm, fold_dir, user, data_hash)
    else:
        out, predict, choice, loggers = _run_online(cfg, dm, fold_dir, user, data_hash)
    scores, records = _score(dm, out["probs"], out["threshold"])
    # the fold's pooled scores are its metrics; per gesture and mode they go to "groups"
    metrics = {k: v for k, v in scores.items() if "/" not in k}
    groups = {k: v for k, v in scores.items() if "/" in k}
    metrics.update(out.get("alarm_metrics", {}))
    metrics["threshold"] = float(out["threshold"])
    if cfg.latency_windows and predict is not None:
        timing = measure_latency(predict, n_runs=int(cfg.latency_windows))
        metrics["ms_per_frame" if name == ONLINE_MODEL else "ms_per_segment"] = timing["p50_ms"]
    log_final(loggers, cfg, metrics, {})
    if "traces" in out:
        for record, trace in zip(records, out["traces"], strict=True):
            record["trace"] = [round(p, 5) for p in trace]
    result = {
        "held_out": user,
        "metrics": metrics,
        "model_selection": choice,
        "fold": fold_split(dm),
        "thresholds": {
            "decision": float(out["threshold"]),
            **({"alarm": float(out["alarm_threshold"])} if "alarm_threshold" in out else {}),
            "chosen_on": CHOSEN_ON.get(
                out["chosen_on"], f"{out['chosen_on']} trials of the training users"
            ),
        },
        "groups": groups,
        "gestures": list(dm.gestures),
        "modes": list(dm.modes),
        "segments": records,
    }
    if "classifier" in out:  # errors_hgb online: the stream's error stage
        meta = {**_meta(cfg, dm, data_hash), "model": name, "online_window": window_of(cfg)}
        if trailing_of(cfg):
            meta["trailing_window"] = trailing_of(cfg)
        save_hgb(fold_dir, out["classifier"], meta)
    if "alarm_threshold" in out:
        result["max_false_alarms"] = float(OmegaConf.select(cfg, "model.max_false_alarms"))
    return result
