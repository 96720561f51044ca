"""task=errors: its metrics against scikit-learn, the online model's causality, thresholds chosen
without the test user, and tiny end-to-end runs on the synthetic data."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from factories import compose_cfg
from sklearn.metrics import balanced_accuracy_score, f1_score, roc_auc_score

from surgact.data.error_segments import ErrorDataModule, extra_summary, frames_summary, resample
from surgact.data.features import frame_features
from surgact.data.synthetic import SyntheticSource
from surgact.errors import ConfigError
from surgact.experiment.preflight import preflight_problems
from surgact.experiment.tasks.errors import (
    CHOSEN_ON,
    MIN_JITTERED_FRAMES,
    _hgb_inputs,
    hgb_push_traces,
    hgb_user_folds,
    jittered_inputs,
    linear_average,
    linear_inputs,
    push_frames,
    run_fold,
)
from surgact.metrics.errors import alarm_scores, alarm_threshold, best_f1_threshold, error_scores
from surgact.models.error_detection import OnlineErrorNet


@pytest.fixture(scope="module")
def trials():
    return SyntheticSource(users="BCD", trials_per_user=(2, 2)).load(["kinematics", "errors"])


def test_scores_agree_with_sklearn() -> None:
    rng = np.random.default_rng(0)
    label = rng.integers(0, 2, 200)
    prob = np.clip(label * 0.3 + rng.random(200) * 0.7, 0, 1)
    gestures = rng.choice([2, 3], 200)
    modes = {"attempts": np.where(rng.random(200) < 0.5, label, -1)}
    out = error_scores(prob, label, 0.5, gestures, modes)
    pred = prob >= 0.5
    assert out["auc"] == pytest.approx(roc_auc_score(label, prob), abs=1e-6)
    assert out["f1"] == pytest.approx(f1_score(label, pred), abs=1e-6)
    assert out["bacc"] == pytest.approx(balanced_accuracy_score(label, pred), abs=1e-6)
    g3 = gestures == 3
    assert out["G3/auc"] == pytest.approx(roc_auc_score(label[g3], prob[g3]), abs=1e-6)
    rated = modes["attempts"] >= 0
    assert out["mode/attempts/auc"] == pytest.approx(
        roc_auc_score(label[rated], prob[rated]), abs=1e-6
    )
    one_class = error_scores(prob[:5], np.zeros(5, int), 0.5, gestures[:5])
    assert math.isnan(one_class["auc"]) and math.isnan(one_class["bacc"])


def test_best_f1_threshold_maximizes_f1() -> None:
    rng = np.random.default_rng(1)
    label = rng.integers(0, 2, 100)
    prob = rng.random(100) * 0.5 + label * 0.3
    t = best_f1_threshold(prob, label)
    best = f1_score(label, prob >= t)
    assert all(f1_score(label, prob >= c) <= best + 1e-12 for c in np.unique(prob))


def test_alarm_scores_and_threshold() -> None:
    traces = [
        np.array([0.1, 0.2, 0.9, 0.9]),
        np.array([0.1, 0.1]),
        np.array([0.3, 0.8]),
        np.array([0.2, 0.4]),
    ]
    labels = [1, 1, 0, 0]
    out = alarm_scores(traces, labels, 0.5)
    assert out["flagged"] == 0.5 and out["false_alarms"] == 0.5
    assert out["alarm_ms"] == pytest.approx(2 * 1000 / 30) and out["alarm_share"] == 0.75
    t = alarm_threshold(traces, labels, max_false_alarms=0.5)
    assert alarm_scores(traces, labels, t)["false_alarms"] <= 0.5
    assert 0.4 < t <= 0.8 + 1e-9  # the lowest threshold that keeps one normal gesture quiet
    assert alarm_scores(traces, labels, alarm_threshold(traces, labels, 0.0))["false_alarms"] == 0


def test_online_probability_at_t_ignores_later_frames() -> None:
    torch.manual_seed(0)
    net = OnlineErrorNet(in_dim=5, n_gestures=3, hidden=16, layers=1, dropout=0.0).eval()
    x = torch.randn(1, 40, 5)
    g = torch.randint(-1, 3, (1, 40))
    e = torch.rand(1, 40)
    with torch.no_grad():
        before, _ = net(x, g, e)
        x2, g2, e2 = x.clone(), g.clone(), e.clone()
        x2[:, 25:] = torch.randn(1, 15, 5) * 10
        g2[:, 25:] = (g2[:, 25:] + 1) % 3
        e2[:, 25:] += 3.0
        after, _ = net(x2, g2, e2)
    assert torch.equal(before[:, :25], after[:, :25])
    assert not torch.allclose(before[:, 25:], after[:, 25:])
    # frame by frame with the state carried: the same probabilities
    state, steps = None, []
    with torch.no_grad():
        for t in range(40):
            out, state = net(x[:, t : t + 1], g[:, t : t + 1], e[:, t : t + 1], state)
            steps.append(out)
    assert torch.allclose(torch.cat(steps, dim=1), before, atol=1e-5)


def test_datamodule_scaler_sees_training_trials_only(trials) -> None:
    dm = ErrorDataModule(trials, ["k14"], list(range(1, 12)), "B")
    dm.setup()
    train = [t for t in trials if t.name in dm.fold.train]
    frames = np.concatenate([frame_features(t, ["k14"])[t.labeled_mask()] for t in train])
    assert np.allclose(dm.scaler.mean_, frames.mean(0), atol=1e-4)
    assert {s.user for s in dm.segments["test"]} == {"B"}
    assert not {s.user for s in dm.segments["train"] + dm.segments["val"]} & {"B"}
    x = dm.tensors("test").tensors[0]
    assert x.shape[1:] == (48, 14)
    ramp = np.arange(5, dtype=np.float32)[:, None]
    assert np.allclose(resample(ramp, 9)[:, 0], np.linspace(0, 4, 9))


class _MeanClassifier:
    """A stand-in classifier: P(erroneous) = sigmoid(the mean of the inputs)."""

    def predict_proba(self, x: np.ndarray) -> np.ndarray:
        p = 1.0 / (1.0 + np.exp(-np.asarray(x, np.float64).mean(1)))
        return np.stack([1.0 - p, p], axis=1)


def test_hgb_online_reads_the_gesture_so_far_at_the_pushes(trials) -> None:
    dm = ErrorDataModule(trials, ["k14"], list(range(1, 12)), "B")
    dm.setup()
    cfg = compose_cfg("task=errors", "model=errors_hgb", "features=k14")
    clf = _MeanClassifier()
    seg = max(dm.segments["test"], key=lambda s: len(s.frames))
    ends = push_frames(seg, 30)
    assert ends and all((seg.label.start - 1 + k) % 30 == 0 for k in ends)
    trace = hgb_push_traces(cfg, clf, dm, "test", 30)[dm.segments["test"].index(seg)]
    assert len(trace) == len(seg.frames) and np.all(trace[: ends[0] - 1] == 0.0)
    onehot = np.eye(len(dm.gestures))[dm.gestures.index(seg.label.gesture)]
    at = ends[0]  # the value at a push: the classifier on the frames up to it, held after it
    expected = clf.predict_proba(np.concatenate([frames_summary(seg.frames[:at]), onehot])[None])
    upto = ends[1] - 1 if len(ends) > 1 else len(trace)
    np.testing.assert_allclose(trace[at - 1 : upto], expected[0, 1], atol=1e-6)
    # causal: later frames changed, the values up to the first push do not move
    seg.frames = seg.frames.copy()
    seg.frames[at:] += 5.0
    after = hgb_push_traces(cfg, clf, dm, "test", 30)[dm.segments["test"].index(seg)]
    np.testing.assert_allclose(after[:at], trace[:at], rtol=1e-6)
    assert not np.allclose(after[at:], trace[at:])
    # a push every frame: the last value is the whole segment's (errors_hgb's segment input)
    last = hgb_push_traces(cfg, clf, dm, "test", 1)[dm.segments["test"].index(seg)][-1]
    whole = np.concatenate([frames_summary(seg.frames), onehot])[None]
    assert last == pytest.approx(clf.predict_proba(whole)[0, 1])


def test_jittered_inputs_move_the_training_boundaries_only(trials) -> None:
    """model.boundary_jitter: copies of every training segment with its ends moved by at most
    the jitter (the duration column tells), labels their own, each segment weighing one; the
    same seed the same copies; the test user's segments never enter."""
    dm = ErrorDataModule(trials, ["k14"], list(range(1, 12)), "B")
    dm.setup()
    train = dm.segments["train"]
    x, y, w = jittered_inputs(dm, 15, 3, seed=0)
    assert len(x) == 3 * len(train) and x.shape[1] == _hgb_inputs(dm, "train").shape[1]
    np.testing.assert_array_equal(y, np.repeat([s.label.erroneous for s in train], 3))
    np.testing.assert_allclose(w, 1 / 3)
    assert float(w.sum()) == pytest.approx(len(train))
    duration = x[:, 6 * dm.n_features]  # frames_summary's last column: seconds
    own = np.repeat([len(s.frames) / 30.0 for s in train], 3)
    assert np.all(np.abs(duration - own) <= 2 * 15 / 30.0 + 1e-6)
    assert np.all(duration >= MIN_JITTERED_FRAMES / 30.0 - 1e-6)
    assert np.mean(np.abs(duration - own) > 1e-6) > 0.5  # most copies moved
    np.testing.assert_array_equal(jittered_inputs(dm, 15, 3, seed=0)[0], x)
    assert not np.array_equal(jittered_inputs(dm, 15, 3, seed=1)[0], x)
    whole = jittered_inputs(dm, 0, 1, seed=0)[0]  # no jitter: the segments' own inputs
    np.testing.assert_allclose(whole, _hgb_inputs(dm, "train"), rtol=1e-6)
    flipped = ErrorDataModule(_flip_test_user(trials, "B"), ["k14"], list(range(1, 12)), "B")
    flipped.setup()
    np.testing.assert_array_equal(jittered_inputs(flipped, 15, 3, seed=0)[0], x)


