"""The online error detector in the live path: a tiny recognition run and a tiny
``model=errors_online`` run on the same synthetic data, streamed together, exported and applied
by ``surgact predict``."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from factories import SMALL_BOUNDED, TINY_RUN, assert_one_line_error, compose_cfg, streamed_errors

from surgact.commands.export import export_run
from surgact.commands.stream import agreement, load_trial, replay
from surgact.errors import ConfigError
from surgact.experiment import loop
from surgact.runtime.backends import PARITY_TOLERANCE
from surgact.runtime.error_stream import recording_probabilities
from surgact.runtime.pipeline import StreamingPipeline

pytestmark = pytest.mark.slow
FOLD = "B"


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("error_stream_runs")
    rec, err = out / "rec", out / "err"
    small = ["model.net.d_model=16", "model.net.n_layers=1", "model.net.ff_dim=32"]
    loop.run(compose_cfg(*TINY_RUN, "features=k14", *small, "model.net.tcn_channels=[16]", out=rec))
    loop.run(compose_cfg(*TINY_RUN, "task=errors", "model=errors_online", "features=k14", out=err))
    return {"rec": rec, "err": err}


@pytest.fixture(scope="module")
def bounded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A bounded-future recognition run on the errors run's data and fold."""
    out = tmp_path_factory.mktemp("error_stream_bounded") / "rec"
    loop.run(compose_cfg(*TINY_RUN, *SMALL_BOUNDED, "features=k14", out=out))
    return out


def _test_trial(run: Path) -> str:
    from surgact.runtime.run_folder import run_header

    return str(run_header(run, FOLD)["fold"]["test"][0])


def _stream(runs: dict[str, Path], backend: str = "eager"):  # noqa: ANN202
    pipe = StreamingPipeline.from_run(runs["rec"], FOLD, backend, errors_run=runs["err"])
    trial = _test_trial(runs["rec"])
    features, positions = load_trial(runs["rec"], FOLD, trial)
    results, tail = replay(pipe, features, positions)
    return pipe, trial, features, results, tail


@pytest.mark.parametrize("backend", ["eager", "export", "onnx"])
def test_stream_gives_the_error_probability_of_one_causal_pass(
    runs: dict[str, Path], backend: str
) -> None:
    pipe, trial, features, results, tail = _stream(runs, backend)
    assert all(r.error_probs is not None and len(r.error_probs) == pipe.window for r in results)
    assert results[0].error_probability == pytest.approx(float(results[0].error_probs[-1]))
    streamed, ids = streamed_errors(results, tail, len(features))
    offline = recording_probabilities(pipe.errors.graph, pipe.errors.meta, features, ids)
    np.testing.assert_allclose(streamed, offline, atol=1e-5)
    assert np.ptp(streamed) > 0  # a trace that moves, not a constant
    assert pipe.newest_error == (len(features) - 1, float(streamed[-1]))  # the flushed tail's
    report = agreement(pipe, trial, results, tail, runs["rec"], features)["errors"]
    assert report["max_diff_vs_pass"] <= 1e-5 and report["alarm_threshold"] is not None


def test_error_probability_at_t_ignores_later_frames(runs: dict[str, Path]) -> None:
    """Frames after a window do not change that window's error probabilities (the
    recognizer's labels of a window depend on the window's frames only; the detector is
    causal)."""
    pipe, _, features, results, _ = _stream(runs)
    cut = 2 * pipe.window
    changed = features.copy()
    changed[cut:] = changed[cut:][::-1] * 3.0 + 1.0
    pipe.reset()
    again = [pipe.push(f) for f in changed]
    again = [r for r in again if r is not None]
    before = np.concatenate([r.error_probs for r in results[:2]])
    np.testing.assert_array_equal(np.concatenate([r.error_probs for r in again[:2]]), before)
    later = np.concatenate([r.error_probs for r in again[2:]])
    assert not np.allclose(later, np.concatenate([r.error_probs for r in results[2:]]))


def test_detector_of_another_fold_is_refused(runs: dict[str, Path], tmp_path: Path) -> None:
    from surgact.runtime.error_stream import error_stage_model
    from surgact.runtime.run_folder import fold_checkpoint

    other = compose_cfg(
        *TINY_RUN, "task=errors", "model=errors_online", "features=k14", "fold=C", out=tmp_path
    )
    loop.run(other)
    with pytest.raises(ConfigError, match="pair the same fold"):
        StreamingPipeline.from_checkpoints(
            fold_checkpoint(runs["rec"], FOLD), errors=error_stage_model(tmp_path, "C")
        )


