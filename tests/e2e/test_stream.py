"""Streaming API: a tiny run trained on the mini fixture, replayed frame by frame, must give the
offline evaluation's stitched predictions (recognition and, end to end, prediction)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from factories import MINI, TINY_TRAINING, compose_cfg

from surgact.commands.stream import agreement, load_trial, main, replay
from surgact.errors import ConfigError
from surgact.experiment import loop
from surgact.runtime.pipeline import StreamingPipeline

# TorchScript is deprecated: no torch.jit deprecation may come out of these paths.
pytestmark = pytest.mark.filterwarnings("error::DeprecationWarning:torch.jit")
FOLD, TRIAL = "E", "Suturing_E003"  # training users B (B002 = validation) and C
TINY = [
    *TINY_TRAINING,
    f"fold={FOLD}",
    "data=jigsaws",
]


def _run(overrides: list[str]) -> None:
    loop.run(compose_cfg(*TINY, *overrides))


@pytest.fixture(scope="session")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A recognition run (k14) and an end-to-end prediction run (k14_g) reusing it."""
    root = MINI / "JIGSAWS"
    out = tmp_path_factory.mktemp("stream_runs")
    rec, pred = out / "rec", out / "pred"
    _run(
        [
            f"data.root={root}",
            "features=k14",
            f"output_dir={rec}",
            "model.net.d_model=16",
            "model.net.n_layers=1",
            "model.net.ff_dim=32",
            "model.net.tcn_channels=[16]",
        ]
    )
    _run(
        [
            f"data.root={root}",
            "task=prediction",
            "features=k14_g",
            "task.gestures=recognized",
            "task.recognition.model=recognition",  # the window run above
            "task.recognition.overrides=[]",
            f"task.recognition.dir={rec / 'folds'}",
            f"output_dir={pred}",
            "model.net.d_model=16",
            "model.net.enc_layers=1",
            "model.net.dec_layers=1",
            "model.net.ff_dim=32",
        ]
    )
    return {"rec": rec, "pred": pred}


@pytest.mark.parametrize("backend", ["eager", "export", "onnx"])
def test_recognition_matches_offline(runs: dict[str, Path], backend: str) -> None:
    if backend == "onnx":
        pytest.importorskip("onnxruntime")
    pipe = StreamingPipeline.from_run(runs["rec"], FOLD, backend=backend)
    assert not pipe.has_prediction
    features, positions = load_trial(runs["rec"], FOLD, TRIAL)
    results, tail = replay(pipe, features, positions)
    report = agreement(pipe, TRIAL, results, tail, runs["rec"])
    assert report["full_window_frames"] == len(features) // 30 * 30 > 0
    assert report["full_window_matches"] == report["full_window_frames"]
    assert report["tail_frames"] == len(features) % 30
    assert report["tail_matches"] == report["tail_frames"]
    assert all(len(r.gestures) == 30 for r in results)


@pytest.mark.parametrize("backend", ["eager", "onnx"])
def test_prediction_stream_matches_offline(runs: dict[str, Path], backend: str) -> None:
    if backend == "onnx":
        pytest.importorskip("onnxruntime")
    pipe = StreamingPipeline.from_run(runs["pred"], FOLD, backend=backend)
    assert pipe.has_prediction
    features, positions = load_trial(runs["pred"], FOLD, TRIAL)
    results, tail = replay(pipe, features, positions)
    report = agreement(pipe, TRIAL, results, tail, runs["pred"])
    assert report["gestures_match"] and report["tail_matches"] == report["tail_frames"]
    pred = report["prediction"]
    assert pred["offline_gestures"] == "recognized"
    assert pred["compared_windows"] >= 2
    assert pred["gesture_windows_match"] == pred["compared_windows"]
    assert pred["max_position_diff_mm"] < 2e-3  # offline positions are rounded to 1 um
    first = results[0]
    assert first.future_gestures.shape == (10,) and first.future_positions.shape == (10, 6)