def test_trailing_inputs_read_the_last_frames_up_to_each_copys_end(trials) -> None:
    """model.trailing_window: one row per (jittered) training copy at its last frame, the
    summary of the trailing frames up to it (into the gesture before where the copy is
    shorter), its duration column the copy's length; without jitter the segments' own ends."""
    from surgact.data.error_segments import trailing_inputs

    dm = ErrorDataModule(trials, ["k14"], list(range(1, 12)), "B")
    dm.setup()
    train = dm.segments["train"]
    d, trailing = dm.n_features, 45
    x, y, w = jittered_inputs(dm, 0, 1, seed=0, trailing=trailing)
    assert x.shape == _hgb_inputs(dm, "train").shape
    np.testing.assert_array_equal(y, [s.label.erroneous for s in train])
    rows, since, heads = [], [], []
    for trial in dm.splits["train"]:
        feats = dm.scaled(trial)
        for s in trial.error_labels:
            if s.gesture in dm.gestures:
                rows.append(feats[max(s.end - trailing, 0) : s.end])
                since.append(s.end - s.start + 1)
                heads.append(dm.gestures.index(s.gesture))
    np.testing.assert_array_equal(x, trailing_inputs(rows, since, heads, len(dm.gestures)))
    np.testing.assert_allclose(x[:, 6 * d], [len(s.frames) / 30.0 for s in train], rtol=1e-6)
    short = [i for i, s in enumerate(train) if len(s.frames) < trailing and s.label.start > 1]
    assert short  # a short segment's window reaches into the frames before it
    i = short[0]
    before = rows[i][: trailing - len(train[i].frames)]
    assert len(before) and not np.allclose(x[i, :d], train[i].frames.mean(0))
    jittered = jittered_inputs(dm, 15, 3, seed=0, trailing=trailing)[0]
    assert len(jittered) == 3 * len(train)
    assert np.all(np.abs(jittered[:, 6 * d] - np.repeat(x[:, 6 * d], 3)) <= 1.0 + 1e-6)


