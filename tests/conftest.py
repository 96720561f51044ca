"""Shared pytest fixtures: the mini JIGSAWS fixture and the location of the real data."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
FIXTURES = Path(__file__).resolve().parent / "fixtures"


@pytest.fixture
def jigsaws_mini() -> Path:
    """Root of the mini fixture (contains ``JIGSAWS/`` and ``COMPASS/``)."""
    return FIXTURES / "jigsaws_mini"


@pytest.fixture
def shared_data() -> Path:
    """The real data (``$SURGACT_SHARED_DATA`` or ``<repo>/../shared/data``); skips if absent."""
    path = Path(os.environ.get("SURGACT_SHARED_DATA", REPO.parent / "shared" / "data"))
    if not (path / "JIGSAWS").is_dir():
        pytest.skip(f"real data not found at {path} (set SURGACT_SHARED_DATA to its location)")
    return path
