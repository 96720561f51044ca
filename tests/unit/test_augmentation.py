"""The training crops' augmentation (surgact.data.augmentation): what each transform keeps,
that labels and category columns stay aligned and whole, determinism, the refusals, the data
module's use of it (training crops only; off = today's crops) and short runs with all of it on."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from factories import compose_cfg, make_dataset, module_kwargs

from surgact.config import ConfigProblems, validate
from surgact.data.augmentation import (
    CropAugmentation,
    CropColumns,
    resample,
    rotate,
    rotation_matrix,
    scale_arms,
)
from surgact.data.sequences import SequenceDataModule
from surgact.errors import ConfigError
from surgact.experiment.checkpoints import load_module
from surgact.experiment.loop import run
from surgact.models.recognition_offline import OfflineRecognitionModule

# a crop of k14 (columns 0-13), two COMPASS-like codes (14, 15) and a one-hot pair (16, 17)
COLUMNS = CropColumns(width=18, k14=0, categorical=(14, 15, 16, 17))
POSITIONS = [0, 1, 2, 7, 8, 9]
VELOCITIES = [3, 4, 5, 10, 11, 12]
ALL_ON = dict(rotation_deg=20.0, speed=0.3, arm_scale=0.2, noise=0.1)
OFF = {"hand_inversion": 0.0}  # its own tests: tests/unit/test_hand_inversion.py


def crop(n: int = 120, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A raw crop (positions near 0.05 m, velocities, grippers, codes, one-hot) and labels."""
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, COLUMNS.width)).astype(np.float32)
    x[:, POSITIONS] = 0.05 + 0.01 * np.cumsum(rng.normal(size=(n, 6)), axis=0)
    x[:, 14] = rng.integers(0, 3, n)
    x[:, 15] = 2.0 * rng.integers(0, 2, n)
    hot = rng.integers(0, 2, n)
    x[:, 16], x[:, 17] = hot == 0, hot == 1
    labels = np.repeat(np.arange(4), math.ceil(n / 4))[:n].astype(np.int64)
    return x, labels


def points(x: np.ndarray) -> np.ndarray:
    """Every position of both tools over the crop, ``[2T, 3]``."""
    return x[:, POSITIONS].astype(np.float64).reshape(-1, 3)


def pairwise(p: np.ndarray) -> np.ndarray:
    return np.linalg.norm(p[:, None] - p[None], axis=2)


def speeds(x: np.ndarray) -> np.ndarray:
    return np.linalg.norm(x[:, VELOCITIES].astype(np.float64).reshape(len(x), 2, 3), axis=2)