def _flip_test_user(trials, user: str):
    """The same trials with the test user's labels flipped and kinematics perturbed."""
    import copy

    out = []
    for t in trials:
        t = copy.deepcopy(t)
        if t.user == user:
            t.kinematics = t.kinematics + np.float32(0.5)
            t.error_labels = [
                type(s)(s.trial, s.gesture, s.start, s.end, 1 - s.erroneous, dict(s.modes), s.where)
                for s in t.error_labels
            ]
        out.append(t)
    return out


@pytest.mark.parametrize(
    ("model", "chosen_on"),
    [
        ("errors_prior", "val trials of the training users"),
        # errors_hgb's default: model.threshold_on=users
        pytest.param("errors_hgb", CHOSEN_ON["users"], marks=pytest.mark.slow),
        pytest.param(
            "errors_hgb model.threshold_on=val",
            "val trials of the training users",
            marks=pytest.mark.slow,
        ),
        pytest.param(
            "errors_hgb model.linear_weight=0.3", CHOSEN_ON["users"], marks=pytest.mark.slow
        ),
    ],
)
def test_baseline_thresholds_ignore_the_test_user(
    trials, tmp_path: Path, model: str, chosen_on: str
) -> None:
    name, *over = model.split()
    cfg = compose_cfg(
        "task=errors", f"model={name}", *over, "features=k14", "latency_windows=0", out=tmp_path
    )
    a = run_fold(cfg, trials, "B", tmp_path / "a", "h")
    b = run_fold(cfg, _flip_test_user(trials, "B"), "B", tmp_path / "b", "h")
    assert a["thresholds"] == b["thresholds"]
    assert a["thresholds"]["chosen_on"] == chosen_on
    assert a["metrics"]["auc"] != b["metrics"]["auc"]  # the test user did change: its scores


