"""The door of a fold's stored errors_hgb classifier (:mod:`surgact.experiment.hgb_store`): a
regular file the run wrote, or one line naming the file."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from sklearn.ensemble import HistGradientBoostingClassifier

from surgact.errors import ConfigError
from surgact.experiment.hgb_store import META_FILE, MODEL_FILE, load_hgb, save_hgb
from surgact.runtime.error_stream import error_stage_model

pytestmark = pytest.mark.slow  # fits two (tiny) classifiers


def _meta(fold: str) -> dict:
    return {
        "task": "errors",
        "model": "errors_hgb",
        "online_window": 30,
        "features": ["k14"],
        "gestures": [1, 2],
        "held_out": fold,
        "scaler_mean": [0.0] * 14,
        "scaler_scale": [1.0] * 14,
    }


@pytest.fixture()
def run(tmp_path: Path) -> Path:
    """A run folder with folds B and C, each its own small fitted classifier."""
    rng = np.random.default_rng(0)
    x = rng.standard_normal((80, 3))
    for k, fold in enumerate("BC"):
        clf = HistGradientBoostingClassifier(max_iter=3 + k).fit(x, x[:, k] > 0)
        save_hgb(tmp_path / "run" / "folds" / f"fold_{fold}", clf, _meta(fold))
    return tmp_path / "run"


def _refused(run: Path, fold: str, *words: str) -> str:
    """Both doors (the loader and the stream's) refuse the fold in one line with ``words``."""
    for door in (load_hgb, error_stage_model):
        with pytest.raises(ConfigError) as info:
            door(run, fold)
        line = str(info.value)
        assert "\n" not in line and all(w in line for w in words), line
    return line


def test_the_run_folder_door_reads_the_folds_own_file(run: Path) -> None:
    clf, meta = load_hgb(run, "B")
    assert clf.n_iter_ == 3 and meta["held_out"] == "B"
    assert error_stage_model(run, "C")[0].n_iter_ == 4


@pytest.mark.parametrize("target", ["outside", "other fold"])
def test_a_link_in_place_of_the_skops_file_is_refused(
    run: Path, tmp_path: Path, target: str
) -> None:
    """A link to a copy outside the run folder, or to another fold's classifier inside it
    (fold C's, trained with fold B's test user): refused, the file named."""
    model = run / "folds" / "fold_B" / MODEL_FILE
    if target == "outside":
        to = tmp_path / "elsewhere.skops"
        to.write_bytes(model.read_bytes())
    else:
        to = run / "folds" / "fold_C" / MODEL_FILE
    model.unlink()
    model.symlink_to(to)
    _refused(run, "B", str(model), "link")


@pytest.mark.parametrize("name", [MODEL_FILE, META_FILE])
def test_a_fifo_in_place_of_a_fold_file_is_refused(run: Path, name: str) -> None:
    """A FIFO is refused without hanging (no writer ever opens it), the file named."""
    path = run / "folds" / "fold_B" / name
    path.unlink()
    os.mkfifo(path)
    _refused(run, "B", str(path), "found a FIFO")
