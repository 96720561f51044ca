"""Prediction: 10 Hz windows, end-to-end gesture source safety, trajectory metrics, a short run."""

from __future__ import annotations

import json
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from factories import TINY_END_TO_END, compose_cfg, module_kwargs, net_kwargs

from surgact.data import forecast, windows
from surgact.data.features import modalities_for
from surgact.data.prediction_data import PredictionDataModule
from surgact.data.trial import Trial
from surgact.errors import ConfigError, DataError
from surgact.experiment.fold_data import config_source
from surgact.experiment.tasks import forecast_scores, prediction

CLASSES = [1, 2, 3, 4, 5, 6, 8, 9, 10, 11]
SMALL_DATA = [
    "++data.users=BCD",
    "++data.trials_per_user=[2,2]",
    "++data.mean_duration_s=30",
]


def indexed_trial(name: str, n_frames: int) -> Trial:
    """Every kinematic column holds the frame index; the class index at 10 Hz step s is s % 10."""
    frames = np.arange(n_frames, dtype=np.float32)
    kinematics = np.repeat(frames[:, None], 76, axis=1)
    gestures = np.array([CLASSES[(f // 3) % 10] for f in range(n_frames)], dtype=np.int64)
    return Trial(name=name, user=name.split("_")[1][0], kinematics=kinematics, gestures=gestures)


def indexed_dm(trials: list[Trial], **kwargs) -> PredictionDataModule:
    dm = PredictionDataModule(
        trials, ["k14", "g"], CLASSES, "B", train_stride=1, val="none", **kwargs
    )
    dm.setup("fit")
    return dm


def test_downsampling_and_window_alignment():
    trials = [indexed_trial(f"Suturing_{u}001", 95) for u in "BCD"]
    dm = indexed_dm(trials)
    x, g_obs, g_fut, _, pos_obs, pos_fut = dm.train_set.tensors[:6]
    # 95 frames -> 32 steps (frames 0, 3, ..., 93); pairs need 20 steps: starts 0..12
    assert forecast.n_steps(95, 3) == 32 == len(windows.downsample(np.arange(95), 3))
    assert len(x) == 2 * 13
    for i in range(13):
        steps = np.arange(i, i + 20)
        assert np.allclose(pos_obs[i, :, 0].numpy(), 3 * steps[:10])
        assert np.allclose(pos_fut[i, :, 0].numpy(), 3 * steps[10:])  # right after the obs
        assert g_obs[i].tolist() == (steps[:10] % 10).tolist()
        assert g_fut[i].tolist() == (steps[10:] % 10).tolist()
        raw = dm.scaler.inverse_transform(x[i].numpy())
        assert np.allclose(raw[:, 0], 3 * steps[:10], atol=1e-3)


def test_gesture_history_is_causal_and_counts_steps():
    observed = np.array([0, 0, 1, 1, 1, 2, 0, 0])
    ends = np.array([0, 1, 4, 5, 7])
    elapsed, past, pace = forecast.gesture_history(observed, ends, n_past=2)
    assert elapsed.tolist() == [1, 2, 3, 1, 2]
    assert past.tolist() == [[-1, -1], [-1, -1], [0, -1], [1, 0], [2, 1]]
    # mean length of the completed segments ([0, 0] | [1, 1, 1] | [2]); none yet: 0
    assert pace.tolist() == [0.0, 0.0, 2.0, 2.5, 2.0]
    # the pairs carry it at their last observed step, with the ground-truth current gesture
    trials = [indexed_trial(f"Suturing_{u}001", 95) for u in "BCD"]
    dm = indexed_dm(trials)
    g_obs, g_cur, elapsed, past = (dm.train_set.tensors[i] for i in (1, 6, 7, 8))
    assert (g_cur == g_obs[:, -1]).all() and (elapsed == 1).all()  # a new class every step
    assert past[3].tolist() == [11 % 10, 10 % 10, 9, 8]  # pair 3 ends at step 12


def test_eval_windows_tile_the_scored_timeline_once():
    trials = [indexed_trial(f"Suturing_{u}001", 95) for u in "BCD"]
    dm = indexed_dm(trials)
    (test,) = dm.test_trials
    assert windows.forecast_eval_starts(32, 10, 10).tolist() == [0, 10, 12]
    assert test.n_frames == 22 and test.starts.tolist() == [0, 10, 12]
    _, _, g_fut, _, _, pos_fut = dm.test_set.tensors[:6]
    stitched = dm.stitch_test(g_fut.numpy())[test.name]
    assert stitched.tolist() == (np.arange(10, 32) % 10).tolist()  # steps obs .. S-1
    assert np.allclose(dm.stitch_test(pos_fut.numpy())[test.name][:, 0], 3 * np.arange(10, 32))


def test_val_user_holds_out_one_training_user_for_validation():
    """task.datamodule.val=user (the one fold builder): the validation pairs, on which the
    epoch and the change gate are chosen, are the evaluation windows of the training user after
    the test user (C), and that user trains nothing; the test user stays out of both."""
    lengths = {"B": 95, "C": 125, "D": 155, "E": 185}  # 32 / 42 / 52 / 62 steps at 10 Hz
    trials = [indexed_trial(f"Suturing_{u}001", n) for u, n in lengths.items()]
    dm = PredictionDataModule(trials, ["k14", "g"], CLASSES, "B", train_stride=1, val="user")
    dm.setup("fit")
    assert dm.fold.val == ("Suturing_C001",) and dm.fold.train == ("Suturing_D001", "Suturing_E001")
    pos_val = dm.val_set.tensors[5][..., 0].numpy()  # raw future positions = frame indices
    assert len(pos_val) == len(windows.forecast_eval_starts(42, 10, 10))
    assert pos_val.max() == 3 * 41  # C's last step: no other user's frames
    pos_train = dm.train_set.tensors[5][..., 0].numpy()
    assert len(pos_train) == (52 - 19) + (62 - 19)  # D and E, every start
    assert pos_train.max() == 3 * 61


def test_targets_normalized_with_training_statistics_only():
    lengths = {"B": 300, "C": 95, "D": 95}
    trials = [indexed_trial(f"Suturing_{u}001", n) for u, n in lengths.items()]
    dm = indexed_dm(trials, trajectory_target="absolute")
    pos = dm.train_set.tensors[5][..., 0].numpy()
    assert np.isclose(dm.target_scaler.mean[0], pos.mean(), atol=1e-3)  # not the long test trial
    y = dm.train_set.tensors[3].numpy()
    assert abs(y.mean()) < 1e-4


def test_observed_gesture_override_applies_to_test_trials_only():
    trials = [indexed_trial(f"Suturing_{u}001", 95) for u in "BCD"]
    dm = indexed_dm(trials, test_observed_gestures={"Suturing_B001": np.full(95, 7)})
    assert (dm.test_set.tensors[1] == 7).all()
    assert not (dm.train_set.tensors[1] == 7).all()
    assert (dm.test_set.tensors[2] != 7).any()  # targets stay ground truth


def test_short_trials_are_skipped_with_a_warning_or_fail():
    trials = [indexed_trial(f"Suturing_{u}001", 95) for u in "BCD"]
    trials.append(indexed_trial("Suturing_C002", 50))  # 17 steps < obs + pred
    with pytest.warns(UserWarning, match="Suturing_C002"):
        dm = indexed_dm(trials)
    assert len(dm.train_set) == 2 * 13
    trials[1] = indexed_trial("Suturing_C001", 40)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(DataError, match="user C"):
            indexed_dm(trials)


def test_baselines_and_trajectory_metrics_on_a_linear_trajectory():
    v = np.array([1, -2, 3, 0.5, 0, -1], dtype=np.float64) * 1e-3  # metres per step
    path = np.arange(40)[:, None] * v[None, :] + 0.0503
    starts = windows.forecast_eval_starts(40, 10, 10)
    pos_obs, pos_fut = windows.cut(path, starts, 10), windows.cut(path, starts + 10, 10)
    cv = forecast.baseline_constant_velocity(pos_obs, 10)
    still = forecast.baseline_still(pos_obs, 10)
    assert np.allclose(cv, pos_fut)
    truth = {"t": windows.stitch(pos_fut, starts, 30)}
    errors = forecast_scores.trajectory_metrics({"t": windows.stitch(cv, starts, 30)}, truth)
    assert errors["rmse_mean"] == pytest.approx(0.0, abs=1e-6)
    errors = forecast_scores.trajectory_metrics({"t": windows.stitch(still, starts, 30)}, truth)
    k = np.arange(1, 11)  # every tiled window sees horizons 1..10
    assert errors["rmse_x1"] == pytest.approx(1.0 * np.sqrt((k**2).mean()), rel=1e-5)  # mm
    assert errors["mae_z1"] == pytest.approx(3.0 * k.mean(), rel=1e-5)
    ape = (2.0e-3 * k) / np.abs(0.0503 - 2e-3 * (9 + k + 10 * np.arange(3)[:, None]))
    assert errors["mape_y1"] == pytest.approx(100 * ape.mean(), rel=1e-5)
    last = forecast.baseline_last_gesture(np.array([[1, 2, 3]]), 4)
    assert last.tolist() == [[3, 3, 3, 3]]


def test_change_gate_keeps_the_observed_gesture_below_its_threshold():
    outputs = {
        "gestures": np.array([[1, 2], [3, 3], [4, 5]]),
        "last": np.array([[0, 0], [0, 0], [9, 9]]),
        "p_change": np.array([0.2, 0.6, 0.9]),
    }
    assert forecast_scores.gated(outputs, 0.5).tolist() == [[0, 0], [3, 3], [4, 5]]
    assert (forecast_scores.gated(outputs, 1.0) == outputs["last"]).all()
    assert (forecast_scores.gated(outputs, 0.0) == outputs["gestures"]).all()


def make_cfg(tmp_path: Path, *overrides: str):
    return compose_cfg(
        f"output_dir={tmp_path}",
        "task=prediction",
        "fold=B",
        "trainer.enable_progress_bar=false",
        "latency_windows=5",
        *SMALL_DATA,
        *overrides,
    )


def load(cfg) -> tuple[list[Trial], str]:
    """Trials and data hash of a composed config."""
    source = config_source(cfg)
    modalities = modalities_for(list(cfg.features.parts))
    return source.load(modalities), source.fingerprint(modalities)


def test_change_gate_auto_needs_a_validation_split():
    """model=prediction trains without one by default: auto says what to set."""
    dm = indexed_dm([indexed_trial(f"Suturing_{u}001", 95) for u in "BCD"])  # val=none
    assert dm.val_set is None
    with pytest.raises(ConfigError, match="chooses on validation: set task.datamodule.val"):
        forecast_scores.change_gate("auto", None, dm)


def test_recognition_meta_mismatch_is_refused():
    meta = {
        "task": "recognition",
        "features": ["k14"],
        "classes": CLASSES,
        "held_out": "B",
        "train_trials": ["Suturing_C001"],
        "val_trials": [],
        "data_hash": "abc",
    }
    args = (Path("r.ckpt"), ["k14"], CLASSES, "B", "abc", ["Suturing_B001"])
    prediction.check_recognition_meta(meta, *args)
    for key, value, message in (
        ("features", ["k14", "c"], "features"),
        ("classes", CLASSES[:-1], "classes"),
        ("held_out", "C", "fold 'C'"),
        ("data_hash", "def", "data"),
        ("train_trials", ["Suturing_B001"], "test trial"),
    ):
        with pytest.raises(ConfigError, match=message):
            prediction.check_recognition_meta({**meta, key: value}, *args)


@pytest.mark.slow
def test_end_to_end_uses_only_the_same_folds_recognition_model(tmp_path, caplog):
    from surgact.experiment.loop import run

    cfg = make_cfg(
        tmp_path,
        *TINY_END_TO_END,
        "task.datamodule.val=trial",
        "+task.recognition.trainer.max_epochs=2",  # the default recognizer, not its 30 epochs
    )
    with caplog.at_level("INFO"):
        results = run(cfg)
    assert "training recognition model for fold B first" in caplog.text
    ckpt = prediction.own_recognition_dir(cfg) / "fold_B" / "checkpoints" / "best.ckpt"
    assert ckpt.parents[3].name.startswith("k14_recognition_offline_")  # the default recognizer
    assert ckpt.is_file()
    assert "recognition_acc" in results["per_fold"]["B"]
    # the same model scored with ground-truth observed gestures equals the gt-mode run
    gt_cfg = make_cfg(
        tmp_path / "gt",
        "features=k14_g",
        "task.gestures=gt",
        "trainer.max_epochs=1",
        "figures=false",
        "task.datamodule.train_stride=5",
        "task.datamodule.val=trial",
    )
    gt_fold = run(gt_cfg)["per_fold"]["B"]
    for key in ("acc", "edit", "f1@50", "rmse_mean"):
        assert results["per_fold"]["B"][f"gt_{key}"] == pytest.approx(gt_fold[key], abs=1e-6)
    # end to end again, scoring the gt run's models (task.model_dir) instead of training: the
    # same numbers; a run whose model settings differ is refused
    reuse = (
        *TINY_END_TO_END,
        "task.datamodule.val=trial",
        f"task.model_dir={tmp_path / 'gt' / 'folds'}",
        f"task.recognition.dir={ckpt.parents[2]}",
    )
    reused = run(make_cfg(tmp_path / "reused", *reuse))["per_fold"]["B"]
    for key in ("acc", "gt_acc", "edit", "rmse_mean", "change_acc", "baseline_last_acc"):
        assert reused[key] == pytest.approx(results["per_fold"]["B"][key], abs=1e-6)
    with pytest.raises(ConfigError, match="model="):
        run(make_cfg(tmp_path / "refused", *reuse, "model.net.d_model=32"))
    # the change gate: threshold 1 keeps the observed gesture everywhere (= persistence); auto
    # chooses on validation, so its validation accuracy is at least the model's and persistence's
    always = run(make_cfg(tmp_path / "gate1", *reuse, "task.change_gate=1.0"))["per_fold"]["B"]
    assert always["gated_acc"] == pytest.approx(always["baseline_last_acc"], abs=1e-6)
    assert always["acc"] == pytest.approx(reused["acc"], abs=1e-6)  # the model, ungated
    auto = run(make_cfg(tmp_path / "auto", *reuse, "task.change_gate=auto"))["per_fold"]["B"]
    assert auto["change_gate"] in forecast_scores.GATE_GRID and "gt_gated_acc" in auto
    val = json.loads((tmp_path / "auto" / "folds" / "fold_B.json").read_text())["validation"]
    assert val["gated_acc"] >= max(val["acc"], val["baseline_last_acc"]) - 1e-9
    with pytest.raises(ConfigError, match="change_gate"):
        run(make_cfg(tmp_path / "bad", *reuse, "task.change_gate=2"))
    trials, data_hash = load(cfg)
    # a checkpoint of another fold, put where fold C's would be, is refused
    other = ckpt.parents[2] / "fold_C" / "checkpoints" / "best.ckpt"
    other.parent.mkdir(parents=True)
    shutil.copyfile(ckpt, other)
    with pytest.raises(ConfigError, match="fold 'B', this is fold 'C'"):
        prediction.recognized_gestures(cfg, trials, "C", data_hash)
    # a checkpoint of another feature set is refused (k14_g_c needs recognition on k14 + c)
    cfg_c = make_cfg(
        tmp_path,
        "features=k14_g_c",
        "task.gestures=recognized",
        f"task.recognition.dir={ckpt.parents[2]}",
    )
    trials_c, hash_c = load(cfg_c)
    with pytest.raises(ConfigError, match="features"):
        prediction.recognized_gestures(cfg_c, trials_c, "B", hash_c)


@pytest.mark.slow
def test_short_run_against_the_naive_baselines(tmp_path):
    """A 3-epoch run learns the trajectories: its RMSE beats "the tools stay put" (an untrained
    offset head is that baseline plus noise; seeds 0-4 gave 6.2-6.9 vs 7.1 mm). Its gestures
    keep up with "the last gesture continues", the prior the persistence skip starts from
    (seeds 0-4: -5.0 to +0.4 points): beating it is not expected from so short a run (nor
    does the full real-data run, docs/RESULTS.md), so the test does not ask for it."""
    from surgact.experiment.loop import run

    torch.manual_seed(0)
    cfg = make_cfg(
        tmp_path,
        "features=k14_g",
        "trainer.max_epochs=3",
        "task.datamodule.train_stride=2",
        "task.datamodule.batch_size=10",
        "task.datamodule.val=user",
        "model.scheduler.warmup_steps=100",
        "model.scheduler.lr_factor=0.2",
        "model.traj_weight=0.01",
        "++data.users=BCDEFG",
        "++data.mean_duration_s=25",
    )
    metrics = run(cfg)["per_fold"]["B"]
    assert metrics["rmse_mean"] < metrics["baseline_still_rmse_mean"]
    assert metrics["acc"] >= metrics["baseline_last_acc"] - 6.0
    for key in (
        "ms_per_window",
        "rmse_x2",
        "mae_z2",
        "mape_x1",
        "baseline_cv_rmse_mean",
        "baseline_last_f1@50",
        "baseline_still_mae_y1",
    ):
        assert np.isfinite(metrics[key])
    # change-aware scores, for the model and the baseline (wrong on changed steps by construction)
    assert metrics["baseline_last_changed_acc"] == 0.0 == metrics["baseline_last_change_recall"]
    assert 0 < metrics["change_windows"] == metrics["baseline_last_change_windows"]
    for key in ("change_acc", "changed_acc", "change_time_err_ms", "acc_step_1", "acc_step_10"):
        assert np.isfinite(metrics[key]) and np.isfinite(metrics[f"baseline_last_{key}"])
    assert metrics["baseline_last_acc_step_1"] > metrics["baseline_last_acc_step_10"]
    fold = json.loads((tmp_path / "folds" / "fold_B.json").read_text())
    assert fold["validation"]["baseline_last_changed_acc"] == 0.0
    assert np.isfinite(fold["validation"]["change_acc"])
    assert (tmp_path / "results.json").is_file()
    assert list((tmp_path / "tensorboard").rglob("events.out.tfevents.*"))


def history_batch(n: int = 8, pred: int = 10, change_at: int = 3, seed: int = 0):
    """Windows whose gesture 1 changes to 4 at future step ``change_at`` (all alike)."""
    gen = torch.Generator().manual_seed(seed)
    x = torch.randn(n, 10, 14, generator=gen)
    g_obs = torch.ones(n, 10, dtype=torch.long)
    g_fut = torch.ones(n, pred, dtype=torch.long)
    g_fut[:, change_at:] = 4
    y = torch.zeros(n, pred, 6)
    pos = torch.zeros(n, 10, 6)
    elapsed = torch.full((n,), 25, dtype=torch.long)
    past = torch.tensor([[0, 3, -1, -1]] * n)
    pace = torch.full((n,), 40.0)
    return (x, g_obs, g_fut, y, pos, torch.zeros(n, pred, 6), g_obs[:, -1], elapsed, past, pace)


@pytest.mark.slow
@pytest.mark.parametrize("history", [[], ["elapsed"], ["past"], ["pace"], ["elapsed", "past"]])
def test_transition_head_starts_at_no_change_and_learns_when_and_what(history):
    from surgact.models.prediction import PredictionModule

    torch.manual_seed(0)
    module = PredictionModule(
        14,
        10,
        **module_kwargs(
            "prediction", net=dict(history=history, gesture_head="transition", dropout=0.0)
        ),
    )
    batch = history_batch()
    hist = forecast.history_of(batch)
    classes, _ = module.predict_positions(batch[0], batch[1], batch[4], hist)
    assert (classes == 1).all()  # untrained: "no change" is the default
    opt = torch.optim.Adam(module.parameters(), lr=3e-3)
    first = module._losses(batch)["loss"].item()
    # 100 steps, bound first / 10: the loss starts at 5.7-7.6 and is near 0.01 by 90-100 steps
    # (history [elapsed, past]: 1.68 at 60 steps, right at the old bound first / 4 on some
    # CPUs, 0.011 at 90), so the bound has a wide margin on any float path and still needs
    # learning.
    for _ in range(100):
        loss = module._losses(batch)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < first / 10
    module.eval()
    classes, _ = module.predict_positions(batch[0], batch[1], batch[4], hist)
    assert (classes == batch[2]).all()  # learned: change at step 3, to G5 (class 4)


@pytest.mark.slow
@pytest.mark.parametrize("history", [[], ["pace"]])
def test_pace_tells_a_slow_surgeon_from_a_fast_one(history):
    """The same window and the same elapsed time, two surgeons: the fast one (completed gestures
    of 2 s on average) changes gesture at step 3, the slow one (8 s) does not. Only a model that
    reads the trial's pace can get both right."""
    from surgact.models.prediction import PredictionModule

    torch.manual_seed(0)
    fast, slow = history_batch(n=16, change_at=3), history_batch(n=16, change_at=10)
    fast[9][:], slow[9][:] = 20.0, 80.0
    batch = [torch.cat([a, b]) for a, b in zip(fast, slow, strict=True)]
    batch[0] = torch.randn(32, 10, 14).mul(0.01) + batch[0][:1]  # the windows look alike
    small = dict(d_model=32, enc_layers=1, dec_layers=1, ff_dim=64, dropout=0.0)
    module = PredictionModule(
        14, 10, **module_kwargs("prediction", net=dict(history=history, **small))
    )
    opt = torch.optim.Adam(module.parameters(), lr=3e-3)
    for _ in range(150):
        loss = module._losses(batch)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    module.eval()
    classes, _ = module.predict_positions(batch[0], batch[1], batch[4], forecast.history_of(batch))
    accuracy = (classes == batch[2]).float().mean().item()
    assert accuracy == 1.0 if history else accuracy < 0.9


def test_transition_decode_changes_at_most_once():
    from surgact.models.prediction import GesturePredictor

    torch.manual_seed(1)
    net = GesturePredictor(
        14, 10, **net_kwargs("prediction", gesture_head="transition", no_change_init=-3.0)
    ).eval()
    batch = history_batch(n=64)
    logits, _ = net(batch[0], batch[1])
    classes = logits.argmax(-1)
    changes = (classes[:, 1:] != classes[:, :-1]).sum(1)
    assert changes.max() <= 1 and (changes == 1).any()
    starts_current = classes[:, 0] == 1
    assert (starts_current | (changes == 0)).all()  # a change leaves the current gesture
    assert torch.allclose(logits.exp().sum(-1), torch.ones(64, 10), atol=1e-4)


def test_history_options_are_checked():
    from surgact.models.prediction import GesturePredictor

    with pytest.raises(ValueError, match="unknown"):
        GesturePredictor(14, 10, **net_kwargs("prediction", history=["duration"]))
    with pytest.raises(ValueError, match="observed gestures"):
        GesturePredictor(
            14, 10, use_gestures=False, **net_kwargs("prediction", gesture_head="transition")
        )
    net = GesturePredictor(14, 10, **net_kwargs("prediction", history=["elapsed"]))
    with pytest.raises(ValueError, match="pass history"):
        net(torch.zeros(1, 10, 14), torch.zeros(1, 10, dtype=torch.long))


@pytest.mark.parametrize("kwargs", [{"history": ["elapsed"]}, {"gesture_head": "transition"}])
def test_streaming_graph_refuses_what_it_cannot_feed(kwargs):
    from surgact.models.prediction import GesturePredictor
    from surgact.runtime.graphs import PredictionGraph

    with pytest.raises(ConfigError, match="streaming and export"):
        PredictionGraph(
            GesturePredictor(14, 10, **net_kwargs("prediction", **kwargs)),
            torch.zeros(6),
            torch.ones(6),
            True,
        )
