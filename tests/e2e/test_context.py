"""task=context: the COMPASS state encoding, the context datamodule, a short run, its report."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from factories import compose_cfg

from surgact.data.compass import CONTEXT_WIDTH, context_indices, context_one_hot
from surgact.data.recognition_data import ContextDataModule
from surgact.data.synthetic import SyntheticSource
from surgact.errors import ConfigError, DataError
from surgact.experiment.checkpoints import read_checkpoint
from surgact.experiment.loop import run
from surgact.experiment.preflight import preflight
from surgact.reporting.tables import build_report

SMALL = [
    "data.users=BCDE",
    "data.trials_per_user=[3,3]",
    "data.mean_duration_s=40",
    "latency_windows=5",
    "figures=false",
]


def test_states_become_class_indices_and_one_hot_blocks() -> None:
    states = np.array([[0, 2, 3, 4, 0], [4, 0, 0, 2, 2], [3, 3, 2, 0, 1]])
    idx = context_indices(states)
    assert idx.tolist() == [[0, 1, 2, 3, 0], [3, 0, 0, 1, 2], [2, 2, 1, 0, 1]]
    hot = context_one_hot(idx)
    assert hot.shape == (3, CONTEXT_WIDTH) == (3, 19)
    assert hot.sum(axis=1).tolist() == [5.0, 5.0, 5.0]  # one state per variable
    assert np.flatnonzero(hot[1]).tolist() == [3, 4, 8, 13, 18]
    with pytest.raises(DataError, match=r"left_holding = 1 is not a known state"):
        context_indices(np.array([[1, 0, 0, 0, 0]]))


@pytest.mark.parametrize("features", ["k14_c", "k14_ci", "k14_g"])
def test_context_task_refuses_context_or_gesture_inputs(features: str, tmp_path) -> None:
    cfg = compose_cfg("task=context", "model=context", f"features={features}", out=tmp_path)
    with pytest.raises(ConfigError, match="task=context recognizes the context"):
        preflight(cfg)  # the rule's one place: before any data is read or folder claimed


def test_context_datamodule_labels_are_the_states_of_the_labeled_frames() -> None:
    trials = SyntheticSource(users="BCD", trials_per_user=(2, 2), mean_duration_s=30).load(
        ["kinematics", "context"]
    )
    classes = sorted({int(g) for t in trials for g in np.unique(t.gestures) if g})
    dm = ContextDataModule(trials, ["k14"], classes, "B")
    dm.setup("fit")
    x, y = dm.train_set.tensors
    assert x.shape[1:] == (30, 14) and y.shape[1:] == (30, 5) and y.dtype == torch.int64
    test = dm.test_trials[0]
    trial = next(t for t in trials if t.name == test.name)
    expected = context_indices(trial.context[trial.labeled_mask()])
    np.testing.assert_array_equal(test.labels, expected)


def test_short_context_run_beats_the_majority_state(tmp_path) -> None:
    cfg = compose_cfg(
        *SMALL, "task=context", "features=k14", "fold=B", "trainer.max_epochs=4", out=tmp_path
    )
    results = run(cfg)
    fold = json.loads((tmp_path / "folds" / "fold_B.json").read_text())
    metrics = results["per_fold"]["B"]
    target = np.concatenate([np.array(p["target"]) for p in fold["predictions"].values()])
    majority = np.mean([np.bincount(target[:, j]).max() / len(target) for j in range(5)]) * 100
    assert metrics["acc"] > majority + 5, f"acc {metrics['acc']:.1f}, majority {majority:.1f}"
    pred = np.concatenate([np.array(p["pred"]) for p in fold["predictions"].values()])
    for j, name in enumerate(fold["context_names"]):  # each variable's accuracy, recomputed
        assert metrics[f"{name}/acc"] == pytest.approx(np.mean(pred[:, j] == target[:, j]) * 100)
    per_variable = [metrics[f"{n}/f1"] for n in fold["context_names"]]
    assert metrics["f1"] == pytest.approx(np.mean(per_variable))
    state = read_checkpoint(fold["model_selection"]["checkpoint"])  # weights_only: plain meta
    meta = state["hyper_parameters"]["meta"]
    assert meta["task"] == "context" and meta["held_out"] == "B"
    assert not {n for n in meta["train_trials"] + meta["val_trials"] if "_B" in n}

    report = build_report(tmp_path)
    table = next(t for t in report.tables if t.name == "context")
    assert [r[0] for r in table.rows][-1] == "k14 [context, lookahead] mean"
    assert table.rows[-1][1].startswith(f"{metrics['acc']:.1f} ± n/a (n=1)")  # one fold: no std
