"""``surgact check-data``: per-trial summary, every problem collected, exit status 0 / 1 / 2."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from surgact.commands import cli
from surgact.commands.check_data import main

TASK = Path("JIGSAWS/Suturing")
KIN = TASK / "kinematics/AllGestures"
TRS = TASK / "transcriptions"
CTX = Path("COMPASS/Datasets/dV/Suturing/transcriptions")


def args(root: Path, *more: str) -> list[str]:
    return ["--root", str(root / "JIGSAWS"), "--compass-root", str(root / "COMPASS"), *more]


@pytest.fixture
def mini_copy(jigsaws_mini: Path, tmp_path: Path) -> Path:
    root = tmp_path / "data"
    shutil.copytree(jigsaws_mini, root)
    return root


def test_clean_fixture(jigsaws_mini: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(args(jigsaws_mini)) == 0
    out = capsys.readouterr().out
    assert "4 transcripts, 4 usable trials, 4 clean, 0 problem(s)" in out
    header, b001 = out.splitlines()[0].split(), out.splitlines()[1].split()
    assert header[:4] == ["trial", "user", "skill", "frames"]
    assert b001[:3] == ["B001", "B", "N"] and b001[-1] == "ok"
    assert "vres: not configured" in out and "vseg: not configured" in out


def test_every_problem_is_collected(mini_copy: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Three broken trials, one user left without a usable trial: all reported, exit 1."""
    kin = mini_copy / KIN / "Suturing_E003.txt"
    lines = kin.read_bytes().splitlines(keepends=True)
    lines[10] = b"nan".rjust(15) + lines[10][15:]
    kin.write_bytes(b"".join(lines))
    tr = mini_copy / TRS / "Suturing_B002.txt"
    tr.write_bytes(tr.read_bytes().replace(b"79 200 G5", b"70 200 G5"))
    ctx = mini_copy / CTX / "Suturing_S02_T01.txt"
    ctx_lines = ctx.read_bytes().splitlines(keepends=True)
    ctx_lines[2] = ctx_lines[2][:-3] + b"7\r\n"
    ctx.write_bytes(b"".join(ctx_lines))
    (mini_copy / KIN / "Suturing_C005.txt").unlink()

    assert main(args(mini_copy)) == 1
    out = capsys.readouterr().out
    assert f"Suturing_E003: {kin}: line 11: non-finite" in out
    assert f"Suturing_B002: {tr}: line 2: overlapping segments" in out
    assert f"Suturing_B001: {ctx}: line 3: needle_state = 7" in out
    assert "user C: no usable trial" in out and "user E: no usable trial" in out
    assert "Suturing_C005: transcript but no kinematics" in out
    rows = {line.split()[0]: line for line in out.splitlines()[1:5]}
    assert rows["C005"].rstrip().endswith("skipped (no kinematics)")
    assert "1 problem(s)" in rows["E003"] and "1 problem(s)" in rows["B001"]


