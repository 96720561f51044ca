"""``surgact predict`` and ``surgact evaluate``: a finished run's fold models applied without
training, reproducing the run's own offline evaluation; model identity in the run's files."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from factories import MINI, TINY_TRAINING, compose_cfg
from omegaconf import open_dict

from surgact.commands.cli import main as cli_main
from surgact.config import compose_config
from surgact.data.jigsaws_format import read_kinematics
from surgact.experiment import loop
from surgact.experiment.identity import causality, model_name
from surgact.reporting.tables import build_report

JIGSAWS = MINI / "JIGSAWS"
KINEMATICS = JIGSAWS / "Suturing" / "kinematics" / "AllGestures"
FOLD, TRIAL = "E", "Suturing_E003"
TINY = [
    *TINY_TRAINING,
    f"fold={FOLD}",
    "data=jigsaws",
    f"data.root={JIGSAWS}",
    "features=k14",
]
WINDOW = [
    "model.net.d_model=16",
    "model.net.n_layers=1",
    "model.net.ff_dim=32",
    "model.net.tcn_channels=[16]",
]
STREAM = [  # the real-time recognizer: the offline network with 1 s of future
    "model=recognition_offline",
    "model.net.channels=8",
    "model.net.n_layers=3",
    "model.net.n_stages=2",
    "model.net.frame_step=3",
    "model.net.future=30",
]


def _run(overrides: list[str]) -> None:
    loop.run(compose_cfg(*TINY, *overrides))


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Two models of the same features and data: the paper's window model and the stream one."""
    out = tmp_path_factory.mktemp("apply_runs")
    _run([*WINDOW, f"output_dir={out / 'window'}"])
    _run([*STREAM, f"output_dir={out / 'stream'}"])
    return {"window": out / "window", "stream": out / "stream"}


def labeled_frames_file(folder: Path) -> Path:
    """The test trial's labeled frames as a kinematics file without a transcript (what the
    offline evaluation scores, so predict must give the fold JSON's predictions)."""
    from surgact.data.jigsaws import JigsawsSource

    (trial,) = [t for t in JigsawsSource(str(JIGSAWS)).load({"kinematics"}) if t.name == TRIAL]
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{TRIAL}.txt"
    np.savetxt(path, trial.kinematics[trial.labeled_mask()], fmt="%.6e")
    return path


def test_results_record_the_model_and_its_causality(runs: dict[str, Path]) -> None:
    window = json.loads((runs["window"] / "results.json").read_text())
    stream = json.loads((runs["stream"] / "results.json").read_text())
    assert (window["model"], window["causality"]) == ("recognition", "lookahead")
    assert (stream["model"], stream["causality"]) == ("recognition_offline", "lookahead")
    fold = json.loads((runs["stream"] / "folds" / f"fold_{FOLD}.json").read_text())
    assert fold["model"] == "recognition_offline"
    # both runs side by side in one report, one row each
    both = runs["window"].parent
    t1 = next(t for t in build_report(both).tables if t.name == "table1")
    assert [r[0] for r in t1.rows] == [
        "k14 [recognition, lookahead]",
        "k14 [recognition_offline, lookahead]",
    ]


def test_identity_of_older_results_and_options() -> None:
    stream = {"_target_": "surgact.models.recognition_offline.OfflineRecognitionModule"}
    assert model_name({"model": stream}) == "recognition_offline"
    assert causality({"model": {**stream, "net": {"future": 0}}}) == "causal"
    assert causality({"model": {**stream, "net": {"future": 30}}}) == "lookahead"
    assert causality({"model": stream}) == "offline"
    assert model_name({"model": {"name": "recognition_hgb"}}) == "recognition_hgb"
    assert causality({"model": {"name": "recognition_hgb"}}) == "causal"
    hgb = {"name": "errors_hgb", "online_window": None}
    assert causality({"model": hgb}) == "lookahead"  # each segment judged whole
    assert causality({"model": {**hgb, "online_window": 30}}) == "causal"  # at the pushes
    assert model_name({"task": {"name": "recognition"}, "model": {"d_model": 60}}) == "recognition"
    # a result file's own record wins (e.g. an offline option of the same class)
    assert causality({"model": stream}, recorded="causal") == "causal"
    assert model_name({"model": stream}, recorded="recognition_hgb") == "recognition_hgb"


