"""`surgact export --help` and `surgact bench --help` load no torch (checked in the process's
``sys.modules``, not by timing); a failed export leaves no file that would block its rerun."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from factories import REPO

from surgact.commands.export import _no_leftovers

PROBE = """
import sys
from surgact.commands.cli import main
try:
    main({argv!r})
except SystemExit:
    pass
print("loaded:", sorted(m for m in ("torch", "lightning", "onnx") if m in sys.modules))
"""


@pytest.mark.parametrize(
    "argv", [["export", "--help"], ["bench", "--help"], ["bench", "latency", "--help"]]
)
def test_help_loads_no_torch(argv: list[str]) -> None:
    proc = subprocess.run(
        [sys.executable, "-c", PROBE.format(argv=argv)],
        capture_output=True,
        text=True,
        env={"PYTHONPATH": str(REPO / "src"), "PATH": "/usr/bin:/bin"},
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert "usage: surgact" in proc.stdout
    assert proc.stdout.strip().endswith("loaded: []"), proc.stdout[-300:]


def test_a_failed_export_leaves_no_file(tmp_path: Path) -> None:
    out = tmp_path / "export"
    names = ["recognition.pt2", "recognition.b1.onnx", "meta.json"]
    with pytest.raises(RuntimeError), _no_leftovers(out, names):
        (out / "recognition.pt2").write_bytes(b"half a program")
        raise RuntimeError("the ONNX exporter failed")
    assert not out.exists()  # the folder it made is gone with its files

    out.mkdir()
    (out / "meta.json").write_text("{}")  # an earlier export's file (given --overwrite)
    (out / "notes.txt").write_text("mine")
    with pytest.raises(KeyboardInterrupt), _no_leftovers(out, names):
        (out / "recognition.b1.onnx").write_bytes(b"x")
        raise KeyboardInterrupt
    assert sorted(p.name for p in out.iterdir()) == ["meta.json", "notes.txt"]