def load_hgb_file(fold_dir: Path):  # noqa: ANN201
    """The classifier a fold directory holds, read as the stream reads it."""
    import skops.io as sio

    from surgact.experiment.hgb_store import MODEL_FILE, TRUSTED

    return sio.loads((fold_dir / MODEL_FILE).read_bytes(), trusted=list(TRUSTED))


@pytest.mark.slow
def test_hgb_threshold_on_users_uses_out_of_fold_predictions(trials) -> None:
    """threshold_on=users: the threshold of highest F1 on the training users' out-of-fold
    probabilities (each from a classifier fit without that user), the test segments scored by
    one fit on every training segment (the validation trials' included)."""
    from sklearn.ensemble import HistGradientBoostingClassifier

    cfg = compose_cfg("task=errors", "model=errors_hgb", "features=k14")
    assert cfg.model.threshold_on == "users"
    dm = ErrorDataModule(trials, ["k14"], list(range(1, 12)), "B")
    dm.setup()
    assert dm.segments["val"]  # else the test could not tell the two fits apart
    threshold, prob, predict = hgb_user_folds(cfg, cfg.model.classifier, dm)
    segs = dm.segments["train"] + dm.segments["val"]
    x = np.concatenate([_hgb_inputs(dm, "train"), _hgb_inputs(dm, "val")])
    y = np.array([s.label.erroneous for s in segs])
    users = np.array([s.user for s in segs])
    assert set(users) == {"C", "D"}
    params = dict(cfg.model.classifier)
    params.pop("_target_")
    oof = np.zeros(len(y))
    for u in ("C", "D"):
        clf = HistGradientBoostingClassifier(**params).fit(x[users != u], y[users != u])
        oof[users == u] = clf.predict_proba(x[users == u])[:, 1]
    assert threshold == best_f1_threshold(oof, y)
    whole = HistGradientBoostingClassifier(**params).fit(x, y)
    test = _hgb_inputs(dm, "test")
    np.testing.assert_allclose(prob, whole.predict_proba(test)[:, 1])
    train_only = HistGradientBoostingClassifier(**params).fit(
        _hgb_inputs(dm, "train"), y[: len(dm.segments["train"])]
    )
    assert not np.allclose(prob, train_only.predict_proba(test)[:, 1])
    assert predict().shape == (1, 2)
    one_user = ErrorDataModule(
        [t for t in trials if t.user != "D"], ["k14"], list(range(1, 12)), "B"
    )
    one_user.setup()
    with pytest.raises(ConfigError, match="threshold_on=users needs two training users"):
        hgb_user_folds(cfg, cfg.model.classifier, one_user)
    bad = compose_cfg("task=errors", "model=errors_hgb", "model.threshold_on=test", "features=k14")
    assert preflight_problems(bad, outputs=False) == [
        "model.threshold_on='test': choose one of ['val', 'users']"
    ]


