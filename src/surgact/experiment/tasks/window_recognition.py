"""End-to-end observed gestures: the fold's recognizer labels each observation window itself.

A prediction pair observes a span of frames (1 s: ``obs`` steps at 10 Hz); in end-to-end mode
its observed gestures are what the recognizer outputs for exactly that span at the span's last
frame, never labels that a later frame informed (``forecast.eval_spans``):

- a window model (``model=recognition``): applied to the span's own frames (tumbling windows of
  its size inside the span, the last one aligned to the span's end);
- a bounded-future offline model (``model=recognition_offline`` with a finite ``model.net.future``,
  e.g. 0): its whole-trial forward over the trial's frames up to the span's last one only, as if
  the trial ended there (what its stream gives when flushed at that frame): a frame block not
  complete at the span's end is padded with the span's last frame, and a label's future past
  the span's end is the forward's end padding. A whole-trial one (``future=null``) is refused: it is
  not real time. So is a future that would let the history (below) see past a span's end
  (``future + frame_step - 1`` > the span's frames: 24 frames at 1 s and 5 Hz).

Each trial's ``timeline`` (read only before a span, for the gesture history) is the recognizer's
own offline labeling: tumbling windows from the trial's first frame, or the whole trial (a
bounded-future model's label of a frame before a span then sees at most the span's frames).
"""

from __future__ import annotations

from typing import Any

import lightning as L
import numpy as np
import torch

from surgact.data import windows
from surgact.data.datamodule import PreparedTrial, prepare_trials
from surgact.data.forecast import WindowGestures, eval_spans
from surgact.data.trial import Trial
from surgact.errors import ConfigError
from surgact.models.recognition_offline import OfflineEnsemble


def is_bounded_offline(module: L.LightningModule) -> bool:
    """Whether the recognizer is a ``model=recognition_offline`` network (bounded future or not)."""
    return isinstance(getattr(module, "net", None), OfflineEnsemble)


def check_bounded_offline(module: L.LightningModule, length: int) -> None:
    """Refuse an offline recognizer that would see past an observation span of ``length``
    frames: a whole-trial one, or one whose history labels would (module doc)."""
    net = module.net
    future, step = net.members[0].future_frames, int(net.frame_step)
    if future is None:
        raise ConfigError(
            "task.recognition.model=recognition_offline: the recognizer's model.net.future is "
            "null (it sees the whole trial, not real time); end-to-end prediction needs a "
            "finite future, e.g. model.net.future=0 (task.recognition.overrides or .dir)"
        )
    if future + step - 1 > length:
        raise ConfigError(
            f"task.recognition: a recognition_offline recognizer with {future} frames of future "
            f"(frame_step {step}) would label the history before an observation window of "
            f"{length} frames from frames after its end; at most {length - step + 1} frames"
        )


def window_size(module: L.LightningModule, meta: dict[str, Any]) -> int:
    """Frames the recognizer labels together: its window (0: a bounded-future one's prefixes)."""
    if is_bounded_offline(module):
        return 0  # whole trials, or their prefixes
    return int(meta["window"])


def timeline(module: L.LightningModule, features: np.ndarray, size: int) -> np.ndarray:
    """Class indices ``[T]`` of a trial as the recognizer's own evaluation labels it."""
    x = torch.from_numpy(features)
    if is_bounded_offline(module):
        return module.frame_predictions(x[None])[0].numpy()
    starts = windows.eval_starts(len(features), size)
    labels = module.frame_predictions(torch.from_numpy(windows.cut(features, starts, size)))
    return windows.stitch(labels.numpy(), starts, len(features))


def window_model_spans(
    module: L.LightningModule, features: np.ndarray, starts: np.ndarray, length: int, size: int
) -> np.ndarray:
    """``[N, length]`` labels of the spans, each from its own frames only."""
    offsets = windows.eval_starts(length, size)
    index = (starts[:, None] + offsets[None, :]).reshape(-1)
    cut = torch.from_numpy(windows.cut(features, index, size))
    labels = module.frame_predictions(cut).numpy().reshape(len(starts), len(offsets), size)
    return np.stack([windows.stitch(v, offsets, length) for v in labels]).astype(np.int64)


