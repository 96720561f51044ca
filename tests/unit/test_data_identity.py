"""Data identity (issue 32): a trial is who its ASCII name says, a recording filed twice (exactly
or as a near-copy) is a leak, and the parse cache serves only what it wrote (test_cache.py tests
entries edited in place)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from factories import make_trial

from surgact.commands.check_data import main as check_data
from surgact.data.compass import jigsaws_to_compass
from surgact.data.jigsaws import JigsawsSource
from surgact.data.trial import refuse_duplicate_recordings, same_recordings
from surgact.errors import DataError

KIN = Path("JIGSAWS/Suturing/kinematics/AllGestures")
TRS = Path("JIGSAWS/Suturing/transcriptions")


@pytest.fixture
def mini_copy(jigsaws_mini: Path, tmp_path: Path) -> Path:
    root = tmp_path / "data"
    shutil.copytree(jigsaws_mini, root)
    return root


def _file_as(root: Path, trial: str, name: str, rewrite=None) -> None:
    """Trial ``trial``'s files again under ``name`` (its kinematics rewritten by ``rewrite``)."""
    for folder in (KIN, TRS):
        text = (root / folder / f"{trial}.txt").read_text()
        if folder == KIN and rewrite is not None:
            text = rewrite(text)
        (root / folder / f"{name}.txt").write_text(text, encoding="utf-8")


# -- trial names -----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "name",
    [
        "Suturing_C\u0660\u0660\u0661",  # Arabic-Indic digits: read as C001 by \d and int()
        "Suturing_\uff23001",  # a fullwidth C
        "Suturing_C\u0967\u0966\u0966",  # Devanagari digits
    ],
)
def test_a_trial_name_outside_ascii_is_refused_naming_the_file(mini_copy: Path, name) -> None:
    _file_as(mini_copy, "Suturing_C005", name)
    source = JigsawsSource(str(mini_copy / "JIGSAWS"), surgical_task="Suturing")
    with pytest.raises(DataError) as error:
        source.load(("kinematics",))
    message = str(error.value)
    assert message.startswith(str(mini_copy / TRS / f"{name}.txt")), message
    assert "not an ASCII trial name" in message and "\n" not in message
    assert check_data(["--root", str(mini_copy / "JIGSAWS")]) == 1


def test_a_stray_file_is_still_only_ignored(mini_copy: Path) -> None:
    (mini_copy / TRS / "notes.txt").write_text("not a trial\n")
    with pytest.warns(UserWarning, match="not a Suturing trial name, ignored"):
        names = JigsawsSource(str(mini_copy / "JIGSAWS"), surgical_task="Suturing").trial_names()
    assert "notes" not in names


@pytest.mark.parametrize("name", ["Suturing_C\u0660\u0660\u0661", "Suturing_\uff23001"])
def test_no_context_for_a_non_ascii_trial_name(name: str) -> None:
    with pytest.raises(DataError, match="not a JIGSAWS trial name"):
        jigsaws_to_compass(name)
    assert jigsaws_to_compass("Suturing_C001") == "Suturing_S03_T01"


def test_the_trial_number_of_a_non_ascii_name_is_not_a_number() -> None:
    assert make_trial("Suturing_B\u0660\u0660\u0661").supertrial != "1"
    assert make_trial("Suturing_B001").supertrial == "1"


# -- near-copies -----------------------------------------------------------------------------------
def _reprint(text: str, digits: int) -> str:
    return "\n".join(
        " ".join(f"{float(v):.{digits}g}" for v in line.split()) for line in text.splitlines()
    )


@pytest.mark.parametrize(
    ("rewrite", "kind"),
    [
        (lambda text: _reprint(text, 6), "re-printed with 6 significant digits"),
        (lambda text: _reprint(text, 7), "re-printed with 7 significant digits"),
        (lambda text: text.replace(" ", "  "), "the same values, other spacing"),
    ],
)
def test_a_near_copy_under_another_users_name_is_a_leak(mini_copy: Path, rewrite, kind) -> None:
    _file_as(mini_copy, "Suturing_B001", "Suturing_D001", rewrite)
    trials = JigsawsSource(str(mini_copy / "JIGSAWS"), surgical_task="Suturing").load(
        ("kinematics",)
    )
    with pytest.raises(DataError, match=r"Suturing_B001.txt = .*Suturing_D001.txt") as error:
        refuse_duplicate_recordings(trials)
    assert "identical kinematics under different trial names" in str(error.value), kind
    assert check_data(["--root", str(mini_copy / "JIGSAWS")]) == 1


def test_near_copies_are_grouped_and_other_trials_are_not() -> None:
    base = make_trial("Suturing_B001", n_frames=90, seed=1).kinematics
    arrays = {
        "Suturing_B001": base,
        "Suturing_D001": base + np.float32(5e-5),  # within 1e-4
        "Suturing_E001": base * np.float32(1 + 2e-6),  # within 6 significant digits
        "Suturing_F001": base + np.float32(1e-2),  # another recording
        "Suturing_G001": base[:-1],  # another length
        "Suturing_H001": make_trial("Suturing_H001", n_frames=90, seed=2).kinematics,
    }
    assert same_recordings(arrays) == [["Suturing_B001", "Suturing_D001", "Suturing_E001"]]
    assert same_recordings({k: v for k, v in arrays.items() if k[-4] in "FGH"}) == []


# -- report rows keyed by data identity ------------------------------------------------------------
def test_report_keeps_other_data_settings_apart_and_still_refuses_changed_data(
    tmp_path: Path,
) -> None:
    """CI's tiny synthetic rows (other source settings) get tables of their own beside the full
    synthetic set's; data of the same settings but another content is still refused."""
    import json

    from test_report import write_cell

    from surgact.reporting.cells import ReportError
    from surgact.reporting.tables import build_report

    root = tmp_path / "results"
    for user, base in (("B", 70.0), ("C", 74.0)):
        write_cell(root / "full", "recognition", "k14", user, base, data="synthetic")
        tiny = write_cell(root / "tiny", "recognition", "k14", user, base - 30, data="synthetic")
        result = json.loads(tiny.read_text())
        result["config"]["data"]["users"] = "BC"
        result["data_hash"] = "e" * 64
        tiny.write_text(json.dumps(result))
    report = build_report(root)
    assert len(report.rows) == 2  # one row per data set, never one mixed row
    firsts = [t for t in report.tables if t.name.startswith("table1_synthetic")]
    assert len(firsts) == 2 and len({t.name for t in firsts}) == 2
    assert all("(users=" in t.title for t in firsts), [t.title for t in firsts]
    moved = json.loads(tiny.read_text())
    moved["config"]["data"]["root"] = "/elsewhere"  # a place, not a setting: the same data set
    tiny.write_text(json.dumps(moved))
    assert len(build_report(root).rows) == 2
    write_cell(root / "full", "recognition", "k14", "D", 50.0, data="synthetic", data_hash="f" * 64)
    with pytest.raises(ReportError, match="mixes results of different data"):
        build_report(root)
