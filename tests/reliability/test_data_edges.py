"""Data edge cases (issue 15): a UTF-8 byte-order mark in each of the four file kinds, a data root
that is a file, and training users with a single trial (fallback or up-front refusal, reported by
``surgact check-data``)."""

from __future__ import annotations

import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
from factories import make_dataset, recorded_accuracy
from test_robustness import jigsaws_cfg

from surgact.commands.check_data import main as check_data
from surgact.data import compass
from surgact.data.folds import make_fold
from surgact.data.jigsaws import JigsawsSource
from surgact.data.jigsaws_format import BOM, read_kinematics, read_meta, read_transcript
from surgact.errors import ConfigError, DataError
from surgact.experiment.loop import run

TRIAL = "Suturing_B001"


@pytest.fixture
def mini(jigsaws_mini: Path, tmp_path: Path) -> Path:
    root = tmp_path / "data"
    shutil.copytree(jigsaws_mini, root)
    return root


def add_bom(path: Path) -> Path:
    path.write_bytes(BOM + path.read_bytes())
    return path


def test_kinematics_with_a_bom(jigsaws_mini: Path, mini: Path) -> None:
    name = f"JIGSAWS/Suturing/kinematics/AllGestures/{TRIAL}.txt"
    plain = read_kinematics(jigsaws_mini / name)
    np.testing.assert_array_equal(read_kinematics(add_bom(mini / name)), plain)


def test_transcript_with_a_bom(jigsaws_mini: Path, mini: Path) -> None:
    name = f"JIGSAWS/Suturing/transcriptions/{TRIAL}.txt"
    plain = read_transcript(jigsaws_mini / name, 200)
    np.testing.assert_array_equal(read_transcript(add_bom(mini / name), 200), plain)


def test_meta_with_a_bom_keeps_the_first_trials_skill(jigsaws_mini: Path, mini: Path) -> None:
    name = "JIGSAWS/Suturing/meta_file_Suturing.txt"
    plain = read_meta(jigsaws_mini / name)
    assert read_meta(add_bom(mini / name)) == plain
    first = (jigsaws_mini / name).read_text().split()[0]
    trials = JigsawsSource(mini / "JIGSAWS").load(["kinematics"])
    assert next(t for t in trials if t.name == first).skill == plain[first][0]


def test_context_with_a_bom(jigsaws_mini: Path, mini: Path) -> None:
    path = compass.context_path(jigsaws_mini / "COMPASS", "Suturing", TRIAL)
    plain = compass.read_context(path, 200)
    copy = compass.context_path(mini / "COMPASS", "Suturing", TRIAL)
    np.testing.assert_array_equal(compass.read_context(add_bom(copy), 200), plain)


@pytest.mark.parametrize("which", ["root", "compass_root"])
def test_a_data_root_that_is_a_file(mini: Path, tmp_path: Path, which: str) -> None:
    file = tmp_path / "a_file"
    file.write_text("x")
    roots = {"root": mini / "JIGSAWS", "compass_root": mini / "COMPASS", which: file}
    source = JigsawsSource(roots["root"], compass_root=roots["compass_root"])
    with pytest.raises(DataError, match="is a file, not a folder"):
        source.load(["kinematics", "context"])


def test_check_data_says_a_root_file_is_not_a_folder(tmp_path: Path, capsys) -> None:
    file = tmp_path / "a_file"
    file.write_text("x")
    assert check_data(["--root", str(file)]) == 2
    assert "is a file, not a folder" in capsys.readouterr().err


# -- single-trial training users ------------------------------------------------------------------
def test_single_trial_users_fall_back_to_a_validation_user() -> None:
    trials = make_dataset("BCD", 1)  # every user has one trial
    with pytest.warns(UserWarning, match="fold B: every training user has a single trial"):
        fold = make_fold(trials, "B", "trial")
    assert fold.val == ("Suturing_C001",) and fold.train == ("Suturing_D001",)


def test_a_fold_without_training_trials_is_refused() -> None:
    trials = make_dataset("BC", 1)
    for val in ("trial", "user"):
        with pytest.raises(ConfigError, match=f"fold B: task.datamodule.val={val} leaves no"):
            make_fold(trials, "B", val)
    assert make_fold(trials, "B", "none").train == ("Suturing_C001",)


@pytest.mark.slow
def test_the_mini_fixtures_fold_b_trains_with_the_fallback(jigsaws_mini: Path, tmp_path: Path):
    """Fold B's training users C and E have one trial each (before: a Lightning traceback)."""
    cfg = jigsaws_cfg(
        tmp_path / "out",
        jigsaws_mini,
        "features=k14",
        "fold=B",
        "latency_windows=0",
        "figures=false",
    )
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        results = run(cfg)
    assert any("val=user" in str(w.message) for w in caught)
    assert results["per_fold"]["B"]["acc"] == pytest.approx(
        recorded_accuracy(tmp_path / "out", "B")
    )


def test_two_users_with_val_user_are_refused_before_training(mini: Path, tmp_path: Path) -> None:
    for name in ("Suturing_E003",):
        (mini / f"JIGSAWS/Suturing/transcriptions/{name}.txt").unlink()
    cfg = jigsaws_cfg(tmp_path / "out", mini, "features=k14", "fold=B", "task.datamodule.val=user")
    with pytest.raises(ConfigError, match="leaves no training trial"):
        run(cfg)
    assert not (tmp_path / "out").exists()


def test_check_data_reports_single_trial_users(jigsaws_mini: Path, capsys) -> None:
    assert check_data(["--root", str(jigsaws_mini / "JIGSAWS")]) == 0
    out = capsys.readouterr().out
    assert "user(s) ['C', 'E'] have a single trial" in out
    assert "fold B: every training user has a single trial" in out
