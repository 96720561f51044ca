"""task.training_gestures: the training pairs observe a recognizer's labels of the training trials
(the fold's own recognizer, or cross-fit ones that never saw the group they label)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from factories import TINY_END_TO_END, compose_cfg
from omegaconf import OmegaConf

from surgact.data import windows
from surgact.data.prediction_data import PredictionDataModule
from surgact.data.trial import Trial
from surgact.errors import ConfigError
from surgact.experiment.checkpoints import load_recognition_checkpoint
from surgact.experiment.config_key import config_key
from surgact.experiment.tasks import prediction
from surgact.experiment.tasks.window_recognition import recognized_timelines

CLASSES = [1, 2, 3, 4, 5, 6, 8, 9, 10, 11]
# A recognition_offline recognizer with no future that trains in seconds.
SMALL_RECOGNIZER = "task.recognition.overrides=[{}]".format(
    ",".join(
        f"'model.net.{s}'"
        for s in ("channels=8", "n_layers=5", "n_stages=2", "frame_step=3", "future=0")
    )
)


def indexed_trial(name: str, n_frames: int) -> Trial:
    gestures = np.array([CLASSES[(f // 3) % 10] for f in range(n_frames)], dtype=np.int64)
    kinematics = np.repeat(np.arange(n_frames, dtype=np.float32)[:, None], 76, axis=1)
    return Trial(name=name, user=name.split("_")[1][0], kinematics=kinematics, gestures=gestures)


def make_cfg(tmp_path, *overrides: str):
    return compose_cfg(
        f"output_dir={tmp_path}",
        "task=prediction",
        "fold=B",
        "trainer.enable_progress_bar=false",
        "latency_windows=0",
        "++data.users=BCDE",
        "++data.trials_per_user=[2,2]",
        "++data.mean_duration_s=30",
        *TINY_END_TO_END,
        SMALL_RECOGNIZER,
        "+task.recognition.trainer.max_epochs=1",
        *overrides,
    )


def test_training_observed_gestures_replace_train_and_val_trials_only():
    trials = [indexed_trial(f"Suturing_{u}001", 95) for u in "BCDE"]
    given = {t.name: np.full(95, 7) for t in trials if t.user != "B"}
    dm = PredictionDataModule(
        trials,
        ["k14", "g"],
        CLASSES,
        "B",
        train_stride=1,
        val="user",
        train_observed_gestures=given,
    )
    dm.setup("fit")
    assert (dm.train_set.tensors[1] == 7).all() and (dm.val_set.tensors[1] == 7).all()
    assert not (dm.test_set.tensors[1] == 7).all()  # the test trials keep theirs
    assert (dm.train_set.tensors[2] != 7).any()  # targets stay ground truth
    with pytest.raises(ConfigError, match="Suturing_E001"):
        PredictionDataModule(
            trials,
            ["k14", "g"],
            CLASSES,
            "B",
            val="none",
            train_observed_gestures={k: v for k, v in given.items() if "E" not in k},
        ).setup("fit")


def test_options_are_checked(tmp_path):
    for overrides, message in (
        (["task.training_gestures=recognised"], "choose one of"),
        (["task.training_gestures=recognized_in_sample", "task.gestures=gt"], "end-to-end"),
        (["task.training_gestures=recognized_crossfit", "task.crossfit_groups=1"], ">= 2"),
    ):
        with pytest.raises(ConfigError, match=message):
            prediction.recognizer_problems(make_cfg(tmp_path, *overrides))
    assert prediction.crossfit_groups(["E", "C", "D"], 2) == [["C", "E"], ["D"]]
    with pytest.raises(ConfigError, match="more groups than"):
        prediction.crossfit_groups(["C", "D"], 3)


def test_default_keeps_the_config_key(tmp_path):
    cfg = make_cfg(tmp_path)
    before = OmegaConf.create(OmegaConf.to_container(cfg))
    for key in ("training_gestures", "crossfit_groups"):
        del before.task[key]  # a run recorded before the option
    assert config_key(cfg) == config_key(before)
    assert config_key(cfg) != config_key(
        make_cfg(tmp_path, "task.training_gestures=recognized_in_sample")
    )


def watched_datamodules(monkeypatch) -> list:
    built = []
    original = prediction.build_datamodule

    def build(*args, **kwargs):
        built.append(original(*args, **kwargs))
        return built[-1]

    monkeypatch.setattr(prediction, "build_datamodule", build)
    return built


def train_observed(dm: PredictionDataModule, labels: dict[str, np.ndarray]) -> np.ndarray:
    """The observed gestures ``[N, obs]`` of the training pairs of ``dm`` cut from 30 Hz
    ``labels`` of its training trials (the data module's order and starts)."""
    cut = []
    for name in dm.fold.train:
        steps = windows.downsample(labels[name], dm.downsample)
        starts = windows.forecast_starts(len(steps), dm.obs, dm.pred, dm.train_stride)
        cut.append(windows.cut(steps, starts, dm.obs))
    return np.concatenate(cut)


@pytest.mark.slow
def test_training_pairs_observe_the_recognizers_labels(tmp_path, monkeypatch):
    from surgact.experiment.loop import run

    built = watched_datamodules(monkeypatch)
    cfg = make_cfg(tmp_path, "task.training_gestures=recognized_in_sample")
    fold = run(cfg)["per_fold"]["B"]
    dm = built[0]
    path = prediction.own_recognition_dir(cfg) / "fold_B" / "checkpoints" / "best.ckpt"
    module = load_recognition_checkpoint(path)
    meta = dict(module.hparams["meta"])
    trials = [t for t in dm._trials.values() if t.user != "B"]
    labels, truth = recognized_timelines(module, meta, trials, CLASSES)
    assert sorted(labels) == sorted(dm.fold.train + dm.fold.val)
    assert np.array_equal(dm.train_set.tensors[1].numpy(), train_observed(dm, labels))
    wrong = sum(int((labels[n] != truth[n]).sum()) for n in labels)
    assert wrong > 0  # a one-epoch recognizer: not the ground truth under another name
    assert fold["training_observed_acc"] == pytest.approx(prediction.label_accuracy(labels, truth))

    # cross-fit: the training users C, D, E in 2 groups, [C, E] and [D], each labeled by a
    # recognizer trained on the other group only (never on B, the fold's test user)
    built.clear()
    cross = make_cfg(
        tmp_path / "cross", "task.training_gestures=recognized_crossfit", "task.crossfit_groups=2"
    )
    run(cross)
    record = json.loads((tmp_path / "cross" / "folds" / "fold_B.json").read_text())
    groups = record["training_gestures"]["groups"]
    assert [g["users"] for g in groups] == [["C", "E"], ["D"]]
    dm = built[0]
    users = {t.name: t.user for t in dm._trials.values()}
    crossfit = {}
    for group in groups:
        ckpt = load_recognition_checkpoint(group["checkpoint"])
        seen = {users[n] for n in ckpt.hparams["meta"]["train_trials"]}
        assert seen == {"C", "D", "E"} - set(group["users"])
        assert group["trained_now"]
        labeled = [t for t in dm._trials.values() if t.user in group["users"]]
        crossfit.update(recognized_timelines(ckpt, ckpt.hparams["meta"], labeled, CLASSES)[0])
    assert sorted(crossfit) == sorted(dm.fold.train + dm.fold.val)
    assert np.array_equal(dm.train_set.tensors[1].numpy(), train_observed(dm, crossfit))
    # reused, not trained again, by a second run of the same folder
    (tmp_path / "cross" / "folds" / "fold_B.json").unlink()
    run(cross)
    again = json.loads((tmp_path / "cross" / "folds" / "fold_B.json").read_text())
    assert not any(g["trained_now"] for g in again["training_gestures"]["groups"])
