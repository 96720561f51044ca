"""Bad input through the whole framework (issue 7, item 1): one clear line, nothing overwritten.

Reader-level errors are tested where the readers are: test_jigsaws.py (missing/empty root,
kinematics column count, truncation, non-numeric, NaN/inf, transcript frames beyond the trial,
overlapping/unsorted segments, unknown gestures, missing context), test_compass.py (context
column count, unknown states), test_video.py (missing/wrong-width/NaN feature files),
test_folds.py (trial shorter than a window, unknown fold user at fold level). Here: the same
errors seen from ``python train.py`` / ``experiment.run``, and the gaps. Nothing here trains.
"""

from __future__ import annotations

import json
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from factories import assert_one_line_error, make_cfg, module_kwargs, train_py
from omegaconf import DictConfig

from surgact.data.video import read_video_features
from surgact.errors import ConfigError, DataError, SurgactError
from surgact.experiment.checkpoints import load_recognition_checkpoint
from surgact.experiment.fold_data import load_data
from surgact.experiment.loop import ResumeError, config_key, run
from surgact.models.recognition import RecognitionModule

CLASSES = [1, 2, 3, 4, 5, 6, 8, 9, 10, 11]


def snapshot(folder: Path) -> dict[str, tuple[bytes, int]]:
    """Bytes and mtime of every file under ``folder``."""
    return {
        str(p.relative_to(folder)): (p.read_bytes(), p.stat().st_mtime_ns)
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


# -- data roots through `python train.py` --------------------------------------------------------
@pytest.mark.slow
def test_train_py_bad_data_root_one_line(tmp_path: Path) -> None:
    """The whole entry point: exit 2, one ``error:`` line naming the root, no traceback."""
    root, run_dir = tmp_path / "nope", tmp_path / "run"
    proc = train_py("data=jigsaws", f"data.root={root}", "features=k14", f"hydra.run.dir={run_dir}")
    line = assert_one_line_error(proc, str(root), "JIGSAWS data root not found")
    assert proc.returncode == 2, line
    assert not (run_dir / "results.json").exists() and not (run_dir / "folds").exists()


@pytest.mark.parametrize(
    ("make", "problem"),
    [
        pytest.param(lambda p: p / "nope", "JIGSAWS data root not found", id="missing-root"),
        pytest.param(lambda p: p, "task folder 'Suturing' not found", id="empty-root"),
        pytest.param(
            lambda p: (p / "Suturing" / "transcriptions").mkdir(parents=True) or p,
            "no usable trial",
            id="no-trials",
        ),
    ],
)
def test_bad_data_root_in_experiment(tmp_path: Path, make, problem: str) -> None:
    root = make(tmp_path / "data")
    (tmp_path / "data").mkdir(exist_ok=True)
    with pytest.raises(DataError) as err:
        run(
            make_cfg(
                tmp_path / "out", "data=jigsaws", f"data.root={root}", "features=k14", tiny=False
            )
        )
    assert str(root) in str(err.value) and problem in str(err.value)
    assert not (tmp_path / "out").exists()


# -- config errors (Hydra's own messages for groups and strict keys) ------------------------------
@pytest.mark.slow
@pytest.mark.parametrize(
    ("override", "needles"),
    [
        pytest.param("features=k15", ["features/k15", "k14", "k14_c", "vseg"], id="feature-group"),
        pytest.param(
            "task=segmentation", ["task/segmentation", "recognition", "prediction"], id="task-group"
        ),
        pytest.param("trainer.max_epoch=1", ["max_epoch", "not in struct"], id="misspelt-key"),
        pytest.param("data=jigsaw", ["data/jigsaw", "jigsaws", "synthetic"], id="data-group"),
    ],
)
def test_hydra_config_errors_are_clear(tmp_path: Path, override: str, needles: list[str]) -> None:
    proc = train_py(override, f"hydra.run.dir={tmp_path / 'run'}")
    assert proc.returncode != 0
    assert "Traceback" not in proc.stderr + proc.stdout, proc.stderr
    for needle in needles:
        assert needle in proc.stderr, proc.stderr
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize(
    ("overrides", "error", "problem"),
    [
        pytest.param(["fold=Z"], ConfigError, "fold=['Z']: no such user", id="fold-user"),
        pytest.param(["fold=[B,Q]"], ConfigError, "no such user in the data", id="fold-list"),
        pytest.param(
            ["task.name=segmentation"], ConfigError, "task.name='segmentation'", id="task-name"
        ),
        pytest.param(
            ["features.parts=[k15]"], ConfigError, "unknown part(s) ['k15']", id="feature-part"
        ),
        pytest.param(["features.parts=[]"], ConfigError, "features.parts is empty", id="no-part"),
    ],
)
def test_config_errors_before_training(
    tmp_path: Path, overrides: list[str], error: type[SurgactError], problem: str
) -> None:
    with pytest.raises(error) as err:
        run(make_cfg(tmp_path, *overrides))
    assert problem in str(err.value)
    assert "\n" not in str(err.value)
    assert not (tmp_path / "folds").exists() and not (tmp_path / "results.json").exists()


# -- real-format data through the experiment ----------------------------------------------------
def jigsaws_cfg(out: Path, root: Path, *overrides: str) -> DictConfig:
    return make_cfg(
        out,
        "data=jigsaws",
        f"data.root={root / 'JIGSAWS'}",
        f"data.compass_root={root / 'COMPASS'}",
        "trainer.max_epochs=1",
        "~logger",
        *overrides,
        tiny=False,
    )


def test_missing_video_feature_file_names_the_root_and_trial(
    jigsaws_mini: Path, tmp_path: Path
) -> None:
    feats = tmp_path / "vres"
    feats.mkdir()
    np.save(feats / "Suturing_B001_Left.npy", np.zeros((200, 2048), np.float32))
    cfg = jigsaws_cfg(
        tmp_path / "out", jigsaws_mini, "features=k14_vres", f"data.video.vres={feats}"
    )
    with pytest.raises(DataError) as err:
        run(cfg)
    msg = str(err.value)
    assert msg.startswith(str(feats)) and "Suturing_B002" in msg and "Suturing_B001 " not in msg


def test_video_feature_not_configured(jigsaws_mini: Path, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="feature vspatial needs data.video.vspatial"):
        run(jigsaws_cfg(tmp_path / "out", jigsaws_mini, "features=k14_vspatial"))


def test_user_with_no_usable_trial(jigsaws_mini: Path, tmp_path: Path) -> None:
    """C's only trial loses its kinematics: C is dropped (warning) and fold=C is refused."""
    root = tmp_path / "data"
    shutil.copytree(jigsaws_mini, root)
    (root / "JIGSAWS/Suturing/kinematics/AllGestures/Suturing_C005.txt").unlink()
    cfg = jigsaws_cfg(tmp_path / "out", root, "features=k14", "fold=C")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with pytest.raises(ConfigError) as err:
            run(cfg)
    assert "fold=['C']: no such user in the data (louo); have ['B', 'E']" in str(err.value)
    assert any("Suturing_C005" in str(w.message) and "kinematics" in str(w.message) for w in caught)


@pytest.mark.parametrize(
    ("modality", "name", "write", "problem"),
    [
        pytest.param(
            "vseg",
            "x.csv",
            lambda p: p.write_text("1,2\n3,abc\n"),
            "non-numeric",
            id="vseg-non-numeric",
        ),
        pytest.param(
            "vseg", "x.csv", lambda p: p.write_text("1,2\n3,inf\n"), "NaN/inf", id="vseg-inf"
        ),
        pytest.param(
            "vseg",
            "x.csv",
            lambda p: p.write_text("1,2\n3,4\n5"),
            "different numbers",
            id="vseg-truncated",
        ),
        pytest.param(
            "vres",
            "x.npy",
            lambda p: np.save(p, np.full((3, 2048), np.inf)),
            "NaN/inf",
            id="vres-inf",
        ),
        pytest.param(
            "vres",
            "x.npy",
            lambda p: p.write_bytes(np.zeros(3).tobytes()),
            "unreadable",
            id="vres-corrupt",
        ),
    ],
)
def test_bad_video_values(tmp_path: Path, modality: str, name: str, write, problem: str) -> None:
    path = tmp_path / name
    write(path)
    width = 2 if modality == "vseg" else None
    with pytest.raises(DataError) as err:
        read_video_features(modality, path, width=width)
    assert str(path) in str(err.value) and problem in str(err.value)


# -- checkpoints ----------------------------------------------------------------------------------
def save_checkpoint(path: Path, in_dim: int = 14, classes: list[int] = CLASSES) -> Path:
    """A recognition checkpoint as Lightning writes it (state_dict + hyper_parameters.meta)."""
    torch.manual_seed(0)
    meta = {
        "task": "recognition",
        "features": ["k14"],
        "classes": classes,
        "held_out": "B",
        "train_trials": ["Suturing_C001"],
        "val_trials": ["Suturing_C002"],
        "data_hash": "abc",
        "scaler_mean": [0.0] * in_dim,
        "scaler_scale": [1.0] * in_dim,
        "window": 30,
    }
    module = RecognitionModule(
        in_dim,
        len(classes),
        meta=meta,
        **module_kwargs("recognition", net={"tcn_channels": [8], "ff_dim": 16}),
    )
    torch.save({"state_dict": module.state_dict(), "hyper_parameters": dict(module.hparams)}, path)
    return path


def test_checkpoint_loads_when_it_matches(tmp_path: Path) -> None:
    path = save_checkpoint(tmp_path / "best.ckpt")
    expect = {"in_dim": 14, "classes": CLASSES, "features": ["k14"], "held_out": "B"}
    module = load_recognition_checkpoint(path, expect)
    assert isinstance(module, RecognitionModule) and not module.training
    assert module(torch.zeros(1, 30, 14)).shape == (1, 30, len(CLASSES))


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _swap_weights(path: Path) -> None:
    """Hyper-parameters of a 14-feature model, weights of a 19-feature one."""
    state = torch.load(path, weights_only=False)
    other = torch.load(save_checkpoint(path.with_name("o.ckpt"), in_dim=19), weights_only=False)
    torch.save({**state, "state_dict": other["state_dict"]}, path)


def _drop_meta(path: Path) -> None:
    state = torch.load(path, weights_only=False)
    state["hyper_parameters"].pop("meta")
    torch.save(state, path)


@pytest.mark.parametrize(
    ("damage", "expect", "error", "problem"),
    [
        pytest.param(
            lambda p: p.write_bytes(b"\x80\x04garbage"),
            {},
            DataError,
            "unreadable checkpoint",
            id="corrupt",
        ),
        pytest.param(_truncate, {}, DataError, "unreadable checkpoint", id="truncated"),
        pytest.param(
            lambda p: p.unlink(), {}, DataError, "checkpoint file not found", id="missing"
        ),
        pytest.param(
            lambda p: torch.save({"a": 1}, p), {}, DataError, "not a Lightning", id="not-lightning"
        ),
        pytest.param(_drop_meta, {}, ConfigError, "no surgact meta", id="no-meta"),
        pytest.param(_swap_weights, {}, DataError, "weights do not match", id="weights"),
        pytest.param(
            None, {"in_dim": 19}, ConfigError, "feature width (in_dim) is 14", id="feature-width"
        ),
        pytest.param(
            None, {"classes": [1, 2, 3]}, ConfigError, "checkpoint classes is", id="class-set"
        ),
        pytest.param(
            None, {"features": ["k14", "c"]}, ConfigError, "checkpoint features", id="features"
        ),
        pytest.param(None, {"held_out": "C"}, ConfigError, "held_out is 'B'", id="fold"),
    ],
)
def test_bad_checkpoint(tmp_path: Path, damage, expect: dict, error: type, problem: str) -> None:
    path = save_checkpoint(tmp_path / "best.ckpt")
    if damage is not None:
        damage(path)
    before = path.read_bytes() if path.exists() else None
    with pytest.raises(error) as err:
        load_recognition_checkpoint(path, expect)
    msg = str(err.value)
    assert msg.startswith(str(path)) and problem in msg and "\n" not in msg, msg
    assert (path.read_bytes() if path.exists() else None) == before  # never rewritten


# -- results folders: resume refuses foreign results and never overwrites ----------------------
def plant_fold(cfg: DictConfig, out: Path, **changes: object) -> Path:
    """A finished fold_B.json as ``run`` writes it (config key + data hash + metrics)."""
    _, _, _, data_hash = load_data(cfg)
    result = {
        "config_key": config_key(cfg),
        "data_hash": data_hash,
        "held_out": "B",
        "metrics": {"acc": 55.5, "edit": 40.0},
        **changes,
    }
    path = out / "folds" / "fold_B.json"
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps(result))
    return path


