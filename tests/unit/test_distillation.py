"""Distillation (``model.distill``): a fold's offline teacher, trained once on that fold's
training users and cached under its config key, supervises the bounded-future student."""

from __future__ import annotations

import functools
import json
from pathlib import Path

import pytest
import torch
from factories import TINY_RUN, compose_cfg

from surgact.errors import ConfigError
from surgact.experiment.checkpoints import read_checkpoint
from surgact.experiment.loop import run
from surgact.experiment.tasks.teacher import check_teacher_meta, teacher_config
from surgact.models.recognition_offline import OfflineEnsemble, OfflineRecognitionModule

SMALL = ["model.net.channels=8", "model.net.n_layers=4", "model.net.n_stages=2"]
TEACHER = (
    "model.distill.teacher=['model.net.channels=8','model.net.n_layers=4','model.net.n_stages=2']"
)


def student(out: Path, teachers: Path, *extra: str):
    overrides = [
        *TINY_RUN,
        "model=recognition_offline",
        *SMALL,
        "model.net.future=6",
        "model.net.frame_step=3",
        "trainer.max_epochs=2",
        "task.datamodule.val=trial",  # the student picks its epoch on them, the teacher not
        TEACHER,
        f"model.distill.dir={teachers}",
        *extra,
    ]
    return compose_cfg(*overrides, out=out)


def _module(distill: dict | None) -> OfflineRecognitionModule:
    torch.manual_seed(0)
    settings = dict(
        n_models=1, first_stage="tcn", channels=8, n_layers=3, n_stages=2, kernel_size=3,
        gru_hidden=4, gru_layers=1, dropout=0.0, feature_dropout=0.0, frame_step=2,
        future=2, future_spread="even",
    )  # fmt: skip

    net = functools.partial(OfflineEnsemble, **settings)

    adamw = functools.partial(torch.optim.AdamW, lr=1e-3, weight_decay=0.0)
    return OfflineRecognitionModule(5, 4, net, adamw, None, 0.15, 4.0, "none", None, distill)


def test_the_kl_term_is_zero_for_the_teachers_own_distribution_and_positive_otherwise():
    module = _module({"teacher": [], "weight": 1.0, "temperature": 2.0})
    x, y = torch.randn(1, 40, 5), torch.randint(0, 4, (1, 40))
    outputs = module.net(x)
    final = module.net.members[0].upsample(outputs[0][-1], 40)
    zero = module._distill_loss([[outputs[0][-1]]], final.detach(), y).detach()
    assert float(zero) == pytest.approx(0.0, abs=1e-6)
    other = module._distill_loss(outputs, torch.randn(1, 40, 4) * 3, y)
    assert float(other.detach()) > 0.01
    y[:, 20:] = -100  # unlabelled frames do not count
    partial = module._distill_loss(outputs, torch.randn(1, 40, 4) * 3, y)
    assert float(partial) > 0 and float(partial) != float(other)
    with pytest.raises(ConfigError, match="no teacher was given"):
        module.training_step((x, y), 0)
    with pytest.raises(ConfigError, match="temperature"):
        _module({"teacher": [], "weight": 1.0, "temperature": 0.0})


