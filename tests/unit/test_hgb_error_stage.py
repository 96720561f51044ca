"""The errors_hgb online classifier as the stream's error stage (:class:`HGBErrorStage`): step
by step it gives what ``task=errors`` computed offline (:func:`hgb_push_traces`), causally."""

from __future__ import annotations

import numpy as np
import pytest
from factories import compose_cfg
from sklearn.ensemble import HistGradientBoostingClassifier

from surgact.data.error_segments import ErrorDataModule
from surgact.data.features import frame_features
from surgact.data.synthetic import SyntheticSource
from surgact.experiment.tasks.errors import _hgb_inputs, _labels, hgb_push_traces
from surgact.runtime.error_stream import HGBErrorStage

pytestmark = pytest.mark.slow  # fits a (small) classifier
WINDOW = 30


@pytest.fixture(scope="module")
def fold():  # noqa: ANN201
    trials = SyntheticSource(users="BCD", trials_per_user=(2, 2)).load(["kinematics", "errors"])
    dm = ErrorDataModule(trials, ["k14"], list(range(1, 12)), "B")
    dm.setup()
    clf = HistGradientBoostingClassifier(max_iter=30, min_samples_leaf=3, early_stopping=False)
    clf.fit(_hgb_inputs(dm, "train"), _labels(dm.segments["train"]))
    meta = {
        "features": ["k14"],
        "gestures": list(dm.gestures),
        "online_window": WINDOW,
        "scaler_mean": dm.scaler.mean_.tolist(),
        "scaler_scale": dm.scaler.scale_.tolist(),
    }
    return dm, clf, meta


def _transcript(trial) -> np.ndarray:  # noqa: ANN001
    ids = np.asarray(trial.gestures, np.int64).copy()
    ids[~trial.labeled_mask()] = -1
    return ids


def _stepped(stage: HGBErrorStage, raw: np.ndarray, ids: np.ndarray, step: int) -> np.ndarray:
    stage.reset()
    out = [
        stage.probabilities(raw[i : i + step], ids[i : i + step]).copy()
        for i in range(0, len(ids), step)
    ]
    return np.concatenate(out)


@pytest.mark.parametrize("step", [WINDOW, 6])
def test_stage_steps_give_the_offline_push_traces(fold, step: int) -> None:  # noqa: ANN001
    """Window by window (a window recognizer) or block by block (a bounded one), with the
    transcript's gestures as the recognized ones: each test segment's frames get the offline
    run's trace; frames outside a segment with a head get 0."""
    dm, clf, meta = fold
    cfg = compose_cfg("task=errors", "model=errors_hgb", "features=k14")
    offline = hgb_push_traces(cfg, clf, dm, "test", WINDOW)
    stage = HGBErrorStage(clf, meta, ["k14"], step)
    i = 0
    for trial in dm.splits["test"]:
        ids = _transcript(trial)
        streamed = _stepped(stage, frame_features(trial, ["k14"]), ids, step)
        np.testing.assert_allclose(streamed, stage.recording(frame_features(trial, ["k14"]), ids))
        inside = np.zeros(len(ids), bool)
        for s in trial.error_labels:
            if s.gesture in dm.gestures:
                np.testing.assert_allclose(streamed[s.start - 1 : s.end], offline[i], atol=1e-6)
                inside[s.start - 1 : s.end] = True
                i += 1
        assert np.all(streamed[~inside] == 0.0)
    assert i == len(offline) and max(np.ptp(t) for t in offline) > 0


def test_stage_is_causal_and_a_new_gesture_restarts_it(fold) -> None:  # noqa: ANN001
    dm, clf, meta = fold
    trial = dm.splits["test"][0]
    raw, ids = frame_features(trial, ["k14"]), _transcript(trial)
    stage = HGBErrorStage(clf, meta, ["k14"], WINDOW)
    before = _stepped(stage, raw, ids, WINDOW)
    k = 4 * WINDOW  # frames from window 4 on changed: windows 0-3 keep their probabilities
    changed = raw.copy()
    changed[k:] = changed[k:][::-1] * 3.0 + 1.0
    after = _stepped(stage, changed, ids, WINDOW)
    np.testing.assert_array_equal(after[:k], before[:k])
    assert not np.allclose(after[k:], before[k:])
    # one gesture id over the whole trial: one summary from frame 0, never restarted
    one = np.full(len(ids), int(dm.gestures[0]))
    whole = _stepped(stage, raw, one, WINDOW)
    push = 3 * WINDOW - 1
    row = np.concatenate([stage_summary(stage, raw[: push + 1]), np.eye(len(dm.gestures))[0]])
    assert whole[push] == pytest.approx(clf.predict_proba(row[None])[0, 1])
    assert np.all(whole[: WINDOW - 1] == 0.0)


def stage_summary(stage: HGBErrorStage, raw: np.ndarray) -> np.ndarray:
    """The summary the stage reads: of the frames standardized with the fold's scaler."""
    from surgact.data.error_segments import frames_summary

    x = ((raw - stage.mean) / stage.scale).astype(np.float32)
    return frames_summary(x)


def test_stage_refuses_other_features(fold) -> None:  # noqa: ANN001
    from surgact.errors import ConfigError

    _, clf, meta = fold
    with pytest.raises(ConfigError, match="train the error detector on the recognizer's"):
        HGBErrorStage(clf, meta, ["k14", "c"], WINDOW)
