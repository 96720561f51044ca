"""Decoded everywhere (issue 32): the online decoder's metrics a run prints (``decoded_*``) are in
``evaluate``'s results and ``report``'s tables and CSVs, and ``predict`` labels through the run's
decoder unless ``--raw``. One tiny bounded-future model=recognition_offline run (decoder:
hysteresis k=30) is trained once for the module."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from factories import SMALL_BOUNDED, make_cfg

from surgact.commands.cli import main as cli
from surgact.experiment.loop import run
from surgact.models.decoding import Decoder, GestureGrammar
from surgact.reporting.tables import build_report

DATA = [
    "++data.users=BCD",
    "++data.trials_per_user=[2,2]",
    "++data.mean_duration_s=20",
]


@pytest.fixture(scope="module")
def stream_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("decoded") / "run"
    decoder = ["model.decoder=hysteresis", "model.decoder_params={k: 30, lag: 29}"]
    overrides = [*SMALL_BOUNDED, *decoder, "features=k14", "trainer.max_epochs=2", *DATA]
    results = run(make_cfg(out, *overrides))
    assert "decoded_acc" in results["summary"]  # what the run prints
    return out


@pytest.mark.slow
def test_evaluate_and_report_carry_the_decoded_metrics(stream_run: Path, tmp_path: Path) -> None:
    out = tmp_path / "evaluated"
    assert cli(["evaluate", "--run", str(stream_run), "--out", str(out), *DATA]) == 0
    evaluated = json.loads((out / "results.json").read_text())
    trained = json.loads((stream_run / "results.json").read_text())
    for metric in ("decoded_acc", "decoded_edit", "decoded_f1@10", "decoder_lag_ms"):
        # the same data and models: the same scores as the run's own
        assert evaluated["per_fold"]["B"][metric] == pytest.approx(
            trained["per_fold"]["B"][metric], abs=1e-3
        ), metric
    for folder in (stream_run, out):
        report = build_report(folder)
        table = next(t for t in report.tables if t.name == "table1_decoded")
        assert table.rows and "decoded acc" in table.columns
        metrics = {r["metric"] for r in table.records}
        assert {"decoded_acc", "decoded_edit", "decoded_f1@10"} <= metrics
        per_fold = report.per_fold[0]
        assert "decoded_acc" in per_fold.columns
    assert cli(["report", str(out), "--out", str(tmp_path / "tables")]) == 0
    with open(tmp_path / "tables" / "table1_decoded.csv") as handle:
        assert any(row["metric"] == "decoded_acc" for row in csv.DictReader(handle))


@pytest.mark.slow
def test_predict_applies_the_runs_decoder_unless_raw(
    stream_run: Path, tmp_path: Path, jigsaws_mini: Path
) -> None:
    trials = sorted((jigsaws_mini / "JIGSAWS/Suturing/kinematics/AllGestures").glob("*.txt"))
    given = tmp_path / "in"
    given.mkdir()
    for path in trials[:2]:
        shutil.copy(path, given / path.name)
    decoded, raw = tmp_path / "decoded", tmp_path / "raw"
    assert (
        cli(
            ["predict", "--run", str(stream_run), "--kinematics", str(given), "--out", str(decoded)]
        )
        == 0
    )
    args = ["predict", "--run", str(stream_run), "--kinematics", str(given), "--out", str(raw)]
    assert cli([*args, "--raw"]) == 0
    summary = json.loads((decoded / "predict.json").read_text())
    assert summary["decoder"]["kind"] == "hysteresis" and summary["decoder"]["params"]["k"] == 30
    assert json.loads((raw / "predict.json").read_text())["decoder"] is None
    for name, entry in summary["files"].items():
        raw_entry = json.loads((raw / "predict.json").read_text())["files"][name]
        # hysteresis k=30 removes every run shorter than 30 frames: never more segments
        assert entry["segments"] <= raw_entry["segments"]
        assert entry["ground_truth"] is None  # no transcript beside the copied files
        lines = Path(entry["transcript"]).read_text().splitlines()
        lengths = [int(b) - int(a) + 1 for a, b, _ in (line.split() for line in lines)]
        assert all(n >= 30 for n in lengths[1:-1]), lengths  # inner segments last >= k frames


def test_a_recorded_hmm_decoder_is_rebuilt_with_its_grammar() -> None:
    grammar = GestureGrammar.fit([np.array([0] * 40 + [1] * 30 + [2] * 50)], 3)
    decoder = Decoder("hmm", {"duration": 1.0, "sharpness": 1.0}, grammar)
    again = Decoder.from_record(json.loads(json.dumps(decoder.describe())), "fold_B.json")
    probs = np.random.default_rng(0).dirichlet(np.ones(3), size=90)
    np.testing.assert_array_equal(again.decode(probs), decoder.decode(probs))
    hysteresis = Decoder("hysteresis", {"k": 5, "lag": 4})
    assert Decoder.from_record(hysteresis.describe(), "x").describe() == hysteresis.describe()
    with pytest.raises(Exception, match="recorded without its gesture grammar"):
        Decoder.from_record({"kind": "hmm", "params": {"duration": 1.0, "sharpness": 1.0}}, "x")


@pytest.mark.slow
def test_predict_shows_the_ground_truth_when_a_transcript_exists(
    stream_run: Path, tmp_path: Path, jigsaws_mini: Path
) -> None:
    kinematics = jigsaws_mini / "JIGSAWS/Suturing/kinematics/AllGestures"
    path = sorted(kinematics.glob("*.txt"))[0]
    out = tmp_path / "out"
    assert (
        cli(["predict", "--run", str(stream_run), "--kinematics", str(path), "--out", str(out)])
        == 0
    )
    entry = json.loads((out / "predict.json").read_text())["files"][str(path)]
    assert entry["ground_truth"] == str(
        jigsaws_mini / "JIGSAWS/Suturing/transcriptions" / path.name
    )


def test_the_timeline_has_a_truth_row_only_when_the_truth_is_given() -> None:
    import matplotlib.pyplot as plt

    from surgact.utils.figures import prediction_timeline_figure

    probs = np.random.default_rng(0).dirichlet(np.ones(3), size=60)
    truth = np.array([-1] * 10 + [0] * 20 + [2] * 30)
    with_truth = prediction_timeline_figure(probs, ["G1", "G2", "G3"], "t", truth=truth)
    without = prediction_timeline_figure(probs, ["G1", "G2", "G3"], "t")
    rows = [[a.get_ylabel() for a in f.axes] for f in (with_truth, without)]
    assert rows == [["truth", "predicted", "probability"], ["predicted", "probability"]]
    for fig in (with_truth, without):
        plt.close(fig)
