"""Shared pytest fixtures: the tiny-run config factory, the mini JIGSAWS fixture, the real data,
and the rule that a test which trains a model is marked ``slow``.

Tests import paths, recipes and builders from ``tests/factories.py`` (``tests/`` is on the import
path, see ``pythonpath`` in pyproject.toml).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import pytest
from factories import MINI, REPO, make_cfg
from omegaconf import DictConfig


@pytest.fixture(autouse=True)
def _training_is_marked_slow(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch):
    """Outside tests marked ``slow``, fitting a Lightning model or the HGB baseline fails the
    test, so ``pytest -m "not slow"`` never trains. (Training in a subprocess, or in a fixture
    shared by a module, is not seen here: those tests carry the mark by hand.)"""
    if request.node.get_closest_marker("slow") is not None:
        return
    import lightning
    from sklearn.ensemble import HistGradientBoostingClassifier

    def refuse(*args: object, **kwargs: object) -> None:
        pytest.fail(f"{request.node.nodeid} trains a model: mark it @pytest.mark.slow")

    monkeypatch.setattr(lightning.Trainer, "fit", refuse)
    monkeypatch.setattr(HistGradientBoostingClassifier, "fit", refuse)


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
