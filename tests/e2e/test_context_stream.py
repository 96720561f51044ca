"""The live pipeline kinematics -> context -> gestures (-> forecast): replay matches offline."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from factories import compose_cfg

from surgact.data.features import frame_features
from surgact.data.synthetic import SyntheticSource
from surgact.errors import ConfigError
from surgact.experiment.checkpoints import load_context_checkpoint
from surgact.experiment.loop import run
from surgact.experiment.tasks.context import recognize_context
from surgact.runtime.context_pipeline import ContextGraph, ContextStreamingPipeline, ci_columns

SOURCE = dict(users="BCDE", trials_per_user=(3, 3), mean_duration_s=40)
SMALL = [
    "data.users=BCDE",
    "data.trials_per_user=[3,3]",
    "data.mean_duration_s=40",
    "latency_windows=0",
    "figures=false",
    "task.context.model=context",  # the window recognizer (context_offline: tests of its own)
    "trainer.max_epochs=1",
    "task.context.inner_folds=2",
]


def test_ci_columns_and_context_graph() -> None:
    assert ci_columns(["k14", "ci"], 33) == (14, 33)
    assert ci_columns(["k14", "ci", "vspatial"], 161) == (14, 33)
    assert ci_columns(["k14", "vseg", "ci"], 161) == (142, 161)
    with pytest.raises(ConfigError, match="ci must follow"):
        ci_columns(["vseg", "ci", "vspatial"], 275)
    net = torch.nn.Linear(3, 19)
    states, hot = ContextGraph(net, [4, 4, 4, 4, 3])(torch.randn(2, 30, 3))
    assert states.shape == (2, 30, 5) and hot.shape == (2, 30, 19)
    assert torch.all(hot.sum(-1) == 5) and torch.all(states[..., 4] < 3)


@pytest.mark.parametrize("backend", ["eager", "onnx"])
def test_replay_of_a_test_trial_matches_the_offline_evaluation(tmp_path, backend) -> None:
    if backend == "onnx":
        pytest.importorskip("onnxruntime")
    cfg = compose_cfg(*SMALL, "features=k14_ci", "fold=B", f"output_dir={tmp_path}")
    run(cfg)
    fold = json.loads((tmp_path / "folds" / "fold_B.json").read_text())
    pipe = ContextStreamingPipeline.from_run(tmp_path, "B", backend)
    assert set(pipe.checkpoints) == {"recognition", "context"}
    trials = {t.name: t for t in SyntheticSource(**SOURCE).load(["kinematics", "context"])}
    name = sorted(fold["predictions"])[0]
    trial = trials[name]
    module = load_context_checkpoint(pipe.checkpoints["context"])
    offline_ctx = recognize_context(module, pipe.ctx_meta, [trial], pipe.ctx_meta["classes"])
    gestures, states = [], []
    for frame in frame_features(trial, ["k14"])[trial.labeled_mask()]:
        result = pipe.push(frame)
        if result is not None:
            gestures.append(result.gestures)
            states.append(result.context)
    tail = pipe.flush()
    if tail is not None:
        gestures.append(tail.gestures)
        states.append(tail.context)
    np.testing.assert_array_equal(np.concatenate(gestures), fold["predictions"][name]["pred"])
    np.testing.assert_array_equal(np.concatenate(states), offline_ctx[name])

    if backend == "onnx":  # the exported files cover the context stage too, with their parity
        from surgact.commands.export import export_run
        from surgact.runtime.backends import PARITY_TOLERANCE

        report = export_run(tmp_path, "B", tmp_path / "exported")
        assert {"context.pt2", "context.onnx", "context.b1.onnx"} <= set(report["files"])
        assert report["meta"]["context"]["ci_columns"] == [14, 33]
        for diffs in report["parity"]["context"].values():
            assert max(diffs.values()) <= PARITY_TOLERANCE
