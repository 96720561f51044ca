"""JIGSAWS column map, parsers and JigsawsSource: the real-data fixture and broken copies of it."""

from __future__ import annotations

import shutil
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from surgact.data import jigsaws
from surgact.data.jigsaws import COLUMNS, K14, K38, K76, TOOLTIP_POSITIONS, JigsawsSource
from surgact.data.trial import UNLABELED
from surgact.errors import ConfigError, DataError

TASK = Path("JIGSAWS/Suturing")
KIN = TASK / "kinematics/AllGestures"
TRS = TASK / "transcriptions"
CTX = Path("COMPASS/Datasets/dV/Suturing/transcriptions")
MINI_TRIALS = ["Suturing_B001", "Suturing_B002", "Suturing_C005", "Suturing_E003"]


def source(root: Path, **kw: object) -> JigsawsSource:
    """A source over a copy laid out like the fixture (``JIGSAWS/`` + ``COMPASS/``)."""
    kw.setdefault("compass_root", str(root / "COMPASS"))
    return JigsawsSource(str(root / "JIGSAWS"), **kw)  # type: ignore[arg-type]


# -- column map ---------------------------------------------------------------------------------
def test_column_map() -> None:
    assert jigsaws.N_COLUMNS == len(COLUMNS) == len(set(COLUMNS)) == 76
    assert K76 == tuple(range(76)) and K38 == tuple(range(38, 76))
    assert COLUMNS[0] == "mtm_left_pos_x" and COLUMNS[19] == "mtm_right_pos_x"
    assert COLUMNS[38] == "psm_left_pos_x" and COLUMNS[57] == "psm_right_pos_x"
    assert COLUMNS[56] == "psm_left_gripper_angle" and COLUMNS[75] == "psm_right_gripper_angle"
    k14 = [COLUMNS[i] for i in K14]
    assert k14[:7] == [
        "psm_left_pos_x",
        "psm_left_pos_y",
        "psm_left_pos_z",
        "psm_left_lin_vel_x",
        "psm_left_lin_vel_y",
        "psm_left_lin_vel_z",
        "psm_left_gripper_angle",
    ]
    assert k14[7:] == [n.replace("left", "right") for n in k14[:7]]
    assert TOOLTIP_POSITIONS == (38, 39, 40, 57, 58, 59)
    assert jigsaws.TRAJECTORY_NAMES == ("x1", "y1", "z1", "x2", "y2", "z2")
    assert jigsaws.column_index("psm_right_pos_z") == 59
    with pytest.raises(ConfigError):
        jigsaws.column_index("psm_middle_pos_x")


# -- parsers on the fixture ---------------------------------------------------------------------
def test_read_kinematics(jigsaws_mini: Path) -> None:
    path = jigsaws_mini / KIN / "Suturing_B001.txt"
    kin = jigsaws.read_kinematics(path)
    assert kin.shape == (200, 76) and kin.dtype == np.float32
    first = [float(v) for v in path.read_text().splitlines()[0].split()]
    np.testing.assert_array_equal(kin[0], np.asarray(first, np.float32))
    assert kin[0, 0] == np.float32(0.103402)


def test_read_transcript_is_one_based(jigsaws_mini: Path) -> None:
    # Suturing_B002 begins "5 78 G1", "79 200 G5": frame 5 (1-based) is index 4.
    path = jigsaws_mini / TRS / "Suturing_B002.txt"
    first = path.read_text().splitlines()[0].split()
    assert first == ["5", "78", "G1"]
    g = jigsaws.read_transcript(path, 200)
    assert g.shape == (200,) and g.dtype == np.int64
    assert (g[:4] == UNLABELED).all() and g[4] == 1 and g[77] == 1
    assert g[78] == 5 and g[199] == 5
    b001 = jigsaws.read_transcript(jigsaws_mini / TRS / "Suturing_B001.txt", 210)
    assert (b001[:79] == UNLABELED).all() and (b001[79:200] == 1).all()
    assert (b001[200:] == UNLABELED).all()


def test_read_transcript_allowed_set(jigsaws_mini: Path) -> None:
    path = jigsaws_mini / TRS / "Suturing_C005.txt"  # G1, G5, G8
    jigsaws.read_transcript(path, 200, gestures={1, 5, 8})
    with pytest.raises(DataError, match="line 3: unknown gesture label 'G8'"):
        jigsaws.read_transcript(path, 200, gestures={1, 5})


def test_read_meta(jigsaws_mini: Path) -> None:
    meta = jigsaws.read_meta(jigsaws_mini / TASK / "meta_file_Suturing.txt")
    assert meta == {
        "Suturing_B001": ("N", 13.0),
        "Suturing_B002": ("N", 17.0),
        "Suturing_C005": ("I", 17.0),
        "Suturing_E003": ("E", 19.0),
    }


def test_load_fixture(jigsaws_mini: Path) -> None:
    trials = source(jigsaws_mini).load(["kinematics", "context"])
    assert [t.name for t in trials] == MINI_TRIALS
    assert [t.user for t in trials] == ["B", "B", "C", "E"]
    assert [t.skill for t in trials] == ["N", "N", "I", "E"]
    for t in trials:
        assert t.kinematics.shape == (200, 76) and t.gestures.shape == (200,)
        assert t.context is not None and t.context.shape == (200, 5)
        assert set(t.sources) == {"kinematics", "gestures", "meta", "context"}
        assert Path(t.sources["kinematics"]).name == f"{t.name}.txt"
    assert Path(trials[0].sources["context"]).name == "Suturing_S02_T01.txt"
    assert trials[0].context[0].tolist() == [0, 0, 0, 2, 2]
    no_ctx = source(jigsaws_mini).load(["kinematics"])
    assert all(t.context is None and "context" not in t.sources for t in no_ctx)