def _exported_detector(report: dict, out: Path, frames: int) -> None:
    """The detector's files are written, match eager, and take ``frames`` frames a call."""
    from surgact.runtime.backends import OnnxRunner

    assert {"errors.pt2", "errors.onnx", "errors.b1.onnx"} <= set(report["files"])
    parity = report["parity"]["errors"]
    assert set(parity) == {"export", "onnx", "onnx_static"}
    assert max(max(d.values()) for d in parity.values()) <= PARITY_TOLERANCE
    assert report["meta"]["errors"]["held_out"] == FOLD
    assert report["meta"]["errors"]["frames"] == frames
    for name in ("errors.onnx", "errors.b1.onnx"):
        shapes = {i.name: i.shape for i in OnnxRunner(out / name).session.get_inputs()}
        assert shapes["x"][:2] == shapes["gesture"] == shapes["elapsed"] == [1, frames]


def test_export_writes_the_detector_with_parity(runs: dict[str, Path], tmp_path: Path) -> None:
    report = export_run(runs["rec"], FOLD, tmp_path / "x", errors_run=runs["err"])
    _exported_detector(report, tmp_path / "x", 30)  # a window recognizer's step: the window


def test_export_writes_the_detector_at_the_block_beside_a_bounded_recognizer(
    runs: dict[str, Path], bounded: Path, tmp_path: Path
) -> None:
    """Beside a bounded recognizer the detector runs block by block: its files take a block."""
    report = export_run(bounded, FOLD, tmp_path / "x", errors_run=runs["err"])
    assert {"recognition.pt2", "recognition.b1.onnx"} <= set(report["files"])
    assert max(report["parity"]["recognition"]["onnx_static"].values()) <= PARITY_TOLERANCE
    _exported_detector(report, tmp_path / "x", report["meta"]["frame_step"])
    pipe = StreamingPipeline.from_run(bounded, FOLD, errors_run=runs["err"])
    assert pipe.errors.frames == pipe.step == report["meta"]["frame_step"] < pipe.window


def test_surgact_stream_replays_the_detector_beside_a_bounded_recognizer(
    runs: dict[str, Path], bounded: Path, tmp_path: Path
) -> None:
    """``surgact stream --errors-run`` with a bounded-future recognizer: the windows' error
    probabilities (each ``lag`` frames late) and the tail's are the one causal pass over the
    streamed gestures, which are the offline evaluation's."""
    import json

    from surgact.commands.cli import main as cli_main

    trial = _test_trial(bounded)
    out = tmp_path / "stream.json"
    argv = ["stream", "--run", str(bounded), "--fold", FOLD, "--trial", trial]
    assert cli_main([*argv, "--errors-run", str(runs["err"]), "--out", str(out)]) == 0
    report = json.loads(out.read_text())["agreement"]
    assert report["gestures_match"] and report["tail_matches"] == report["tail_frames"] > 0
    errors = report["errors"]
    assert errors["frames"] == report["frames"] and errors["max_diff_vs_pass"] <= 1e-5
    pipe = StreamingPipeline.from_run(bounded, FOLD, errors_run=runs["err"])
    assert pipe.bounded and pipe.lag == 6
    features, positions = load_trial(bounded, FOLD, trial)
    results, tail = replay(pipe, features, positions)
    assert tail is not None and len(tail.error_probs) == len(tail.gestures) > 6
    streamed = np.concatenate([*(r.error_probs for r in results), tail.error_probs])
    ids = np.concatenate([*(r.gesture_ids for r in results), tail.gesture_ids])
    offline = recording_probabilities(pipe.errors.graph, pipe.errors.meta, features, ids)
    np.testing.assert_allclose(streamed, offline, atol=1e-5)


