"""The console of ``python train.py``: every line once, no Lightning advertisement, no
library-internal deprecation, the data warning for a trial without kinematics once."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest
from factories import REPO

TINY = [
    "data=jigsaws",
    "features=k14",
    "trainer.max_epochs=1",
    "trainer.enable_progress_bar=false",
    "latency_windows=2",
    "figures=false",
    "model.net.d_model=16",
    "model.net.n_layers=1",
    "model.net.ff_dim=32",
    "model.net.tcn_channels=[16]",
]
# Hydra's "[time][logger][LEVEL] - " and Lightning's own "INFO: " prefixes
PREFIX = re.compile(r"^(\[[^\]]*\]\[[^\]]*\]\[[A-Z]+\] - |[A-Z]+: )")


def messages(text: str) -> list[str]:
    return [PREFIX.sub("", line).strip() for line in text.splitlines() if line.strip()]


def train(tmp_path: Path, jigsaws_mini: Path, *overrides: str) -> list[str]:
    """Run train.py on a copy of the mini fixture whose D001 has a transcript, no kinematics."""
    root = tmp_path / "JIGSAWS"
    shutil.copytree(jigsaws_mini / "JIGSAWS", root)
    tdir = root / "Suturing" / "transcriptions"
    shutil.copy(tdir / "Suturing_B001.txt", tdir / "Suturing_D001.txt")
    out = subprocess.run(
        [
            sys.executable,
            "train.py",
            *TINY,
            f"data.root={root}",
            *overrides,
            f"hydra.run.dir={tmp_path / 'run'}",
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    return messages(out.stdout + "\n" + out.stderr)


def assert_quiet(lines: list[str], folds: int) -> None:
    text = "\n".join(lines)
    assert "Tip:" not in text and "litlogger" not in text  # the advertisement
    assert "LeafSpec" not in text and "DeprecationWarning" not in text
    missing = [m for m in lines if "Suturing_D001: transcript present but kinematics" in m]
    assert len(missing) == 1, missing  # one line, printed once
    counts = Counter(lines)
    assert counts["GPU available: False, used: False"] == folds  # one per fold's Trainer
    assert max(counts.values()) <= folds, [m for m, c in counts.items() if c > folds]


def test_one_fold_prints_every_line_once(tmp_path: Path, jigsaws_mini: Path) -> None:
    lines = train(tmp_path, jigsaws_mini, "fold=E")
    assert_quiet(lines, folds=1)
    assert any("fold E: done (1 of 1)" in m for m in lines)


@pytest.mark.slow
def test_fold_workers_print_every_line_once_per_fold(tmp_path: Path, jigsaws_mini: Path) -> None:
    lines = train(tmp_path, jigsaws_mini, "fold=[E,C]", "fold_workers=2")
    assert_quiet(lines, folds=2)


def test_progress_table_exclusions_and_file_modes(tmp_path: Path, jigsaws_mini: Path) -> None:
    """The progress bar has no ``v_num=ld_<U>``; the results table shows every metric (wrapped
    to the terminal, not cut); an excluded trial is left out and recorded with its reason; the
    result files get the umask's mode (0644), not a temporary file's 0600."""
    import json
    import os
    import stat

    os.umask(0o022)
    lines = train(
        tmp_path,
        jigsaws_mini,
        "fold=E",
        "trainer.enable_progress_bar=true",
        "data.exclude={Suturing_C005: 'video cut short'}",
    )
    text = "\n".join(lines)
    assert "Epoch 0" in text and "v_num" not in text
    results = json.loads((tmp_path / "run" / "results.json").read_text())
    assert results["excluded"] == {"Suturing_C005": "video cut short"}
    split = json.loads((tmp_path / "run" / "folds" / "fold_E.json").read_text())["fold"]
    used = [name for names in split.values() for name in names]
    assert "Suturing_B001" in used and "Suturing_C005" not in used
    assert len(results["summary"]) > 12
    header = [m for m in lines if m.split()[:1] == ["fold"] and not m.split()[1].endswith(":")]
    shown = {c for line in header for c in line.split()[1:]}
    assert shown == set(results["summary"]), set(results["summary"]) - shown
    for path in (tmp_path / "run" / "results.json", tmp_path / "run" / "folds" / "fold_E.json"):
        assert stat.S_IMODE(path.stat().st_mode) == 0o644, path
