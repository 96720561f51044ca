"""model=context_offline trained by task=context and as the ci recognizer of a k14_ci run with
the bounded-future gesture recognizer; the live path (kinematics -> context -> gestures)
replays the recorded trials as the offline evaluation labelled them."""

from __future__ import annotations

import json

import numpy as np
import pytest
from factories import SMALL_BOUNDED, compose_cfg

from surgact.data.features import frame_features
from surgact.data.synthetic import SyntheticSource
from surgact.experiment.checkpoints import load_context_checkpoint
from surgact.experiment.loop import run
from surgact.experiment.tasks.context import recognize_context
from surgact.models.context_offline import OfflineContextModule
from surgact.runtime.context_pipeline import ContextStreamingPipeline

SOURCE = dict(users="BCDE", trials_per_user=(3, 3), mean_duration_s=40)
DATA = [
    "data.users=BCDE",
    "data.trials_per_user=[3,3]",
    "data.mean_duration_s=40",
    "figures=false",
    "fold=B",
]
# model=context_offline at a size that trains in seconds (frame step 3, future 0)
SMALL_CONTEXT = [
    "model.net.channels=8",
    "model.net.n_layers=5",
    "model.net.n_stages=2",
    "model.net.frame_step=3",
    "trainer.max_epochs=3",
]


@pytest.mark.slow
def test_a_context_run_records_its_states_and_causality(tmp_path) -> None:
    context = [*DATA, "task=context", "model=context_offline", "features=k14", *SMALL_CONTEXT]
    cfg = compose_cfg(*context, "latency_windows=5", out=tmp_path)
    results = run(cfg)
    assert results["model"] == "context_offline" and results["causality"] == "causal"
    fold = json.loads((tmp_path / "folds" / "fold_B.json").read_text())
    assert "ms_per_window" not in fold["metrics"]  # it streams by blocks, not 1 s windows
    module = load_context_checkpoint(fold["model_selection"]["checkpoint"])
    assert isinstance(module, OfflineContextModule) and module.net.future == 0
    trials = {t.name: t for t in SyntheticSource(**SOURCE).load(["kinematics", "context"])}
    meta = dict(module.hparams["meta"])
    for name, recorded in fold["predictions"].items():  # the checkpoint labels them again
        states = recognize_context(module, meta, [trials[name]], meta["classes"])[name]
        np.testing.assert_array_equal(states, recorded["pred"])


@pytest.mark.slow
def test_k14_ci_with_the_bounded_recognizers_streams_as_evaluated(tmp_path) -> None:
    context = ",".join(repr(o) for o in SMALL_CONTEXT)
    cfg = compose_cfg(
        *DATA,
        *SMALL_BOUNDED,
        "features=k14_ci",
        "trainer.max_epochs=2",
        "task.context.model=context_offline",
        f"task.context.overrides=[{context}]",
        "task.context.inner_folds=2",
        "latency_windows=0",
        out=tmp_path,
    )
    run(cfg)
    fold = json.loads((tmp_path / "folds" / "fold_B.json").read_text())
    pipe = ContextStreamingPipeline.from_run(tmp_path, "B")
    assert pipe.bounded and pipe.inner.bounded
    module = load_context_checkpoint(pipe.checkpoints["context"])
    assert isinstance(module, OfflineContextModule)
    trials = {t.name: t for t in SyntheticSource(**SOURCE).load(["kinematics", "context"])}
    for name in sorted(fold["predictions"])[:2]:  # two trials: nothing carried between them
        trial = trials[name]
        offline = recognize_context(module, pipe.ctx_meta, [trial], pipe.ctx_meta["classes"])
        assert len(np.unique(offline[name], axis=0)) > 1  # the states change along the trial
        pipe.reset()
        frames = frame_features(trial, ["k14"])[trial.labeled_mask()]
        results = [r for f in frames if (r := pipe.push(f)) is not None]
        tail = pipe.flush()
        results += [tail] if tail is not None else []
        gestures = np.concatenate([r.gestures for r in results])
        np.testing.assert_array_equal(gestures, fold["predictions"][name]["pred"])
        np.testing.assert_array_equal(np.concatenate([r.context for r in results]), offline[name])
