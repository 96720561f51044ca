"""Hand inversion (``task.datamodule.augmentation.hand_inversion``): the two hands swapped and
the workspace mirrored through the one JIGSAWS column map; twice is the identity."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from factories import make_cfg

from surgact.data import jigsaws_format as jf
from surgact.data.augmentation import CropAugmentation, CropColumns, invert_hands, refusal
from surgact.data.features import KINEMATIC_PARTS
from surgact.errors import ConfigError
from surgact.experiment.loop import run


def test_the_column_map_swaps_the_hands_and_mirrors_x():
    source, sign = jf.hand_inversion()
    col = jf.column_index
    assert source[col("psm_left_pos_x")] == col("psm_right_pos_x")
    assert source[col("mtm_right_gripper_angle")] == col("mtm_left_gripper_angle")
    assert sign[col("psm_left_pos_x")] == sign[col("psm_right_lin_vel_x")] == -1.0
    assert sign[col("psm_left_pos_y")] == sign[col("psm_left_gripper_angle")] == 1.0
    assert sign[col("psm_left_rot_r12")] == -1.0 and sign[col("psm_left_rot_r22")] == 1.0
    assert sign[col("psm_left_rot_vel_x")] == 1.0 and sign[col("psm_left_rot_vel_z")] == -1.0
    assert all(source[source[i]] == i for i in range(jf.N_COLUMNS))  # an involution
    assert all(sign[i] == sign[source[i]] for i in range(jf.N_COLUMNS))


def test_a_mirrored_rotation_matrix_is_a_rotation():
    """R -> M R M with M = diag(-1, 1, 1): orthogonal with determinant 1 again."""
    source, sign = jf.hand_inversion()
    rot = [jf.column_index(f"psm_left_rot_r{i}{j}") for i in (1, 2, 3) for j in (1, 2, 3)]
    angle = 0.7
    c, s = np.cos(angle), np.sin(angle)
    matrix = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ np.array(
        [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]
    )
    row = np.zeros(jf.N_COLUMNS)
    right = [source[i] for i in rot]  # psm_right's rotation columns
    row[right] = matrix.reshape(-1)
    inverted = (row[list(source)] * np.asarray(sign))[rot].reshape(3, 3)
    mirror = np.diag([-1.0, 1.0, 1.0])
    np.testing.assert_allclose(inverted, mirror @ matrix @ mirror)
    assert np.isclose(np.linalg.det(inverted), 1.0)


@pytest.mark.parametrize("parts", [["k14"], ["k38"], ["k76"], ["k14", "k38"]])
def test_twice_is_the_identity_and_each_part_maps_its_own_columns(parts):
    widths = [len(KINEMATIC_PARTS[p]) for p in parts]
    starts = np.cumsum([0, *widths[:-1]])
    columns = CropColumns(sum(widths), kinematic=tuple(zip(parts, map(int, starts), strict=True)))
    x = np.random.default_rng(0).standard_normal((50, sum(widths))).astype(np.float32)
    once = invert_hands(x, columns)
    assert once.dtype == x.dtype and not np.allclose(once, x)
    np.testing.assert_array_equal(invert_hands(once, columns), x)
    source, sign = jf.hand_inversion()
    for part, start in columns.kinematic:
        cols = KINEMATIC_PARTS[part]
        for i, c in enumerate(cols):  # column i of the part takes the other hand's field
            j = cols.index(source[c])
            np.testing.assert_array_equal(once[:, start + i], sign[c] * x[:, start + j])


def test_k14_left_position_becomes_the_mirrored_right_one():
    columns = CropColumns(14, k14=0, kinematic=(("k14", 0),))
    x = np.arange(14, dtype=np.float64)[None]  # k14: left pos xyz, vel xyz, grip; right ...
    out = invert_hands(x, columns)[0]
    np.testing.assert_array_equal(out[:7], [-7, 8, 9, -10, 11, 12, 13])
    np.testing.assert_array_equal(out[7:], [-0, 1, 2, -3, 4, 5, 6])


def test_the_probability_draws_from_the_crop_generator():
    columns = CropColumns(14, k14=0, kinematic=(("k14", 0),))
    x = np.random.default_rng(1).standard_normal((20, 14))
    labels = np.zeros(20, dtype=np.int64)
    always = CropAugmentation(0.0, 0.0, 0.0, 0.0, hand_inversion=1.0)
    np.testing.assert_array_equal(always.raw(x, labels, columns)[0], invert_hands(x, columns))
    half = CropAugmentation(0.0, 0.0, 0.0, 0.0, hand_inversion=0.5)
    generator = torch.Generator().manual_seed(0)
    inverted = [
        not np.array_equal(half.raw(x, labels, columns, generator)[0], x) for _ in range(200)
    ]
    assert 70 < sum(inverted) < 130
    assert not CropAugmentation(0.0, 0.0, 0.0, 0.0, hand_inversion=0.0).active and always.active


def test_parts_it_cannot_invert_are_refused_in_one_line(tmp_path):
    assert refusal({"hand_inversion": 0.5}, ["k14", "g"]) is None
    for parts in (["k14", "c"], ["k14", "ci"], ["kgeo"], ["k14", "vspatial"]):
        line = refusal({"hand_inversion": 0.5}, parts)
        assert line and "hand_inversion=0.5" in line and "\n" not in line
    cfg = make_cfg(
        tmp_path,
        "model=recognition_offline",
        "features=k14_c",
        "task.datamodule.augmentation.hand_inversion=0.5",
    )
    with pytest.raises(ConfigError, match="hand_inversion=0.5 swaps and mirrors"):
        run(cfg)
    assert not (tmp_path / "results.json").exists()
    with pytest.raises(ConfigError, match="hand_inversion"):
        CropAugmentation(0.0, 0.0, 0.0, 0.0, hand_inversion=1.5)


@pytest.mark.slow
@pytest.mark.parametrize("future", ["null", "30"])
def test_a_run_with_hand_inversion_trains(future, tmp_path):
    from test_recognition_offline import offline_run

    results = offline_run(
        tmp_path,
        "features=k14",
        "trainer.max_epochs=2",
        f"model.net.future={future}",
        "task.datamodule.augmentation.hand_inversion=0.5",
    )
    assert results["config"]["task"]["datamodule"]["augmentation"]["hand_inversion"] == 0.5
    assert 0 < results["per_fold"]["B"]["acc"] <= 100
