"""Tests of the embedded synthetic Suturing dataset."""

from __future__ import annotations

import numpy as np
import pytest

from surgact.data.synthetic import (
    ALLOWED_TRANSITIONS,
    GESTURES,
    START_PROBS,
    VIDEO_WIDTHS,
    SyntheticSource,
)
from surgact.data.trial import FPS, UNLABELED
from surgact.errors import ConfigError

K14 = [38, 39, 40, 50, 51, 52, 56, 57, 58, 59, 69, 70, 71, 75]
ALL = ("kinematics", "context", "vres", "vspatial", "vseg")


@pytest.fixture(scope="module")
def trials():
    return SyntheticSource(seed=0).load(["kinematics", "context"])


def _segments(gestures: np.ndarray) -> list[int]:
    lab = gestures[gestures != UNLABELED]
    change = np.flatnonzero(np.diff(lab)) + 1
    return [int(lab[0])] + [int(v) for v in lab[change]]


def test_users_trials_and_names(trials) -> None:
    users = sorted({t.user for t in trials})
    assert users == list("BCDEFGHI")
    for u in users:
        mine = [t for t in trials if t.user == u]
        assert 4 <= len(mine) <= 5
        assert [t.name for t in mine] == [f"Suturing_{u}{i + 1:03d}" for i in range(len(mine))]
        assert len({t.skill for t in mine}) == 1
    assert {t.skill for t in trials} == {"N", "I", "E"}


def test_shapes_dtypes_and_lengths(trials) -> None:
    for t in trials:
        n = t.n_frames
        assert t.kinematics.shape == (n, 76) and t.kinematics.dtype == np.float64
        assert t.gestures.shape == (n,) and t.gestures.dtype.kind == "i"
        assert t.context is not None and t.context.shape == (n, 5)
        assert 600 <= n <= 3000
        assert np.isfinite(t.kinematics).all()
    mean_s = np.mean([t.n_frames for t in trials]) / FPS
    assert 35 <= mean_s <= 70


def test_gestures_follow_grammar(trials) -> None:
    for t in trials:
        g = t.gestures
        assert set(np.unique(g)) <= set(GESTURES) | {UNLABELED}
        assert g[0] == UNLABELED and g[-1] == UNLABELED  # unlabeled head and tail
        lab = np.flatnonzero(g != UNLABELED)
        assert np.all(np.diff(lab) == 1)  # segments are contiguous
        seq = _segments(g)
        assert seq[0] in START_PROBS and seq[-1] == 11
        for a, b in zip(seq, seq[1:], strict=False):
            assert b in ALLOWED_TRANSITIONS[a], (t.name, a, b)
        assert seq.count(3) >= 1


def test_context_values(trials) -> None:
    ctx = np.concatenate([t.context for t in trials])
    for j in range(4):
        assert set(np.unique(ctx[:, j])) <= {0, 2, 3, 4}
    assert set(np.unique(ctx[:, 4])) == {0, 1, 2}
    # needle mostly in tissue during G3
    g = np.concatenate([t.gestures for t in trials])
    assert np.mean(ctx[g == 3, 4] == 2) > 0.6


def test_kinematics_plausible_and_consistent(trials) -> None:
    t = trials[0]
    k = t.kinematics
    for base in (0, 19, 38, 57):
        rot = k[:, base + 3 : base + 12].reshape(-1, 3, 3)
        eye = np.einsum("tij,tkj->tik", rot, rot)
        assert np.allclose(eye, np.eye(3), atol=1e-6)
        pos, vel = k[:, base : base + 3], k[:, base + 12 : base + 15]
        assert np.allclose(np.diff(pos, axis=0) * FPS, vel[1:], atol=1e-5)
    psm = k[:, 38:41]
    assert np.all(np.abs(psm) < 0.3)  # metres
    assert 0.003 < psm.std(axis=0).mean() < 0.05  # cm-scale motion


def test_video_widths_dtypes() -> None:
    src = SyntheticSource(seed=1, users="BC", trials_per_user=(1, 1), mean_duration_s=20)
    out = src.load(ALL)
    assert len(out) == 2
    for t in out:
        assert set(t.video) == set(VIDEO_WIDTHS)
        for m, w in VIDEO_WIDTHS.items():
            assert t.video[m].shape == (t.n_frames, w) and t.video[m].dtype == np.float32
        assert (t.video["vres"] >= 0).mean() > 0.5
    only = src.load(["vspatial"])
    assert set(only[0].video) == {"vspatial"} and only[0].context is None
    assert np.array_equal(only[0].video["vspatial"], out[0].video["vspatial"])
    assert np.array_equal(only[0].kinematics, out[0].kinematics)


def test_determinism_and_fingerprint() -> None:
    kw = {"users": "BCD", "trials_per_user": (1, 2), "mean_duration_s": 20.0}
    a = SyntheticSource(seed=3, **kw).load(ALL)
    b = SyntheticSource(seed=3, **kw).load(ALL)
    c = SyntheticSource(seed=4, **kw).load(ALL)
    for x, y in zip(a, b, strict=True):
        assert x.name == y.name
        assert np.array_equal(x.kinematics, y.kinematics)
        assert np.array_equal(x.gestures, y.gestures) and np.array_equal(x.context, y.context)
        for m in VIDEO_WIDTHS:
            assert np.array_equal(x.video[m], y.video[m])
    assert not np.array_equal(a[0].kinematics[:100], c[0].kinematics[:100])
    f = SyntheticSource(seed=3, **kw).fingerprint(["context"])
    assert len(f) == 64 and f == SyntheticSource(seed=3, **kw).fingerprint(["context"])
    assert f != SyntheticSource(seed=4, **kw).fingerprint(["context"])
    assert f != SyntheticSource(seed=3, **kw).fingerprint(["kinematics"])
    assert f != SyntheticSource(seed=3, difficulty=1.5, **kw).fingerprint(["context"])


def test_bad_settings() -> None:
    with pytest.raises(ConfigError):
        SyntheticSource(trials_per_user=(3, 2))
    with pytest.raises(ConfigError):
        SyntheticSource().load(["depth"])


@pytest.mark.slow
def test_learnable_not_trivial(trials) -> None:
    """Single-frame logistic regression on K14, leave user E out: clearly above majority."""
    from sklearn.linear_model import LogisticRegression
    from sklearn.preprocessing import StandardScaler

    def xy(ts):
        x = np.concatenate([t.kinematics[t.labeled_mask()][:, K14] for t in ts])
        y = np.concatenate([t.gestures[t.labeled_mask()] for t in ts])
        return x, y

    xtr, ytr = xy([t for t in trials if t.user != "E"])
    xte, yte = xy([t for t in trials if t.user == "E"])
    scaler = StandardScaler().fit(xtr)
    clf = LogisticRegression(max_iter=200).fit(scaler.transform(xtr[::2]), ytr[::2])
    acc = clf.score(scaler.transform(xte), yte)
    vals, counts = np.unique(ytr, return_counts=True)
    majority = float(np.mean(yte == vals[counts.argmax()]))
    assert acc > majority + 0.15, (acc, majority)
    assert acc < 0.95, acc
