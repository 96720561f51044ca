"""Feature part ci: out-of-fold context labels, reuse and refusal of context checkpoints."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from factories import compose_cfg

from surgact.data.compass import CONTEXT_WIDTH, context_indices
from surgact.data.features import context_recognizer_parts, frame_features, modalities_for
from surgact.data.recognition_data import RecognitionDataModule
from surgact.data.synthetic import SyntheticSource
from surgact.errors import ConfigError
from surgact.experiment.checkpoints import read_checkpoint
from surgact.experiment.loop import run
from surgact.experiment.preflight import preflight_problems
from surgact.experiment.tasks.inferred_context import check_context_meta, inner_groups

SMALL = [
    "data.users=BCDE",
    "data.trials_per_user=[3,3]",
    "data.mean_duration_s=40",
    "latency_windows=0",
    "figures=false",
    "task.context.model=context",  # the window recognizer (context_offline: tests of its own)
    "trainer.max_epochs=2",
]


def test_recognizer_inputs_and_modalities() -> None:
    assert context_recognizer_parts(["k14", "ci", "vspatial"]) == ["k14", "vspatial"]
    assert context_recognizer_parts(["ci"]) == ["k14"]
    assert modalities_for(["k14", "ci", "vseg"]) == {"kinematics", "context", "vseg"}
    with pytest.raises(ConfigError, match="not both"):
        modalities_for(["k14", "c", "ci"])


def test_inner_folds_cover_the_training_users_once() -> None:
    assert inner_groups(list("CDEFGHI"), None) == [[u] for u in "CDEFGHI"]
    groups = inner_groups(list("CDEFGHI"), 3)
    assert sorted(sum(groups, [])) == list("CDEFGHI") and len(groups) == 3
    assert all(type(u) is str for g in groups for u in g)  # plain values in checkpoint meta
    problems = preflight_problems(
        compose_cfg("features=k14_ci", "task.context.inner_folds=1"), outputs=False
    )
    assert problems == ["task.context.inner_folds=1: null or an integer >= 2"]


def test_ci_is_one_hot_and_left_unscaled() -> None:
    trials = SyntheticSource(users="BCD", trials_per_user=(2, 2), mean_duration_s=30).load(
        ["kinematics", "context"]
    )
    for t in trials:  # stand-in for recognized states: the annotated ones
        t.inferred_context = context_indices(t.context)
    classes = sorted({int(g) for t in trials for g in np.unique(t.gestures) if g})
    dm = RecognitionDataModule(trials, ["k14", "ci"], classes, "B")
    dm.setup("fit")
    assert dm.n_features == 14 + CONTEXT_WIDTH
    assert np.all(dm.scaler.mean_[14:] == 0) and np.all(dm.scaler.scale_[14:] == 1)
    assert np.all(dm.scaler.scale_[:14] != 1)
    x = dm.train_set.tensors[0].numpy()
    assert set(np.unique(x[..., 14:]).tolist()) == {0.0, 1.0}
    assert np.all(x[..., 14:].sum(-1) == 5)  # one state per variable
    raw = frame_features(trials[0], ["ci"])
    assert raw.shape == (trials[0].n_frames, CONTEXT_WIDTH)


def _meta(**kw):
    meta = dict(
        task="context",
        features=["k14"],
        held_out="C",
        data_hash="h",
        train_trials=["S_D001"],
        val_trials=["S_E002"],
    )
    return {**meta, **kw}


@pytest.mark.parametrize(
    "meta, match",
    [
        (_meta(task="recognition"), "not a context one"),
        (_meta(features=["k14", "vspatial"]), "trained on features"),
        (_meta(held_out="D"), "belongs to fold"),
        (_meta(data_hash="other"), "trained on data"),
        (_meta(train_trials=["S_B001", "S_D001"]), r"must not see: \['S_B001'\]"),
        (_meta(val_trials=["S_C001"]), r"must not see: \['S_C001'\]"),
        (None, "no surgact meta"),
    ],
)
def test_context_checkpoint_refusals(meta, match) -> None:
    with pytest.raises(ConfigError, match=match):
        check_context_meta(meta, Path("x.ckpt"), ["k14"], "C", "h", ["S_C001", "S_B001"])


def test_k14_ci_run_out_of_fold_labels_then_reuse(tmp_path) -> None:
    first = tmp_path / "first"
    results = run(compose_cfg(*SMALL, "features=k14_ci", "fold=B", out=first))
    fold = json.loads((first / "folds" / "fold_B.json").read_text())
    ctx = fold["context"]
    assert ctx["trained_now"] and sorted(ctx["inner"]) == ["C", "D", "E"]
    assert results["per_fold"]["B"]["context_acc"] == pytest.approx(ctx["metrics"]["acc"])
    for user, inner in [("B", ctx), *ctx["inner"].items()]:
        meta = read_checkpoint(inner["checkpoint"])["hyper_parameters"]["meta"]
        seen = {n.split("_")[-1][0] for n in meta["train_trials"] + meta["val_trials"]}
        assert meta["held_out"] == user and "B" not in seen and user not in seen
    rec = read_checkpoint(fold["model_selection"]["checkpoint"])["hyper_parameters"]
    assert rec["in_dim"] == 14 + CONTEXT_WIDTH
    assert rec["meta"]["context_checkpoint"] == ctx["checkpoint"]

    # a second run pointed at the same context models reuses them and gets the same result
    again = tmp_path / "again"
    reuse = [*SMALL, "features=k14_ci", "fold=B", f"task.context.dir={first}/context/k14/folds"]
    results2 = run(compose_cfg(*reuse, out=again))
    fold2 = json.loads((again / "folds" / "fold_B.json").read_text())
    assert not fold2["context"]["trained_now"]
    assert not any(i["trained_now"] for i in fold2["context"]["inner"].values())
    assert results2["per_fold"]["B"]["acc"] == pytest.approx(results["per_fold"]["B"]["acc"])

    # fold C finds fold B's model where its own should be: refused, nothing written
    wrong = tmp_path / "wrong"
    (wrong / "fold_C" / "checkpoints").mkdir(parents=True)
    src = first / "context" / "k14" / "folds" / "fold_B" / "checkpoints" / "best.ckpt"
    (wrong / "fold_C" / "checkpoints" / "best.ckpt").write_bytes(src.read_bytes())
    refused = [*SMALL, "features=k14_ci", "fold=C", f"task.context.dir={wrong}"]
    with pytest.raises(ConfigError, match="belongs to fold 'B', this is fold 'C'"):
        run(compose_cfg(*refused, out=tmp_path / "refused"))
    assert not (tmp_path / "refused" / "folds" / "fold_C.json").exists()
