"""Change-aware prediction scores on hand-made windows (surgact.metrics.transitions)."""

from __future__ import annotations

import math

import pytest
import torch

from surgact.metrics import TransitionScores, first_change


def scores(pred, target, current, steps=4, step_ms=100.0):
    metric = TransitionScores(steps, step_ms=step_ms)
    metric.update(torch.tensor(pred), torch.tensor(target), torch.tensor(current))
    return {k: float(v) for k, v in metric.compute().items()}


# current gesture 0 in every window; window 0 changes to 1 at step 2, window 1 stays 0,
# window 2 changes to 2 at step 0.
TARGET = [[0, 0, 1, 1], [0, 0, 0, 0], [2, 2, 2, 2]]
CURRENT = [0, 0, 0]


def test_first_change_index_or_horizon():
    t = torch.tensor(TARGET)
    assert first_change(t, torch.tensor(CURRENT)).tolist() == [2, 4, 0]
    assert first_change(t, torch.tensor([1, 0, 2])).tolist() == [0, 4, 4]


def test_persistence_scores_zero_on_changed_steps():
    last = [[0] * 4] * 3
    s = scores(last, TARGET, CURRENT)
    assert s["changed_acc"] == 0.0
    assert s["change_acc"] == pytest.approx(100 * 2 / 8)  # the two steps before window 0's change
    assert s["stable_acc"] == 100.0
    assert s["change_recall"] == 0.0 and s["false_change_rate"] == 0.0
    # never predicted to change: k_pred = 4 -> |4-2| + |4-0| = 6 steps over 2 windows
    assert s["change_time_err_ms"] == pytest.approx(300.0)
    assert s["change_windows"] == 2 and s["change_window_share"] == pytest.approx(200 / 3)
    assert [s[f"acc_step_{k}"] for k in range(1, 5)] == pytest.approx(
        [200 / 3, 200 / 3, 100 / 3, 100 / 3]
    )


def test_a_perfect_forecast_and_a_late_one():
    perfect = scores(TARGET, TARGET, CURRENT)
    assert perfect["change_acc"] == perfect["changed_acc"] == 100.0
    assert perfect["change_time_err_ms"] == 0.0 and perfect["change_recall"] == 100.0
    # window 0 predicted one step late (and step_ms 50), window 2 right, window 1 a false change
    late = [[0, 0, 0, 1], [0, 0, 0, 3], [2, 2, 2, 2]]
    s = scores(late, TARGET, CURRENT, step_ms=50.0)
    assert s["change_time_err_ms"] == pytest.approx(25.0)  # (1 + 0) steps * 50 ms / 2 windows
    assert s["changed_acc"] == pytest.approx(100 * 5 / 6)
    assert s["false_change_rate"] == 100.0 and s["stable_acc"] == 75.0
    assert s["acc_step_4"] == pytest.approx(200 / 3)


def test_updates_pool_and_empty_scores_are_nan():
    metric = TransitionScores(4)
    metric.update(torch.tensor(TARGET[:1]), torch.tensor(TARGET[:1]), torch.tensor([0]))
    metric.update(torch.tensor(TARGET[1:2]), torch.tensor(TARGET[1:2]), torch.tensor([0]))
    out = metric.compute()
    assert float(out["change_acc"]) == 100.0 and int(out["change_windows"]) == 1
    only_stable = scores([[0] * 4], [[0] * 4], [0])
    assert math.isnan(only_stable["change_acc"]) and math.isnan(only_stable["change_time_err_ms"])


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError, match=r"\[N, 4\]"):
        scores([[0, 0, 0]], [[0, 0, 0]], [0])
    with pytest.raises(ValueError, match="current"):
        scores([[0] * 4], [[0] * 4], [0, 1])
