"""check-data and the loader on every surgical task: the Needle_Passing / Knot_Tying fixtures
(synthetic values in the release layout, tests/fixtures/jigsaws_tasks)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from factories import FIXTURES

from surgact.commands.check_data import check_root, main
from surgact.data.jigsaws import JigsawsSource

FIXTURE = FIXTURES / "jigsaws_tasks"
ROOT, COMPASS = FIXTURE / "JIGSAWS", FIXTURE / "COMPASS"


def _args(task: str, root: Path = ROOT, compass: Path = COMPASS) -> list[str]:
    return ["--root", str(root), "--compass-root", str(compass), "--surgical-task", task]


def test_loader_reads_every_task_with_its_context_states() -> None:
    needle = JigsawsSource(str(ROOT), "Needle_Passing", str(COMPASS)).load({"context"})
    assert [t.user for t in needle] == ["B", "C", "E"]
    assert 5 in np.concatenate([t.context[:, 1] for t in needle])  # the ring
    knots = JigsawsSource(str(ROOT), "Knot_Tying", str(COMPASS))
    names = knots.trial_names()
    assert names == ["Knot_Tying_B001", "Knot_Tying_C002", "Knot_Tying_H003"]
    # C002 as in the real release: its context rows end at frame 40, after the transcript's last
    # labelled frame (49) but 50 frames before the kinematics end: every used frame has context
    short = {t.name: t for t in knots.load({"context"})}["Knot_Tying_C002"]
    assert short.used_frames == 50 and short.n_frames == 90
    assert (short.context[40:] == [3, 0, 3, 0, 0]).all()  # the last row, held to the end


def _cut_context(root: Path, trial: str, last_frame: int) -> None:
    """Keep the context rows of ``trial`` (COMPASS name) up to ``last_frame``."""
    ctx = root / "COMPASS" / "Datasets" / "dV" / "Knot_Tying" / "transcriptions" / f"{trial}.txt"
    rows = [r for r in ctx.read_text().splitlines() if int(r.split()[0]) <= last_frame]
    ctx.write_text("\n".join(rows) + "\n")


def test_context_must_cover_the_labelled_frames_or_the_trial_is_excluded(tmp_path: Path) -> None:
    shutil.copytree(FIXTURE, tmp_path / "f")
    _cut_context(tmp_path / "f", "Knot_Tying_S03_T02", 30)  # frames 40-49 labelled, no context
    root, compass = str(tmp_path / "f" / "JIGSAWS"), str(tmp_path / "f" / "COMPASS")
    with pytest.raises(
        Exception, match="context rows end at frame 30 but the transcript labels frames up to 50"
    ):
        JigsawsSource(root, "Knot_Tying", compass).load({"context"})
    source = JigsawsSource(root, "Knot_Tying", compass, exclude=["Knot_Tying_C002"])
    assert [t.name for t in source.load({"context"})] == ["Knot_Tying_B001", "Knot_Tying_H003"]
    assert source.excluded == {"Knot_Tying_C002": "listed in data.exclude"}
    assert source.fingerprint({"context"}) != JigsawsSource(
        root, "Knot_Tying", compass
    ).fingerprint({"context"})
    with pytest.raises(Exception, match=r"data.exclude: \['Knot_Tying_X009'\] are not usable"):
        JigsawsSource(root, "Knot_Tying", compass, exclude=["Knot_Tying_X009"]).trial_names()


def test_check_data_needle_passing_is_clean_with_the_task_classes(capsys) -> None:
    assert main(_args("Needle_Passing")) == 0
    out = capsys.readouterr().out
    assert "3 usable trials, 3 clean, 0 problem(s)" in out


def test_check_data_names_every_file_outside_the_class_list(capsys) -> None:
    assert main([*_args("Needle_Passing"), "--classes", "1,2,3,4,5,6,8,11"]) == 1
    out = capsys.readouterr().out
    assert "Needle_Passing_B002.txt: gesture(s) ['G9'] are not classes" in out
    assert "Needle_Passing_C001.txt: gesture(s) ['G10'] are not classes" in out
    assert "4 problem(s)" in out  # and users B, C: no clean trial left


def test_check_data_knot_tying_accepts_context_ending_in_the_unlabelled_tail() -> None:
    report = check_root(JigsawsSource(str(ROOT), "Knot_Tying", str(COMPASS)))
    assert not [t.problems for t in report.trials if t.problems]
    (short,) = [t for t in report.trials if t.name == "Knot_Tying_C002"]
    assert short.used == 50 and short.frames == 90


def test_check_data_lists_every_problem_of_every_file(tmp_path: Path, capsys) -> None:
    shutil.copytree(FIXTURE, tmp_path / "f")
    root, compass = tmp_path / "f" / "JIGSAWS", tmp_path / "f" / "COMPASS"
    kin = root / "Knot_Tying" / "kinematics" / "AllGestures" / "Knot_Tying_B001.txt"
    lines = kin.read_text().splitlines(keepends=True)
    lines[2] = lines[2].replace(lines[2].split()[5], "nan", 1)
    lines[6] = " ".join(lines[6].split()[:70]) + "\n"
    kin.write_text("".join(lines))
    tr = root / "Knot_Tying" / "transcriptions" / "Knot_Tying_B001.txt"
    tr.write_bytes(b"1 40 G13 \r\n41 90 G2 \r\n")  # G2 is no Knot_Tying class
    ctx = compass / "Datasets" / "dV" / "Knot_Tying" / "transcriptions" / "Knot_Tying_S02_T01.txt"
    rows = ctx.read_text().splitlines()
    rows[1] = "10 0 5 0 0 0"  # 5 (ring) is not an object of Knot_Tying
    rows[2] = "20 0 0 0 0 4"  # knot state 4 does not exist
    ctx.write_text("\r\n".join(rows) + "\r\n")
    _cut_context(tmp_path / "f", "Knot_Tying_S03_T02", 30)
    assert main(_args("Knot_Tying", root, compass)) == 1
    out = capsys.readouterr().out
    for expected in (
        "Knot_Tying_B001.txt: line 3: non-finite value nan in column 6",
        "Knot_Tying_B001.txt: line 7: 70 columns, expected 76",
        "Knot_Tying_B001.txt: gesture(s) ['G2'] are not classes of Knot_Tying",
        "Knot_Tying_S02_T01.txt: line 2: left_contact = 5 is not a known state of Knot_Tying",
        "Knot_Tying_S02_T01.txt: line 3: knot_state = 4 is not a known state of Knot_Tying",
        "Knot_Tying_S03_T02.txt: context rows end at frame 30 but the transcript labels",
    ):
        assert expected in out, expected
    assert "8 problem(s)" in out  # and users B, C: no clean trial left


def test_check_data_unknown_task_is_a_usage_error(capsys) -> None:
    assert main(_args("Peg_Transfer")) == 2
    assert "not a JIGSAWS task" in capsys.readouterr().err


def test_check_data_notes_a_transcript_ending_long_before_the_kinematics(monkeypatch) -> None:
    import surgact.commands.check_data as check_data

    monkeypatch.setattr(check_data, "TAIL_NOTE_FRAMES", 30)  # the fixture trials are 90 frames
    report = check_root(JigsawsSource(str(ROOT), "Knot_Tying", str(COMPASS)))
    notes = [n for n in report.notes if "the transcript ends" in n]
    assert len(notes) == 1
    assert "Knot_Tying_C002.txt: the transcript ends at frame 50 of 90" in notes[0]