@pytest.mark.parametrize("recognizer", ["rec", "bounded"])
def test_predict_writes_the_error_column_and_band(
    runs: dict[str, Path], recognizer: str, request: pytest.FixtureRequest, tmp_path: Path
) -> None:
    from surgact.commands.predict import main as predict_main
    from surgact.runtime.error_stream import error_models, kinematic_frames
    from surgact.runtime.run_folder import run_header
    from surgact.utils.registry import build_source

    rec = runs["rec"] if recognizer == "rec" else request.getfixturevalue("bounded")
    header = run_header(rec, FOLD)
    trial = _test_trial(rec)
    source = build_source(header["config"]["data"], "test")
    kin = next(t for t in source.load(["kinematics"]) if t.name == trial).kinematics
    path = tmp_path / f"{trial}.txt"
    np.savetxt(path, kin, fmt="%.6f")
    out = tmp_path / "out"
    args = ["--run", str(rec), "--kinematics", str(path), "--out", str(out)]
    assert predict_main([*args, "--fold", FOLD, "--raw", "--errors-run", str(runs["err"])]) == 0
    table = np.genfromtxt(out / f"{trial}_probabilities.csv", delimiter=",", names=True)
    assert "error" in table.dtype.names
    labels = np.loadtxt(out / f"{trial}.txt", dtype=str)
    ids = np.concatenate([[int(g[1:])] * (int(e) - int(s) + 1) for s, e, g in labels])
    graph, meta = error_models(runs["err"], [FOLD])[0]
    expect = recording_probabilities(graph, meta, kinematic_frames(meta, kin, str(path)), ids)
    np.testing.assert_allclose(table["error"], expect, atol=1e-5)
    assert (out / f"{trial}.png").stat().st_size > 0
    # the live path pushed the same kinematic rows gives the same error column
    pipe = StreamingPipeline.from_run(rec, FOLD, errors_run=runs["err"])
    done = [r for row in kin if (r := pipe.push({"kinematics": row})) is not None]
    done += [tail] if (tail := pipe.flush()) is not None else []
    np.testing.assert_array_equal(np.concatenate([r.gesture_ids for r in done]), ids)
    np.testing.assert_allclose(
        np.concatenate([r.error_probs for r in done]), table["error"], atol=1e-5
    )


def test_end_to_end_scores_with_the_training_users_thresholds(runs: dict[str, Path]) -> None:
    """The e2e evaluation's transcript pass reproduces the errors run's own test scores; the
    recognized pass uses the same thresholds, which the fold record says were chosen on the
    training users' trials."""
    from surgact.commands.errors_e2e import evaluate, fold_thresholds
    from surgact.experiment.run_folder import RunFolder

    report = evaluate(runs["err"], runs["rec"])
    record = RunFolder(runs["err"]).read_fold(FOLD)
    fold = report["folds"][FOLD]
    assert fold["transcript"]["metrics"]["auc"] == pytest.approx(record["metrics"]["auc"], abs=1e-6)
    for key in ("alarm/flagged", "alarm/false_alarms"):
        assert fold["transcript"]["metrics"][key] == pytest.approx(record["metrics"][key])
    decision, _ = fold_thresholds(record)
    assert all(s["pred"] == int(s["prob"] >= decision) for s in fold["recognized"]["segments"])
    shares = [s["recognized_share"] for s in fold["recognized"]["segments"]]
    assert 0.0 <= min(shares) and max(shares) <= 1.0
    with pytest.raises(ConfigError, match="training-user thresholds"):
        fold_thresholds({**record, "thresholds": {"decision": 0.5, "alarm": 0.5, "chosen_on": "x"}})


def test_end_to_end_thresholds_ignore_the_test_users_gestures(
    runs: dict[str, Path], tmp_path: Path
) -> None:
    """Other recognized gestures of the test user change its scores, not the thresholds."""
    import json
    import shutil

    from surgact.commands.errors_e2e import evaluate

    rec = tmp_path / "rec"
    shutil.copytree(runs["rec"], rec, symlinks=True)
    path = rec / "folds" / f"fold_{FOLD}.json"
    record = json.loads(path.read_text())
    for entry in record["predictions"].values():
        entry["pred"] = [(p + 1) % len(record["classes"]) for p in entry["pred"]]
    path.write_text(json.dumps(record))
    a = evaluate(runs["err"], runs["rec"])["folds"][FOLD]
    b = evaluate(runs["err"], rec)["folds"][FOLD]
    assert a["thresholds"] == b["thresholds"]
    probs = [[s["prob"] for s in f["recognized"]["segments"]] for f in (a, b)]
    assert probs[0] != probs[1]


