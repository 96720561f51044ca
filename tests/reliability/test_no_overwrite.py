"""``surgact stream --out`` and ``bench --out`` never replace a file silently (issue 15); the
report's counterpart is in test_report.py, export's in test_export.py."""

from __future__ import annotations

from pathlib import Path

import pytest

from surgact.commands.cli import main as cli


@pytest.mark.parametrize(
    "argv",
    [
        pytest.param(
            ["stream", "--run", "{tmp}/no_run", "--fold", "B", "--trial", "Suturing_B001"],
            id="stream",
        ),
        pytest.param(["bench", "data", "--root", "{mini}/JIGSAWS", "--repeats", "1"], id="bench"),
    ],
)
def test_existing_out_is_refused_before_anything_runs(
    tmp_path: Path, jigsaws_mini: Path, capsys, argv: list[str]
) -> None:
    out = tmp_path / "report.json"
    out.write_text('{"mine": true}')
    args = [a.replace("{tmp}", str(tmp_path)).replace("{mini}", str(jigsaws_mini)) for a in argv]
    assert cli([*args, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(out) in err[0] and "--overwrite" in err[0], err
    assert out.read_text() == '{"mine": true}'


def test_bench_overwrites_when_asked(tmp_path: Path, jigsaws_mini: Path) -> None:
    out = tmp_path / "d.json"
    out.write_text("old")
    argv = ["bench", "data", "--root", str(jigsaws_mini / "JIGSAWS"), "--repeats", "1"]
    assert cli([*argv, "--out", str(out), "--overwrite"]) == 0
    assert out.read_text() != "old"
