"""The package layout as a contract: imports point down the layers, no circles (pyproject)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from factories import REPO


def test_import_contracts_hold() -> None:
    # In a process of its own: lint-imports configures the logging module globally.
    script = Path(sys.executable).with_name("lint-imports")
    if not script.exists():
        pytest.skip("lint-imports is not installed (the dev extra has it)")
    done = subprocess.run(
        [str(script), "--no-cache"], cwd=REPO, capture_output=True, text=True, check=False
    )
    assert done.returncode == 0, done.stdout[-2000:]