def test_end_to_end_with_a_bounded_recognizer_scores_the_live_stream(
    runs: dict[str, Path], bounded: Path
) -> None:
    """With a bounded-future recognizer the e2e evaluation replays each test trial through the
    live pipeline: its gestures are the stream's (which are the recorded offline
    predictions), and the probability a frame is scored with is the pipeline's
    ``newest_error`` after that frame's push: block by block, at least the recognizer's lag
    old, never a whole window's."""
    from surgact.commands.errors_e2e import evaluate, live_stream, newest_trace, recognized_ids
    from surgact.data.features import modalities_for
    from surgact.experiment.run_folder import RunFolder
    from surgact.runtime.run_folder import run_header
    from surgact.utils.registry import build_source

    report = evaluate(runs["err"], bounded)
    fold = report["folds"][FOLD]
    assert fold["recognizer_future"] == 6
    config = run_header(runs["err"], FOLD)["config"]
    source = build_source(config["data"], "test")
    trials = {t.name: t for t in source.load([*modalities_for(["k14"]), "errors"])}
    name = _test_trial(bounded)
    trial = trials[name]
    ids, prob, newest = live_stream(bounded, runs["err"], FOLD, trial)
    # the live pipeline's own replay of the trial gives the same gestures and newest_error
    pipe = StreamingPipeline.from_run(bounded, FOLD, errors_run=runs["err"])
    features, positions = load_trial(bounded, FOLD, name)
    results, held = [], []
    for f, p in zip(features, positions, strict=True):
        if (r := pipe.push({"features": f, "positions": p})) is not None:
            results.append(r)
        held.append(pipe.newest_error)
    tail = pipe.flush()
    held[-1] = pipe.newest_error
    frames = np.flatnonzero(trial.labeled_mask())
    streamed = np.concatenate([*(r.gesture_ids for r in results), tail.gesture_ids])
    np.testing.assert_array_equal(ids[frames], streamed)
    np.testing.assert_array_equal(
        prob[frames], np.concatenate([*(r.error_probs for r in results), tail.error_probs])
    )
    rec = RunFolder(bounded).read_fold(FOLD)
    offline = recognized_ids(trial, rec["predictions"][name]["pred"], rec["classes"])
    np.testing.assert_array_equal(ids, offline)
    trace = newest_trace(prob, newest, frames)
    for i, h in enumerate(held):
        assert (newest[frames[i]] < 0) if h is None else newest[frames[i]] == frames[h[0]]
        assert trace[i] == (0.0 if h is None else pytest.approx(h[1]))
    # causal: a frame's probability is out at least the lag later; block by block, so at
    # every push after the first the newest is less than a window old beyond the lag
    stream_newest = np.searchsorted(frames, newest[frames[:-1]])
    assert np.all(trace[: pipe.lag] == 0.0)
    out = newest[frames[:-1]] >= 0
    gap = np.arange(len(frames) - 1)[out] - stream_newest[out]
    assert gap.min() >= pipe.lag and gap.max() < pipe.lag + pipe.window - 1
    from surgact.commands.errors_e2e import fold_thresholds
    from surgact.metrics.errors import first_alarm

    alarm = fold_thresholds(RunFolder(runs["err"]).read_fold(FOLD))[1]
    held_trace = np.zeros(trial.n_frames)
    held_trace[frames] = trace
    before = 0  # segments whose first frames hold a value about the gesture before
    for seg in (s for s in fold["recognized"]["segments"] if s["trial"] == name):
        a, b = seg["start"] - 1, seg["end"]
        # a value scores the gesture it is about: one about a frame before it began is 0
        own = np.where(newest[a:b] >= a, held_trace[a:b], 0.0)
        before += int(np.any(newest[a:b] < a))
        assert seg["prob"] == pytest.approx(float(own[-1]))
        assert seg["alarm_frame"] == first_alarm(own, alarm)
        assert seg["carried_alarm_frame"] == first_alarm(held_trace[a:b], alarm)
        share = float(np.mean(ids[seg["start"] - 1 : seg["end"]] == seg["gesture"]))
        assert seg["recognized_share"] == pytest.approx(share)
    assert before > 0  # the lag: the gesture before's value opens some segments
    # the transcript pass is the errors run's own, whatever the recognizer
    record = RunFolder(runs["err"]).read_fold(FOLD)
    assert fold["transcript"]["metrics"]["auc"] == pytest.approx(record["metrics"]["auc"], abs=1e-6)
    for key in ("flagged", "false_alarms"):
        assert fold["transcript"]["metrics"][f"carried_alarm/{key}"] == pytest.approx(
            fold["transcript"]["metrics"][f"alarm/{key}"]
        )