def test_push_forms_and_windows(runs: dict[str, Path]) -> None:
    pipe = StreamingPipeline.from_run(runs["pred"], FOLD)
    features, positions = load_trial(runs["pred"], FOLD, TRIAL)
    as_arrays = [pipe.push(f) for f in features[:60]]  # k14 holds the tool-tip positions
    assert [i for i, r in enumerate(as_arrays) if r is not None] == [29, 59]
    assert pipe.flush() is None  # nothing left after the last full window
    pipe.reset()
    frames = zip(features[:60], positions[:60], strict=True)
    as_dicts = [pipe.push({"k14": f, "positions": p}) for f, p in frames]
    for a, b in zip([r for r in as_arrays if r], [r for r in as_dicts if r], strict=True):
        np.testing.assert_array_equal(a.gestures, b.gestures)
        np.testing.assert_array_equal(a.future_gestures, b.future_gestures)
        np.testing.assert_allclose(a.future_positions, b.future_positions, atol=1e-6)
    classes = json.loads((runs["rec"] / "folds" / f"fold_{FOLD}.json").read_text())["classes"]
    assert set(as_dicts[29].gesture_ids.tolist()) <= set(classes)


def test_prediction_off_and_cli(
    runs: dict[str, Path], capsys: pytest.CaptureFixture, tmp_path: Path
) -> None:
    pipe = StreamingPipeline.from_run(runs["pred"], FOLD, prediction=False)
    assert not pipe.has_prediction
    report = tmp_path / "replay.json"
    args = ["--run", str(runs["pred"]), "--fold", FOLD, "--trial", TRIAL, "--out", str(report)]
    code = main(args)
    out = capsys.readouterr().out
    assert code == 0, out
    assert "frames of full windows match" in out and "prediction vs offline" in out
    written = json.loads(report.read_text())  # what it ran on: run, checkpoints, data, commit
    assert written["agreement"]["gestures_match"] and written["data_hash"]
    assert written["machine"]["git"]["commit"] and set(written["checkpoints"]) == {
        "recognition",
        "prediction",
    }


def test_export_run_writes_files_that_match_eager(runs: dict[str, Path], tmp_path: Path) -> None:
    pytest.importorskip("onnxruntime")
    import torch

    from surgact.commands.export import main as export_main
    from surgact.runtime.backends import OnnxRunner

    out = tmp_path / "exported"
    args = ["--run", str(runs["pred"]), "--fold", FOLD, "--out", str(out)]
    assert export_main(args) == 0
    report = json.loads((out / "meta.json").read_text())
    before = (out / "pipeline.b1.onnx").stat().st_mtime_ns
    with pytest.raises(ConfigError, match="already holds"):  # nothing written is replaced
        export_main(args)
    assert (out / "pipeline.b1.onnx").stat().st_mtime_ns == before
    assert export_main([*args, "--overwrite"]) == 0
    assert set(report["parity"]) == {"recognition", "prediction", "pipeline"}
    for name, backends in report["parity"].items():
        assert set(backends) == {"export", "onnx", "onnx_static"}
        assert max(max(d.values()) for d in backends.values()) <= 1e-5, (name, backends)
        for suffix in (".pt2", ".onnx", ".b1.onnx"):
            assert (out / f"{name}{suffix}").is_file()
    # The batch-1 file runs the streaming window: same gestures as the eager pipeline.
    pipe = StreamingPipeline.from_run(runs["pred"], FOLD, backend="eager")
    inputs = pipe.example_inputs("pipeline", batch=1)
    with torch.no_grad():
        want = pipe.graphs()["pipeline"](*(torch.from_numpy(a) for a in inputs))
    got = OnnxRunner(out / "pipeline.b1.onnx")(*inputs, names=("x", "x_obs", "pos_last"))
    np.testing.assert_array_equal(got[1], want[1].numpy())
    np.testing.assert_allclose(got[4], want[4].numpy(), atol=1e-5)
