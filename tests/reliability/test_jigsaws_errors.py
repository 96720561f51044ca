"""JigsawsSource on broken copies of the mini fixture: each DataError names the file and problem."""

from __future__ import annotations

import shutil
import warnings
from collections.abc import Callable
from pathlib import Path

import pytest

from surgact.data.jigsaws import JigsawsSource
from surgact.errors import DataError

TASK = Path("JIGSAWS/Suturing")
KIN = TASK / "kinematics/AllGestures"
TRS = TASK / "transcriptions"
CTX = Path("COMPASS/Datasets/dV/Suturing/transcriptions")


def source(root: Path, **kw: object) -> JigsawsSource:
    """A source over a copy laid out like the fixture (``JIGSAWS/`` + ``COMPASS/``)."""
    kw.setdefault("compass_root", str(root / "COMPASS"))
    return JigsawsSource(str(root / "JIGSAWS"), **kw)  # type: ignore[arg-type]


# -- broken inputs ------------------------------------------------------------------------------
Mutation = Callable[[Path], Path]


def _edit_line(rel: Path, line_no: int, edit: Callable[[bytes], bytes]) -> Mutation:
    def mutate(root: Path) -> Path:
        path = root / rel
        lines = path.read_bytes().splitlines(keepends=True)
        lines[line_no - 1] = edit(lines[line_no - 1])
        path.write_bytes(b"".join(lines))
        return path

    return mutate


def _replace(rel: Path, old: bytes, new: bytes) -> Mutation:
    def mutate(root: Path) -> Path:
        path = root / rel
        data = path.read_bytes()
        assert old in data
        path.write_bytes(data.replace(old, new, 1))
        return path

    return mutate


def _write(rel: Path, data: bytes) -> Mutation:
    def mutate(root: Path) -> Path:
        (root / rel).write_bytes(data)
        return root / rel

    return mutate


def _truncate_last_line(root: Path) -> Path:
    path = root / KIN / "Suturing_C005.txt"
    path.write_bytes(path.read_bytes()[:-500])
    return path


def _remove(rel: Path) -> Mutation:
    def mutate(root: Path) -> Path:
        target = root / rel
        shutil.rmtree(target) if target.is_dir() else target.unlink()
        return target

    return mutate


def _empty_task(root: Path) -> Path:
    shutil.rmtree(root / "JIGSAWS")
    (root / "JIGSAWS").mkdir()
    return root / "JIGSAWS" / "Suturing"


def _no_transcripts(root: Path) -> Path:
    for p in (root / TRS).glob("*.txt"):
        p.unlink()
    return root / TRS


def _no_kinematics(root: Path) -> Path:
    for p in (root / KIN).glob("*.txt"):
        p.unlink()
    return root / TRS


def _blank_value(line: bytes) -> bytes:
    return line[:16] + b"abc".rjust(15) + line[31:]


B002 = TRS / "Suturing_B002.txt"
C005 = TRS / "Suturing_C005.txt"
E003_KIN = KIN / "Suturing_E003.txt"
CTX_B001 = CTX / "Suturing_S02_T01.txt"
K = ["kinematics"]
KC = ["kinematics", "context"]