@pytest.mark.slow
def test_resume_reuses_a_finished_fold_without_training(tmp_path: Path) -> None:
    cfg = make_cfg(tmp_path)
    fold = plant_fold(cfg, tmp_path)
    before = snapshot(tmp_path)
    results = run(make_cfg(tmp_path, "figures=true", "threads=2"))  # not part of the config key
    assert results["per_fold"] == {"B": {"acc": 55.5, "edit": 40.0}}
    assert snapshot(tmp_path)["folds/fold_B.json"] == before["folds/fold_B.json"]
    assert not (tmp_path / "folds" / "fold_B").exists()  # nothing was trained
    assert json.loads((tmp_path / "results.json").read_text())["folds"] == ["B"]
    assert fold.is_file()


@pytest.mark.parametrize(
    ("overrides", "plant", "problem"),
    [
        pytest.param(["seed=1"], {}, "holds results of another config", id="other-config"),
        pytest.param(
            ["model.net.d_model=30"], {}, "holds results of another config", id="other-model"
        ),
        pytest.param([], {"data_hash": "0" * 64}, "results of other data", id="other-data"),
        pytest.param(["resume=false"], {}, "exists and resume=false", id="no-resume"),
    ],
)
def test_foreign_results_are_refused_and_left_untouched(
    tmp_path: Path, overrides: list[str], plant: dict, problem: str
) -> None:
    plant_fold(make_cfg(tmp_path), tmp_path, **plant)
    (tmp_path / "results.json").write_text('{"mine": true}')
    before = snapshot(tmp_path)
    with pytest.raises(ResumeError) as err:
        run(make_cfg(tmp_path, *overrides))
    assert str(tmp_path / "folds" / "fold_B.json") in str(err.value) and problem in str(err.value)
    assert snapshot(tmp_path) == before


def test_partial_fold_result_is_refused_not_overwritten(tmp_path: Path) -> None:
    path = plant_fold(make_cfg(tmp_path), tmp_path)
    path.write_bytes(path.read_bytes()[:25])  # a half-written file (e.g. copied mid-write)
    before = snapshot(tmp_path)
    with pytest.raises(ResumeError, match="unreadable fold result"):
        run(make_cfg(tmp_path))
    assert snapshot(tmp_path) == before