def test_extra_summary_appends_quantiles_and_thirds() -> None:
    """errors_hgb's segment-mode statistics: the summary, then the 10/25/50/75/90 % quantiles
    (quantile-major), then the means of the segment's first, middle and last third."""
    rng = np.random.default_rng(0)
    f = rng.normal(size=(7, 3)).astype(np.float32)
    out = extra_summary(f, ["quantiles", "thirds"])
    d = f.shape[1]
    np.testing.assert_array_equal(out[: 6 * d + 1], frames_summary(f))
    quantiles = out[6 * d + 1 : 11 * d + 1].reshape(5, d)
    for q, row in zip((10, 25, 50, 75, 90), quantiles, strict=True):
        np.testing.assert_allclose(row, np.percentile(f, q, axis=0), rtol=1e-6)
    thirds = out[11 * d + 1 :].reshape(3, d)
    for (a, b), row in zip([(0, 2), (2, 4), (4, 7)], thirds, strict=True):
        np.testing.assert_allclose(row, f[a:b].mean(0), rtol=1e-6)
    np.testing.assert_array_equal(
        extra_summary(f, ["thirds", "quantiles"])[6 * d + 1 : 9 * d + 1], out[11 * d + 1 :]
    )  # in the order given
    one = extra_summary(f[:1], ["thirds"])  # a third of no frame takes the nearest frame
    np.testing.assert_array_equal(one[6 * d + 1 :], np.tile(f[0], 3))
    with pytest.raises(ConfigError, match="linear_stats"):
        extra_summary(f, ["median"])


@pytest.mark.slow
def test_hgb_linear_weight_averages_hgb_and_a_regression(trials) -> None:
    """model.linear_weight=w (segment mode): every probability, out of fold (the threshold's)
    and the test segments', is (1 - w) * HGB's + w * a logistic regression's on the summary,
    the extra statistics and the gesture one-hot, each fit on the same users' segments."""
    from sklearn.ensemble import HistGradientBoostingClassifier
    from sklearn.linear_model import LogisticRegression
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    cfg = compose_cfg("task=errors", "model=errors_hgb", "model.linear_weight=0.3", "features=k14")
    assert linear_average(compose_cfg("task=errors", "model=errors_hgb", "features=k14")) is None
    dm = ErrorDataModule(trials, ["k14"], list(range(1, 12)), "B")
    dm.setup()
    threshold, prob, predict = hgb_user_folds(cfg, cfg.model.classifier, dm, linear_average(cfg))
    segs = dm.segments["train"] + dm.segments["val"]
    x = np.concatenate([_hgb_inputs(dm, "train"), _hgb_inputs(dm, "val")])
    stats = list(cfg.model.linear_stats)
    assert stats == ["quantiles", "thirds"]
    lx = np.concatenate([linear_inputs(dm, "train", stats), linear_inputs(dm, "val", stats)])
    assert lx.shape[1] == x.shape[1] + 8 * dm.n_features
    y = np.array([s.label.erroneous for s in segs])
    users = np.array([s.user for s in segs])
    params = dict(cfg.model.classifier)
    params.pop("_target_")

    def both(xa, la, ya, xb, lb):  # noqa: ANN001, ANN202
        h = HistGradientBoostingClassifier(**params).fit(xa, ya).predict_proba(xb)[:, 1]
        lr = make_pipeline(StandardScaler(), LogisticRegression(C=0.01, max_iter=2000))
        return 0.7 * h + 0.3 * lr.fit(la, ya).predict_proba(lb)[:, 1], h

    oof = np.zeros(len(y))
    for u in ("C", "D"):
        m = users == u
        oof[m] = both(x[~m], lx[~m], y[~m], x[m], lx[m])[0]
    assert threshold == best_f1_threshold(oof, y)
    mixed, hgb = both(x, lx, y, _hgb_inputs(dm, "test"), linear_inputs(dm, "test", stats))
    np.testing.assert_allclose(prob, mixed)
    assert not np.allclose(prob, hgb)
    assert len(predict()) == 2  # the latency probe runs both
    online = compose_cfg(
        "task=errors",
        "model=errors_hgb",
        "model.linear_weight=0.3",
        "model.online_window=30",
        "features=k14",
        "latency_windows=0",
    )
    with pytest.raises(ConfigError, match="linear_weight is errors_hgb's segment mode's"):
        run_fold(online, trials, "B", Path("unused"), "h")
    bad = compose_cfg(
        "task=errors", "model=errors_hgb", "model.linear_stats=[median]", "features=k14"
    )
    assert preflight_problems(bad, outputs=False) == [
        "model.linear_stats: 'median'; choose from ['quantiles', 'thirds']"
    ]