def test_the_teacher_key_follows_what_decides_the_teacher(tmp_path):
    a, key_a = teacher_config(student(tmp_path / "a", tmp_path / "t"), "hash")
    _, key_b = teacher_config(
        student(tmp_path / "b", tmp_path / "t", "model.distill.weight=3"), "hash"
    )
    _, key_c = teacher_config(student(tmp_path / "c", tmp_path / "t"), "other data")
    _, key_d = teacher_config(student(tmp_path / "d", tmp_path / "t", "seed=1"), "hash")
    _, key_p = teacher_config(
        student(tmp_path / "p", tmp_path / "t", "trainer.enable_progress_bar=false"), "hash"
    )  # fold worker processes turn the progress bar off: the same teacher
    assert key_a == key_b == key_p and len({key_a, key_c, key_d}) == 3
    assert a.model.net.future is None and a.model.distill.teacher is None
    assert a.model.net.channels == 8 and a.model.net.frame_step == 6  # the recipe + overrides
    assert a.output_dir == str(tmp_path / "t" / key_a)
    # the teacher keeps its last epoch: nothing chosen on the student's validation trials
    assert a.callbacks.model_checkpoint.monitor is None and a.callbacks.early_stopping is None
    assert a.task.datamodule.val == "trial"  # the student's split
    user = student(tmp_path / "u", tmp_path / "t", "task.datamodule.val=user")
    assert teacher_config(user, "hash")[0].task.datamodule.val == "user"
    # a bounded-future seed ensemble as the teacher: another key
    ensemble, key_e = teacher_config(
        student(
            tmp_path / "e",
            tmp_path / "t",
            "model.distill.teacher=['model.net.future=6','model.net.n_models=3']",
        ),
        "hash",
    )
    assert ensemble.model.net.future == 6 and ensemble.model.net.n_models == 3
    assert ensemble.model.net.channels == 32 and key_e not in {key_a, key_c, key_d}
    with pytest.raises(ConfigError, match="model only"):
        teacher_config(
            student(tmp_path / "e", tmp_path / "t", "model.distill.teacher=['seed=3']"), "hash"
        )


@pytest.mark.slow
def test_a_distilled_run_trains_its_teacher_once_and_the_next_student_reuses_it(tmp_path):
    teachers = tmp_path / "teachers"
    first = run(student(tmp_path / "first", teachers))
    (key,) = [p.name for p in teachers.iterdir()]
    ckpt = teachers / key / "folds" / "fold_B" / "checkpoints" / "best.ckpt"
    assert ckpt.is_file() and (teachers / key / "teacher.json").is_file()
    made = ckpt.stat().st_mtime_ns
    meta = read_checkpoint(tmp_path / "first/folds/fold_B/checkpoints/best.ckpt")
    used = meta["hyper_parameters"]["meta"]["teacher"]
    assert used == {"checkpoint": str(ckpt), "key": key, "trained_now": True}
    assert 0 < first["per_fold"]["B"]["acc"] <= 100
    # the teacher never saw the test user: trained and validated on C and D only
    teacher_meta = read_checkpoint(ckpt)["hyper_parameters"]["meta"]
    seen = [*teacher_meta["train_trials"], *teacher_meta["val_trials"]]
    assert seen and all("_B0" not in t for t in seen) and teacher_meta["held_out"] == "B"
    # it kept its last epoch, not one chosen on its validation trials (the student's)
    record = json.loads((teachers / key / "folds" / "fold_B.json").read_text())
    assert record["model_selection"]["selected"] == "last"
    # a second student (another weight and temperature) reuses it, untouched
    run(student(tmp_path / "second", teachers, "model.distill.temperature=4"))
    assert [p.name for p in teachers.iterdir()] == [key] and ckpt.stat().st_mtime_ns == made
    meta = read_checkpoint(tmp_path / "second/folds/fold_B/checkpoints/best.ckpt")
    assert meta["hyper_parameters"]["meta"]["teacher"]["trained_now"] is False
    # the KL term trained it: the same student (same seed) without distillation ends elsewhere
    run(student(tmp_path / "plain", teachers, "model.distill.teacher=null"))
    weights = [
        torch.load(tmp_path / name / "folds/fold_B/checkpoints/best.ckpt")["state_dict"]
        for name in ("first", "plain")
    ]
    assert weights[0].keys() == weights[1].keys()
    assert any(not torch.equal(weights[0][k], weights[1][k]) for k in weights[0])
    # a cached teacher of another fold, or one that saw the test user, is refused
    cfg = student(tmp_path / "x", teachers)
    with pytest.raises(ConfigError, match="belongs to fold 'B'"):
        check_teacher_meta(teacher_meta, ckpt, cfg, "C", teacher_meta["data_hash"], [])
    with pytest.raises(ConfigError, match="saw the test user"):
        check_teacher_meta(teacher_meta, ckpt, cfg, "B", teacher_meta["data_hash"], seen[:1])