def bounded_offline_spans(
    module: L.LightningModule, features: np.ndarray, starts: np.ndarray, length: int
) -> np.ndarray:
    """``[N, length]`` labels of the spans, each from the trial's frames up to its last one:
    the network's forward over that prefix (module doc)."""
    x = torch.from_numpy(features)[None]
    out = []
    for start in (int(s) for s in starts):
        end = start + length
        out.append(module.frame_predictions(x[:, :end])[0, start:end].numpy())
    return np.stack(out).astype(np.int64) if out else np.zeros((0, length), dtype=np.int64)


def normalized_trials(
    meta: dict[str, Any], trials: list[Trial], classes: list[int]
) -> list[PreparedTrial]:
    """The trials on the recognizer's features, scaled with its training-split scaler."""
    mean, scale = np.asarray(meta["scaler_mean"]), np.asarray(meta["scaler_scale"])
    prepared = prepare_trials(trials, list(meta["features"]), classes)
    for t in prepared:
        t.features = ((t.features - mean) / scale).astype(np.float32)
    return prepared


@torch.inference_mode()
def recognize_windows(
    module: L.LightningModule,
    meta: dict[str, Any],
    trials: list[Trial],
    classes: list[int],
    factor: int,
    obs: int,
    pred: int,
) -> tuple[dict[str, WindowGestures], dict[str, np.ndarray]]:
    """Recognized observed gestures of every trial (per observation window, and the timeline),
    with the ground-truth class indices of its labeled frames."""
    size = window_size(module, meta)
    length = obs * factor
    if is_bounded_offline(module):
        check_bounded_offline(module, length)
    if size > length:
        raise ConfigError(
            f"task.datamodule: an observation window of obs * downsample = {length} frames is "
            f"shorter than the recognizer's window of {size} frames; it cannot be labeled alone"
        )
    recognized, truth = {}, {}
    for t in normalized_trials(meta, trials, classes):
        if len(t.labels) < max(size, 1):
            continue  # too short for prediction too (obs + pred steps > one recognition window)
        starts, _ = eval_spans(len(t.labels), factor, obs, pred)
        if is_bounded_offline(module):
            spans = bounded_offline_spans(module, t.features, starts, length)
        else:
            spans = window_model_spans(module, t.features, starts, length, size)
        recognized[t.name] = WindowGestures(timeline(module, t.features, size), spans, starts)
        truth[t.name] = t.labels
    return recognized, truth


@torch.inference_mode()
def recognized_timelines(
    module: L.LightningModule, meta: dict[str, Any], trials: list[Trial], classes: list[int]
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Class indices ``[T]`` of every trial's labeled frames as the recognizer's own offline
    evaluation labels it (:func:`timeline`), with the ground truth: the observed gestures of
    training trials (``task.training_gestures``); a trial shorter than a window model's window
    is left out."""
    size = window_size(module, meta)
    labels, truth = {}, {}
    for t in normalized_trials(meta, trials, classes):
        if len(t.labels) >= max(size, 1):
            labels[t.name] = np.asarray(timeline(module, t.features, size), dtype=np.int64)
            truth[t.name] = t.labels
    return labels, truth


def observed_accuracy(recognized: dict[str, WindowGestures], truth: dict[str, np.ndarray]) -> float:
    """Accuracy (%) of the recognized labels the pairs observe (every span frame, 30 Hz)."""
    hits, total = 0, 0
    for name, observed in recognized.items():
        target = windows.cut(truth[name], observed.starts, observed.windows.shape[1])
        hits += int((observed.windows == target).sum())
        total += target.size
    return 100.0 * hits / max(total, 1)