def test_short_trial_and_orphan_kinematics(
    mini_copy: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (mini_copy / TRS / "Suturing_B002.txt").write_bytes(b"5 20 G1 \r\n")
    shutil.copy(mini_copy / KIN / "Suturing_B001.txt", mini_copy / KIN / "Suturing_H002.txt")
    assert main(args(mini_copy)) == 1
    out = capsys.readouterr().out
    assert "16 labeled frames, fewer than one window (30)" in out
    assert "Suturing_H002: kinematics but no transcript (ignored, not an official trial)" in out


def test_video_modalities(
    mini_copy: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    vres = tmp_path / "vres"
    vres.mkdir()
    np.save(vres / "Suturing_B001_Left.npy", np.zeros((200, 2048), np.float32))
    np.save(vres / "Suturing_B002_Right.npy", np.zeros((150, 2048), np.float32))  # too short
    assert main(args(mini_copy, "--vres", str(vres))) == 1
    out = capsys.readouterr().out
    rows = {line.split()[0]: line.split() for line in out.splitlines()[1:5]}
    header = out.splitlines()[0].split()
    col = header.index("vres") - 2  # "gestures (G)" and "ctx rows/frames" are two words each
    assert rows["B001"][col] == "yes" and rows["C005"][col] == "-"
    assert "differ by more than data.video_tolerance=5" in out
    assert f"Suturing_C005: no vres feature file under {vres}" in out
    assert "vres: feature files missing for 2 trial(s)" in out
    assert "vspatial: not configured" in out


def test_vseg_fold_roots_and_missing_video_root(
    mini_copy: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Per-fold V_Seg projections: every fold folder is checked; a missing root is a problem."""
    vseg = tmp_path / "vseg"
    names = ["Suturing_B001", "Suturing_B002", "Suturing_C005", "Suturing_E003"]
    for fold in "BCE":
        (vseg / f"fold_{fold}").mkdir(parents=True)
        for name in names[: 3 if fold == "E" else 4]:
            rows = "\n".join(",".join(["0.5"] * 128) for _ in range(67))
            (vseg / f"fold_{fold}" / f"{name}.csv").write_text(rows + "\n")
    assert main(args(mini_copy, "--vseg", str(vseg), "--vspatial", str(tmp_path / "no"))) == 1
    out = capsys.readouterr().out
    assert f"Suturing_E003: no vseg feature file under {vseg} (fold_E)" in out
    assert f"{tmp_path / 'no'}: vspatial feature root does not exist" in out
    assert sum("no vseg feature file" in line for line in out.splitlines()) == 1


def test_usage_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main([]) == 2
    assert "--root" in capsys.readouterr().err
    assert main(["--root", str(tmp_path / "nope")]) == 2
    err = capsys.readouterr().err
    assert err.strip() == f"error: {tmp_path / 'nope'}: JIGSAWS data root not found"
    assert main(["--root", str(tmp_path)]) == 1  # exists but holds no task folder
    assert "task folder 'Suturing' not found" in capsys.readouterr().out


def test_registered_in_cli(jigsaws_mini: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert "check-data" in cli.COMMANDS
    assert cli.main(["check-data", *args(jigsaws_mini)]) == 0
    assert "4 clean" in capsys.readouterr().out


@pytest.mark.slow
@pytest.mark.realdata
def test_real_data_all_38_clean(shared_data: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(args(shared_data)) == 0
    out = capsys.readouterr().out
    assert "39 transcripts, 38 usable trials, 38 clean, 0 problem(s)" in out
    assert "Suturing_G001: transcript but no kinematics" in out
    assert "Suturing_H002: kinematics but no transcript (ignored, not an official trial)" in out
    for modality in ("vres", "vspatial", "vseg"):
        assert f"{modality}: not configured" in out
    assert sum(1 for line in out.splitlines() if line.rstrip().endswith(" ok")) == 38


def test_vspatial_split_copies(
    mini_copy: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Differing V_Spatial copies across split folders are a problem until each fold's split is
    given; then every split folder is checked."""
    savemat = pytest.importorskip("scipy.io").savemat
    vspatial = tmp_path / "vspatial"
    names = ["Suturing_B001", "Suturing_B002", "Suturing_C005", "Suturing_E003"]
    for k, split in enumerate(("Split_1", "Split_2", "Split_3")):
        (vspatial / split).mkdir(parents=True)
        for name in names:
            values = np.full((67, 128), float(k))
            savemat(str(vspatial / split / f"{name}_capture1.mat"), {"A": values})
    assert main(args(mini_copy, "--vspatial", str(vspatial))) == 1
    assert "differing copies" in capsys.readouterr().out
    splits = "B=Split_1,C=Split_2,E=Split_3"
    assert main(args(mini_copy, "--vspatial", str(vspatial), "--vspatial-splits", splits)) == 0
    assert main(args(mini_copy, "--vspatial", str(vspatial), "--vspatial-splits", "B")) == 2
