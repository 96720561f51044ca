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


def reference_probabilities(stage: HGBErrorStage, raw: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """What the stage computed before it kept running statistics and flattened the trees, frame
    by frame: at each window push the summary of the gesture's frames so far
    (:func:`frames_summary` over all of them), its one-hot, ``predict_proba``."""
    from surgact.data.error_segments import frames_summary, summary_inputs

    x = np.zeros(raw.shape, np.float32)  # the stage's normalization, rounded as it rounds
    np.subtract(raw, stage.mean, out=x)
    np.divide(x, stage.scale, out=x)
    out, current, kept, p = np.zeros(len(ids)), -1, [], 0.0
    for i, gid in enumerate(ids.tolist()):
        if gid != current:
            current, kept, p = gid, [], 0.0
        head = int(stage.heads[gid]) if gid >= 0 else -1
        if head >= 0:
            kept.append(x[i])
            if (i + 1) % stage.window == 0:
                row = summary_inputs(frames_summary(np.stack(kept))[None], [head], stage.n_heads)
                p = float(stage.classifier.predict_proba(row)[0, 1])
        out[i] = p
    return out


def _gesture_runs(trial, fold_gestures, rng: np.random.Generator) -> np.ndarray:  # noqa: ANN001
    """Gesture ids over a trial's frames with short and long runs (up to 700 frames: the
    stage's buffers grow), gestures without a head (7) and unlabeled frames (-1)."""
    ids, n = [], len(trial.gestures)
    choices = [*fold_gestures, 7, -1]
    while len(ids) < n:
        ids += [int(rng.choice(choices))] * int(rng.choice([1, 3, 29, 31, 95, 700]))
    return np.asarray(ids[:n], np.int64)


@pytest.mark.parametrize("step", [1, 6, 30, 37])
def test_stage_gives_the_reference_path_bit_for_bit(fold, step: int) -> None:  # noqa: ANN001
    """The running statistics and the flattened trees give what frames_summary and
    predict_proba gave, to the last bit: steps of a frame, a block, a window and an odd size,
    gesture ids with runs short and long, without a head and unlabeled."""
    dm, clf, meta = fold
    stage = HGBErrorStage(clf, meta, ["k14"], step)
    assert stage.forest is not None, stage.forest_note
    rng = np.random.default_rng(step)
    pushes = 0
    for trial in dm.splits["test"] + dm.splits["train"][:2]:
        raw = frame_features(trial, ["k14"])
        for ids in (_transcript(trial), _gesture_runs(trial, dm.gestures, rng)):
            expected = reference_probabilities(stage, raw, ids)
            np.testing.assert_array_equal(_stepped(stage, raw, ids, step), expected)
            pushes += len(np.unique(expected))
    assert pushes > 20


@pytest.mark.parametrize("ahead", [0, 1, 2])
def test_blocks_given_before_their_labels_give_the_reference(fold, ahead: int) -> None:  # noqa: ANN001
    """As beside a bounded recognizer: each 6-frame block's frames come in (set_frames) before
    its one label (labeled): right before it, or after the next block's frames (``ahead``
    1: the earlier block run ahead is undone) or mixed with general steps (2). A block
    holding a window push is run ahead as the current gesture's; its label continuing the
    gesture or starting another (then undone), the values are the reference's, bit for bit."""
    dm, clf, meta = fold
    stage = HGBErrorStage(clf, meta, ["k14"], 6)
    rng = np.random.default_rng(ahead)
    for trial in dm.splits["test"]:
        raw = frame_features(trial, ["k14"])
        n = len(raw) // 6 * 6
        for ids in (_transcript(trial), _gesture_runs(trial, dm.gestures, rng)):
            ids = np.repeat(ids[:n:6], 6)  # a block's frames share one label
            stage.reset()
            out = []
            for i in range(0, n, 6):
                stage.set_frames(raw[i : i + 6])
                if ahead == 1 and i + 12 <= n and rng.random() < 0.3:
                    stage.set_frames(raw[i + 6 : i + 12])  # another block's frames came in
                    stage.set_frames(raw[i : i + 6])
                if ahead == 2 and rng.random() < 0.3:
                    out.append(stage.labeled(ids[i : i + 6].copy()).copy())
                else:
                    out.append(stage.labeled(int(ids[i])).copy())
            np.testing.assert_array_equal(
                np.concatenate(out), reference_probabilities(stage, raw[:n], ids)
            )


def test_flat_forest_gives_predict_proba_bit_for_bit(fold) -> None:  # noqa: ANN001
    """On probe rows at every split's edge, random rows and rows below / above every threshold;
    a row with a NaN (a missing value) is left to the classifier."""
    from surgact.runtime.hgb_forest import flat_forest, probe_rows

    _, clf, _ = fold
    forest, note = flat_forest(clf)
    assert forest is not None, note
    rng = np.random.default_rng(0)
    rows = np.concatenate(
        [
            probe_rows(forest, 500, seed=3),
            rng.standard_normal((500, forest.n_features)).astype(np.float32) * 3,
        ]
    )
    got = np.asarray([forest.probability(r) for r in rows])
    np.testing.assert_array_equal(got, clf.predict_proba(rows)[:, 1])
    assert len(np.unique(got)) > 100
    rows[0, 3] = np.nan
    assert forest.probability(rows[0]) is None


def test_flat_forest_of_single_leaves_and_missing_values() -> None:
    """Trees of a single leaf (no split allowed) and splits that learnt where missing values
    go: the flattened trees agree with predict_proba; a row with a NaN is left to it."""
    from surgact.runtime.hgb_forest import flat_forest

    rng = np.random.default_rng(1)
    x = rng.standard_normal((300, 5)).astype(np.float32)
    y = (x[:, 0] + 0.3 * rng.standard_normal(300) > 0).astype(int)
    leaves = HistGradientBoostingClassifier(max_iter=5, min_samples_leaf=200).fit(x, y)
    assert all(len(t[0].nodes) == 1 for t in leaves._predictors)
    x[rng.random(300) < 0.2, 1] = np.nan
    missing = HistGradientBoostingClassifier(max_iter=40, max_depth=3, min_samples_leaf=5)
    missing.fit(x, y)
    finite = x[~np.isnan(x).any(1)]
    for clf in (leaves, missing):
        forest, note = flat_forest(clf)
        assert forest is not None, note
        got = np.asarray([forest.probability(r) for r in finite])
        np.testing.assert_array_equal(got, clf.predict_proba(finite)[:, 1])
    assert forest.probability(x[np.isnan(x).any(1)][0]) is None


def test_a_classifier_it_cannot_flatten_is_asked_as_before(fold) -> None:  # noqa: ANN001
    """Multiclass, categorical features, or no trees where scikit-learn kept them: no forest,
    the reason said, and the stage calls predict_proba (the same values)."""
    from surgact.runtime.hgb_forest import flat_forest

    dm, clf, meta = fold
    rng = np.random.default_rng(2)
    x = rng.standard_normal((200, 3))
    three = HistGradientBoostingClassifier(max_iter=5).fit(x, rng.integers(0, 3, 200))
    assert "binary" in flat_forest(three)[1]
    x[:, 2] = rng.integers(0, 4, 200)
    cat = HistGradientBoostingClassifier(max_iter=5, categorical_features=[2])
    assert "categorical" in flat_forest(cat.fit(x, rng.integers(0, 2, 200)))[1]

    class Wrapped:  # the fitted classifier behind an object without its private attributes
        def predict_proba(self, rows: np.ndarray) -> np.ndarray:
            return clf.predict_proba(rows)

    stage = HGBErrorStage(Wrapped(), meta, ["k14"], WINDOW)
    assert stage.forest is None and "_predictors" in stage.forest_note
    trial = dm.splits["test"][0]
    raw, ids = frame_features(trial, ["k14"]), _transcript(trial)
    np.testing.assert_array_equal(
        _stepped(stage, raw, ids, WINDOW), reference_probabilities(stage, raw, ids)
    )


def test_threads_limit_only_the_classifiers_own_calls(fold) -> None:  # noqa: ANN001
    """``threads`` limits OpenMP around the classifier's calls and puts the caller's limit
    back: constructing a stage (and running it) leaves the process's limit as it was."""
    from threadpoolctl import threadpool_info, threadpool_limits

    dm, clf, meta = fold

    def openmp() -> list[int]:
        return [i["num_threads"] for i in threadpool_info() if i["user_api"] == "openmp"]

    seen: list[list[int]] = []

    class Counted:  # predict_proba notes the OpenMP limit it runs under
        def predict_proba(self, rows: np.ndarray) -> np.ndarray:
            seen.append(openmp())
            return clf.predict_proba(rows)

    trial = dm.splits["test"][0]
    raw, ids = frame_features(trial, ["k14"]), _transcript(trial)
    with threadpool_limits(limits=3, user_api="openmp"):
        assert openmp() and set(openmp()) == {3}
        stage = HGBErrorStage(clf, meta, ["k14"], WINDOW, threads=1)
        _stepped(stage, raw, ids, WINDOW)
        assert set(openmp()) == {3}
        counted = HGBErrorStage(Counted(), meta, ["k14"], WINDOW, threads=1)
        _stepped(counted, raw, ids, WINDOW)
        assert seen and all(set(s) == {1} for s in seen)
        assert set(openmp()) == {3}


def test_stage_normalizes_frames_as_the_offline_run(fold) -> None:  # noqa: ANN001
    """The frames the stage keeps are the data module's standardized frames to the last bit
    (StandardScaler.transform in float32), so its summaries are the offline run's."""
    dm, clf, meta = fold
    stage = HGBErrorStage(clf, meta, ["k14"], WINDOW)
    for trial in dm.splits["test"]:
        raw = frame_features(trial, ["k14"])
        stage.reset()
        stage.probabilities(raw, np.full(len(raw), int(dm.gestures[0]), np.int64))
        np.testing.assert_array_equal(stage._gesture[: len(raw)], dm.scaled(trial))


@pytest.mark.parametrize("width", [1, 2, 3, 14, 38, 76])
def test_running_summary_is_frames_summary_bit_for_bit(width: int) -> None:
    """The row a push gives the classifier is summary_inputs(frames_summary(...)) of the
    gesture's frames so far, for frames of any width (the running sum adds row after row as
    numpy's mean over the frames does; one column numpy sums pairwise: summed at the push)."""
    from surgact.data.error_segments import frames_summary, summary_inputs

    rows: list[np.ndarray] = []

    class Rows:  # no trees to flatten: the stage asks it, with the row
        def predict_proba(self, row: np.ndarray) -> np.ndarray:
            rows.append(row[0].copy())
            return np.array([[0.5, 0.5]])

    rng = np.random.default_rng(width)
    meta = {
        "features": ["k14"],
        "gestures": [1, 2],
        "online_window": 7,
        "scaler_mean": rng.normal(0, 1, width).tolist(),
        "scaler_scale": rng.uniform(0.01, 2, width).tolist(),
    }
    stage = HGBErrorStage(Rows(), meta, ["k14"], 5)
    raw = (rng.normal(0, 3, (1500, width)) * rng.uniform(0.01, 100, width)).astype(np.float32)
    ids = np.repeat([1, 2, 1], [40, 1300, 160])
    _stepped(stage, raw, ids, 5)
    x = np.zeros_like(raw)
    np.subtract(raw, stage.mean, out=x)
    np.divide(x, stage.scale, out=x)
    expected = []
    for i in range(6, len(ids), 7):
        start = max(j for j in (0, 40, 1340) if j <= i)
        head = int(ids[i]) - 1
        expected.append(summary_inputs(frames_summary(x[start : i + 1])[None], [head], 2)[0])
    assert len(rows) == len(expected) > 200
    np.testing.assert_array_equal(np.stack(rows), np.stack(expected))


def _long_gestures(stage: HGBErrorStage, gestures, n: int, rng) -> tuple:  # noqa: ANN001
    """Random raw frames ``[n, D]`` about the fold's scaler, one feature nearly constant (a
    large mean, a tiny spread) and one constant, with gesture ids in runs of 600 to 2400 frames
    (beyond :data:`RUNNING_STD_FROM`)."""
    d = len(stage.mean)
    raw = (stage.mean + stage.scale * rng.standard_normal((n, d)) * 0.7).astype(np.float32)
    raw[:, 1] = stage.mean[1] + 50.0 * stage.scale[1] + rng.standard_normal(n) * 1e-3
    raw[:, 2] = stage.mean[2]
    ids: list[int] = []
    while len(ids) < n:
        ids += [int(rng.choice(gestures))] * int(rng.integers(600, 2400))
    return raw, np.asarray(ids[:n], np.int64)


@pytest.mark.parametrize("step", [30, 6])
def test_long_gestures_give_the_reference_bit_for_bit_from_running_sums(fold, step: int) -> None:  # noqa: ANN001
    """Gestures of thousands of frames, fed window by window or block by block: from
    RUNNING_STD_FROM frames on a push bounds the standard deviation from running sums (it
    reads only the frames since the last push) and falls back to reading every frame only
    where a split's cut lies within the bounds; the values are frames_summary + predict_proba's
    (hgb_push_traces' summaries), bit for bit."""
    from surgact.runtime.error_stream import RUNNING_STD_FROM

    dm, clf, meta = fold
    stage = HGBErrorStage(clf, meta, ["k14"], step)
    assert stage.forest is not None and len(stage._std_cut) > 0
    counts = {"exact": 0, "long": 0}
    exact = stage._exact_std

    def counted(n: int) -> None:
        counts["exact"] += n >= RUNNING_STD_FROM
        exact(n)

    stage._exact_std = counted
    rng = np.random.default_rng(step)
    raw, ids = _long_gestures(stage, dm.gestures, 9000, rng)
    expected = reference_probabilities(stage, raw, ids)
    np.testing.assert_array_equal(_stepped(stage, raw, ids, step), expected)
    run = np.concatenate([[0], np.flatnonzero(ids[1:] != ids[:-1]) + 1])
    starts = np.repeat(run, np.diff(np.append(run, len(ids))))
    pushes = (np.arange(len(ids)) + 1) % WINDOW == 0
    counts["long"] = int(np.sum(pushes & (np.arange(len(ids)) - starts + 1 >= RUNNING_STD_FROM)))
    assert counts["long"] > 100 and counts["exact"] < counts["long"] / 2
    assert len(np.unique(expected)) > 20


def test_blocks_run_ahead_and_undone_in_long_gestures_give_the_reference(fold) -> None:  # noqa: ANN001
    """Beside a bounded recognizer (6-frame blocks given before their labels, a block holding
    a push run ahead, undone when another block's frames come in first or when its labels come
    as an array): the running sums are undone with the rest, the values the reference's bit
    for bit."""
    dm, clf, meta = fold
    stage = HGBErrorStage(clf, meta, ["k14"], 6)
    rng = np.random.default_rng(5)
    raw, ids = _long_gestures(stage, dm.gestures, 6000, rng)
    ids = np.repeat(ids[::6], 6)[: len(ids)]
    x = np.zeros_like(raw)  # the frames the stage keeps
    np.subtract(raw, stage.mean, out=x)
    np.divide(x, stage.scale, out=x)
    stage.reset()
    out, undone, checked = [], 0, 0
    for i in range(0, len(ids), 6):
        stage.set_frames(raw[i : i + 6])
        if i + 12 <= len(ids) and rng.random() < 0.2:
            stage.set_frames(raw[i + 6 : i + 12])  # another block's frames came in
            stage.set_frames(raw[i : i + 6])
        undone += stage._ahead is not None
        if rng.random() < 0.3:
            out.append(stage.labeled(ids[i : i + 6].copy()).copy())
        else:
            out.append(stage.labeled(int(ids[i])).copy())
        start = i + 6 - stage._n  # the current gesture's first frame
        if stage._m:  # the running sums: of its first _m frames, none counted twice
            kept = x[start : start + stage._m].astype(np.float64)
            np.testing.assert_allclose(stage._sums, [kept.sum(0), (kept**2).sum(0)], rtol=1e-9)
            checked += 1
    assert undone > 100 and checked > 100
    np.testing.assert_array_equal(np.concatenate(out), reference_probabilities(stage, raw, ids))


@pytest.mark.parametrize("seed", range(4))
def test_running_bounds_hold_np_std(fold, seed: int) -> None:  # noqa: ANN001
    """The float32 value np.std gives (frames_summary's) lies within the bounds a push draws
    from the running float64 sums, at every push of long gestures: features spread, nearly
    constant about a large mean, and constant; a window and single frames at a time."""
    from surgact.data.error_segments import frames_summary

    dm, clf, meta = fold
    rng = np.random.default_rng(seed)
    stage = HGBErrorStage(clf, meta, ["k14"], 30)
    raw, _ = _long_gestures(stage, dm.gestures, 3000, rng)
    raw *= np.float32(10.0 ** rng.integers(-3, 4))
    x = np.zeros_like(raw)
    np.subtract(raw, stage.mean, out=x)
    np.divide(x, stage.scale, out=x)
    stage.reset()
    d, checked = len(stage.mean), 0
    for n in range(1, len(x) + 1):
        stage._run(x[n - 1 : n], np.zeros(1), int(dm.gestures[0]))  # (the pushes it makes too)
        if n % 97 == 0 or n == len(x):
            stage._bounded_std(n)
            summary = frames_summary(x[:n])
            mean, std = summary[:d], summary[d : 2 * d]
            low, high = stage._bounds32
            assert np.all(low <= std) and np.all(std <= high), n
            spread = std > 1e-2 * np.abs(mean)  # there as tight as the rounding it bounds
            assert spread.sum() >= d - 3
            assert np.all((high - low)[spread] <= 2 * (n + 16) * 2.0**-24 * std[spread])
            checked += 1
    assert checked > 30


TRAILING = 45  # model.trailing_window: longer than a window, so pushes overlap


@pytest.fixture(scope="module")
def trailing_fold(fold):  # noqa: ANN001, ANN201
    """The fold's classifier refit with model.trailing_window (rows of jittered copies)."""
    from surgact.experiment.tasks.errors import jittered_inputs

    dm, _, meta = fold
    x, y, w = jittered_inputs(dm, 15, 3, seed=0, trailing=TRAILING)
    clf = HistGradientBoostingClassifier(max_iter=30, min_samples_leaf=3, early_stopping=False)
    clf.fit(x, y, sample_weight=w)
    return dm, clf, {**meta, "trailing_window": TRAILING}


def trailing_reference(stage: HGBErrorStage, raw: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """model.trailing_window frame by frame: at each window push inside a gesture with a head,
    frames_summary of the last ``trailing`` frames (any gesture), its duration column the
    frames since the gesture began, the one-hot, predict_proba; held; 0 from a new gesture."""
    from surgact.data.error_segments import frames_summary

    x = np.zeros(raw.shape, np.float32)
    np.subtract(raw, stage.mean, out=x)
    np.divide(x, stage.scale, out=x)
    out, current, run, p = np.zeros(len(ids)), -1, 0, 0.0
    for i, gid in enumerate(ids.tolist()):
        if gid != current:
            current, run, p = gid, 0, 0.0
        run += 1
        head = int(stage.heads[gid]) if gid >= 0 else -1
        if head >= 0 and (i + 1) % stage.window == 0:
            summary = frames_summary(x[max(i + 1 - stage.trailing, 0) : i + 1])
            summary[-1] = np.float32(run / 30.0)
            row = np.concatenate([summary, np.eye(stage.n_heads, dtype=np.float32)[head]])
            p = float(stage.classifier.predict_proba(row[None])[0, 1])
        out[i] = p
    return out


@pytest.mark.parametrize("step", [1, 6, WINDOW, 37])
def test_trailing_stage_gives_the_offline_traces(trailing_fold, step: int) -> None:  # noqa: ANN001
    """model.trailing_window: the stage fed window by window, block by block, frame by frame or
    in odd steps gives the fold runner's traces (hgb_trailing_traces) on the test segments,
    and the frame-by-frame reference on gesture runs short and long, headless and unlabeled."""
    from surgact.experiment.tasks.errors import hgb_trailing_traces

    dm, clf, meta = trailing_fold
    cfg = compose_cfg("task=errors", "model=errors_hgb", "features=k14")
    offline = hgb_trailing_traces(cfg, clf, dm, "test", WINDOW, TRAILING)
    stage = HGBErrorStage(clf, meta, ["k14"], step)
    rng = np.random.default_rng(step)
    i = 0
    for trial in dm.splits["test"]:
        raw, ids = frame_features(trial, ["k14"]), _transcript(trial)
        streamed = _stepped(stage, raw, ids, step)
        np.testing.assert_allclose(streamed, stage.recording(raw, ids))
        for s in trial.error_labels:
            if s.gesture in dm.gestures:
                np.testing.assert_allclose(streamed[s.start - 1 : s.end], offline[i], atol=1e-6)
                i += 1
        runs = _gesture_runs(trial, dm.gestures, rng)
        expected = trailing_reference(stage, raw, runs)
        np.testing.assert_allclose(_stepped(stage, raw, runs, step), expected, atol=1e-12)
    assert i == len(offline) and max(np.ptp(t) for t in offline) > 0


def test_trailing_stage_reads_frames_before_the_gesture(fold, trailing_fold) -> None:  # noqa: ANN001
    """With model.trailing_window the first push of a gesture reads frames of the gesture
    before (within the window); without it, only the gesture's own frames; labels given block
    by block after their frames (set_frames, labeled) give the same values."""
    dm, clf, meta = trailing_fold
    trial = dm.splits["test"][0]
    raw = frame_features(trial, ["k14"])
    ids = np.full(len(raw), int(dm.gestures[0]))
    start = 2 * WINDOW - 10  # a gesture starting 10 frames before the push at 2 * WINDOW - 1
    ids[start:] = int(dm.gestures[1])
    changed = raw.copy()
    changed[start - 20 : start] = changed[start - 20 : start] * 3.0 + 1.0
    push = 2 * WINDOW - 1
    trailing = HGBErrorStage(clf, meta, ["k14"], 6)
    a, b = (_stepped(trailing, r, ids, 6) for r in (raw, changed))
    assert a[push] != b[push]  # the frames before the gesture's start moved its first push
    np.testing.assert_array_equal(a[start:push], 0.0)  # 0 from the gesture's start to it
    _, plain_clf, plain_meta = fold
    plain = HGBErrorStage(plain_clf, plain_meta, ["k14"], 6)
    c, d = (_stepped(plain, r, ids, 6) for r in (raw, changed))
    assert c[push] == d[push]
    n = len(raw) // 6 * 6
    blocks = HGBErrorStage(clf, meta, ["k14"], 6)
    out = []
    for i in range(0, n, 6):
        blocks.set_frames(raw[i : i + 6])
        out.append(blocks.labeled(int(ids[i])).copy())
    np.testing.assert_array_equal(
        np.concatenate(out), trailing_reference(blocks, raw[:n], np.repeat(ids[:n:6], 6))
    )