def test_run_folders_carry_the_model() -> None:
    cfg, paper = compose_config(["model=recognition_offline"]), compose_config()
    from hydra.core.hydra_config import HydraConfig

    before = HydraConfig.instance().cfg
    try:
        for config, model in ((cfg, "recognition_offline"), (paper, "recognition")):
            with open_dict(config):
                config.hydra.job.num = 3  # set by the launcher of a multirun
            HydraConfig.instance().set_config(config)  # what resolves ${hydra:...}
            run_dir = str(config.hydra.run.dir)
            assert f"outputs/recognition/synthetic/Suturing/{model}/k14_c/" in run_dir
            assert config.hydra.sweep.subdir == f"3_recognition_Suturing_{model}_k14_c"
    finally:  # no Hydra job is running in the other tests
        HydraConfig.instance().cfg = before


@pytest.mark.parametrize("model", ["window", "stream"])
def test_predict_gives_the_offline_evaluation(
    runs: dict[str, Path], model: str, tmp_path: Path
) -> None:
    run = runs[model]
    source = labeled_frames_file(tmp_path / "in")
    out = tmp_path / "out"
    assert (
        cli_main(
            [
                "predict",
                "--run",
                str(run),
                "--kinematics",
                str(source.parent),
                "--out",
                str(out),
                "--fold",
                FOLD,
            ]
        )
        == 0
    )
    offline = json.loads((run / "folds" / f"fold_{FOLD}.json").read_text())["predictions"][TRIAL]
    classes = [1, 2, 3, 4, 5, 6, 8, 9, 10, 11]
    # the transcript: start end Gk lines covering every frame once
    labels = []
    for line in (out / f"{TRIAL}.txt").read_text().splitlines():
        start, end, gesture = line.split()
        assert int(start) == len(labels) + 1
        labels += [classes.index(int(gesture[1:]))] * (int(end) - int(start) + 1)
    assert labels == offline["pred"]
    rows = list(csv.reader((out / f"{TRIAL}_probabilities.csv").open()))
    assert rows[0] == ["frame", *(f"G{c}" for c in classes)]
    probs = np.array([[float(v) for v in r[1:]] for r in rows[1:]])
    assert len(probs) == len(labels) and np.allclose(probs.sum(1), 1.0, atol=1e-3)
    assert (probs.argmax(1) == np.array(labels)).mean() > 0.99  # ties at 5 decimals aside
    assert (out / f"{TRIAL}.png").stat().st_size > 1000
    summary = json.loads((out / "predict.json").read_text())
    assert summary["folds"] == [FOLD] and summary["mode"].split(", decoder ")[0] == f"fold {FOLD}"


