"""A trained bounded-future offline recognizer (``model=recognition_offline`` with a finite
``model.net.future``) in the product: ``surgact stream``, ``surgact predict``, ``surgact bench
latency`` and the live :class:`~surgact.runtime.pipeline.StreamingPipeline` give its whole-trial
forward's labels, and a label never depends on frames past its block and future."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from factories import MINI, SMALL_BOUNDED, TINY_TRAINING, assert_latency_row, compose_cfg

from surgact.commands.cli import main as cli_main
from surgact.commands.stream import agreement, load_trial, replay
from surgact.experiment import loop
from surgact.runtime.pipeline import StreamingPipeline
from surgact.runtime.run_folder import fold_checkpoint, load_recognition

JIGSAWS = MINI / "JIGSAWS"
FOLD, TRIAL = "E", "Suturing_E003"
BOUNDED = [
    *SMALL_BOUNDED,
    "model.net.feature_dropout=0.0",
    "trainer.max_epochs=2",
]


def _train(out: Path, *overrides: str) -> Path:
    loop.run(compose_cfg(*TINY_TRAINING, *BOUNDED, *overrides, out=out))
    return out


@pytest.fixture(scope="module")
def mini_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A bounded-future run on the mini JIGSAWS fixture (real file formats), fold E."""
    out = tmp_path_factory.mktemp("bounded") / "run"
    return _train(out, "data=jigsaws", f"data.root={JIGSAWS}", "features=k14", f"fold={FOLD}")


def whole_trial_labels(run: Path, fold: str, features: np.ndarray) -> np.ndarray:
    """The fold model's whole-trial forward on raw features (normalized as the fold was)."""
    from surgact.experiment.checkpoints import load_module
    from surgact.models.recognition_offline import OfflineRecognitionModule

    path = fold_checkpoint(run, fold)
    module = load_module(OfflineRecognitionModule, path)
    meta = module.hparams["meta"]
    x = (features - np.asarray(meta["scaler_mean"])) / np.asarray(meta["scaler_scale"])
    with torch.no_grad():
        return (
            module.net.predict(torch.from_numpy(x.astype(np.float32))[None])[0].argmax(-1).numpy()
        )


def streamed(pipe: StreamingPipeline, features: np.ndarray) -> np.ndarray:
    pipe.reset()
    results = [r for f in features if (r := pipe.push(f)) is not None]
    tail = pipe.flush()
    assert [r.start for r in results] == [30 * i for i in range(len(results))]
    return np.concatenate([*(r.gestures for r in results), *([tail.gestures] if tail else [])])


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["eager", "export", "onnx"])
def test_surgact_stream_gives_the_offline_evaluation(mini_run: Path, backend, tmp_path) -> None:
    if backend == "onnx":
        pytest.importorskip("onnxruntime")
    out = tmp_path / "stream.json"
    argv = ["stream", "--run", str(mini_run), "--fold", FOLD, "--trial", TRIAL]
    assert cli_main([*argv, "--backend", backend, "--out", str(out)]) == 0
    report = json.loads(out.read_text())["agreement"]
    assert report["gestures_match"] and report["full_window_frames"] > 0
    assert report["tail_matches"] == report["tail_frames"] > 0  # the frames still owed at the end
    assert report["full_window_frames"] + report["tail_frames"] == report["frames"]


@pytest.mark.slow
def test_the_live_pipeline_is_the_whole_trial_forward_and_causal(mini_run: Path) -> None:
    pipe = StreamingPipeline.from_run(mini_run, FOLD)
    assert pipe.bounded and pipe.lag == 6 and pipe.step == 3
    features, positions = load_trial(mini_run, FOLD, TRIAL)
    labels = streamed(pipe, features)
    np.testing.assert_array_equal(labels, whole_trial_labels(mini_run, FOLD, features))
    results, tail = replay(pipe, features, positions)
    assert agreement(pipe, TRIAL, results, tail, mini_run)["gestures_match"]
    # window k comes out with the push of frame (k + 1) * 30 - 1 + lag
    pipe.reset()
    returned = [i for i, f in enumerate(features) if pipe.push(f) is not None]
    assert returned == [30 * (k + 1) - 1 + 6 for k in range(len(returned))]
    # causality: the labels up to frame t (its block's last frame) do not change when every
    # frame after t + future changes
    t = 3 * 20 - 1
    changed = features.copy()
    changed[t + 7 :] = np.random.default_rng(0).standard_normal(changed[t + 7 :].shape) * 5
    np.testing.assert_array_equal(streamed(pipe, changed)[: t + 1], labels[: t + 1])
    # ... while frame t + future itself is seen (the step's log-probabilities of block t move)
    from surgact.runtime.bounded_stream import stream_trial

    step, meta = load_recognition(fold_checkpoint(mini_run, FOLD))
    x = (features - np.asarray(meta["scaler_mean"])) / np.asarray(meta["scaler_scale"])
    moved = x.copy()
    moved[t + 6] += 5.0
    a, b = stream_trial(step, x), stream_trial(step, moved)
    assert not torch.allclose(a[t], b[t]) and torch.equal(a[: t - 2], b[: t - 2])