@pytest.mark.slow
def test_hgb_online_thresholds_ignore_the_test_user(trials, tmp_path: Path) -> None:
    over = ["task=errors", "model=errors_hgb", "model.online_window=30", "features=k14"]
    cfg = compose_cfg(*over, "latency_windows=3", out=tmp_path)
    a = run_fold(cfg, trials, "B", tmp_path / "a", "h")
    b = run_fold(cfg, _flip_test_user(trials, "B"), "B", tmp_path / "b", "h")
    assert a["thresholds"] == b["thresholds"] and "alarm" in a["thresholds"]
    assert a["thresholds"]["chosen_on"] == "val trials of the training users"
    assert a["metrics"]["auc"] != b["metrics"]["auc"] and a["max_false_alarms"] == 0.1
    assert {"alarm/flagged", "alarm/false_alarms", "val_alarm/flagged", "ms_per_segment"} <= set(
        a["metrics"]
    )
    clf = load_hgb_file(tmp_path / "a")  # the fitted classifier kept for the stream
    assert clf.predict_proba(np.zeros((1, clf.n_features_in_))).shape == (1, 2)
    seg = a["segments"][0]  # scored with the value it holds at its last frame
    assert len(seg["trace"]) == seg["end"] - seg["start"] + 1
    assert seg["prob"] == pytest.approx(seg["trace"][-1], abs=1e-5)
    bad = compose_cfg(*over, "model.max_false_alarms=2", out=tmp_path / "bad")
    assert preflight_problems(bad, outputs=False) == ["model.max_false_alarms=2: must be <= 1.0"]


@pytest.mark.slow
def test_hgb_online_boundary_jitter_fits_on_the_jittered_copies(trials, tmp_path: Path) -> None:
    over = ["task=errors", "model=errors_hgb", "features=k14", "latency_windows=0"]
    on = [*over, "model.online_window=30"]
    plain = run_fold(compose_cfg(*on, out=tmp_path / "a"), trials, "B", tmp_path / "a", "h")
    cfg = compose_cfg(*on, "model.boundary_jitter=15", out=tmp_path / "b")
    jittered = run_fold(cfg, trials, "B", tmp_path / "b", "h")
    clf = load_hgb_file(tmp_path / "b")
    dm = ErrorDataModule(trials, ["k14"], list(range(1, 12)), "B")
    dm.setup()
    x, y, w = jittered_inputs(dm, 15, 3, seed=int(cfg.seed))
    from hydra.utils import instantiate

    expected = instantiate(cfg.model.classifier).fit(x, y, sample_weight=w)
    probe = _hgb_inputs(dm, "test")
    np.testing.assert_allclose(clf.predict_proba(probe), expected.predict_proba(probe))
    assert [s["prob"] for s in plain["segments"]] != [s["prob"] for s in jittered["segments"]]
    with pytest.raises(ConfigError, match="boundary_jitter is errors_hgb's online mode"):
        bad = compose_cfg(*over, "model.boundary_jitter=15", out=tmp_path / "c")
        run_fold(bad, trials, "B", tmp_path / "c", "h")


@pytest.mark.slow
def test_hgb_online_trailing_window_fits_and_scores_the_trailing_rows(
    trials, tmp_path: Path
) -> None:
    """model.trailing_window: the fold's classifier is the one fit on the trailing rows of the
    jittered copies, its traces hgb_trailing_traces', the stream's meta names the window; the
    segment mode refuses it; set, it is in the config key."""
    from hydra.utils import instantiate

    from surgact.experiment.config_key import config_key
    from surgact.experiment.tasks.errors import hgb_trailing_traces

    over = ["task=errors", "model=errors_hgb", "features=k14", "latency_windows=0"]
    on = [*over, "model.online_window=30", "model.boundary_jitter=15"]
    cfg = compose_cfg(*on, "model.trailing_window=45", out=tmp_path / "a")
    out = run_fold(cfg, trials, "B", tmp_path / "a", "h")
    clf = load_hgb_file(tmp_path / "a")
    dm = ErrorDataModule(trials, ["k14"], list(range(1, 12)), "B")
    dm.setup()
    x, y, w = jittered_inputs(dm, 15, 3, seed=int(cfg.seed), trailing=45)
    expected = instantiate(cfg.model.classifier).fit(x, y, sample_weight=w)
    np.testing.assert_allclose(clf.predict_proba(x), expected.predict_proba(x))
    traces = hgb_trailing_traces(cfg, expected, dm, "test", 30, 45)
    for seg, trace in zip(out["segments"], traces, strict=True):
        np.testing.assert_allclose(seg["trace"], trace, atol=1e-5)
    meta = json.loads((tmp_path / "a" / "errors_hgb.json").read_text())
    assert meta["trailing_window"] == 45 and meta["online_window"] == 30
    assert config_key(compose_cfg(*on, out=tmp_path / "b")) != config_key(cfg)
    with pytest.raises(ConfigError, match="trailing_window is errors_hgb's online mode"):
        bad = compose_cfg(*over, "model.trailing_window=45", out=tmp_path / "c")
        run_fold(bad, trials, "B", tmp_path / "c", "h")


