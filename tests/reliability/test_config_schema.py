"""The config schema (issue 15): every bad setting refused at once, one line each, before any data
is read; a model's checks come with the model; path parts cannot leave the output folder."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
from factories import TINY_RUN, make_cfg, train_py
from omegaconf import OmegaConf

from surgact.commands.check_data import main as check_data
from surgact.config import (
    MODEL_SCHEMAS,
    ConfigProblems,
    problems,
    register_model_schema,
    setting,
    validate,
)
from surgact.experiment.loop import run

BAD = [
    ("fold=[]", "fold=[]: an empty list of folds"),
    ("fold=[B,B]", "fold=['B', 'B']: user(s) ['B'] listed twice"),
    ("trainer.max_epochs=0", "trainer.max_epochs=0: must be >= 1"),
    ("trainer.max_epochs=-1", "trainer.max_epochs=-1: must be >= 1"),
    ("model.net.d_model=0", "model.net.d_model=0: must be >= 1"),
    ("task.datamodule.batch_size=0", "task.datamodule.batch_size=0: must be >= 1"),
    ("model.net.dropout=1.0", "model.net.dropout=1.0: must be < 1.0"),
    ("model.net.dropout=-0.1", "model.net.dropout=-0.1: must be >= 0.0"),
    ("model.net.n_heads=7", "model.net.n_heads=7: must divide model.net.d_model=60"),
    ("threads=0", "threads=0: must be >= 1"),
    ("model.scheduler.lr_factor=0", "model.scheduler.lr_factor=0: must be > 0.0"),
    ("latency_windows=-1", "latency_windows=-1: must be >= 0"),
    ("fold_workers=0", "fold_workers=0: must be >= 1"),
    ("model.net.d_model=abc", "model.net.d_model='abc': must be int"),
    ("features.name=../../../x", "features.name='../../../x': must be a plain name"),
    ("+logger.tensorboard.name=/abs", "logger.tensorboard.name='/abs': must be a plain name"),
]


@pytest.mark.parametrize(("override", "line"), BAD, ids=[b[0] for b in BAD])
def test_each_bad_setting_is_named(tmp_path: Path, override: str, line: str) -> None:
    overrides = [override] if "logger" not in override else [override.lstrip("+")]
    tiny = [o for o in TINY_RUN if not (o == "~logger" and "logger" in override)]
    cfg = make_cfg(tmp_path / "out", *tiny, *overrides, tiny=False)
    with pytest.raises(ConfigProblems) as err:
        run(cfg)
    assert err.value.problems == [line] or err.value.problems[0].startswith(line), err.value
    assert not (tmp_path / "out").exists()  # nothing read, nothing written


def test_prediction_model_has_its_own_ranges(tmp_path: Path) -> None:
    cfg = make_cfg(tmp_path, "task=prediction", "model.net.enc_heads=3", "model.traj_weight=-1")
    assert sorted(problems(cfg)) == [
        "model.net.enc_heads=3: must divide model.net.d_model=64",
        "model.traj_weight=-1: must be >= 0.0",
    ]


@pytest.mark.slow
def test_every_problem_at_once_one_line_each_before_data(tmp_path: Path) -> None:
    """Through ``python train.py``: all lines, exit 2, no traceback, no run folder (the names
    that become the run dir are checked before Hydra creates it)."""
    run_dir = tmp_path / "run"
    proc = train_py(
        "data=jigsaws",
        "data.root=/does/not/exist",
        "trainer.max_epochs=0",
        "model.net.d_model=0",
        "fold=[]",
        "features.name=../escape",
        f"hydra.run.dir={run_dir}",
    )
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error: ")]
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert len(errors) == 4, errors  # the data root is never looked at
    assert not any("/does/not/exist" in e for e in errors)
    assert not run_dir.exists() and not (tmp_path / "escape").exists()


@pytest.mark.slow
def test_data_root_required_is_one_line(tmp_path: Path) -> None:
    proc = train_py("data=jigsaws", f"hydra.run.dir={tmp_path / 'run'}")
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error: ")]
    assert proc.returncode == 2 and errors == ["error: data.root: required, give data.root=..."]
    assert "Traceback" not in proc.stderr


def test_a_valid_config_has_no_problems(tmp_path: Path) -> None:
    for overrides in (
        [],
        ["task=prediction"],
        ["fold=[B,C]", "threads=null"],
        ["model=recognition_hgb"],
        ["model=recognition_offline"],
        ["task=context"],
        ["task=context", "model=context_offline", "features=k14"],
    ):
        assert problems(make_cfg(tmp_path, *overrides)) == [], overrides


def test_model_settings_are_checked_against_the_constructors(tmp_path: Path) -> None:
    """A model's settings (and its net's) are what its class's signature takes: a misspelt one,
    or one of the wrong type, is named before any data is read."""
    cfg = make_cfg(tmp_path, "+model.net.widht=3", "model.net.d_model=abc", "+model.lr=0.1")
    found = problems(cfg)
    assert found[0] == "model.net.d_model='abc': must be int"
    assert found[1].startswith("model.net.widht: GestureRecognizer takes no such setting")
    assert found[2].startswith("model.lr: RecognitionModule takes no such setting (it takes in_")
    assert len(found) == 3


def test_an_option_without_a_class_brings_its_schema_by_name() -> None:
    name = "fake_model"
    cfg = OmegaConf.create({"model": {"name": name, "width": 0}})
    assert problems(cfg) == []  # no schema: its own code validates it

    @register_model_schema(name)
    @dataclasses.dataclass
    class FakeSchema:
        width: int = setting(ge=1)

    try:
        with pytest.raises(ConfigProblems, match="model.width=0: must be >= 1"):
            validate(cfg)
    finally:
        MODEL_SCHEMAS.pop(name)


def test_check_data_refuses_a_negative_window(jigsaws_mini: Path, capsys) -> None:
    code = check_data(["--root", str(jigsaws_mini / "JIGSAWS"), "--window", "-5"])
    assert code == 2 and "argument --window: -5 is not in [1, 3000]" in capsys.readouterr().err


def test_an_unresolved_interpolation_is_one_line_wherever_it_is(tmp_path: Path) -> None:
    """The same line for a constructor's setting, an optimizer's and a schema's (one reader)."""
    cfg = make_cfg(
        tmp_path / "out",
        "model.net.dropout=${nope}",
        "model.optimizer.lr=${nope}",
        "trainer.max_epochs=${nope}",
    )
    found = problems(cfg)
    for key in ("model.net.dropout", "model.optimizer.lr", "trainer.max_epochs"):
        assert [p for p in found if p.startswith(f"{key}: ")] == [
            f"{key}: Interpolation key 'nope' not found"
        ], found
