"""The errors_hgb online classifier in the live path: a tiny recognition run (window and bounded
future) and a tiny ``model=errors_hgb model.online_window=30`` run on the same synthetic data,
streamed together, scored end to end, applied by ``surgact predict`` and beside an export."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from factories import (
    SMALL_BOUNDED,
    SMALL_NET,
    TINY_RUN,
    assert_latency_row,
    compose_cfg,
    streamed_errors,
)

from surgact.commands.stream import agreement, load_trial, replay
from surgact.errors import ConfigError
from surgact.experiment import loop
from surgact.experiment.hgb_store import MODEL_FILE
from surgact.experiment.run_folder import RunFolder
from surgact.runtime.error_stream import HGBErrorStage, error_stage_model, recording_probabilities
from surgact.runtime.pipeline import StreamingPipeline

pytestmark = pytest.mark.slow
FOLD = "B"
HGB_ONLINE = ["task=errors", "model=errors_hgb", "model.online_window=30", "features=k14"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("hgb_stream_runs")
    rec, bounded, err = out / "rec", out / "bounded", out / "err"
    loop.run(compose_cfg(*TINY_RUN, "features=k14", *SMALL_NET, out=rec))
    loop.run(compose_cfg(*TINY_RUN, *SMALL_BOUNDED, "features=k14", out=bounded))
    loop.run(compose_cfg(*TINY_RUN, *HGB_ONLINE, out=err))
    return {"rec": rec, "bounded": bounded, "err": err}


def _trial(runs: dict[str, Path], name: str):  # noqa: ANN202
    from surgact.data.features import modalities_for
    from surgact.runtime.run_folder import run_header
    from surgact.utils.registry import build_source

    source = build_source(run_header(runs["err"], FOLD)["config"]["data"], "test")
    return next(t for t in source.load([*modalities_for(["k14"]), "errors"]) if t.name == name)


def test_the_stream_stage_gives_the_runs_own_traces(runs: dict[str, Path]) -> None:
    """Parity: the stage the pipeline loads, fed a test trial window by window with the
    transcript's gestures as the recognized ones, gives each labelled segment the trace
    ``task=errors`` computed offline for it (the fold record's, rounded to 5 decimals)."""
    from surgact.commands.errors_e2e import transcript_ids
    from surgact.data.features import frame_features

    pipe = StreamingPipeline.from_run(runs["rec"], FOLD, errors_run=runs["err"])
    stage = pipe.errors
    assert isinstance(stage, HGBErrorStage) and stage.window == pipe.window == 30
    described = pipe.describe()["errors"]
    assert "not exportable" in described["stage"]
    assert described["online_window"] == 30 and described["trailing_window"] is None
    assert "errors" not in pipe.graphs()
    record = RunFolder(runs["err"]).read_fold(FOLD)
    checked = 0
    for name in record["fold"]["test"]:
        trial = _trial(runs, name)
        raw, ids = frame_features(trial, ["k14"]), transcript_ids(trial)
        stage.reset()
        streamed = np.concatenate(
            [
                stage.probabilities(raw[i : i + 30], ids[i : i + 30]).copy()
                for i in range(0, len(ids), 30)
            ]
        )
        for seg in (s for s in record["segments"] if s["trial"] == name):
            got = streamed[seg["start"] - 1 : seg["end"]]
            np.testing.assert_allclose(got, seg["trace"], atol=1e-5)
            checked += 1
    assert checked == len(record["segments"]) > 0


@pytest.mark.parametrize("recognizer", ["rec", "bounded"])
def test_stream_gives_the_error_probability_of_one_causal_pass(
    runs: dict[str, Path], recognizer: str
) -> None:
    pipe = StreamingPipeline.from_run(runs[recognizer], FOLD, errors_run=runs["err"])
    trial = str(RunFolder(runs["err"]).read_fold(FOLD)["fold"]["test"][0])
    features, positions = load_trial(runs[recognizer], FOLD, trial)
    results, tail = replay(pipe, features, positions)
    streamed, ids = streamed_errors(results, tail, len(features))
    offline = recording_probabilities(pipe.errors.classifier, pipe.errors.meta, features, ids)
    np.testing.assert_allclose(streamed, offline, atol=1e-6)
    assert pipe.newest_error is not None and pipe.newest_error[0] == len(features) - 1
    if recognizer == "rec":
        report = agreement(pipe, trial, results, tail, runs["rec"], features)["errors"]
        assert report["max_diff_vs_pass"] <= 1e-6 and report["alarm_threshold"] is not None


def test_error_probability_at_window_k_ignores_later_frames(runs: dict[str, Path]) -> None:
    pipe = StreamingPipeline.from_run(runs["rec"], FOLD, errors_run=runs["err"])
    trial = str(RunFolder(runs["err"]).read_fold(FOLD)["fold"]["test"][0])
    features, positions = load_trial(runs["rec"], FOLD, trial)
    results, _ = replay(pipe, features, positions)
    cut = 3 * pipe.window
    changed = features.copy()
    changed[cut:] = changed[cut:][::-1] * 3.0 + 1.0
    pipe.reset()
    again = [r for f in changed if (r := pipe.push(f)) is not None]
    before = np.concatenate([r.error_probs for r in results[:3]])
    np.testing.assert_array_equal(np.concatenate([r.error_probs for r in again[:3]]), before)


def test_end_to_end_scores_the_hgb_stage(runs: dict[str, Path]) -> None:
    """errors_e2e takes the errors_hgb online run: its transcript pass reproduces the run's
    own scores, and with a bounded recognizer it replays the live stream."""
    from surgact.commands.errors_e2e import evaluate

    record = RunFolder(runs["err"]).read_fold(FOLD)
    for rec in ("rec", "bounded"):
        fold = evaluate(runs["err"], runs[rec])["folds"][FOLD]
        got = fold["transcript"]["metrics"]
        assert got["auc"] == pytest.approx(record["metrics"]["auc"], abs=1e-6)
        for key in ("alarm/flagged", "alarm/false_alarms"):
            assert got[key] == pytest.approx(record["metrics"][key])
        assert fold["recognizer_future"] == (6 if rec == "bounded" else None)
        assert len(fold["recognized"]["segments"]) == len(record["segments"])


def test_predict_writes_the_hgb_error_column(runs: dict[str, Path], tmp_path: Path) -> None:
    from surgact.commands.predict import main as predict_main
    from surgact.runtime.error_stream import error_models, kinematic_frames

    trial = str(RunFolder(runs["err"]).read_fold(FOLD)["fold"]["test"][0])
    kin = _trial(runs, trial).kinematics
    path = tmp_path / f"{trial}.txt"
    np.savetxt(path, kin, fmt="%.6f")
    out = tmp_path / "out"
    args = ["--run", str(runs["rec"]), "--kinematics", str(path), "--out", str(out)]
    assert predict_main([*args, "--fold", FOLD, "--raw", "--errors-run", str(runs["err"])]) == 0
    table = np.genfromtxt(out / f"{trial}_probabilities.csv", delimiter=",", names=True)
    labels = np.loadtxt(out / f"{trial}.txt", dtype=str)
    ids = np.concatenate([[int(g[1:])] * (int(e) - int(s) + 1) for s, e, g in labels])
    clf, meta = error_models(runs["err"], [FOLD])[0]
    expect = recording_probabilities(clf, meta, kinematic_frames(meta, kin, str(path)), ids)
    np.testing.assert_allclose(table["error"], expect, atol=1e-5)
    assert np.ptp(table["error"]) > 0


def test_export_writes_the_recognizer_and_says_the_hgb_stage_stays(
    runs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from surgact.commands.export import main as export_main

    out = tmp_path / "x"
    argv = ["--run", str(runs["rec"]), "--fold", FOLD, "--out", str(out)]
    assert export_main([*argv, "--errors-run", str(runs["err"])]) in (0, None)
    printed = capsys.readouterr().out
    assert sum("not exportable" in line for line in printed.splitlines()) == 1
    assert not list(out.glob("errors.*")) and (out / "recognition.pt2").is_file()


def test_bad_errors_runs_are_one_line_naming_the_file(
    runs: dict[str, Path], tmp_path: Path
) -> None:
    import shutil

    import skops.io as sio
    from sklearn.linear_model import LogisticRegression

    segment = tmp_path / "segment"  # errors_hgb without model.online_window: no stream stage
    loop.run(compose_cfg(*TINY_RUN, "task=errors", "model=errors_hgb", "features=k14", out=segment))
    with pytest.raises(ConfigError, match=rf"{segment}.*fold {FOLD} has no error detector"):
        error_stage_model(segment, FOLD)
    with pytest.raises(ConfigError, match="fold C has no error detector"):
        error_stage_model(runs["err"], "C")
    other = tmp_path / "other"
    shutil.copytree(runs["err"], other, symlinks=True)
    model = RunFolder(other).fold_dir(FOLD) / MODEL_FILE
    model.write_bytes(sio.dumps(LogisticRegression().fit([[0.0], [1.0]], [0, 1])))
    with pytest.raises(ConfigError, match=rf"{model}: a LogisticRegression, not the HGB"):
        error_stage_model(other, FOLD)
    model.write_bytes(b"not a skops file")
    with pytest.raises(ConfigError, match=rf"{model}: not a readable skops file"):
        error_stage_model(other, FOLD)


def test_bench_times_one_hgb_push_beside_the_pipelines(runs: dict[str, Path]) -> None:
    from surgact.commands.bench.errors import HGB_GESTURES, rows

    out = rows(str(runs["rec"]), str(runs["err"]), FOLD, "eager", 3)
    names = [r["pipeline"] for r in out]
    assert names[:2] == ["recognition", "recognition + errors"]
    pushes = ("one errors_hgb push", "the same push, frames_summary + predict_proba")
    assert names[3:] == [f"{k} ({n}-frame gesture)" for n in HGB_GESTURES for k in pushes]
    assert all(r["copy_push"]["n"] == r["every_push"]["n"] - r["window_push"]["n"] for r in out[:2])
    for row in out[3:]:  # 50 calls at least, 5 rounds of 10
        assert_latency_row(row, 50)