@pytest.mark.slow
def test_surgact_predict_labels_as_the_stream(mini_run: Path, tmp_path: Path) -> None:
    from surgact.data.jigsaws import JigsawsSource
    from surgact.data.jigsaws_format import read_kinematics
    from surgact.runtime.trained_run import (
        Recording,
        finished_run,
        fold_models,
        frame_probabilities,
    )

    (trial,) = [t for t in JigsawsSource(str(JIGSAWS)).load({"kinematics"}) if t.name == TRIAL]
    source = tmp_path / "in" / f"{TRIAL}.txt"
    source.parent.mkdir()
    np.savetxt(source, trial.kinematics[trial.labeled_mask()], fmt="%.6e")
    out = tmp_path / "out"
    argv = ["predict", "--run", str(mini_run), "--kinematics", str(source), "--out", str(out)]
    assert cli_main([*argv, "--fold", FOLD, "--raw"]) == 0
    labels: list[int] = []
    classes = json.loads((out / "predict.json").read_text())["classes"]
    for line in (out / f"{TRIAL}.txt").read_text().splitlines():
        start, end, gesture = line.split()
        labels += [classes.index(gesture)] * (int(end) - int(start) + 1)
    kinematics = read_kinematics(source)
    pipe = StreamingPipeline.from_run(mini_run, FOLD)
    pushed = streamed_dicts(pipe, kinematics)
    np.testing.assert_array_equal(np.asarray(labels), pushed)
    run = finished_run(mini_run)
    (model,) = fold_models(run, [FOLD])
    probs = frame_probabilities(model, Recording(TRIAL, kinematics, str(source)), "Suturing")
    np.testing.assert_array_equal(probs.argmax(1), pushed)


def streamed_dicts(pipe: StreamingPipeline, kinematics: np.ndarray) -> np.ndarray:
    """Raw 76-column kinematic rows pushed as the live path gets them."""
    pipe.reset()
    results = [r for row in kinematics if (r := pipe.push({"kinematics": row})) is not None]
    tail = pipe.flush()
    return np.concatenate([*(r.gestures for r in results), *([tail.gestures] if tail else [])])


@pytest.mark.slow
def test_bench_latency_times_the_block_step_and_the_api(mini_run: Path, tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    argv = ["bench", "latency", "--run", str(mini_run), "--fold", FOLD, "--backends", "eager"]
    assert cli_main([*argv, "--n", "40", "--out", str(out)]) == 0
    rows = {r["model"]: r for r in json.loads(out.read_text())["rows"]}
    name = "bounded f=6 step=3"
    assert set(rows) == {
        f"{name}: block step (3 frames)",
        f"{name}: API push, frame copied",
        f"{name}: API push, block step",
        f"{name}: API push, every push",
        f"{name}: API window",
        f"{name}: API window+pred",
    }
    assert_latency_row(rows[f"{name}: block step (3 frames)"], 40)
    assert_latency_row(rows[f"{name}: API window+pred"], 20)  # max(20, 40 // 10) windows
    # 20 windows of 30 pushes: 20 return one, 180 more run a block, the other 400 copy a frame
    assert rows[f"{name}: API push, frame copied"]["n"] == 400
    assert rows[f"{name}: API push, block step"]["n"] == 180
    every = rows[f"{name}: API push, every push"]  # its mean: the cost per frame, amortised
    assert every["n"] == 600 and every["p50_ms"] <= every["max_ms"]


@pytest.mark.slow
@pytest.mark.parametrize("task", ["Needle_Passing", "Knot_Tying"])
def test_a_bounded_run_streams_on_the_synthetic_tasks(task: str, tmp_path: Path) -> None:
    run = _train(
        tmp_path / "run",
        f"data.surgical_task={task}",
        "++data.users=BCD",
        "++data.trials_per_user=[2,2]",
        "++data.mean_duration_s=10",
        "fold=B",
    )
    record = json.loads((run / "folds" / "fold_B.json").read_text())
    pipe = StreamingPipeline.from_run(run, "B", backend="onnx")
    for trial in record["fold"]["test"]:
        features, positions = load_trial(run, "B", trial)
        results, tail = replay(pipe, features, positions)
        assert agreement(pipe, trial, results, tail, run)["gestures_match"]
        assert tail is not None and tail.tail
        assert np.array_equal(
            tail.gestures, record["predictions"][trial]["pred"][-len(tail.gestures) :]
        )
