"""Shared pytest fixtures: the tiny-run config factory, the mini JIGSAWS fixture, the real data,
and the rule that a test which trains a model is marked ``slow``.

Tests import paths, recipes and builders from ``tests/factories.py`` (``tests/`` is on the import
path, see ``pythonpath`` in pyproject.toml).
"""

from __future__ import annotations

import functools
import os
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
from factories import MINI, REPO, make_cfg
from omegaconf import DictConfig

# The test being set up or run: fixtures it requests (module-scoped ones included) train for it.
_CURRENT: list[pytest.Item] = []
_CHECKED: set[type] = set()


def _needs_the_slow_mark(fit: Callable[..., object]) -> Callable[..., object]:
    @functools.wraps(fit)
    def checked(*args: object, **kwargs: object) -> object:
        if _CURRENT and _CURRENT[0].get_closest_marker("slow") is None:
            pytest.fail(f"{_CURRENT[0].nodeid} trains a model: mark it @pytest.mark.slow")
        return fit(*args, **kwargs)

    return checked


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item: pytest.Item) -> None:
    """Fitting a Lightning model or the HGB baseline fails a test not marked ``slow`` (also in
    a fixture it requests), so ``pytest -m "not slow"`` never trains. The check wraps ``fit``
    once its library is imported (by the test modules, at collection); training in a subprocess
    is not seen here: those tests carry the mark by hand."""
    _CURRENT[:] = [item]
    trainers = []
    if "lightning" in sys.modules:
        trainers.append(sys.modules["lightning"].Trainer)
    if "sklearn.ensemble" in sys.modules:
        trainers.append(sys.modules["sklearn.ensemble"].HistGradientBoostingClassifier)
    for cls in trainers:
        if cls not in _CHECKED:
            cls.fit = _needs_the_slow_mark(cls.fit)
            _CHECKED.add(cls)


@pytest.fixture
def tiny_cfg(tmp_path: Path) -> Callable[..., DictConfig]:
    """``tiny_cfg(*overrides, out=None)``: the tiny run's config (``factories.make_cfg``) with
    ``overrides``, its output in ``out`` (default: ``<tmp_path>/run``)."""

    def make(*overrides: str, out: Path | None = None) -> DictConfig:
        return make_cfg(out if out is not None else tmp_path / "run", *overrides)

    return make


@pytest.fixture
def jigsaws_mini() -> Path:
    """Root of the mini fixture (contains ``JIGSAWS/`` and ``COMPASS/``)."""
    return MINI


@pytest.fixture
def shared_data() -> Path:
    """The real data (``$SURGACT_SHARED_DATA`` or ``<repo>/../shared/data``); skips if absent."""
    path = Path(os.environ.get("SURGACT_SHARED_DATA", REPO.parent / "shared" / "data"))
    if not (path / "JIGSAWS").is_dir():
        pytest.skip(f"real data not found at {path} (set SURGACT_SHARED_DATA to its location)")
    return path
