"""Metrics against values computed by hand (the arithmetic is in the comments)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from surgact.metrics import (
    EditScore,
    FrameAccuracy,
    SegmentalF1,
    TrajectoryErrors,
    WindowAccuracy,
    WindowEditScore,
    edit_score,
    f1_counts,
    f1_from_counts,
    levenshtein,
    segmentation_metrics,
    to_segments,
    window_edit_score,
    window_labels,
    window_metrics,
)

# Case A: target segments (1,0,3) (2,3,5) (3,5,6); pred segments (1,0,2) (2,2,5) (3,5,6).
A_T = [1, 1, 1, 2, 2, 3]
A_P = [1, 1, 2, 2, 2, 3]
# Case B: target (0,0,5) (1,5,10); pred (0,0,1) (1,1,10).
#   IoU(pred 0, gt 0) = 1/5 = 0.2  -> between the 10 % and 25 % thresholds
#   IoU(pred 1, gt 1) = 5/9 = 0.556
B_T = [0] * 5 + [1] * 5
B_P = [0] + [1] * 9
# Case O (over-segmentation): target (1,0,6); pred (1,0,3) (2,3,4) (1,4,6).
O_T = [1] * 6
O_P = [1, 1, 1, 2, 1, 1]


def t(x: list[int]) -> torch.Tensor:
    return torch.tensor(x, dtype=torch.long)


# ---------------------------------------------------------------- to_segments


def test_to_segments_numpy_torch_list() -> None:
    expected = [(1, 0, 3), (2, 3, 5), (3, 5, 6)]
    assert to_segments(A_T) == expected
    assert to_segments(np.array(A_T)) == expected
    assert to_segments(t(A_T)) == expected
    assert to_segments([]) == []
    assert to_segments([4]) == [(4, 0, 1)]
    # label reappearing later is a new segment
    assert to_segments([0, 0, 1, 0]) == [(0, 0, 2), (1, 2, 3), (0, 3, 4)]


def test_to_segments_rejects_2d() -> None:
    with pytest.raises(ValueError, match="1-D"):
        to_segments(np.zeros((2, 3), dtype=int))


# ---------------------------------------------------------------- edit score


def test_levenshtein_known() -> None:
    # kitten -> sitting: 2 substitutions + 1 insertion
    assert levenshtein(list("kitten"), list("sitting")) == 3
    assert levenshtein([], [1, 2]) == 2
    assert levenshtein([1, 2, 3], [1, 2, 3]) == 0


def test_edit_identical_is_100() -> None:
    assert edit_score(A_T, A_T) == 100.0
    # boundaries differ but segment order is the same -> still 100
    assert edit_score(A_P, A_T) == 100.0
    assert edit_score([], []) == 100.0


def test_edit_missing_segment() -> None:
    # segment labels: pred [1, 3], target [1, 2, 3]: lev 1 (one deletion), max len 3
    # (1 - 1/3) * 100 = 66.667
    pred = [1, 1, 3, 3, 3, 3]
    target = [1, 1, 2, 2, 3, 3]
    assert edit_score(pred, target) == pytest.approx(200.0 / 3.0)


def test_edit_over_segmentation() -> None:
    # pred labels [1,2,1], target [1]: lev 2, max len 3 -> (1 - 2/3)*100 = 33.333
    assert edit_score(O_P, O_T) == pytest.approx(100.0 / 3.0)
    # pred labels [1,2,1,2,1,2] vs target [1,2]: lev 4, max 6 -> 33.333
    pred = [1, 1, 2, 1, 2, 2, 1, 2]
    target = [1, 1, 1, 1, 2, 2, 2, 2]
    assert edit_score(pred, target) == pytest.approx(100.0 / 3.0)


def test_edit_substitution_symmetric() -> None:
    # labels [1,2] vs [1,3]: 1 substitution / 2 -> 50
    assert edit_score([1, 2], [1, 3]) == pytest.approx(50.0)
    assert edit_score([1, 3], [1, 2]) == pytest.approx(50.0)


# ---------------------------------------------------------------- segmental F1


def test_f1_counts_case_a() -> None:
    # IoUs: 2/3, 2/3, 1 -> all >= 0.5: tp 3
    for ov in (0.1, 0.25, 0.5):
        assert f1_counts(A_P, A_T, ov) == (3, 0, 0)
    # at 0.7 only the last segment (IoU 1) matches: tp 1, fp 2, fn 2
    assert f1_counts(A_P, A_T, 0.7) == (1, 2, 2)


def test_f1_iou_between_thresholds() -> None:
    # IoUs 0.2 and 0.556
    assert f1_counts(B_P, B_T, 0.10) == (2, 0, 0)  # F1 100
    assert f1_counts(B_P, B_T, 0.25) == (1, 1, 1)  # P = R = 1/2 -> F1 50
    assert f1_counts(B_P, B_T, 0.50) == (1, 1, 1)
    assert f1_counts(B_P, B_T, 0.60) == (0, 2, 2)
    assert f1_from_counts(*f1_counts(B_P, B_T, 0.25)) == pytest.approx(50.0)


def test_f1_threshold_is_inclusive() -> None:
    # target (0,0,4) (1,4,8); pred (0,0,1) (1,1,8): IoU 1/4 = 0.25 exactly, 4/7
    target = [0] * 4 + [1] * 4
    pred = [0] + [1] * 7
    assert f1_counts(pred, target, 0.25) == (2, 0, 0)
    assert f1_counts(pred, target, 0.26) == (1, 1, 1)


def test_f1_over_segmentation_double_match_is_fp() -> None:
    # pred (1,0,3): IoU 3/6 = 0.5 -> tp; (2,3,4): no gt of label 2 -> fp;
    # (1,4,6): IoU 2/6, but gt already matched -> fp.  fn = 1 - 1 = 0
    assert f1_counts(O_P, O_T, 0.5) == (1, 2, 0)
    # P = 1/3, R = 1 -> F1 = 2 * (1/3) / (4/3) = 0.5 -> 50
    assert f1_from_counts(1, 2, 0) == pytest.approx(50.0)
    # even at overlap 0 the non-overlapping / wrong-label segment is not a tp
    assert f1_counts(O_P, O_T, 0.0) == (1, 2, 0)


def test_f1_from_counts_undefined_is_zero() -> None:
    assert f1_from_counts(0, 0, 0) == 0.0
    assert f1_from_counts(0, 3, 2) == 0.0
    assert f1_from_counts(0, 0, 2) == 0.0


def test_f1_rejects_bad_overlap() -> None:
    with pytest.raises(ValueError, match="overlap"):
        f1_counts(A_P, A_T, 1.5)
    with pytest.raises(ValueError, match="overlap"):
        SegmentalF1(-0.1)


# ---------------------------------------------------------------- Metric classes


def test_frame_accuracy_with_ignore() -> None:
    # valid frames 0..3: pred [0,1,1,1] vs target [0,0,1,1] -> 3/4 = 75 %
    m = FrameAccuracy()
    m.update(t([0, 1, 1, 1, 1, 0]), t([0, 0, 1, 1, -100, -100]))
    assert m.compute().item() == pytest.approx(75.0)


def test_frame_accuracy_pools_frames() -> None:
    # seq 1: 5/6 correct, seq 2: 0/2 -> pooled 5/8 = 62.5 (per-seq mean would be 41.7)
    m = FrameAccuracy()
    m.update(t(A_P), t(A_T))
    m.update(t([1, 1]), t([0, 0]))
    assert m.compute().item() == pytest.approx(62.5)


def test_frame_accuracy_is_the_masked_mean_and_torchmetrics_micro_accuracy() -> None:
    # random trials with ignored frames: the pooled masked mean (numpy, float64), and
    # torchmetrics' micro MulticlassAccuracy with the same ignore_index up to its float32 division
    from torchmetrics.classification import MulticlassAccuracy

    rng = np.random.default_rng(7)
    ours = FrameAccuracy()
    theirs = MulticlassAccuracy(10, average="micro", ignore_index=-100)
    correct = total = 0
    for length in rng.integers(50, 400, size=6):
        pred, target = rng.integers(0, 10, length), rng.integers(0, 10, length)
        target[rng.random(length) < 0.2] = -100
        valid = target != -100
        correct += int((pred[valid] == target[valid]).sum())
        total += int(valid.sum())
        ours.update(t(pred.tolist()), t(target.tolist()))
        theirs.update(t(pred.tolist()), t(target.tolist()))
    assert 0 < correct < total < 6 * 400
    assert ours.compute().item() == np.float32(100.0 * correct / total)
    assert 100 * theirs.compute().item() == pytest.approx(ours.compute().item(), rel=1e-6)


def test_edit_metric_averages_sequences() -> None:
    # A: 100, O: 33.333 -> mean 66.667
    m = EditScore()
    m.update(t(A_P), t(A_T))
    m.update(t(O_P), t(O_T))
    assert m.compute().item() == pytest.approx(200.0 / 3.0, abs=1e-4)


def test_segmental_f1_pools_counts() -> None:
    # @50: A tp3 fp0 fn0 + O tp1 fp2 fn0 = tp4 fp2 fn0
    # P = 4/6, R = 1 -> F1 = 2 * (2/3) / (5/3) = 0.8 -> 80 (mean of per-seq F1s would be 75)
    m = SegmentalF1(0.5)
    m.update(t(A_P), t(A_T))
    m.update(t(O_P), t(O_T))
    assert (int(m.tp), int(m.fp), int(m.fn)) == (4, 2, 0)
    assert m.compute().item() == pytest.approx(80.0)


def test_segmental_metrics_drop_ignored_frames() -> None:
    # trailing padding removed: same as case A
    pad = [-100, -100]
    f1, edit = SegmentalF1(0.7), EditScore()
    for m in (f1, edit):
        m.update(t(A_P + [5, 5]), t(A_T + pad))
    assert edit.compute().item() == pytest.approx(100.0)
    # case A @70: tp1 fp2 fn2 -> P = R = 1/3 -> 33.333
    assert f1.compute().item() == pytest.approx(100.0 / 3.0, abs=1e-4)


def test_update_rejects_length_mismatch() -> None:
    with pytest.raises(ValueError, match="lengths differ"):
        FrameAccuracy().update(t([1, 2]), t([1, 2, 3]))


def test_metric_collection_keys_reset_and_compute() -> None:
    coll = segmentation_metrics()
    assert set(coll.keys()) == {"acc", "edit", "f1@10", "f1@25", "f1@50"}
    # a perfect first sequence gives every F1 the same state; they must not be merged
    coll.update(t([1, 1, 2, 2]), t([1, 1, 2, 2]))
    coll.update(t(B_P), t(B_T))
    out = {k: v.item() for k, v in coll.compute().items()}
    # acc: 4/4 + 6/10 -> 10/14 = 71.43; edit: mean(100, 100) = 100
    assert out["acc"] == pytest.approx(1000.0 / 14.0, abs=1e-4)
    assert out["edit"] == pytest.approx(100.0)
    # @10: tp 2+2, fp 0 -> 100; @25 and @50: tp 2+1, fp 1, fn 1 -> P = R = 3/4 -> 75
    assert out["f1@10"] == pytest.approx(100.0)
    assert out["f1@25"] == pytest.approx(75.0)
    assert out["f1@50"] == pytest.approx(75.0)

    coll.reset()
    coll.update(t(O_P), t(O_T))
    out = {k: v.item() for k, v in coll.compute().items()}
    # only O: acc 5/6, edit 33.333, F1 50 at every threshold
    assert out["acc"] == pytest.approx(500.0 / 6.0, abs=1e-4)
    assert out["edit"] == pytest.approx(100.0 / 3.0, abs=1e-4)
    for k in ("f1@10", "f1@25", "f1@50"):
        assert out[k] == pytest.approx(50.0)


def test_metric_collection_incremental_equals_pure_functions() -> None:
    rng = np.random.default_rng(0)
    seqs = []
    for _ in range(5):
        n = int(rng.integers(20, 60))
        target = np.repeat(rng.integers(0, 4, size=n // 5), 5)
        pred = target.copy()
        flip = rng.random(target.size) < 0.15
        pred[flip] = rng.integers(0, 4, size=int(flip.sum()))
        seqs.append((pred, target))
    coll = segmentation_metrics()
    for p, tg in seqs:
        coll.update(torch.from_numpy(p), torch.from_numpy(tg))
    out = coll.compute()
    correct = sum(int((p == tg).sum()) for p, tg in seqs)
    total = sum(tg.size for _, tg in seqs)
    assert out["acc"].item() == pytest.approx(100.0 * correct / total, abs=1e-4)
    mean_edit = float(np.mean([edit_score(p, tg) for p, tg in seqs]))
    assert out["edit"].item() == pytest.approx(mean_edit, abs=1e-4)
    for ov, key in ((0.1, "f1@10"), (0.25, "f1@25"), (0.5, "f1@50")):
        counts = np.sum([f1_counts(p, tg, ov) for p, tg in seqs], axis=0)
        assert out[key].item() == pytest.approx(f1_from_counts(*counts), abs=1e-4)


# ---------------------------------------------------------------- trajectory


def _traj_example() -> tuple[torch.Tensor, torch.Tensor]:
    target = torch.full((2, 6), 0.05, dtype=torch.float64)
    pred = target.clone()
    # x1: errors 1 mm and 3 mm on targets 0.1 m and 0.2 m
    target[:, 0] = torch.tensor([0.1, 0.2], dtype=torch.float64)
    pred[:, 0] = torch.tensor([0.101, 0.197], dtype=torch.float64)
    # z2: error 2 mm where target is 0 (excluded from MAPE), 0 mm on target 0.5 m
    target[:, 5] = torch.tensor([0.0, 0.5], dtype=torch.float64)
    pred[:, 5] = torch.tensor([0.002, 0.5], dtype=torch.float64)
    return pred, target


def test_trajectory_hand_computed() -> None:
    pred, target = _traj_example()
    m = TrajectoryErrors()
    m.update(pred, target)
    out = {k: v.item() for k, v in m.compute().items()}
    # x1: RMSE sqrt((1 + 9) / 2) = sqrt(5) mm; MAE (1 + 3)/2 = 2 mm;
    #     MAPE ((0.001/0.1) + (0.003/0.2)) / 2 * 100 = (1 % + 1.5 %) / 2 = 1.25 %
    assert out["rmse_x1"] == pytest.approx(math.sqrt(5.0), abs=1e-5)
    assert out["mae_x1"] == pytest.approx(2.0, abs=1e-5)
    assert out["mape_x1"] == pytest.approx(1.25, abs=1e-5)
    # z2: RMSE sqrt(4 / 2) = sqrt(2) mm; MAE 1 mm; MAPE only from the second sample: 0 %
    assert out["rmse_z2"] == pytest.approx(math.sqrt(2.0), abs=1e-5)
    assert out["mae_z2"] == pytest.approx(1.0, abs=1e-5)
    assert out["mape_z2"] == pytest.approx(0.0, abs=1e-6)
    assert out["mape_excluded"] == 1
    for name in ("y1", "z1", "x2", "y2"):
        assert out[f"rmse_{name}"] == pytest.approx(0.0, abs=1e-6)
        assert out[f"mape_{name}"] == pytest.approx(0.0, abs=1e-6)
    # means over the 6 coordinates
    assert out["rmse_mean"] == pytest.approx((math.sqrt(5.0) + math.sqrt(2.0)) / 6.0, abs=1e-5)
    assert out["mae_mean"] == pytest.approx(3.0 / 6.0, abs=1e-5)
    assert out["mape_mean"] == pytest.approx(1.25 / 6.0, abs=1e-5)


def test_trajectory_all_excluded_is_nan_and_custom_names() -> None:
    m = TrajectoryErrors(names=("a", "b"))
    # b target is always 0 -> mape_b undefined; mape_mean uses a only
    m.update(torch.tensor([[1.1, 0.001]]), torch.tensor([[1.0, 0.0]]))
    out = m.compute()
    assert math.isnan(out["mape_b"].item())
    assert out["mape_a"].item() == pytest.approx(10.0, abs=1e-4)
    assert out["mape_mean"].item() == pytest.approx(10.0, abs=1e-4)
    assert out["mae_b"].item() == pytest.approx(1.0, abs=1e-4)  # 1 mm
    with pytest.raises(ValueError, match="expected"):
        m.update(torch.zeros(3, 6), torch.zeros(3, 6))


def test_trajectory_batchwise_equals_one_shot() -> None:
    gen = torch.Generator().manual_seed(0)
    target = torch.rand(10, 4, 6, generator=gen) * 0.2 - 0.1
    pred = target + torch.randn(10, 4, 6, generator=gen) * 0.003
    target[0, 0, 2] = 0.0  # one excluded MAPE value
    one = TrajectoryErrors()
    one.update(pred, target)
    batched = TrajectoryErrors()
    for i in range(0, 10, 3):
        batched.update(pred[i : i + 3], target[i : i + 3])
    a, b = one.compute(), batched.compute()
    assert a.keys() == b.keys()
    for k in a:
        assert torch.allclose(a[k].double(), b[k].double(), rtol=1e-5, atol=1e-6), k
    # [N, T, 6] is the same as the flattened [N*T, 6]
    flat = TrajectoryErrors()
    flat.update(pred.reshape(-1, 6), target.reshape(-1, 6))
    assert torch.allclose(flat.compute()["rmse_mean"], a["rmse_mean"])
    # direct check of one coordinate in mm
    err = (pred - target)[..., 0].double() * 1000.0
    assert a["rmse_x1"].item() == pytest.approx(err.pow(2).mean().sqrt().item(), rel=1e-5)


# ----- window-level metrics (the public code's scoring) --------------------------------------
# Window 3 over W_T = [0 0 0 | 1 1 0 | 1 1] -> window labels 0, 1 (2 of 3), 1 (remainder of 2)
W_T = [0, 0, 0, 1, 1, 0, 1, 1]
# W_P = [0 1 1 | 1 1 1 | 2 2]         -> window labels 1, 1, 2
W_P = [0, 1, 1, 1, 1, 1, 2, 2]


def test_window_labels_majority_and_remainder() -> None:
    assert window_labels(W_T, 3).tolist() == [0, 1, 1]
    assert window_labels(W_P, 3).tolist() == [1, 1, 2]
    # a tie (one 4, one 2) takes the lowest label; the remainder window is a single frame
    assert window_labels([4, 2, 7], 2).tolist() == [2, 7]
    assert window_labels([], 30).tolist() == []
    with pytest.raises(ValueError, match="window"):
        window_labels([1, 2], 0)


def test_window_edit_is_not_the_segmental_edit() -> None:
    # windows [0,1,1] vs [1,1,2]: lev = 2 (substitute 0->1, 1->2), max length 3
    assert window_edit_score(W_P, W_T, 3) == pytest.approx((1 - 2 / 3) * 100)
    # one long segment: segment edit is 100 however many windows; window edit too when equal
    assert window_edit_score([5] * 9, [5] * 9, 3) == 100.0
    # target windows [1, 2, 2, 2], pred [1, 1, 2, 2]: segment sequences equal (edit 100)
    # but the window sequences differ in one place: 1 - 1/4
    target, pred = [1] * 3 + [2] * 9, [1] * 6 + [2] * 6
    assert edit_score(pred, target) == 100.0
    assert window_edit_score(pred, target, 3) == pytest.approx(75.0)


def test_window_metrics_pool_windows_and_average_edit() -> None:
    coll = window_metrics(3)
    coll.update(t(W_P), t(W_T))  # windows 1 of 3 correct, edit 33.3
    coll.update(t([2, 2, 2]), t([2, 2, 2]))  # 1 of 1, edit 100
    out = {k: float(v) for k, v in coll.compute().items()}
    assert out["window_acc"] == pytest.approx(2 / 4 * 100)
    assert out["window_edit"] == pytest.approx((100 / 3 + 100) / 2, rel=1e-5)


def test_window_metrics_drop_ignored_frames() -> None:
    m = WindowAccuracy(3)
    # the two padded frames are dropped before windowing: [0 0 0 | 1] vs [0 0 0 | 1]
    m.update(t([0, 0, 0, 1, 9, 9]), t([0, 0, 0, 1, -100, -100]))
    assert float(m.compute()) == 100.0
    e = WindowEditScore(3)
    assert float(e.compute()) == 0.0  # before any update