def test_end_to_end_thresholds_on_recognized_replays_of_the_validation_trials(
    runs: dict[str, Path], bounded: Path, tmp_path: Path
) -> None:
    """--threshold-recognition-run: the recognized pass's thresholds are chosen on the errors
    run's validation trials replayed live through a recognizer that did not train on them; the
    transcript pass keeps the run's; a recognizer that trained on them is refused."""
    from surgact.commands.errors_e2e import evaluate, live_traces
    from surgact.data.features import modalities_for
    from surgact.experiment.run_folder import RunFolder
    from surgact.metrics.errors import alarm_threshold, best_f1_threshold
    from surgact.runtime.run_folder import run_header
    from surgact.utils.registry import build_source

    held = tmp_path / "held"
    cfg = compose_cfg(
        *TINY_RUN, *SMALL_BOUNDED, "features=k14", "task.datamodule.val=trial", out=held
    )
    loop.run(cfg)
    record = RunFolder(runs["err"]).read_fold(FOLD)
    val = list(record["fold"]["val"])
    assert val and not set(val) & set(RunFolder(held).read_fold(FOLD)["fold"]["train"])
    fold = evaluate(runs["err"], bounded, held)["folds"][FOLD]
    chosen = fold["recognized_thresholds"]
    assert all(name in chosen["chosen_on"] for name in val)
    config = run_header(runs["err"], FOLD)["config"]
    trials = {
        t.name: t
        for t in build_source(config["data"], "test").load([*modalities_for(["k14"]), "errors"])
    }
    gestures = [int(g) for g in record["gestures"]]
    traces, labels = live_traces(held, runs["err"], FOLD, [trials[n] for n in val], gestures)
    assert chosen["alarm"] == alarm_threshold(traces, labels, record["max_false_alarms"])
    ends = np.array([t[-1] for t in traces])
    assert chosen["decision"] == best_f1_threshold(ends, np.array(labels))
    segs = fold["recognized"]["segments"]
    assert all(s["pred"] == int(s["prob"] >= chosen["decision"]) for s in segs)
    plain = evaluate(runs["err"], bounded)["folds"][FOLD]
    assert fold["transcript"] == plain["transcript"]  # the run's own thresholds
    assert [s["prob"] for s in segs] == [s["prob"] for s in plain["recognized"]["segments"]]
    with pytest.raises(ConfigError, match="trained on the errors run's validation trials"):
        evaluate(runs["err"], bounded, bounded)


def test_end_to_end_refuses_a_whole_trial_recognizer(runs: dict[str, Path], tmp_path: Path) -> None:
    from surgact.commands.errors_e2e import main as e2e_main

    rec = tmp_path / "whole"
    loop.run(
        compose_cfg(*TINY_RUN, *SMALL_BOUNDED, "features=k14", "model.net.future=null", out=rec)
    )
    out = tmp_path / "e2e.json"
    argv = ["--errors-run", str(runs["err"]), "--recognition-run", str(rec), "--out", str(out)]
    with pytest.raises(ConfigError, match=r"whole-trial offline recognizer.*not real time"):
        e2e_main(argv)
    assert not out.exists()
    # from the command line: one line, no traceback
    command = [sys.executable, "-m", "surgact.commands.errors_e2e", *argv]
    proc = subprocess.run(command, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert_one_line_error(proc, "whole-trial offline recognizer", "not real time")
    assert not out.exists()


def test_bench_times_the_error_stage_at_the_step_the_stream_runs(
    runs: dict[str, Path], bounded: Path
) -> None:
    """``bench.errors`` times the stage on the step the stream runs it on: a window recognizer's
    window, a bounded recognizer's block (whose other block pushes it times apart)."""
    from surgact.commands.bench.errors import rows

    for rec in (runs["rec"], bounded):
        pipe = StreamingPipeline.from_run(rec, FOLD, errors_run=runs["err"])
        out = rows(str(rec), str(runs["err"]), FOLD, "eager", 3)
        on = "a block" if pipe.bounded else "a window"
        names = [
            "recognition",
            "recognition + errors",
            f"the error stage on {on} ({pipe.step} frames)",
        ]
        assert [r["pipeline"] for r in out] == names
        assert out[-1]["frames"] == pipe.errors.frames == pipe.step
        assert all(bool(r["step_push"]) == pipe.bounded for r in out[:2])