@pytest.mark.slow
def test_online_thresholds_ignore_the_test_user(trials, tmp_path: Path) -> None:
    over = ["task=errors", "model=errors_online", "features=k14", "latency_windows=3"]
    over += ["trainer.max_epochs=1", "logger=csv", "trainer.enable_progress_bar=false"]
    cfg = compose_cfg(*over, out=tmp_path)
    a = run_fold(cfg, trials, "C", tmp_path / "a", "h")
    b = run_fold(cfg, _flip_test_user(trials, "C"), "C", tmp_path / "b", "h")
    assert a["thresholds"] == b["thresholds"] and "alarm" in a["thresholds"]
    for key in ("alarm/flagged", "alarm/false_alarms", "ms_per_frame", "auc"):
        assert key in a["metrics"]
    seg = a["segments"][0]
    assert len(seg["trace"]) == seg["end"] - seg["start"] + 1
    assert seg["prob"] == pytest.approx(seg["trace"][-1], abs=1e-5)


@pytest.mark.slow
@pytest.mark.parametrize("model", ["errors", "errors_online", "errors_prior", "errors_hgb"])
def test_train_py_runs_task_errors_on_synthetic_data(tmp_path: Path, model: str) -> None:
    from surgact.experiment.loop import run

    over = ["task=errors", f"model={model}", "features=k14", "fold=[B,C]", "trainer.max_epochs=1"]
    over += ["logger=csv", "trainer.enable_progress_bar=false", "latency_windows=0"]
    over += ["data.users=BCD", "data.trials_per_user=[2,2]"]
    results = run(compose_cfg(*over, out=tmp_path))
    assert results["folds"] == ["B", "C"] and results["model"] == model
    fold = json.loads((tmp_path / "folds/fold_B.json").read_text())
    assert fold["segments"] and {"G3/auc", "mode/attempts/auc"} & set(fold["groups"])
    assert 0.0 <= fold["metrics"]["auc"] <= 1.0


@pytest.mark.slow
def test_segment_blend_mixes_the_network_and_hgb(trials, tmp_path: Path) -> None:
    """``model.blend.weight`` w scores (1 - w) * the network's P(erroneous) + w * the errors_hgb
    baseline's (same training trials, same classifier settings): 0 is the network alone, 1 the
    baseline's probabilities; the threshold is chosen on the blend."""
    over = ["task=errors", "model=errors", "features=k14", "latency_windows=0"]
    over += ["trainer.max_epochs=1", "logger=csv", "trainer.enable_progress_bar=false"]
    probs = {}
    for w in (0.0, 0.5, 1.0):
        cfg = compose_cfg(*over, f"model.blend.weight={w}", out=tmp_path / str(w))
        fold = run_fold(cfg, trials, "B", tmp_path / str(w), "h")
        probs[w] = np.array([s["prob"] for s in fold["segments"]])
    # the blend's HGB is fit on the training trials without the validation trials, as
    # errors_hgb's with model.threshold_on=val (its default, users, fits on both)
    hgb_over = ["task=errors", "model=errors_hgb", "model.threshold_on=val", "features=k14"]
    hgb_cfg = compose_cfg(*hgb_over, out=tmp_path / "h")
    hgb_fold = run_fold(hgb_cfg, trials, "B", tmp_path / "h", "h")
    hgb = np.array([s["prob"] for s in hgb_fold["segments"]])
    np.testing.assert_allclose(probs[1.0], hgb, atol=1e-6)
    np.testing.assert_allclose(probs[0.5], 0.5 * probs[0.0] + 0.5 * hgb, atol=1e-6)
    assert not np.allclose(probs[0.0], hgb)
    cfg = compose_cfg(*over, "model.blend.weight=1.5", out=tmp_path / "bad")
    with pytest.raises(Exception, match="blend.weight"):
        run_fold(cfg, trials, "B", tmp_path / "bad", "h")
