"""Executional-error labels: the released layouts read, bad lines refused, check-data's report,
and the synthetic dataset's erroneous gestures (the data without errors unchanged)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from surgact.commands.check_data import main as check_data
from surgact.data.error_labels import attach_error_labels, read_error_labels, write_error_labels
from surgact.data.jigsaws import JigsawsSource
from surgact.data.synthetic import SyntheticSource
from surgact.errors import ConfigError, DataError

CLIP = "/home/annotator/Gesture_Clips/Suturing/G{g}/{name}.avi"


def write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def mini_labels(root: Path) -> Path:
    """Labels of the mini fixture's segments in the Suturing layout (index column, clip paths,
    a mode file with empty trailing columns and one unrated row)."""
    labels = root / "ERRORS"
    g1 = [("Suturing_B001_80_200", 1), ("Suturing_B002_5_78", 0), ("Suturing_C005_24_56", 0)]
    rows = "".join(f"{i},{CLIP.format(g=1, name=n)},{v}\n" for i, (n, v) in enumerate(g1))
    write(labels / "Suturing/error_S_G1.csv", ",files,label_err1_nor0\n" + rows)
    write(
        labels / "Suturing/error_S_G5.csv",
        f",files,label_err1_nor0\n3,{CLIP.format(g=5, name='Suturing_B002_79_200')},1\n",
    )
    write(
        labels / "Suturing/Error_specific/error_S_G1_curve_DRAFT.csv",
        ",files,label_err1_nor0,,\n"
        f"0,{CLIP.format(g=1, name='Suturing_B001_80_200')},1,,\n"
        f"1,{CLIP.format(g=1, name='Suturing_B002_5_78')},,,\n",
    )
    return labels


@pytest.fixture
def mini_copy(jigsaws_mini: Path, tmp_path: Path) -> Path:
    root = tmp_path / "data"
    shutil.copytree(jigsaws_mini, root)
    mini_labels(root)
    return root


def test_suturing_layout_with_index_and_trailing_columns(mini_copy: Path) -> None:
    labels, problems = read_error_labels(mini_copy / "ERRORS", "Suturing")
    assert problems == []
    assert [(s.trial, s.gesture, s.start, s.end, s.erroneous) for s in labels] == [
        ("Suturing_B001", 1, 80, 200, 1),
        ("Suturing_B002", 1, 5, 78, 0),
        ("Suturing_B002", 5, 79, 200, 1),
        ("Suturing_C005", 1, 24, 56, 0),
    ]
    # the mode file's name loses _DRAFT; an empty label is "not rated", not normal
    assert labels[0].modes == {"curve": 1} and labels[1].modes == {}
    assert labels[0].where.endswith("error_S_G1.csv:2")


def test_name_layout(tmp_path: Path) -> None:
    write(
        tmp_path / "Needle_Passing/error_N_G3.csv",
        "name,label_err1_nor0\nNeedle_Passing_B001_10_40,1\nNeedle_Passing_B001_41_90.avi,0\n",
    )
    labels, _ = read_error_labels(tmp_path, "Needle_Passing")
    assert [(s.trial, s.gesture, s.start, s.end, s.erroneous) for s in labels] == [
        ("Needle_Passing_B001", 3, 10, 40, 1),
        ("Needle_Passing_B001", 3, 41, 90, 0),
    ]


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        (",files,label_err1_nor0\n0,a/Suturing_B001_80_200.avi,2\n", "line 2: label '2'"),
        (",files,label_err1_nor0\n0,a/Suturing_B001.avi,1\n", "line 2: clip name"),
        (",files,label_err1_nor0\n0,a/Suturing_B001_90_80.avi,1\n", "line 2: frames 90-80"),
        (",files,label_err1_nor0\n0,a/Suturing_B001_80_200.avi,1,x\n", "line 2: expected 3"),
        ("clip,label\n0,1\n", "line 1: header"),
        (
            ",files,label_err1_nor0\n0,a/Suturing_B001_80_200.avi,1\n1,b/Suturing_B001_80_200.avi,0\n",
            "line 3: segment Suturing_B001 80-200 labelled twice",
        ),
    ],
)
def test_malformed_line_is_one_line_naming_file_and_line(
    tmp_path: Path, text: str, problem: str
) -> None:
    path = write(tmp_path / "Suturing/error_S_G1.csv", text)
    with pytest.raises(DataError) as caught:
        read_error_labels(tmp_path, "Suturing")
    message = str(caught.value)
    assert message.startswith(f"{path}: {problem}") and "\n" not in message
    _, found = read_error_labels(tmp_path, "Suturing", collect=True)
    assert len(found) == 1 and found[0].startswith(f"{path}: {problem}")


def test_mode_row_of_no_segment_is_refused(mini_copy: Path) -> None:
    mode = mini_copy / "ERRORS/Suturing/Error_specific/error_S_G1_attempts.csv"
    write(mode, f",files,label_err1_nor0\n0,{CLIP.format(g=1, name='Suturing_B001_81_200')},1\n")
    with pytest.raises(DataError, match=r"error_S_G1_attempts.csv: line 2: mode label of"):
        read_error_labels(mini_copy / "ERRORS", "Suturing")


def test_source_attaches_labels_and_hashes_them(mini_copy: Path) -> None:
    root, errors = mini_copy / "JIGSAWS", mini_copy / "ERRORS"
    source = JigsawsSource(str(root), errors_root=str(errors))
    with pytest.warns(UserWarning, match=r"1 trial\(s\) without error labels.*Suturing_E003"):
        trials = {t.name: t for t in source.load(["kinematics", "errors"])}
    assert [s.gesture for s in trials["Suturing_B002"].error_labels] == [1, 5]
    assert trials["Suturing_E003"].error_labels is None
    plain = JigsawsSource(str(root)).fingerprint(["kinematics"])
    assert source.fingerprint(["kinematics"]) == plain  # labels not asked for: the same hash
    labelled = source.fingerprint(["kinematics", "errors"])
    path = errors / "Suturing/error_S_G5.csv"
    path.write_text(path.read_text().replace(",1\n", ",0\n"))
    assert source.fingerprint(["kinematics", "errors"]) != labelled
    with pytest.raises(ConfigError, match="needs data.errors_root"):
        JigsawsSource(str(root)).load(["kinematics", "errors"])


def test_label_of_other_gesture_is_refused_by_the_loader(mini_copy: Path) -> None:
    write(
        mini_copy / "ERRORS/Suturing/error_S_G8.csv",
        f",files,label_err1_nor0\n0,{CLIP.format(g=8, name='Suturing_C005_57_139')},1\n",
    )
    source = JigsawsSource(str(mini_copy / "JIGSAWS"), errors_root=str(mini_copy / "ERRORS"))
    with pytest.raises(
        DataError, match=r"error_S_G8.csv:2: Suturing_C005 57-139 \(G8\) matches no"
    ):
        source.load(["kinematics", "errors"])


def test_check_data_reports_unmatched_labels_and_unlabelled_trials(
    mini_copy: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    base = ["--root", str(mini_copy / "JIGSAWS"), "--errors-root", str(mini_copy / "ERRORS")]
    assert check_data(base) == 0
    out = capsys.readouterr().out
    assert "Suturing_E003: no error label (left out of task=errors)" in out
    assert "error labels: 4 segments of 3 trials, 2 erroneous; modes: curve" in out
    write(
        mini_copy / "ERRORS/Suturing/error_S_G8.csv",
        ",files,label_err1_nor0\n"
        f"0,{CLIP.format(g=8, name='Suturing_C005_140_199')},1\n"
        f"1,{CLIP.format(g=8, name='Suturing_C005_57_139')},1\n"
        f"2,{CLIP.format(g=8, name='Suturing_F001_1_20')},0\n",
    )
    assert check_data(base) == 1
    out = capsys.readouterr().out
    assert "error_S_G8.csv:2: Suturing_C005 140-199 G8 matches no transcript line" in out
    assert (
        "error_S_G8.csv:3: Suturing_C005 57-139 G8 matches no transcript line "
        "(the transcript has G5 there)" in out
    )
    assert "error_S_G8.csv:4: trial Suturing_F001 has no transcript" in out


def test_synthetic_without_errors_is_unchanged() -> None:
    """The data every other test and run uses: the hash recorded before errors existed."""
    source = SyntheticSource()
    assert source.fingerprint(["kinematics"]) == (
        "fe204a41818e79155ba31585591555a3258b62d281ef61bac1712cf5a9a12767"
    )
    assert source.fingerprint(["kinematics", "context"]) == (
        "edd931a6a4dd197954427e8268fce035864365d5d9bb84b86411267ef894cd02"
    )
    assert all(t.error_labels is None for t in source.load(["kinematics"]))


def test_synthetic_errors_change_only_their_segments() -> None:
    source = SyntheticSource(users="BC", trials_per_user=(2, 2))
    plain = source.load(["kinematics", "context"])
    with_errors = source.load(["kinematics", "context", "errors"])
    assert source.fingerprint(["kinematics", "errors"]) == source.fingerprint(
        ["kinematics", "errors"]
    )
    n_err = 0
    for a, b in zip(plain, with_errors, strict=True):
        assert np.array_equal(a.gestures, b.gestures) and np.array_equal(a.context, b.context)
        assert b.error_labels, "every synthetic trial is labelled"
        changed = np.any(a.kinematics != b.kinematics, axis=1)
        for s in b.error_labels:
            inside = changed[s.start - 1 : s.end]
            assert np.array_equal(a.gestures[s.start - 1 : s.end], np.full(s.n_frames, s.gesture))
            if s.erroneous:
                n_err += 1
                assert inside.mean() > 0.2, (s, inside.mean())
                assert sum(s.modes.values()) == 1  # one mode, rated 1
            else:
                # a normal segment keeps its motion, but for the velocity at its first frame
                assert not inside[1:-1].any(), s
                assert not any(s.modes.values())
        # G10 and G11 are not labelled, as in the release
        assert {s.gesture for s in b.error_labels}.isdisjoint({10, 11})
    assert n_err >= 4


@pytest.mark.parametrize("layout", ["files", "name"])
def test_synthetic_labels_round_trip_through_the_released_layout(
    tmp_path: Path, layout: str
) -> None:
    trials = SyntheticSource(users="BC", trials_per_user=(2, 2)).load(["kinematics", "errors"])
    labels = [s for t in trials for s in t.error_labels]
    written = write_error_labels(labels, tmp_path, "Suturing", layout=layout)
    assert any("Error_specific" in str(p) for p in written)
    read, problems = read_error_labels(tmp_path, "Suturing")
    assert problems == []
    key = lambda s: (s.trial, s.start)  # noqa: E731
    assert [(s, s.modes) for s in sorted(labels, key=key)] == [(s, s.modes) for s in read]
    for t in trials:
        t.error_labels = None
    attach_error_labels(trials, read)
    assert sum(len(t.error_labels) for t in trials) == len(labels)
    with pytest.raises(DataError, match="never overwritten"):
        write_error_labels(labels, tmp_path, "Suturing", layout=layout)


@pytest.mark.slow
def test_real_labels_match_the_transcripts(shared_data: Path) -> None:
    if not (shared_data / "ERRORS/Suturing").is_dir():
        pytest.skip("real error labels not found")
    labels, problems = read_error_labels(shared_data / "ERRORS", "Suturing")
    assert problems == [] and len(labels) == 750 and sum(s.erroneous for s in labels) == 345
    source = JigsawsSource(str(shared_data / "JIGSAWS"), errors_root=str(shared_data / "ERRORS"))
    with pytest.warns(UserWarning):  # Suturing_G001 has no kinematics
        trials = source.load(["kinematics", "errors"])
    assert all(t.error_labels for t in trials)
