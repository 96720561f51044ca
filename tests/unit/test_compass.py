"""COMPASS trial-name mapping and context parser: the real-data fixture and broken copies."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from surgact.data import compass
from surgact.errors import DataError

CTX = Path("COMPASS/Datasets/dV/Suturing/transcriptions")


@pytest.mark.parametrize(
    ("jigsaws", "compass_name"),
    [
        ("Suturing_B001", "Suturing_S02_T01"),
        ("Suturing_H004", "Suturing_S08_T04"),
        ("Suturing_I005", "Suturing_S09_T05"),
        ("Knot_Tying_C002", "Knot_Tying_S03_T02"),
    ],
)
def test_name_mapping(jigsaws: str, compass_name: str) -> None:
    assert compass.jigsaws_to_compass(jigsaws) == compass_name
    assert compass.compass_to_jigsaws(compass_name) == jigsaws


def test_name_mapping_round_trip() -> None:
    for user in "BCDEFGHI":
        for k in range(1, 6):
            name = f"Suturing_{user}{k:03d}"
            assert compass.compass_to_jigsaws(compass.jigsaws_to_compass(name)) == name


@pytest.mark.parametrize("name", ["Suturing_A001", "Suturing_J001", "Suturing_B1", "B001"])
def test_bad_jigsaws_name(name: str) -> None:
    with pytest.raises(DataError, match="not a JIGSAWS trial name"):
        compass.jigsaws_to_compass(name)


@pytest.mark.parametrize("name", ["Suturing_S01_T01", "Suturing_S10_T01", "Suturing_S02"])
def test_bad_compass_name(name: str) -> None:
    with pytest.raises(DataError, match="not a COMPASS trial name"):
        compass.compass_to_jigsaws(name)


def test_context_path(tmp_path: Path) -> None:
    path = compass.context_path(tmp_path, "Suturing", "Suturing_C005")
    assert path == tmp_path / "Datasets/dV/Suturing/transcriptions/Suturing_S03_T05.txt"


def test_read_context_forward_fill(jigsaws_mini: Path) -> None:
    # Suturing_S03_T05 (= C005) rows: 60 -> 0 0 2 0 2, 70 -> 0 0 2 0 0, 140 -> 2 0 2 0 0,
    # 150..200 -> 2 0 0 0 0.
    ctx = compass.read_context(jigsaws_mini / CTX / "Suturing_S03_T05.txt", 200)
    assert ctx.shape == (200, 5) and ctx.dtype == np.int64
    assert (ctx[0] == [0, 0, 0, 0, 2]).all()
    assert (ctx[60:70] == [0, 0, 2, 0, 2]).all()
    assert (ctx[70] == [0, 0, 2, 0, 0]).all()
    assert (ctx[59] == [0, 0, 0, 2, 2]).all()
    assert (ctx[140:150] == [2, 0, 2, 0, 0]).all()
    assert (ctx[150:200] == [2, 0, 0, 0, 0]).all()


def test_read_context_ignores_rows_past_the_end(jigsaws_mini: Path) -> None:
    # The fixture file has a row at frame 200; with 195 frames the last used row is 190.
    ctx = compass.read_context(jigsaws_mini / CTX / "Suturing_S02_T01.txt", 195)
    assert ctx.shape == (195, 5)
    assert (ctx[190:] == [0, 0, 0, 0, 2]).all()
    assert (ctx[180:190] == [0, 0, 0, 2, 2]).all()


def test_read_context_short_kinematics_within_tolerance(jigsaws_mini: Path) -> None:
    # Last row at frame 200 covers up to 210 kinematic frames.
    assert compass.read_context(jigsaws_mini / CTX / "Suturing_S02_T01.txt", 210).shape == (210, 5)


ROWS = "0 0 0 0 2 2\r\n10 0 0 0 2 2\r\n20 2 0 0 2 1\r\n30 2 4 0 2 1\r\n"


@pytest.mark.parametrize(
    ("text", "n_frames", "problem"),
    [
        ("0 0 0 0 2\r\n", 5, "line 1: expected 6 columns"),
        ("0 0 0 0 2 2\r\n10 0 0 0 2 2 7\r\n", 15, "line 2: expected 6 columns"),
        ("0 0 0 0 2 2\r\n10 0 x 0 2 2\r\n", 15, "line 2: non-integer value"),
        ("0 0 0 0 2 2\r\n10 0 0.5 0 2 2\r\n", 15, "line 2: non-integer value"),
        (ROWS + "20 0 0 0 2 2\r\n", 35, "line 5: unsorted frame 20"),
        ("0 0 0 0 2 2\r\n10 0 0 0 2 2\r\n10 0 0 0 2 2\r\n", 15, "line 3: duplicate frame 10"),
        ("0 0 0 0 2 2\r\n20 0 0 0 2 2\r\n", 25, "line 2: frame 20 leaves a gap"),
        ("0 0 0 0 2 2\r\n10 5 0 0 2 2\r\n", 15, "line 2: left_holding = 5 is not a known state"),
        ("0 0 0 0 2 2\r\n10 0 1 0 2 2\r\n", 15, "line 2: left_contact = 1 is not a known state"),
        ("0 0 0 0 2 3\r\n", 5, "line 1: needle_state = 3 is not a known state"),
        ("0 0 0 0 2 -1\r\n", 5, "line 1: needle_state = -1 is not a known state"),
        ("10 0 0 0 2 2\r\n20 0 0 0 2 2\r\n", 25, "line 1: first row is frame 10, expected 0"),
        (ROWS, 45, "context rows end at frame 30 but the kinematics have 45 frames"),
        ("", 5, "context file has no rows"),
        ("\r\n\r\n", 5, "context file has no rows"),
    ],
)
def test_read_context_errors(tmp_path: Path, text: str, n_frames: int, problem: str) -> None:
    path = tmp_path / "Suturing_S02_T01.txt"
    path.write_bytes(text.encode())
    with pytest.raises(DataError) as err:
        compass.read_context(path, n_frames)
    assert str(path) in str(err.value)
    assert problem in str(err.value)


def test_read_context_valid_small(tmp_path: Path) -> None:
    path = tmp_path / "c.txt"
    path.write_bytes(ROWS.encode())
    ctx = compass.read_context(path, 40)
    assert (ctx[25] == [2, 0, 0, 2, 1]).all() and (ctx[39] == [2, 4, 0, 2, 1]).all()


def test_read_context_missing_file(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="context file not found") as err:
        compass.read_context(tmp_path / "Suturing_S02_T01.txt", 10)
    assert "Suturing_S02_T01.txt" in str(err.value)


@pytest.mark.realdata
def test_all_real_context_files(shared_data: Path) -> None:
    files = sorted((shared_data / CTX).glob("*.txt"))
    assert len(files) == 39
    seen: list[set[int]] = [set() for _ in range(5)]
    for path in files:
        last = int(path.read_text().split()[-6])
        ctx = compass.read_context(path, last + 1)
        for j in range(5):
            seen[j] |= set(np.unique(ctx[:, j]).tolist())
        assert compass.compass_to_jigsaws(path.stem).startswith("Suturing_")
    assert all(s <= {0, 2, 3, 4} for s in seen[:4])
    assert seen[4] == {0, 1, 2}
    print("context value sets:", [sorted(s) for s in seen])
