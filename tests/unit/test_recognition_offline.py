"""The offline recognizer: acausal, trains end to end, labelled offline, refused by streaming."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from factories import compose_cfg, recorded_accuracy
from test_report import write_cell

from surgact.commands.cli import main as cli_main
from surgact.errors import ConfigError
from surgact.experiment.loop import run
from surgact.models.recognition_offline import OfflineEnsemble, OfflineRecognizer
from surgact.reporting.render import render_markdown
from surgact.reporting.tables import build_report
from surgact.runtime.pipeline import StreamingPipeline

OFFLINE = "offline (not real time)"


# network settings of the tests' small recognizers (conf/model/recognition_offline.yaml: net)
SMALL = dict(
    first_stage="tcn",
    channels=8,
    n_layers=4,
    n_stages=2,
    kernel_size=3,
    gru_hidden=8,
    gru_layers=2,
    dropout=0.5,
    feature_dropout=0.0,
    frame_step=1,
)


def make_net(frame_step: int = 1, first_stage: str = "tcn") -> OfflineRecognizer:
    torch.manual_seed(0)
    net = OfflineRecognizer(5, 4, **{**SMALL, "first_stage": first_stage, "frame_step": frame_step})
    return net.eval()


@pytest.mark.parametrize("frame_step", [1, 3])
@pytest.mark.parametrize("first_stage", ["tcn", "bigru"])
def test_a_future_frame_changes_an_earlier_label(frame_step, first_stage):
    net = make_net(frame_step, first_stage)
    x = torch.randn(1, 80, 5)
    changed = x.clone()
    changed[:, 50:] += 3.0  # frames 50.. change
    with torch.no_grad():
        a, b = net.predict(x)[0], net.predict(changed)[0]
    assert a.shape == (80, 4)
    assert not torch.allclose(a[:40], b[:40])  # labels before frame 40 see frames 50..


def test_frame_step_averages_blocks_and_repeats_the_logits():
    net = make_net(frame_step=3)
    x = torch.arange(8.0).reshape(1, 8, 1).expand(1, 8, 5)  # 8 frames: blocks of 3, 3, 2 (+1)
    low = net.downsample(x)
    assert low.shape == (1, 3, 5)
    torch.testing.assert_close(low[0, :, 0], torch.tensor([1.0, 4.0, 7.0 * 2 / 3 + 6.0 / 3]))
    with torch.no_grad():
        stages = net(x)
        full = net.predict(x)
    assert [s.shape for s in stages] == [(1, 3, 4)] * 2
    assert full.shape == (1, 8, 4)
    torch.testing.assert_close(full[0, :3], stages[-1][0, :1].expand(3, 4))


def test_an_ensemble_predicts_the_mean_of_its_members_probabilities():
    torch.manual_seed(0)
    settings = {**SMALL, "n_layers": 3, "future": None, "future_spread": "even"}
    ensemble = OfflineEnsemble(5, 4, n_models=3, **settings)
    ensemble.eval()
    x = torch.randn(1, 30, 5)
    with torch.no_grad():
        probs = [torch.softmax(m.predict(x), -1) for m in ensemble.members]
        mean = ensemble.predict(x).exp()
    assert not torch.allclose(probs[0], probs[1])  # independent members
    torch.testing.assert_close(mean, torch.stack(probs).mean(0))


def test_bad_settings_are_refused():
    with pytest.raises(ConfigError, match="first_stage"):
        OfflineRecognizer(5, 4, **{**SMALL, "first_stage": "lstm"})
    with pytest.raises(ConfigError, match="odd"):
        OfflineRecognizer(5, 4, **{**SMALL, "kernel_size": 4})


def offline_run(out: Path, *extra: str) -> dict:
    overrides = [
        "model=recognition_offline",
        "fold=B",
        "features=k14_c",
        "data.users=BCDE",
        "data.trials_per_user=[3,3]",
        "data.mean_duration_s=40",
        "latency_windows=5",
        "figures=false",
        "model.net.channels=16",
        "model.net.n_layers=6",
        "model.net.n_stages=2",
        "model.optimizer.lr=0.005",
        "model.net.dropout=0.2",
        *extra,
        f"output_dir={out}",
    ]
    return run(compose_cfg(*overrides))


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("offline") / "run"
    offline_run(out, "trainer.max_epochs=12")
    return out


@pytest.mark.slow
def test_short_training_run_learns_and_is_labelled_offline(trained):
    results = json.loads((trained / "results.json").read_text())
    fold = json.loads((trained / "folds" / "fold_B.json").read_text())
    targets = np.concatenate([np.array(p["target"]) for p in fold["predictions"].values()])
    majority = np.bincount(targets).max() / len(targets) * 100
    acc = results["per_fold"]["B"]["acc"]
    assert acc > majority + 15, f"accuracy {acc:.1f} vs majority class {majority:.1f}"
    assert (results["model"], results["causality"]) == ("recognition_offline", "offline")
    assert (fold["model"], fold["causality"]) == ("recognition_offline", "offline")
    assert "ms_per_window" not in results["per_fold"]["B"]  # no live window to time
    assert fold["model_selection"]["selected"] == "last"  # val=none: every training trial


@pytest.mark.slow
def test_the_report_marks_offline_rows_and_sets_them_beside_causal_ones(trained, tmp_path):
    rows = tmp_path / "rows"
    made = (
        ("recognition_offline", "offline", 80.0),
        ("recognition_offline", "lookahead", 70.0),
        ("recognition_offline", "causal", 60.0),
    )
    for model, kind, base in made:
        path = write_cell(rows / kind, "recognition", "k14", "B", base, config_key=kind)
        cell = json.loads(path.read_text())
        path.write_text(json.dumps({**cell, "model": model, "causality": kind}))
    report = build_report(rows)
    table1 = next(t for t in report.tables if t.name == "table1")
    assert [r[0] for r in table1.rows] == [  # one model: by causality
        "k14 [recognition_offline, causal]",
        "k14 [recognition_offline, lookahead]",
        f"k14 [recognition_offline, {OFFLINE}]",
    ]
    price = next(t for t in report.tables if t.name == "causality")
    assert price.columns[1:4] == ["offline acc", "offline edit", "offline f1@10"]
    assert price.rows[0][0] == (
        "k14 [offline: recognition_offline; lookahead: recognition_offline; causal: "
        "recognition_offline]"
    )
    assert [c.split(" ")[0] for c in price.rows[0][1::3]] == ["80.0", "70.0", "60.0"]
    # a real run's report: its row is named offline
    assert f"k14_c [recognition_offline, {OFFLINE}]" in render_markdown(build_report(trained))


@pytest.mark.slow
def test_an_offline_run_cannot_be_streamed_or_exported(trained, tmp_path, capsys):
    with pytest.raises(ConfigError, match="offline recognizer"):
        StreamingPipeline.from_run(trained, "B")
    code = cli_main(["export", "--run", str(trained), "--fold", "B", "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "offline recognizer" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "x").exists()


@pytest.mark.slow
@pytest.mark.parametrize("task", ["Needle_Passing", "Knot_Tying"])
def test_every_jigsaws_task_trains(task, tmp_path):
    results = offline_run(
        tmp_path,
        f"data.surgical_task={task}",
        "data.users=BCD",
        "trainer.max_epochs=2",
        "model.net.frame_step=2",
    )
    fold = json.loads((tmp_path / "folds" / "fold_B.json").read_text())
    classes = fold["classes"]
    assert results["causality"] == "offline"
    assert results["per_fold"]["B"]["acc"] == pytest.approx(recorded_accuracy(tmp_path, "B"))
    assert set(np.concatenate([p["pred"] for p in fold["predictions"].values()])) <= set(
        range(len(classes))
    )
    assert fold["config"]["data"]["surgical_task"] == task
