"""End-to-end online error detection: the gestures a fold's real-time recognizer recognized, not
the transcript's, drive the fold's online error detector (``model=errors_online``, or an
errors_hgb online run's classifier at each window push).

    python -m surgact.commands.errors_e2e --errors-run ERR --recognition-run REC --out FILE.json

For every fold both runs finished, with a window recognizer: the test trials'
per-frame gestures are the recognition run's recorded offline predictions (its fold record; a causal
recognizer's offline predictions are what it streams), -1 outside the transcript's span; the
error detector runs over each whole test trial in one causal pass
(:func:`surgact.runtime.error_stream.recording_probabilities`, what the stream gives window by
window).

A bounded-future offline recognizer (``model=recognition_offline`` with a finite
``model.net.future``) gives a frame's gesture ``lag`` frames late, so each test trial is
replayed through the live pipeline (:class:`~surgact.runtime.pipeline.StreamingPipeline` with
the errors run's fold beside it, the replay of ``surgact stream``): its gestures and error
probabilities are the stream's, and the probability a frame is scored with is the one the
stream held after that frame's push, its
:attr:`~surgact.runtime.pipeline.StreamingPipeline.newest_error` (:func:`newest_trace`: the
newest frame whose probability is out, block by block, the recognizer's lag included; 0 before
the first; the trial's last frame: after the flush), what an alarm reads live. A whole-trial
offline recognizer (``model.net.future=null``) is refused: it is not real time.

Each labelled segment (transcript boundaries, as in ``task=errors``) is scored with its
probability at its last frame (AUC, F1, balanced accuracy at the fold's decision threshold) and
frame by frame against the fold's alarm threshold (flagged before the end, false alarms, time to
alarm). A live value scores the gesture it is about: the stream's newest probability is that of
a frame ``lag`` or more frames back, and while that frame is still before the gesture's start
(its first second or so) the value is the gesture before's, so it counts as 0
(:func:`attributed`); ``carried_alarm/*`` are the alarm scores with those values counted too
(the scoring before). Both thresholds are those the errors run chose on its training users'
validation trials (its fold record): nothing of the test user reaches them. The same pass
with the transcript's gestures is scored beside, as a check of the path (it reproduces the
errors run's own scores).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from surgact.errors import ConfigError


def fold_thresholds(record: dict[str, Any]) -> tuple[float, float]:
    """The decision and alarm thresholds of an online errors fold record (chosen on its
    training users' trials: the record says where)."""
    thresholds = record.get("thresholds") or {}
    if "alarm" not in thresholds or "training users" not in str(thresholds.get("chosen_on")):
        raise ConfigError("not an online errors fold record with training-user thresholds")
    return float(thresholds["decision"]), float(thresholds["alarm"])


def recognized_ids(trial: Any, pred: list[int], classes: list[int]) -> np.ndarray:
    """Gesture ids ``[T]`` of a whole trial from a recognizer's predictions over its labelled
    frames (class indices), -1 elsewhere."""
    mask = trial.labeled_mask()
    if int(mask.sum()) != len(pred):
        raise ConfigError(
            f"{trial.name}: {len(pred)} recognized frames for {int(mask.sum())} labelled ones "
            "(the recognition run saw other data)"
        )
    ids = np.full(trial.n_frames, -1, np.int64)
    ids[mask] = np.asarray(classes, np.int64)[np.asarray(pred, np.int64)]
    return ids


def recognizer_future(recognition_run: Path, fold: str) -> int | None:
    """``model.net.future`` of a bounded-future recognition run's fold (None: another
    recognizer); a whole-trial offline recognizer is refused (ConfigError)."""
    from surgact.experiment.checkpoints import read_checkpoint
    from surgact.runtime.run_folder import fold_checkpoint

    path = fold_checkpoint(recognition_run, fold)
    if not path.is_file():
        raise ConfigError(f"{path}: no checkpoint (did fold {fold} of this run finish?)")
    net = read_checkpoint(path)["hyper_parameters"].get("net") or {}
    if not str(net.get("_target_", "")).startswith("surgact.models.recognition_offline."):
        return None
    if net.get("future") is None:
        raise ConfigError(
            f"{recognition_run}: a whole-trial offline recognizer (model.net.future=null) is not "
            "real time: train it with a finite model.net.future"
        )
    return int(net["future"])


def live_stream(
    recognition_run: Path, errors_run: Path, fold: str, trial: Any
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A test trial replayed through the live pipeline (recognizer + the errors run's
    detector): the gesture ids ``[T]`` and error probabilities ``[T]`` it returned (the
    trial's labelled frames, -1 / 0 elsewhere) and, per frame ``[T]``, the trial frame of the
    pipeline's ``newest_error`` after that frame's push (-1: none yet, and outside the
    labelled frames; the last labelled frame: after the flush)."""
    from surgact.commands.stream import load_trial
    from surgact.runtime.pipeline import StreamingPipeline

    pipe = StreamingPipeline.from_run(recognition_run, fold, errors_run=errors_run)
    features, positions = load_trial(recognition_run, fold, trial.name)
    frames = np.flatnonzero(trial.labeled_mask())
    if len(frames) != len(features):
        raise ConfigError(
            f"{trial.name}: {len(features)} replayed frames for {len(frames)} labelled ones "
            "(the recognition run saw other data)"
        )
    ids = np.full(trial.n_frames, -1, np.int64)
    prob = np.zeros(trial.n_frames)
    newest = np.full(trial.n_frames, -1, np.int64)
    pipe.reset()
    done = []
    for i in range(len(features)):
        result = pipe.push({"features": features[i], "positions": positions[i]})
        if result is not None:
            done.append(result)
        if pipe.newest_error is not None:
            newest[frames[i]] = frames[pipe.newest_error[0]]
    if (tail := pipe.flush()) is not None:
        done.append(tail)
        if pipe.newest_error is not None:
            newest[frames[-1]] = frames[pipe.newest_error[0]]
    for result in done:
        at = frames[result.start : result.start + len(result.gesture_ids)]
        ids[at], prob[at] = result.gesture_ids, result.error_probs
    if sum(len(r.gesture_ids) for r in done) != len(frames):
        raise ConfigError(f"{trial.name}: the stream did not return every frame")
    return ids, prob, newest


def newest_trace(prob: np.ndarray, newest: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """The error probability the stream held at each of ``frames``: that of its newest frame
    whose probability was out (``newest``, :func:`live_stream`), 0 before the first."""
    at = newest[frames]
    return np.where(at >= 0, prob[np.maximum(at, 0)], 0.0)


def held_probabilities(trial: Any, prob: np.ndarray, newest: np.ndarray) -> np.ndarray:
    """``[T]`` the error probability the stream held at each of the trial's labelled frames
    (:func:`newest_trace` of a :func:`live_stream` replay), 0 elsewhere."""
    frames = np.flatnonzero(trial.labeled_mask())
    held = np.zeros(trial.n_frames)
    held[frames] = newest_trace(prob, newest, frames)
    return held


def score_fold(
    graph: Any,
    meta: dict[str, Any],
    trials: list[Any],
    recognized: dict[str, np.ndarray],
    thresholds: tuple[float, float],
    live: dict[str, tuple[np.ndarray, np.ndarray]] | None = None,
    recognized_thresholds: tuple[float, float] | None = None,
) -> dict[str, Any]:
    """Scores of one fold's test trials with recognized and with transcript gestures
    (``live``: per trial the stream's error probabilities and its newest one at each frame,
    for the recognized pass; :func:`live_stream`; ``recognized_thresholds``: the recognized
    pass's, when chosen apart: :func:`replayed_thresholds`)."""
    from surgact.data.features import frame_features
    from surgact.metrics.errors import alarm_scores, error_scores, first_alarm
    from surgact.runtime.error_stream import recording_probabilities

    parts = [str(p) for p in meta["features"]]
    out: dict[str, Any] = {}
    for source in ("recognized", "transcript"):
        decision, alarm = (
            recognized_thresholds
            if source == "recognized" and recognized_thresholds is not None
            else thresholds
        )
        traces, carried, labels, gestures, segments = [], [], [], [], []
        for t in trials:
            ids = recognized[t.name] if source == "recognized" else transcript_ids(t)
            about = np.arange(t.n_frames)  # the frame each frame's probability is about
            if source == "recognized" and live is not None:
                prob = held_probabilities(t, *live[t.name])
                about = live[t.name][1]
            else:
                prob = recording_probabilities(graph, meta, frame_features(t, parts), ids)
            for s in t.error_labels or []:
                if s.gesture not in meta["gestures"]:
                    continue
                whole = prob[s.start - 1 : s.end]
                trace = attributed(whole, about[s.start - 1 : s.end], s.start - 1)
                traces.append(trace)
                carried.append(whole)
                labels.append(int(s.erroneous))
                gestures.append(int(s.gesture))
                segments.append(
                    {
                        "trial": t.name,
                        "gesture": int(s.gesture),
                        "start": s.start,
                        "end": s.end,
                        "label": int(s.erroneous),
                        "prob": float(trace[-1]),
                        "pred": int(trace[-1] >= decision),
                        "recognized_share": float(np.mean(ids[s.start - 1 : s.end] == s.gesture)),
                        "alarm_frame": first_alarm(trace, alarm),
                        "carried_alarm_frame": first_alarm(whole, alarm),
                    }
                )
        ends = np.array([tr[-1] for tr in traces])
        scores = error_scores(ends, np.array(labels), decision, np.array(gestures))
        scores.update({f"alarm/{k}": v for k, v in alarm_scores(traces, labels, alarm).items()})
        scores.update(
            {f"carried_alarm/{k}": v for k, v in alarm_scores(carried, labels, alarm).items()}
        )
        out[source] = {"metrics": scores, "segments": segments}
    return out


def attributed(trace: np.ndarray, about: np.ndarray, start: int) -> np.ndarray:
    """A gesture's probability trace (from trial frame ``start`` on) as it scores that
    gesture: a value about a frame before the gesture began (the stream's newest, ``about``,
    still in the gesture before: the recognizer's lag) is 0, neither an alarm about this
    gesture nor its score."""
    return np.where(np.asarray(about) >= start, trace, 0.0)


def live_traces(
    recognition_run: Path, errors_run: Path, fold: str, trials: list[Any], gestures: list[int]
) -> tuple[list[np.ndarray], list[int]]:
    """Per labelled segment (of a gesture with a head) of ``trials``, replayed live
    (:func:`live_stream`): its probability trace as the recognized pass scores it
    (:func:`held_probabilities`, :func:`attributed`), and its label."""
    traces, labels = [], []
    for t in trials:
        _, prob, newest = live_stream(recognition_run, errors_run, fold, t)
        held = held_probabilities(t, prob, newest)
        for s in t.error_labels or []:
            if s.gesture in gestures:
                a = s.start - 1
                traces.append(attributed(held[a : s.end], newest[a : s.end], a))
                labels.append(int(s.erroneous))
    return traces, labels


def replayed_thresholds(
    threshold_run: Path,
    errors_run: Path,
    fold: str,
    record: dict[str, Any],
    trials: dict[str, Any],
    gestures: list[int],
) -> dict[str, Any]:
    """The recognized pass's thresholds chosen on recognized gestures: the errors fold's
    validation trials (training users only) replayed live through ``threshold_run``'s fold, a
    bounded-future recognizer that did not train on them (``task.datamodule.val=trial``, the
    same validation trials); decision: the highest F1 at the gestures' ends; alarm: the lowest
    flagging at most the errors run's ``max_false_alarms`` of their normal gestures."""
    from surgact.experiment.run_folder import RunFolder
    from surgact.metrics.errors import alarm_threshold, best_f1_threshold

    val = [str(n) for n in record["fold"].get("val") or []]
    if not val:
        raise ConfigError(f"fold {fold}: the errors run has no validation trials to replay")
    folder = RunFolder(threshold_run)
    if not folder.fold_record(fold).is_file():
        raise ConfigError(f"--threshold-recognition-run {threshold_run}: no fold {fold}")
    rec = folder.read_fold(fold)
    if rec["held_out"] != fold or list(rec["fold"]["test"]) != list(record["fold"]["test"]):
        raise ConfigError(f"fold {fold}: the threshold recognizer tests other trials")
    seen = sorted(set(val) & set(rec["fold"]["train"]))
    if seen:
        raise ConfigError(
            f"--threshold-recognition-run {threshold_run}: fold {fold} trained on the errors "
            f"run's validation trials {seen}: train it with task.datamodule.val=trial"
        )
    if recognizer_future(threshold_run, fold) is None:
        raise ConfigError(
            f"--threshold-recognition-run {threshold_run}: not a bounded-future recognizer"
        )
    traces, labels = live_traces(
        threshold_run, errors_run, fold, [trials[n] for n in val], gestures
    )
    if "max_false_alarms" not in record:
        raise ConfigError(f"fold {fold}: the errors fold record has no max_false_alarms")
    share = float(record["max_false_alarms"])
    ends = np.array([t[-1] for t in traces])
    return {
        "decision": best_f1_threshold(ends, np.array(labels)),
        "alarm": alarm_threshold(traces, labels, share),
        "chosen_on": (
            f"live replays of the training users' validation trials {val} through "
            f"{threshold_run} fold {fold} (not trained on them)"
        ),
    }


def transcript_ids(trial: Any) -> np.ndarray:
    """The transcript's gesture ids ``[T]``, -1 outside its segments (as the training saw)."""
    ids = np.asarray(trial.gestures, np.int64).copy()
    ids[~trial.labeled_mask()] = -1
    return ids


def evaluate(
    errors_run: Path, recognition_run: Path, threshold_run: Path | None = None
) -> dict[str, Any]:
    from surgact.data.features import modalities_for
    from surgact.experiment.run_folder import RunFolder
    from surgact.runtime.error_stream import error_stage_model
    from surgact.runtime.run_folder import run_header
    from surgact.utils.registry import build_source

    err_folder, rec_folder = RunFolder(errors_run), RunFolder(recognition_run)
    folds = sorted(err_folder.finished_folds())
    folds = [f for f in folds if rec_folder.fold_record(f).is_file()]
    if not folds:
        raise ConfigError(f"{errors_run} and {recognition_run}: no fold both finished")
    header = run_header(errors_run, folds[0])
    config = header["config"]
    source = build_source(config["data"], f"{header['_path']}: config.data")
    parts = list(config["features"]["parts"])
    trials = {t.name: t for t in source.load([*modalities_for(parts), "errors"])}
    report: dict[str, Any] = {
        "errors_run": str(errors_run),
        "recognition_run": str(recognition_run),
    }
    report["folds"] = {}
    for fold in folds:
        record = err_folder.read_fold(fold)
        rec = rec_folder.read_fold(fold)
        if rec["held_out"] != fold or list(rec["fold"]["test"]) != list(record["fold"]["test"]):
            raise ConfigError(f"fold {fold}: the two runs test different trials")
        graph, meta, _ = error_stage_model(errors_run, fold)
        classes = (
            [int(c) for c in rec["classes"]] if "classes" in rec else config["data"]["classes"]
        )
        test = [trials[n] for n in record["fold"]["test"]]
        live = None
        future = recognizer_future(recognition_run, fold)
        if future is None:
            recognized = {
                t.name: recognized_ids(t, rec["predictions"][t.name]["pred"], classes) for t in test
            }
        else:
            streams = {t.name: live_stream(recognition_run, errors_run, fold, t) for t in test}
            recognized = {name: s[0] for name, s in streams.items()}
            live = {name: s[1:] for name, s in streams.items()}
        chosen = None
        if threshold_run is not None:
            if live is None:
                raise ConfigError("--threshold-recognition-run needs a bounded-future recognizer")
            chosen = replayed_thresholds(
                threshold_run, errors_run, fold, record, trials, [int(g) for g in meta["gestures"]]
            )
        pair = None if chosen is None else (float(chosen["decision"]), float(chosen["alarm"]))
        scored = score_fold(graph, meta, test, recognized, fold_thresholds(record), live, pair)
        scored["recognizer_future"] = future
        scored["thresholds"] = record["thresholds"]
        if chosen is not None:
            scored["recognized_thresholds"] = chosen
        scored["errors_run_auc"] = record["metrics"].get("auc")
        report["folds"][fold] = scored
    return report


def pooled_alarms(segments: list[dict[str, Any]], prefix: str = "alarm") -> dict[str, float]:
    """Alarm scores over the segments of several folds (each at its own fold's threshold;
    ``prefix`` ``carried_alarm``: the values about the gesture before counted too)."""
    from surgact.data.trial import FPS

    key = f"{prefix}_frame"
    err = [s for s in segments if s["label"]]
    norm = [s for s in segments if not s["label"]]
    hit = [s for s in err if s[key] is not None]
    return {
        f"{prefix}/flagged": len(hit) / len(err) if err else float("nan"),
        f"{prefix}/false_alarms": (
            sum(s[key] is not None for s in norm) / len(norm) if norm else float("nan")
        ),
        f"{prefix}/alarm_ms": float(np.mean([s[key] * 1000.0 / FPS for s in hit]))
        if hit
        else float("nan"),
        f"{prefix}/alarm_share": float(
            np.mean([(s[key] + 1) / (s["end"] - s["start"] + 1) for s in hit])
        )
        if hit
        else float("nan"),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="errors_e2e", description=__doc__.split("\n")[0])
    parser.add_argument(
        "--errors-run", required=True, help="a model=errors_online or errors_hgb online run"
    )
    parser.add_argument("--recognition-run", required=True, help="a causal recognition run")
    parser.add_argument("--out", required=True, help="the report (JSON)")
    parser.add_argument(
        "--threshold-recognition-run",
        help="choose the recognized pass's thresholds on the errors run's validation trials "
        "replayed through this bounded-future recognition run (task.datamodule.val=trial: it "
        "did not train on them); default: the errors run's, chosen on transcript gestures",
    )
    args = parser.parse_args(argv)
    from surgact.metrics.errors import pooled_scores
    from surgact.utils.provenance import provenance, refuse_existing, write_json_atomic

    refuse_existing([args.out])
    threshold_run = args.threshold_recognition_run
    report = evaluate(
        Path(args.errors_run),
        Path(args.recognition_run),
        Path(threshold_run) if threshold_run else None,
    )
    report["provenance"] = provenance()
    for source in ("recognized", "transcript"):
        segs = [s for f in report["folds"].values() for s in f[source]["segments"]]
        report[f"pooled_{source}"] = {
            **pooled_scores(segs),
            **pooled_alarms(segs),
            **pooled_alarms(segs, "carried_alarm"),
        }
        for fold, f in report["folds"].items():
            m = f[source]["metrics"]
            print(
                f"{source:<10} fold {fold}: AUC {m['auc']:.3f} F1 {m['f1']:.3f} flagged "
                f"{m['alarm/flagged']:.2f} false alarms {m['alarm/false_alarms']:.2f} "
                f"alarm {m['alarm/alarm_ms']:.0f} ms"
            )
        pooled = report[f"pooled_{source}"]
        print(
            f"{source:<10} pooled AUC {pooled['auc']:.3f} F1 {pooled['f1']:.3f} flagged "
            f"{pooled['alarm/flagged']:.2f} false alarms {pooled['alarm/false_alarms']:.2f} "
            f"(values about the gesture before counted: {pooled['carried_alarm/flagged']:.2f} / "
            f"{pooled['carried_alarm/false_alarms']:.2f})"
        )
    write_json_atomic(args.out, report)
    return 0


if __name__ == "__main__":
    from surgact.errors import SurgactError, report

    try:
        raise SystemExit(main())
    except SurgactError as error:  # bad runs or arguments: one line each, no traceback
        report(error)
        raise SystemExit(2) from None
