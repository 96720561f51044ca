"""Everyday commands: ``surgact --version``, ``bench`` defaults and warnings, the smoke preset,
file modes, and an early stopping that can fire within the default epochs."""

from __future__ import annotations

import os
import shutil
import stat
import warnings

import pytest
from factories import compose_cfg

import surgact
from surgact.commands import bench
from surgact.commands.cli import main as cli
from surgact.utils.provenance import write_json_atomic


def test_version(capsys) -> None:
    assert cli(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"surgact {surgact.__version__}"


def test_bench_latency_help_shows_its_defaults_and_leaves_aoti_out(capsys) -> None:
    with pytest.raises(SystemExit):
        bench.main(["latency", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "(default: eager,export,onnx)" in text and "(default: 300)" in text
    assert "aoti" not in bench.QUICK_BACKENDS


def test_bench_data_warns_once_for_a_trial_without_kinematics(tmp_path, jigsaws_mini) -> None:
    root = tmp_path / "JIGSAWS"
    shutil.copytree(jigsaws_mini / "JIGSAWS", root)
    tdir = root / "Suturing" / "transcriptions"
    shutil.copy(tdir / "Suturing_B001.txt", tdir / "Suturing_D001.txt")
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("default")
        bench.bench_data(str(root), None, ["k14"], repeats=2)  # 2 parses + 1 fill + 2 cached
    missing = [w for w in seen if "Suturing_D001: transcript present" in str(w.message)]
    assert len(missing) == 1, [str(w.message) for w in seen]


def test_result_files_get_the_umask_mode(tmp_path) -> None:
    before = os.umask(0o022)
    try:
        path = write_json_atomic(tmp_path / "r.json", {"a": 1})
        assert stat.S_IMODE(path.stat().st_mode) == 0o644
        os.umask(0o077)
        private = write_json_atomic(tmp_path / "p.json", {"a": 1})
        assert stat.S_IMODE(private.stat().st_mode) == 0o600  # a stricter umask is kept
    finally:
        os.umask(before)


def test_smoke_preset_is_one_short_fold_over_the_defaults() -> None:
    cfg = compose_cfg("experiment=smoke")
    assert (cfg.fold, cfg.trainer.max_epochs, cfg.data.name) == ("B", 1, "synthetic")
    assert cfg.data.trials_per_user == [2, 2]
    assert compose_cfg("experiment=smoke", "features=k14").features.name == "k14"


def test_early_stopping_can_fire_within_the_default_epochs() -> None:
    cfg = compose_cfg()
    assert cfg.callbacks.early_stopping.patience < cfg.trainer.max_epochs
