"""ContextMetrics on hand-made state sequences (values worked out by hand)."""

from __future__ import annotations

import pytest
import torch

from surgact.metrics import ContextMetrics


def seqs(*columns: list[int]) -> torch.Tensor:
    return torch.tensor(columns).T


def test_perfect_prediction_scores_100() -> None:
    m = ContextMetrics(["a", "b"], [3, 2])
    target = seqs([0, 0, 1, 1, 2, 2], [0, 1, 1, 0, 0, 1])
    m.update(target, target)
    out = m.compute()
    for key in ("a/acc", "a/f1", "a/edit", "b/acc", "b/f1", "b/edit", "acc", "f1", "edit"):
        assert out[key].item() == pytest.approx(100.0)


def test_hand_computed_values() -> None:
    m = ContextMetrics(["a", "b"], [3, 2])
    # a: target 0 0 0 1 1 1, pred 0 0 1 1 1 1 -> acc 5/6; segments [0,1] vs [0,1]: edit 100.
    #    class 0: tp 2, fn 1 -> F1 0.8; class 1: tp 3, fp 1 -> F1 6/7; class 2 absent: not counted.
    # b: target 0 0 0 0 0 0, pred 0 1 0 0 0 0 -> acc 5/6; segments [0,1,0] vs [0]: edit 1 - 2/3.
    #    class 0: tp 5, fn 1 -> F1 10/11; class 1: fp 1 -> F1 0.
    target = seqs([0, 0, 0, 1, 1, 1], [0, 0, 0, 0, 0, 0])
    pred = seqs([0, 0, 1, 1, 1, 1], [0, 1, 0, 0, 0, 0])
    m.update(pred, target)
    out = {k: v.item() for k, v in m.compute().items()}
    assert out["a/acc"] == pytest.approx(500 / 6, abs=1e-4)
    assert out["a/edit"] == pytest.approx(100.0)
    assert out["a/f1"] == pytest.approx(100 * (0.8 + 6 / 7) / 2, abs=1e-4)
    assert out["b/edit"] == pytest.approx(100 / 3, abs=1e-4)
    assert out["b/f1"] == pytest.approx(100 * (10 / 11) / 2, abs=1e-4)
    assert out["acc"] == pytest.approx(500 / 6, abs=1e-4)
    assert out["edit"] == pytest.approx((100 + 100 / 3) / 2, abs=1e-4)


def test_pools_frames_and_averages_edit_over_trials() -> None:
    m = ContextMetrics(["a"], [2])
    m.update(seqs([0, 0, 0, 0]), seqs([0, 0, 0, 0]))  # 4 right, edit 100
    m.update(seqs([1, 1]), seqs([0, 0]))  # 2 wrong, edit 0
    out = m.compute()
    assert out["a/acc"].item() == pytest.approx(400 / 6, abs=1e-4)
    assert out["a/edit"].item() == pytest.approx(50.0)
    m.reset()
    m.update(seqs([1, 1]), seqs([1, 1]))
    assert m.compute()["a/acc"].item() == pytest.approx(100.0)


def test_refuses_wrong_shapes() -> None:
    m = ContextMetrics(["a", "b"], [2, 2])
    with pytest.raises(ValueError, match=r"\[T, 2\]"):
        m.update(torch.zeros(5, 3, dtype=torch.long), torch.zeros(5, 3, dtype=torch.long))