BROKEN = [
    pytest.param(_remove(Path("JIGSAWS")), K, "JIGSAWS data root not found", id="root-missing"),
    pytest.param(_empty_task, K, "task folder 'Suturing' not found", id="root-empty"),
    pytest.param(_no_transcripts, K, "no usable trial", id="no-transcripts"),
    pytest.param(_no_kinematics, K, "no usable trial", id="no-kinematics"),
    pytest.param(
        _edit_line(E003_KIN, 5, lambda ln: ln[16:]), K, "line 5: 75 columns", id="kin-75-columns"
    ),
    pytest.param(
        _edit_line(E003_KIN, 7, lambda ln: ln[:16] + ln), K, "line 7: 77 col", id="kin-77-columns"
    ),
    pytest.param(_truncate_last_line, K, "line 200: truncated last line", id="kin-truncated"),
    pytest.param(
        _edit_line(E003_KIN, 9, _blank_value), K, "line 9: non-numeric value", id="kin-non-numeric"
    ),
    pytest.param(
        _edit_line(E003_KIN, 11, lambda ln: b"nan".rjust(15) + ln[15:]),
        K,
        "line 11: non-finite",
        id="kin-nan",
    ),
    pytest.param(
        _edit_line(E003_KIN, 12, lambda ln: ln[:-16] + b"-inf".rjust(16) + b"\n"),
        K,
        "line 12: non-finite",
        id="kin-inf",
    ),
    pytest.param(_write(E003_KIN, b""), K, "kinematics file is empty", id="kin-empty"),
    pytest.param(
        _replace(C005, b"140 200 G8", b"140 230 G8"),
        K,
        "line 3: transcript references frame 230 but the kinematics have only 200 frames",
        id="tr-beyond",
    ),
    pytest.param(
        _replace(C005, b"57 139 G5", b"57 145 G5"),
        K,
        "line 3: overlapping segments",
        id="tr-overlap",
    ),
    pytest.param(
        _write(B002, b"79 200 G5 \r\n5 78 G1 \r\n"),
        K,
        "line 2: unsorted segments",
        id="tr-unsorted",
    ),
    pytest.param(
        _replace(B002, b"G5", b"G16"),
        K,
        "line 2: unknown gesture label 'G16'",
        id="tr-unknown-label",
    ),
    pytest.param(
        _replace(B002, b"G5", b"X5"), K, "line 2: unknown gesture label 'X5'", id="tr-bad-label"
    ),
    pytest.param(
        _replace(B002, b"5 78", b"5 4"),
        K,
        "line 1: end frame 4 < start frame 5",
        id="tr-end-before-start",
    ),
    pytest.param(
        _replace(B002, b"5 78", b"0 78"), K, "line 1: start frame 0 < 1", id="tr-start-zero"
    ),
    pytest.param(
        _replace(B002, b"5 78 G1", b"5 G1"), K, "line 1: expected 'start end Gk'", id="tr-malformed"
    ),
    pytest.param(_write(B002, b"\r\n"), K, "transcript has no segments", id="tr-empty"),
    pytest.param(
        _replace(TASK / "meta_file_Suturing.txt", b"\tN\t", b"\tX\t"),
        K,
        "line 1: unknown skill level 'X'",
        id="meta-bad-skill",
    ),
    pytest.param(
        _remove(CTX_B001), KC, "context file for trial Suturing_B001 not found", id="ctx-missing"
    ),
    pytest.param(
        _remove(Path("COMPASS/Datasets")),
        KC,
        "COMPASS context folder not found",
        id="ctx-folder-missing",
    ),
    pytest.param(
        _edit_line(CTX_B001, 4, lambda ln: ln.replace(b" 2\r", b"\r", 1)),
        KC,
        "line 4: expected 6 columns",
        id="ctx-columns",
    ),
    pytest.param(
        _edit_line(CTX_B001, 3, lambda ln: ln[:-3] + b"7\r\n"),
        KC,
        "line 3: needle_state = 7 is not a known state",
        id="ctx-state",
    ),
    pytest.param(
        _edit_line(CTX_B001, 2, lambda ln: ln.replace(b"0", b"o", 2)),
        KC,
        "line 2: non-integer value",
        id="ctx-non-numeric",
    ),
]


@pytest.mark.parametrize(("mutate", "mods", "problem"), BROKEN)
def test_broken_input(
    jigsaws_mini: Path, tmp_path: Path, mutate: Mutation, mods: list[str], problem: str
) -> None:
    root = tmp_path / "data"
    shutil.copytree(jigsaws_mini, root)
    bad = mutate(root)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(DataError) as err:
            source(root).load(mods)
    msg = str(err.value)
    assert str(bad) in msg, msg
    assert problem in msg, msg
