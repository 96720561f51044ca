"""JIGSAWS column map, parsers and JigsawsSource on the mini fixture (broken copies of it:
test_jigsaws_errors.py)."""

from __future__ import annotations

import shutil
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from surgact.data import jigsaws_format
from surgact.data.jigsaws import JigsawsSource
from surgact.data.jigsaws_format import COLUMNS, K14, K38, K76, TOOLTIP_POSITIONS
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
    assert jigsaws_format.N_COLUMNS == len(COLUMNS) == len(set(COLUMNS)) == 76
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
    assert jigsaws_format.TRAJECTORY_NAMES == ("x1", "y1", "z1", "x2", "y2", "z2")
    assert jigsaws_format.column_index("psm_right_pos_z") == 59
    with pytest.raises(ConfigError):
        jigsaws_format.column_index("psm_middle_pos_x")


# -- parsers on the fixture ---------------------------------------------------------------------
def test_read_kinematics(jigsaws_mini: Path) -> None:
    path = jigsaws_mini / KIN / "Suturing_B001.txt"
    kin = jigsaws_format.read_kinematics(path)
    assert kin.shape == (200, 76) and kin.dtype == np.float32
    first = [float(v) for v in path.read_text().splitlines()[0].split()]
    np.testing.assert_array_equal(kin[0], np.asarray(first, np.float32))
    assert kin[0, 0] == np.float32(0.103402)


def test_read_transcript_is_one_based(jigsaws_mini: Path) -> None:
    # Suturing_B002 begins "5 78 G1", "79 200 G5": frame 5 (1-based) is index 4.
    path = jigsaws_mini / TRS / "Suturing_B002.txt"
    first = path.read_text().splitlines()[0].split()
    assert first == ["5", "78", "G1"]
    g = jigsaws_format.read_transcript(path, 200)
    assert g.shape == (200,) and g.dtype == np.int64
    assert (g[:4] == UNLABELED).all() and g[4] == 1 and g[77] == 1
    assert g[78] == 5 and g[199] == 5
    b001 = jigsaws_format.read_transcript(jigsaws_mini / TRS / "Suturing_B001.txt", 210)
    assert (b001[:79] == UNLABELED).all() and (b001[79:200] == 1).all()
    assert (b001[200:] == UNLABELED).all()


def test_read_transcript_allowed_set(jigsaws_mini: Path) -> None:
    path = jigsaws_mini / TRS / "Suturing_C005.txt"  # G1, G5, G8
    jigsaws_format.read_transcript(path, 200, gestures={1, 5, 8})
    with pytest.raises(DataError, match="line 3: unknown gesture label 'G8'"):
        jigsaws_format.read_transcript(path, 200, gestures={1, 5})


def test_read_meta(jigsaws_mini: Path) -> None:
    meta = jigsaws_format.read_meta(jigsaws_mini / TASK / "meta_file_Suturing.txt")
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
        calls.append((modality, str(root), tolerance))
        for t in trials:
            t.video[modality] = np.zeros((t.n_frames, 3), np.float32)

    monkeypatch.setattr(video, "attach_video", fake)
    src = source(jigsaws_mini, video={"vspatial": "/feats/spatial"}, video_tolerance=3)
    trials = src.load(["kinematics", "vspatial"])
    assert calls == [("vspatial", "/feats/spatial", 3)]
    assert trials[0].video["vspatial"].shape == (200, 3)


# -- missing settings ---------------------------------------------------------------------------
KC = ["kinematics", "context"]


def test_read_kinematics_missing(tmp_path: Path) -> None:
    path = tmp_path / "Suturing_B001.txt"
    with pytest.raises(DataError, match="kinematics file not found") as err:
        jigsaws_format.read_kinematics(path)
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
@pytest.mark.slow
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