def path_length(x: np.ndarray, arm: int) -> float:
    p = x[:, COLUMNS.positions(arm)].astype(np.float64)
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def test_rotation_keeps_distances_and_speeds_and_moves_nothing_at_0_degrees():
    x, _ = crop()
    matrix = rotation_matrix(np.array([0.3, -1.0, 0.5]), math.radians(25))
    np.testing.assert_allclose(matrix @ matrix.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(matrix) == pytest.approx(1.0)
    out = rotate(x, COLUMNS, matrix)
    np.testing.assert_allclose(pairwise(points(out)), pairwise(points(x)), atol=1e-6)
    np.testing.assert_allclose(speeds(out), speeds(x), rtol=1e-5)
    np.testing.assert_allclose(points(out).mean(0), points(x).mean(0), atol=1e-6)
    assert not np.allclose(out[:, POSITIONS], x[:, POSITIONS], atol=1e-4)
    others = [c for c in range(COLUMNS.width) if c not in POSITIONS + VELOCITIES]
    np.testing.assert_array_equal(out[:, others], x[:, others])
    still = rotate(x, COLUMNS, rotation_matrix(np.array([1.0, 2.0, 3.0]), 0.0))
    np.testing.assert_allclose(still, x, rtol=0, atol=1e-7)
    off = CropAugmentation(rotation_deg=0.0, speed=0.0, arm_scale=0.0, noise=0.0, **OFF)
    same, _ = off.raw(x, np.zeros(len(x), dtype=np.int64), COLUMNS)
    assert same is x


def test_a_drawn_rotation_stays_within_rotation_deg():
    x, labels = crop()
    augmentation = CropAugmentation(rotation_deg=10.0, speed=0.0, arm_scale=0.0, noise=0.0, **OFF)
    generator = torch.Generator().manual_seed(3)
    for _ in range(20):
        out, same = augmentation.raw(x, labels, COLUMNS, generator)
        assert same is labels
        before = x[:, VELOCITIES].astype(np.float64).reshape(-1, 3)
        after = out[:, VELOCITIES].astype(np.float64).reshape(-1, 3)
        transposed = np.linalg.lstsq(before, after, rcond=None)[0]  # after = before @ R.T
        angle = math.degrees(math.acos(np.clip((np.trace(transposed) - 1) / 2, -1, 1)))
        assert angle <= 10.0 + 1e-3
        np.testing.assert_allclose(pairwise(points(out)), pairwise(points(x)), atol=1e-6)


def test_speed_factor_1_is_the_identity_and_2_halves_the_crop_and_doubles_velocities():
    x, labels = crop(100)
    same_x, same_labels = resample(x, labels, COLUMNS, 1.0)
    assert same_x is x and same_labels is labels
    t = np.arange(100, dtype=np.float32)
    x[:, POSITIONS] = 0.01 + 0.001 * t[:, None]  # uniform motion: interpolation is exact
    fast, fast_labels = resample(x, labels, COLUMNS, 2.0)
    assert len(fast) == len(fast_labels) == 50
    np.testing.assert_allclose(fast[:, VELOCITIES], 2 * x[::2, VELOCITIES], rtol=1e-6)
    np.testing.assert_allclose(fast[:, POSITIONS], x[::2, POSITIONS], rtol=1e-6)
    np.testing.assert_array_equal(fast_labels, labels[::2])
    slow, _ = resample(x, labels, COLUMNS, 0.5)
    assert len(slow) == 199
    np.testing.assert_allclose(slow[1, POSITIONS], (x[0, POSITIONS] + x[1, POSITIONS]) / 2)
    np.testing.assert_allclose(slow[:, VELOCITIES][::2], 0.5 * x[:, VELOCITIES], rtol=1e-6)


@pytest.mark.parametrize("factor", [2.0, 1.5, 0.7, 1.13])
def test_resampled_labels_keep_their_boundaries_at_the_scaled_frames(factor):
    x, _ = crop(200)
    labels = np.zeros(200, dtype=np.int64)
    labels[50:], labels[130:] = 1, 2  # a step function: boundaries at frames 50 and 130
    context = np.stack([labels, 2 - labels], axis=1)  # [T, V] labels (task=context)
    out, resampled = resample(x, labels, COLUMNS, factor)
    _, states = resample(x, context, COLUMNS, factor)
    assert len(out) == len(resampled) == int(199 / factor) + 1
    boundaries = np.flatnonzero(np.diff(resampled)) + 1
    assert len(boundaries) == 2
    np.testing.assert_allclose(boundaries, np.array([50, 130]) / factor, atol=1.0)
    np.testing.assert_array_equal(states[:, 0], resampled)
    np.testing.assert_array_equal(states[:, 1], 2 - resampled)


def test_per_arm_scaling_scales_each_arms_path_by_its_factor():
    x, _ = crop()
    out = scale_arms(x, COLUMNS, [1.2, 0.9])
    assert path_length(out, 0) == pytest.approx(1.2 * path_length(x, 0), rel=1e-5)
    assert path_length(out, 1) == pytest.approx(0.9 * path_length(x, 1), rel=1e-5)
    np.testing.assert_allclose(speeds(out), speeds(x) * [1.2, 0.9], rtol=1e-5)
    for arm in (0, 1):  # about the arm's own mean
        p = COLUMNS.positions(arm)
        np.testing.assert_allclose(out[:, p].mean(0), x[:, p].mean(0), atol=1e-7)
    grippers = [6, 13]
    np.testing.assert_array_equal(out[:, grippers], x[:, grippers])


def test_noise_touches_the_numeric_columns_only():
    x, _ = crop(4000)
    augmentation = CropAugmentation(rotation_deg=0.0, speed=0.0, arm_scale=0.0, noise=0.3, **OFF)
    out = augmentation.add_noise(x, COLUMNS, torch.Generator().manual_seed(0))
    assert out.dtype == x.dtype
    np.testing.assert_array_equal(out[:, 14:], x[:, 14:])
    change = (out - x)[:, :14]
    assert np.all(change != 0)
    assert change.std() == pytest.approx(0.3, rel=0.05)
    assert abs(change.mean()) < 0.02


def test_category_columns_keep_their_values_through_everything():
    x, labels = crop(300)
    augmentation = CropAugmentation(**ALL_ON, **OFF)
    generator = torch.Generator().manual_seed(1)
    for _ in range(10):
        out, out_labels = augmentation.crop(x, labels, COLUMNS, lambda a: a, generator)
        for c in COLUMNS.categorical:
            assert set(np.unique(out[:, c])) <= set(np.unique(x[:, c]))
        np.testing.assert_array_equal(out[:, 16] + out[:, 17], 1.0)  # still one-hot
        assert set(np.unique(out_labels)) <= set(np.unique(labels))
        assert len(out) == len(out_labels)
        assert np.all(np.diff(out_labels) >= 0)  # the gesture order kept


def test_a_fixed_seed_gives_the_same_crop():
    x, labels = crop(300)
    augmentation = CropAugmentation(**ALL_ON, **OFF)

    def draw(seed: int) -> tuple[np.ndarray, np.ndarray]:
        return augmentation.crop(
            x, labels, COLUMNS, lambda a: a, torch.Generator().manual_seed(seed)
        )

    (a, la), (b, lb), (c, _) = draw(7), draw(7), draw(8)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(la, lb)
    assert a.shape != c.shape or not np.array_equal(a, c)
    torch.manual_seed(5)  # no generator: torch's default one, as in the data loader
    d = augmentation.crop(x, labels, COLUMNS, lambda a: a)[0]
    torch.manual_seed(5)
    np.testing.assert_array_equal(d, augmentation.crop(x, labels, COLUMNS, lambda a: a)[0])


@pytest.mark.parametrize(
    ("setting", "parts", "named"),
    [
        ("rotation_deg", ["k38"], "no k14 part"),
        ("speed", ["c", "vres"], "no k14 part"),
        ("arm_scale", ["k14", "kgeo"], "['kgeo']"),
        ("rotation_deg", ["k76", "k14", "c"], "['k76']"),
    ],
)
def test_k14_transforms_refuse_a_group_they_cannot_transform(setting, parts, named):
    augmentation = CropAugmentation(**{**dict.fromkeys(ALL_ON, 0.0), **OFF, setting: 0.5})
    with pytest.raises(ConfigError) as error:
        augmentation.check_parts(parts)
    message = str(error.value)
    assert "\n" not in message and named in message and str(parts) in message
    assert f"task.datamodule.augmentation.{setting}=0.5" in message
    trials = make_dataset("BCD", trials_per_user=2, n_frames=90)
    with pytest.raises(ConfigError, match=setting):
        SequenceDataModule(trials, parts, [1, 2], "B", chunk=60, augmentation=augmentation)


def test_noise_alone_takes_any_group_and_bad_settings_are_refused():
    CropAugmentation(rotation_deg=0.0, speed=0.0, arm_scale=0.0, noise=0.2, **OFF).check_parts(
        ["k76"]
    )
    CropAugmentation(**ALL_ON, **OFF).check_parts(["k14", "c", "vspatial"])
    with pytest.raises(ConfigError, match="arm_scale"):
        CropAugmentation(rotation_deg=0.0, speed=0.0, arm_scale=1.0, noise=0.0, **OFF)
    with pytest.raises(ConfigError, match="speed"):
        CropAugmentation(rotation_deg=0.0, speed=-0.1, arm_scale=0.0, noise=0.0, **OFF)


def composed(*overrides: str):
    return compose_cfg(*overrides, "output_dir=/unused")


def test_the_config_checks_the_settings_and_refuses_before_reading_data(tmp_path):
    with pytest.raises(ConfigProblems) as error:
        validate(
            composed(
                "model=recognition_offline",
                "task.datamodule.augmentation.arm_scale=1.5",
                "task.datamodule.augmentation.noise=-1",
            )
        )
    assert error.value.problems == [
        "task.datamodule.augmentation.arm_scale=1.5: must be < 1.0",
        "task.datamodule.augmentation.noise=-1: must be >= 0.0",
    ]
    cfg = composed(
        "model=recognition_offline", "features=k14_kgeo", "task.datamodule.augmentation.speed=0.2"
    )
    cfg.output_dir = str(tmp_path / "run")
    with pytest.raises(ConfigError, match=r"augmentation.speed=0.2 .*\['kgeo'\]"):
        run(cfg)
    assert not (tmp_path / "run").exists()


def datamodule(augmentation: CropAugmentation | None, **kw) -> SequenceDataModule:
    trials = make_dataset("BCD", trials_per_user=3, n_frames=150)
    dm = SequenceDataModule(
        trials, ["k14", "c"], [1, 2], "B", chunk=60, augmentation=augmentation, **kw
    )
    dm.setup("fit")
    return dm


def batches(dm: SequenceDataModule, seed: int = 0) -> list[tuple[torch.Tensor, torch.Tensor]]:
    torch.manual_seed(seed)
    return [b for _ in range(2) for b in dm.train_dataloader()]  # two epochs


def test_every_setting_0_gives_the_crops_of_no_augmentation():
    off = CropAugmentation(rotation_deg=0.0, speed=0.0, arm_scale=0.0, noise=0.0, **OFF)
    plain, zero = datamodule(None), datamodule(off)
    assert zero.augmentation is None
    for (x, y), (x0, y0) in zip(batches(plain), batches(zero), strict=True):
        assert torch.equal(x, x0) and torch.equal(y, y0)


def test_only_training_crops_are_augmented_and_noise_spares_the_codes():
    plain = datamodule(None)
    noisy = datamodule(
        CropAugmentation(rotation_deg=0.0, speed=0.0, arm_scale=0.0, noise=0.5, **OFF)
    )
    on = datamodule(CropAugmentation(**ALL_ON, **OFF))
    for dm in (noisy, on):
        np.testing.assert_array_equal(dm.scaler.mean_, plain.scaler.mean_)  # raw, un-augmented
        for a, b in zip(dm.test_sequences, plain.test_sequences, strict=True):
            np.testing.assert_array_equal(a.features, b.features)
        for a, b in zip(dm.train_set.trials, plain.train_set.trials, strict=True):
            np.testing.assert_array_equal(a.features, b.features)
    torch.manual_seed(0)
    x, y = plain.train_set[0]
    torch.manual_seed(0)
    x_noisy, y_noisy = noisy.train_set[0]  # the same crop start, then noise
    assert x_noisy.dtype == torch.float32 and torch.equal(y, y_noisy)
    codes = list(range(14, 19))
    assert torch.equal(x_noisy[:, codes], x[:, codes])
    assert (x_noisy[:, :14] != x[:, :14]).all()
    (xa, ya), (xb, yb) = batches(on, seed=3)[0], batches(on, seed=3)[0]
    assert torch.equal(xa, xb) and torch.equal(ya, yb)  # seeded: reproducible
    assert set(torch.unique(xa[:, :, codes]).tolist()) <= {-0.0, 0.0, 1.0, 2.0, 3.0, 4.0}


def test_a_checkpoint_with_the_old_model_augmentation_settings_still_loads():
    kwargs = module_kwargs("recognition_offline", net={"channels": 8, "n_layers": 2})
    module = OfflineRecognitionModule(14, 3, **kwargs)
    hparams = {**dict(module.hparams), "aug_noise": 0.1, "aug_scale": 0.05}
    state = {"hyper_parameters": hparams, "state_dict": module.state_dict()}
    loaded = load_module(OfflineRecognitionModule, "old.ckpt", state)
    assert "aug_noise" not in loaded.hparams


@pytest.mark.slow
@pytest.mark.parametrize("model", ["recognition_offline"])
def test_a_short_run_with_every_augmentation_on_trains_and_writes_results(model, tmp_path):
    small = {
        "recognition_offline": [
            "model.net.channels=8",
            "model.net.n_layers=3",
            "model.net.n_stages=2",
            "model.net.frame_step=2",
        ],
    }
    cfg = composed(
        f"model={model}",
        "features=k14_c",
        "fold=B",
        "trainer.max_epochs=2",
        "data.users=BCD",
        "data.trials_per_user=[2,2]",
        "data.mean_duration_s=30",
        "latency_windows=0",
        "figures=false",
        *small[model],
        *(f"task.datamodule.augmentation.{k}={v}" for k, v in ALL_ON.items()),
    )
    cfg.output_dir = str(tmp_path)
    results = run(cfg)
    assert math.isfinite(results["per_fold"]["B"]["acc"])
    written = json.loads((tmp_path / "results.json").read_text())
    assert written["per_fold"]["B"]["acc"] == results["per_fold"]["B"]["acc"]
    fold = json.loads((tmp_path / "folds" / "fold_B.json").read_text())
    assert fold["model_selection"]["epochs_run"] == 2