def test_predict_ensemble_and_refusals(runs: dict[str, Path], tmp_path: Path, capsys) -> None:
    run, out = runs["window"], tmp_path / "out"
    raw = KINEMATICS / f"{TRIAL}.txt"
    assert (
        cli_main(["predict", "--run", str(run), "--kinematics", str(raw), "--out", str(out)]) == 0
    )
    summary = json.loads((out / "predict.json").read_text())
    assert summary["mode"] == "ensemble of 1 folds" and summary["model"] == "recognition"
    frames = len(read_kinematics(raw))
    assert summary["files"][str(raw)]["frames"] == frames  # every frame, labelled or not
    before = (out / f"{TRIAL}.txt").read_text()
    capsys.readouterr()

    def refused(*args: str) -> str:
        assert cli_main(["predict", *args]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1, err
        return err[0]

    # nothing already written is replaced
    assert "exist" in refused("--run", str(run), "--kinematics", str(raw), "--out", str(out))
    assert (out / f"{TRIAL}.txt").read_text() == before
    assert "no such run folder" in refused(
        "--run", str(tmp_path / "none"), "--kinematics", str(raw), "--out", str(tmp_path / "o2")
    )
    unfinished = tmp_path / "unfinished"
    shutil.copytree(run, unfinished)
    (unfinished / "results.json").unlink()
    assert "unfinished run" in refused(
        "--run", str(unfinished), "--kinematics", str(raw), "--out", str(tmp_path / "o3")
    )
    bad = tmp_path / "bad" / "Suturing_X001.txt"
    bad.parent.mkdir()
    lines = raw.read_text().splitlines()
    bad.write_text("\n".join([*lines[:4], " ".join(lines[4].split()[:70]), *lines[5:]]) + "\n")
    message = refused("--run", str(run), "--kinematics", str(bad), "--out", str(tmp_path / "o4"))
    assert str(bad) in message and "line 5: 70 columns, expected 76" in message
    assert not (tmp_path / "o4").exists()
    other_fold = ("--out", str(tmp_path / "o5"), "--fold", "Z")
    assert "not a finished fold" in refused(
        "--run", str(run), "--kinematics", str(raw), *other_fold
    )
    assert "inside the run folder" in refused(
        "--run", str(run), "--kinematics", str(raw), "--out", str(run / "p")
    )


def test_predict_refuses_a_run_that_needs_annotated_context(
    runs: dict[str, Path], tmp_path: Path, capsys
) -> None:
    run = tmp_path / "k14_c"
    shutil.copytree(runs["window"], run)
    results = json.loads((run / "results.json").read_text())
    results["config"]["features"] = {"name": "k14_c", "parts": ["k14", "c"]}
    (run / "results.json").write_text(json.dumps(results))
    args = [
        "predict",
        "--run",
        str(run),
        "--kinematics",
        str(KINEMATICS / f"{TRIAL}.txt"),
        "--out",
        str(tmp_path / "out"),
    ]
    assert cli_main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "annotated COMPASS context" in err[0]
    # the HGB baseline keeps no Lightning checkpoint: refused, as a prediction run is
    for model, task, problem in (
        ({"name": "recognition_hgb"}, "recognition", "no Lightning"),
        (results["config"]["model"], "prediction", "'prediction' run"),
    ):
        results["config"].update(model=model, task={"name": task})
        (run / "results.json").write_text(json.dumps(results))
        assert cli_main(args) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and problem in err[0], err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("model", ["window", "stream"])
def test_evaluate_reproduces_the_runs_test_scores(
    runs: dict[str, Path], model: str, tmp_path: Path, capsys
) -> None:
    run, out = runs[model], tmp_path / "eval"
    before = sorted(p.relative_to(run) for p in run.rglob("*"))
    args = [
        "evaluate",
        "--run",
        str(run),
        "--out",
        str(out),
        "data=jigsaws",
        f"data.root={JIGSAWS}",
    ]
    assert cli_main(args) == 0
    assert "Table I" in capsys.readouterr().out
    ours = json.loads((out / "folds" / f"fold_{FOLD}.json").read_text())
    theirs = json.loads((run / "folds" / f"fold_{FOLD}.json").read_text())
    for metric in ("acc", "edit", "f1@10", "window_acc"):
        assert ours["metrics"][metric] == pytest.approx(theirs["metrics"][metric], abs=1e-6)
    assert ours["predictions"][TRIAL]["pred"] == theirs["predictions"][TRIAL]["pred"]
    assert ours["evaluated_run"] == str(run) and ours["model"] == theirs["model"]
    assert sorted(p.relative_to(run) for p in run.rglob("*")) == before  # nothing into the run
    assert build_report(out).rows  # a results folder the report reads
    assert cli_main(args) == 2  # an existing results folder is refused
    assert (
        cli_main(
            ["evaluate", "--run", str(run), "--out", str(tmp_path / "e2"), "trainer.max_epochs=3"]
        )
        == 2
    )


@pytest.fixture(scope="module")
def ci_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A run with inferred context (k14_ci): its fold's context models are trained with it."""
    out = tmp_path_factory.mktemp("apply_ci") / "ci"
    context = [
        "trainer.max_epochs=1",
        "model.net.channels=8",
        "model.net.n_layers=3",
        "model.net.n_stages=2",
        "model.net.frame_step=3",
    ]
    _run(
        [
            *WINDOW,
            "features=k14_ci",
            f"data.compass_root={JIGSAWS.parent / 'COMPASS'}",
            f"task.context.overrides=[{','.join(map(repr, context))}]",
            f"output_dir={out}",
        ]
    )
    return out


def test_inferred_context_comes_from_the_folds_context_model(ci_run: Path, tmp_path: Path) -> None:
    """predict and evaluate infer ci with the fold's own context recognizer, no COMPASS files."""
    source = labeled_frames_file(tmp_path / "in")
    out = tmp_path / "out"
    assert (
        cli_main(
            [
                "predict",
                "--run",
                str(ci_run),
                "--kinematics",
                str(source),
                "--out",
                str(out),
                "--fold",
                FOLD,
            ]
        )
        == 0
    )
    offline = json.loads((ci_run / "folds" / f"fold_{FOLD}.json").read_text())
    rows = list(csv.reader((out / f"{TRIAL}_probabilities.csv").open()))
    labels = np.array([[float(v) for v in r[1:]] for r in rows[1:]]).argmax(1)
    assert (labels == np.array(offline["predictions"][TRIAL]["pred"])).mean() > 0.99
    evaluated = tmp_path / "eval"
    assert (
        cli_main(
            [
                "evaluate",
                "--run",
                str(ci_run),
                "--out",
                str(evaluated),
                "data=jigsaws",
                f"data.root={JIGSAWS}",
            ]
        )
        == 0
    )  # data without COMPASS context
    ours = json.loads((evaluated / "folds" / f"fold_{FOLD}.json").read_text())
    assert ours["metrics"]["acc"] == pytest.approx(offline["metrics"]["acc"], abs=1e-6)
    assert ours["predictions"][TRIAL]["pred"] == offline["predictions"][TRIAL]["pred"]


def test_a_ci_run_streams_and_exports_its_bounded_context_recognizer(ci_run, tmp_path) -> None:
    """The default ci recognizer (model=context_offline, future 0) ahead of the window gesture
    model: the live replay of the test trial gives the run's labels, and export writes its
    block step with its parity."""
    pytest.importorskip("onnxruntime")
    from surgact.commands.export import export_run
    from surgact.data.features import frame_features
    from surgact.data.jigsaws import JigsawsSource
    from surgact.runtime.backends import PARITY_TOLERANCE
    from surgact.runtime.context_pipeline import ContextStreamingPipeline

    pipe = ContextStreamingPipeline.from_run(ci_run, FOLD)
    assert pipe.bounded and not pipe.inner.bounded
    (trial,) = [t for t in JigsawsSource(str(JIGSAWS)).load({"kinematics"}) if t.name == TRIAL]
    results = [
        r for f in frame_features(trial, ["k14"])[trial.labeled_mask()] if (r := pipe.push(f))
    ]
    tail = pipe.flush()
    gestures = np.concatenate([r.gestures for r in results + ([tail] if tail else [])])
    offline = json.loads((ci_run / "folds" / f"fold_{FOLD}.json").read_text())
    np.testing.assert_array_equal(gestures, offline["predictions"][TRIAL]["pred"])
    report = export_run(ci_run, FOLD, tmp_path / "exported")
    assert {"context.pt2", "context.b1.onnx"} <= set(report["files"])
    assert len(report["meta"]["context"]["n_states"]) == 5
    for diffs in report["parity"]["context"].values():
        assert max(diffs.values()) <= PARITY_TOLERANCE


def test_evaluate_writes_beside_the_training_layout_by_default() -> None:
    from surgact.commands.evaluate import data_config, default_out
    from surgact.runtime.trained_run import Run

    stream = {"_target_": "surgact.models.recognition_offline.OfflineRecognitionModule"}
    config = {
        "task": {"name": "recognition"},
        "model": stream,
        "data": {"classes": [1, 2]},
        "features": {"name": "k14", "parts": ["k14"]},
    }
    run = Run(
        Path("outputs/recognition/synthetic/Suturing/recognition_offline/k14/t"),
        {"config": config, "folds": ["B"]},
    )
    cfg = data_config(
        run, ["data=synthetic", "data.surgical_task=Needle_Passing", "data.classes=[1,2]"]
    )
    parts = default_out(run, cfg).parts
    assert parts[:7] == (
        "outputs",
        "evaluate",
        "recognition",
        "synthetic",
        "Needle_Passing",
        "recognition_offline",
        "k14",
    )
    with pytest.raises(Exception, match="differ from the run's"):
        data_config(run, ["data=synthetic"])
