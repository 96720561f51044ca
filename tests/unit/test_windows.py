import numpy as np
import pytest

from surgact.data import windows
from surgact.errors import ConfigError


def test_train_starts_tumbling_and_strided():
    assert windows.train_starts(95, 30, 30).tolist() == [0, 30, 60]
    assert windows.train_starts(70, 30, 20).tolist() == [0, 20, 40]
    assert windows.train_starts(29, 30, 30).tolist() == []


def test_eval_starts_cover_the_tail_with_one_window_ending_at_the_last_frame():
    assert windows.eval_starts(90, 30).tolist() == [0, 30, 60]
    assert windows.eval_starts(95, 30).tolist() == [0, 30, 60, 65]


def test_cut_takes_consecutive_frames():
    x = np.arange(10)
    out = windows.cut(x, np.array([0, 4]), 3)
    assert out.tolist() == [[0, 1, 2], [4, 5, 6]]


def test_stitch_inverts_cut_on_eval_windows():
    labels = np.random.default_rng(0).integers(0, 5, size=95)
    starts = windows.eval_starts(95, 30)
    assert np.array_equal(windows.stitch(windows.cut(labels, starts, 30), starts, 95), labels)


def test_stitch_keeps_the_first_window_for_overlapping_frames():
    starts = np.array([0, 2])
    values = np.array([[1, 1, 1, 1], [2, 2, 2, 2]])
    # frames 0-3 from window 0; frames 4-5 only covered by window 1
    assert windows.stitch(values, starts, 6).tolist() == [1, 1, 1, 1, 2, 2]


def test_stitch_refuses_gaps():
    with pytest.raises(ValueError, match="not covered"):
        windows.stitch(np.zeros((1, 3)), np.array([0]), 5)


def test_downsample_keeps_every_third_frame_from_the_first():
    assert windows.downsample(np.arange(10), 3).tolist() == [0, 3, 6, 9]


def test_bad_window_settings_are_config_errors():
    with pytest.raises(ConfigError):
        windows.train_starts(10, 0, 1)
    with pytest.raises(ConfigError):
        windows.downsample(np.arange(3), 0)
