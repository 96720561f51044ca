"""Speed augmentation (task.datamodule.speed_augment): what a warped training copy holds."""

from __future__ import annotations

import numpy as np
import pytest

from surgact.data import jigsaws_format
from surgact.data.datamodule import LOUODataModule, prepare_trials
from surgact.data.features import kinematic_columns
from surgact.data.time_warp import check_speeds, warp_trial
from surgact.data.trial import Trial
from surgact.errors import ConfigError

CLASSES = [1, 2, 3, 4, 5, 6, 8, 9, 10, 11]
POS_X = jigsaws_format.K14.index(jigsaws_format.column_index("psm_left_pos_x"))
VEL_X = jigsaws_format.K14.index(jigsaws_format.column_index("psm_left_lin_vel_x"))
GRIP = jigsaws_format.K14.index(jigsaws_format.column_index("psm_left_gripper_angle"))


def ramp_trial(name: str, n_frames: int) -> Trial:
    """Every kinematic column holds the frame index; gesture and context change every 7 frames."""
    frames = np.arange(n_frames, dtype=np.float32)
    block = np.arange(n_frames) // 7
    return Trial(
        name=name,
        user=name.split("_")[1][0],
        kinematics=np.repeat(frames[:, None], 76, axis=1),
        gestures=np.array([CLASSES[b % 10] for b in block], dtype=np.int64),
        context=np.repeat((block % 3)[:, None], 5, axis=1).astype(np.int64),
    )


@pytest.mark.parametrize("speed", [0.8, 1.25, 2.0])
def test_warped_copy_resamples_the_movement_and_scales_velocities(speed):
    trial = ramp_trial("Suturing_B001", 100)
    (prepared,) = prepare_trials([trial], ["k14", "c"], CLASSES)
    kinematic, velocity = kinematic_columns(trial, ["k14", "c"])
    assert kinematic.tolist() == [True] * 14 + [False] * 5
    assert np.flatnonzero(velocity).tolist() == [3, 4, 5, 10, 11, 12]
    warped = warp_trial(prepared, speed, kinematic, velocity)
    source = np.arange(0.0, 99 + 1e-9, speed)  # the recorded frame each copy frame replays
    assert len(warped.labels) == len(source) == len(warped.features)
    assert warped.name == f"Suturing_B001@speed{speed:g}"
    assert np.allclose(warped.features[:, POS_X], source, atol=1e-4)  # interpolated
    assert np.allclose(warped.features[:, GRIP], source, atol=1e-4)
    assert np.allclose(warped.features[:, VEL_X], source * speed, atol=1e-4)  # faster: larger
    assert np.allclose(warped.positions[:, 0], source, atol=1e-4)
    nearest = np.minimum(np.rint(source).astype(int), 99)
    assert warped.labels.tolist() == prepared.labels[nearest].tolist()
    context = warped.features[:, 14:]  # states stay states: the nearest frame's, not a blend
    assert np.array_equal(context, prepared.features[nearest, 14:])
    assert prepared.features[1, POS_X] == 1.0  # the recorded trial is left as it was


def test_speed_augment_adds_training_pairs_only_and_keeps_the_scaler():
    trials = [ramp_trial(f"Suturing_{u}001", n) for u, n in {"B": 200, "C": 300, "D": 240}.items()]
    kwargs = dict(task="prediction", train_stride=1, val="user")
    plain = LOUODataModule(trials, ["k14", "g"], CLASSES, "B", **kwargs)
    augmented = LOUODataModule(
        trials, ["k14", "g"], CLASSES, "B", speed_augment=[0.8, 1.25], **kwargs
    )
    plain.setup("fit")
    augmented.setup("fit")
    assert np.allclose(plain.scaler.mean_, augmented.scaler.mean_)  # recorded frames only
    assert np.allclose(plain.scaler.scale_, augmented.scaler.scale_)
    n = {k: len(dm.train_set.tensors[0]) for k, dm in (("plain", plain), ("aug", augmented))}
    steps = [len(np.arange(0.0, 239 + 1e-9, s)[::3]) for s in (1.0, 0.8, 1.25)]
    assert n["plain"] == steps[0] - 19  # D trains (C validates), every start
    assert n["aug"] == sum(k - 19 for k in steps)
    # the same evaluation windows; only the target normalization (fit on the training pairs,
    # copies included) differs, so the targets agree once un-normalized
    for split in ("val_set", "test_set"):
        a_set, b_set = getattr(plain, split).tensors, getattr(augmented, split).tensors
        for i, (a, b) in enumerate(zip(a_set, b_set, strict=True)):
            if i == 3:
                a = a.numpy() * plain.target_scaler.std + plain.target_scaler.mean
                b = b.numpy() * augmented.target_scaler.std + augmented.target_scaler.mean
                assert np.allclose(a, b, atol=1e-3)
            else:
                assert np.array_equal(a.numpy(), b.numpy())


@pytest.mark.parametrize("speeds", [[1.0], [0], [-1.2], ["fast"], [True], [5.0]])
def test_bad_speeds_are_refused(speeds):
    with pytest.raises(ConfigError, match="speed_augment"):
        check_speeds(speeds)


def test_speed_augment_is_refused_outside_prediction():
    trials = [ramp_trial(f"Suturing_{u}001", 100) for u in "BC"]
    with pytest.raises(ConfigError, match="task=prediction only"):
        LOUODataModule(trials, ["k14"], CLASSES, "B", speed_augment=[1.25])