def test_fingerprint(jigsaws_mini: Path, tmp_path: Path) -> None:
    fp = source(jigsaws_mini).fingerprint(["kinematics"])
    assert len(fp) == 64 and fp == source(jigsaws_mini).fingerprint(["kinematics"])
    assert fp != source(jigsaws_mini).fingerprint(["kinematics", "context"])
    copy = tmp_path / "copy"
    shutil.copytree(jigsaws_mini, copy)
    assert source(copy).fingerprint(["kinematics"]) == fp  # location-independent
    path = copy / CTX / "Suturing_S02_T01.txt"
    assert source(copy).fingerprint(["kinematics"]) == fp  # context not requested
    path.write_bytes(path.read_bytes().replace(b"0 0 0 0 2 2", b"0 0 0 0 2 1", 1))
    assert source(copy).fingerprint(["kinematics", "context"]) != source(jigsaws_mini).fingerprint(
        ["kinematics", "context"]
    )
    kin = copy / KIN / "Suturing_E003.txt"
    data = bytearray(kin.read_bytes())
    data[20] = ord("9") if data[20] != ord("9") else ord("8")
    kin.write_bytes(bytes(data))
    assert source(copy).fingerprint(["kinematics"]) != fp


def test_unlabeled_kinematics_ignored_and_unlabeled_trial_skipped(
    jigsaws_mini: Path, tmp_path: Path
) -> None:
    root = tmp_path / "d"
    shutil.copytree(jigsaws_mini, root)
    # H002-like: kinematics without a transcript -> ignored silently.
    shutil.copy(root / KIN / "Suturing_B001.txt", root / KIN / "Suturing_H002.txt")
    # G001-like: transcript without kinematics -> skipped with a warning naming it.
    shutil.copy(root / TRS / "Suturing_B001.txt", root / TRS / "Suturing_G001.txt")
    with pytest.warns(UserWarning, match="Suturing_G001"):
        trials = source(root).load(["kinematics"])
    assert [t.name for t in trials] == MINI_TRIALS


def test_video_is_delegated(jigsaws_mini: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import surgact.data.video as video

    calls: list[tuple[str, str, int]] = []

    def fake(trials: list, modality: str, root: str, *, tolerance: int = 5, **_: object) -> None:
        calls.append((modality, root, tolerance))
        for t in trials:
            t.video[modality] = np.zeros((t.n_frames, 3), np.float32)

    monkeypatch.setattr(video, "attach_video", fake)
    src = source(jigsaws_mini, video={"vspatial": "/feats/spatial"}, video_tolerance=3)
    trials = src.load(["kinematics", "vspatial"])
    assert calls == [("vspatial", "/feats/spatial", 3)]
    assert trials[0].video["vspatial"].shape == (200, 3)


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


def test_read_kinematics_missing(tmp_path: Path) -> None:
    path = tmp_path / "Suturing_B001.txt"
    with pytest.raises(DataError, match="kinematics file not found") as err:
        jigsaws.read_kinematics(path)
    assert str(path) in str(err.value)


def test_context_needs_compass_root(jigsaws_mini: Path) -> None:
    with pytest.raises(ConfigError, match="feature c needs data.compass_root"):
        JigsawsSource(str(jigsaws_mini / "JIGSAWS")).load(KC)


@pytest.mark.parametrize("modality", ["vres", "vspatial", "vseg"])
def test_video_needs_a_root(jigsaws_mini: Path, modality: str) -> None:
    src = source(jigsaws_mini, video={modality: None})
    with pytest.raises(ConfigError, match=f"data.video.{modality}") as err:
        src.load(["kinematics", modality])
    assert "no video features ship with the JIGSAWS kinematics" in str(err.value)
    with pytest.raises(ConfigError, match=f"data.video.{modality}"):
        source(jigsaws_mini).fingerprint(["kinematics", modality])


def test_unknown_modality(jigsaws_mini: Path) -> None:
    with pytest.raises(ConfigError, match="unknown modality 'audio'"):
        source(jigsaws_mini).load(["kinematics", "audio"])


# -- the full real data -------------------------------------------------------------------------
@pytest.mark.realdata
def test_load_all_real_trials(shared_data: Path) -> None:
    src = JigsawsSource(str(shared_data / "JIGSAWS"), compass_root=str(shared_data / "COMPASS"))
    t0 = time.perf_counter()
    with pytest.warns(UserWarning, match="Suturing_G001") as record:
        trials = src.load(KC)
    elapsed = time.perf_counter() - t0
    assert len(record) == 1
    names = [t.name for t in trials]
    assert len(trials) == 38 and names == sorted(names)
    assert "Suturing_G001" not in names and "Suturing_H002" not in names
    assert sorted({t.user for t in trials}) == list("BCDEFGHI")
    ids = set(np.unique(np.concatenate([t.gestures for t in trials])).tolist()) - {UNLABELED}
    assert ids <= {1, 2, 3, 4, 5, 6, 8, 9, 10, 11}
    assert all(t.context is not None and t.context.shape == (t.n_frames, 5) for t in trials)
    assert all(t.skill in ("N", "I", "E") for t in trials)
    lengths = [t.n_frames for t in trials]
    t1 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fp = src.fingerprint(KC)
    print(
        f"\nloaded 38 real trials with context in {elapsed:.2f} s "
        f"(frames {min(lengths)}..{max(lengths)}); fingerprint {fp[:12]} in "
        f"{time.perf_counter() - t1:.2f} s"
    )
