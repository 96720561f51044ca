"""surgact's errors cross process boundaries (fold workers) as they are."""

from __future__ import annotations

import pickle
from pathlib import Path

import pytest

from surgact.errors import ConfigError, DataError, SurgactError


@pytest.mark.parametrize(
    "error",
    [
        DataError(Path("folds/fold_B/checkpoints/best.ckpt"), "meta of an older surgact"),
        DataError(None, "no trials left"),
        ConfigError("task.context.dir: no finished context model"),
    ],
)
def test_an_error_survives_pickling(error: SurgactError) -> None:
    again = pickle.loads(pickle.dumps(error))
    assert type(again) is type(error)
    assert str(again) == str(error)
    if isinstance(error, DataError):
        assert (again.path, again.problem) == (error.path, error.problem)
